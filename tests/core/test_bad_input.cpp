// Property tests of the public entry points with random bad input: random sizes, NaN/inf patterns, random
// bytes and mutated files. Every call must either succeed (with finite results where a result is a number) or
// throw darkhole::Error; anything else (another exception, a crash, a sanitizer report) fails the suite.

#include <doctest/doctest.h>

#include <fstream>
#include <source_location>
#include <random>

#include "darkhole/darkhole.hpp"
#include "darkhole/io/io.hpp"
#include "test_support.hpp"

using namespace darkhole;
namespace fs = std::filesystem;

namespace {

/// Counts of what a property test threw at an entry point and how it answered.
struct Tally {
    long tried = 0, accepted = 0, rejected = 0;
    void report(const char* what) const {
        MESSAGE(std::string(what), ": ", tried, " inputs, ", accepted, " accepted, ", rejected, " rejected with darkhole::Error");
    }
};

/// Calls `f`; a darkhole::Error is a rejection, any other exception a test failure.
template <class F>
void attempt(Tally& t, F&& f, const std::source_location where = std::source_location::current()) {
    INFO("attempt at line " << where.line());
    ++t.tried;
    try {
        f();
        ++t.accepted;
    } catch (const Error&) {
        ++t.rejected;
    } catch (const std::exception& e) {
        const std::string message = std::string("not a darkhole::Error: ") + typeid(e).name() + ": " + e.what();
        FAIL(message);
    }
}

/// Checks a result that has been computed (a throw inside CHECK would count as a failure, not a rejection).
template <class T>
void check_finite(const T& array) {
    CHECK(array.allFinite());
}

/// Random values that break things: NaN, ±inf, zero, negatives, extremes, and ordinary numbers.
struct Chaos {
    std::mt19937_64 engine;
    explicit Chaos(std::uint64_t seed) : engine(seed) {}
    double value() {
        constexpr double nan = std::numeric_limits<double>::quiet_NaN(), inf = std::numeric_limits<double>::infinity();
        switch (std::uniform_int_distribution<int>(0, 9)(engine)) {
            case 0: return nan;
            case 1: return inf;
            case 2: return -inf;
            case 3: return 0.0;
            case 4: return -1.0;
            case 5: return 1e300;
            case 6: return 1e-300;
            case 7: return std::normal_distribution<double>(0, 1)(engine);
            default: return std::uniform_real_distribution<double>(0, 2)(engine);
        }
    }
    /// Mostly `good`, sometimes a bad value.
    double around(double good) { return coin(0.7) ? good * std::uniform_real_distribution<double>(0.5, 1.5)(engine) : value(); }
    int size(int typical) {
        switch (std::uniform_int_distribution<int>(0, 5)(engine)) {
            case 0: return 0;
            case 1: return std::uniform_int_distribution<int>(-3, 1)(engine);
            case 2: return typical + std::uniform_int_distribution<int>(-2, 2)(engine);
            default: return typical;
        }
    }
    /// A size for an array the test itself builds: never negative.
    Eigen::Index dim(int typical) { return std::max(0, size(typical)); }
    bool coin(double p = 0.5) { return std::bernoulli_distribution(p)(engine); }
    int integer(int lo, int hi) { return std::uniform_int_distribution<int>(lo, hi)(engine); }
    /// An image of about `rows` × `cols` with a few bad values sprinkled in.
    Image image(int rows, int cols, double fill = 1.0) {
        Image m = Image::Constant(std::max(0, size(rows)), std::max(0, size(cols)), fill);
        if (m.size() > 0 && coin())
            for (int i = 0; i < integer(1, 4); ++i) m(integer(0, static_cast<int>(m.size()) - 1)) = value();
        return m;
    }
    Vector vector(Eigen::Index n, double scale = 1e-9) {
        Vector v = Vector::Constant(std::max(0, size(static_cast<int>(n))), 0.0);
        for (Eigen::Index i = 0; i < v.size(); ++i) v(i) = scale * std::normal_distribution<double>(0, 1)(engine);
        if (v.size() > 0 && coin(0.3)) v(integer(0, static_cast<int>(v.size()) - 1)) = value();
        return v;
    }
};

/// A small, valid Lyot-coronagraph model to throw bad arguments at.
struct SmallModel {
    PupilGrid pupil{32, 8.0};
    FocalGrid detector{3.0, 24};
    Image aperture = circular_aperture(pupil);
    OpticalModel<LyotCoronagraph> model{LyotCoronagraph(pupil, detector, OpaqueDisk(1.5), lyot_stop(pupil, {.spider_width = 0})), aperture,
                                        DeformableMirror(pupil, {.actuators_across = 10, .pitch = 1.0 / 9}), 1.6e-6};
    Region dh = half_dark_hole(detector, Side::right, 1.5, 2.5, 5.0);
};

}  // namespace

TEST_CASE("grids, masks and DM geometries: random and non-finite parameters are accepted or rejected, never a crash") {
    Chaos chaos(1);
    Tally grids, masks, mirrors;
    for (int n = 0; n < 1000; ++n) {
        attempt(grids, [&] { PupilGrid(chaos.coin(0.1) ? 1 << 20 : chaos.size(40), chaos.around(8.0), chaos.coin(0.8) ? 0 : chaos.size(48)); });
        attempt(grids, [&] { FocalGrid(chaos.around(3.0), chaos.size(20), chaos.coin(0.1) ? 1 << 20 : chaos.size(20), chaos.coin() ? 0 : chaos.value(), 0.0); });
        attempt(grids, [&] { AngularScale(chaos.around(1.6e-6), chaos.around(8.0)); });
        const PupilGrid grid(24, 8.0, 28);
        attempt(masks, [&] { check_finite(circular_aperture(grid, chaos.around(1.0), chaos.coin() ? 0 : chaos.value())); });
        attempt(masks, [&] { check_finite(annular_aperture(grid, chaos.around(1.0), chaos.around(0.2))); });
        attempt(masks, [&] { check_finite(spider(grid, chaos.value(), 0, 0.5, chaos.value(), chaos.around(0.02))); });
        attempt(masks, [&] {
            check_finite(lyot_stop(grid, {.outer_diameter = chaos.around(0.96), .obstruction_diameter = chaos.around(0.2),
                                   .spider_width = chaos.around(0.025), .patches = {{chaos.value(), 0.1, chaos.around(0.05)}}})
                      );
        });
        attempt(masks, [&] { check_finite(vlt_pupil(grid, {.obstruction_diameter_m = chaos.around(1.116), .spider_width_m = chaos.around(0.04)})); });
        attempt(masks, [&] { check_finite(transmission_map(chaos.image(28, 28), grid)); });
        attempt(masks, [&] { OpaqueDisk(chaos.around(1.5), chaos.coin(0.7) ? 8.0 : chaos.value()); });
        const FocalGrid focal(3.0, 20);
        attempt(masks, [&] { half_dark_hole(focal, chaos.coin() ? Side::left : Side::right, chaos.around(1.0), chaos.around(2.0), chaos.around(4.0)); });
        attempt(masks, [&] { annulus(focal, chaos.around(1.0), chaos.around(3.0)); });
        attempt(masks, [&] { rectangle(focal, chaos.value(), chaos.value(), chaos.value(), chaos.value()); });
        attempt(masks, [&] { Region(focal, BoolMap::Constant(chaos.dim(20), chaos.dim(20), chaos.coin())); });
        attempt(mirrors, [&] {
            DmGeometry g{.actuators_across = chaos.size(8), .pitch = chaos.around(1.0 / 7), .coupling = chaos.around(0.3),
                         .support_radius = chaos.around(3.0), .active_margin = chaos.around(1.0)};
            if (chaos.coin(0.3)) g.dead.push_back({chaos.integer(-2, 70), chaos.value()});
            const DeformableMirror dm(grid, g);
            const Vector command = chaos.vector(dm.actuator_count());
            const Image surface = dm.surface(command);
            check_finite(surface);
        });
    }
    grids.report("grids");
    masks.report("masks and regions");
    mirrors.report("DM geometries and commands");
    CHECK(grids.rejected > 0);
    CHECK(masks.rejected > 0);
    CHECK(mirrors.rejected > 0);
    CHECK(mirrors.accepted > 0);
}

TEST_CASE("models, Jacobians, EFC, pair-wise probing and the loop: random bad arguments give darkhole::Error") {
    const SmallModel s;
    const auto& model = s.model;
    const Jacobian g = jacobian(model, s.dh, model.flat_command());
    const auto n_act = model.dm().actuator_count();
    const auto n_dh = s.dh.count();
    Chaos chaos(2);
    Tally optics, control, estimation, loop;
    for (int n = 0; n < 400; ++n) {
        attempt(optics, [&] {
            OpticalModel<LyotCoronagraph> m(model.coronagraph(), chaos.image(32, 32), model.dm(), chaos.around(1.6e-6));
            check_finite(m.normalized_intensity(m.flat_command()));
        });
        attempt(optics, [&] { check_finite(model.normalized_intensity(chaos.vector(n_act))); });
        attempt(optics, [&] { (void)model.with_aberrations({.log_amplitude = chaos.image(32, 32, 0.0), .phase = chaos.image(32, 32, 0.0)}); });
        attempt(optics, [&] {
            const FocalGrid other(chaos.coin() ? 3.0 : 2.0, chaos.coin() ? 24 : 20);
            const Region r = chaos.coin() ? Region(other, BoolMap::Constant(other.rows(), other.cols(), chaos.coin(0.8))) : s.dh;
            check_finite(jacobian(model, r, chaos.vector(n_act)).matrix);
        });

        attempt(control, [&] {
            Jacobian bad = g;
            if (chaos.coin()) bad.matrix(chaos.integer(0, static_cast<int>(bad.matrix.size()) - 1)) = chaos.value();
            if (chaos.coin(0.2)) bad.matrix.conservativeResize(bad.matrix.rows() - 1, Eigen::NoChange);
            if (chaos.coin(0.2)) bad.matrix.setZero();
            Efc<TruncatedSvd> efc(bad, {chaos.integer(-5, 400)},
                                  {.gain = chaos.around(0.5), .stroke_limit_m = chaos.coin() ? 0.0 : chaos.value(),
                                   .step_limit_m = chaos.coin() ? 0.0 : chaos.value()});
            FieldEstimate e{.field = ComplexVector::Constant(chaos.dim(static_cast<int>(n_dh)), Complex(1e-3, 0)),
                            .valid = Eigen::Array<bool, Eigen::Dynamic, 1>::Constant(chaos.dim(static_cast<int>(n_dh)), chaos.coin(0.8))};
            if (e.field.size() > 0 && chaos.coin(0.3)) e.field(0) = Complex(chaos.value(), 0);
            const Correction c = efc.correct(e, chaos.vector(n_act));
            check_finite(c.command);
        });
        attempt(control, [&] { Efc<Tikhonov> efc(g, {chaos.value()}, {.rank_threshold = chaos.coin(0.7) ? 1e-7 : chaos.value()}); });

        attempt(estimation, [&] {
            Eigen::MatrixXcd fields = Eigen::MatrixXcd::Random(chaos.dim(50), chaos.dim(3));
            if (fields.size() > 0 && chaos.coin()) fields(0) = Complex(chaos.value(), chaos.value());
            const PairwiseInversion inversion(fields, chaos.around(20.0));
            Eigen::MatrixXd differences = Eigen::MatrixXd::Random(chaos.dim(static_cast<int>(fields.rows())), chaos.dim(static_cast<int>(fields.cols())));
            ComplexVector out;
            Eigen::Array<bool, Eigen::Dynamic, 1> valid;
            inversion.estimate(differences, out, valid);
            for (Eigen::Index p = 0; p < out.size(); ++p)
                if (valid(p)) CHECK(std::isfinite(std::abs(out(p))));
        });
        attempt(estimation, [&] {
            std::vector<Vector> probes;
            for (int k = 0; k < chaos.integer(0, 3); ++k) probes.push_back(chaos.coin(0.2) ? Vector::Zero(n_act) : chaos.vector(n_act, 20e-9));
            PairwiseEstimator estimator(model, chaos.coin(0.9) ? s.dh : Region(s.detector, BoolMap::Constant(24, 24, false)), probes,
                                        {.max_condition = chaos.around(20.0), .saturation = chaos.coin() ? 1.0 : chaos.value(),
                                         .outlier_factor = chaos.coin() ? 0.0 : chaos.value()});
            std::vector<Image> images;
            for (int i = 0; i < chaos.size(static_cast<int>(2 * probes.size())); ++i) images.push_back(chaos.image(24, 24, 1e-5));
            const FieldEstimate e = estimator.estimate_from(images);
            for (Eigen::Index p = 0; p < e.field.size(); ++p)
                if (e.valid(p)) CHECK(std::isfinite(std::abs(e.field(p))));
        });
        attempt(estimation, [&] {
            SimulatedInstrument instrument(model, {.peak_photons_per_second = chaos.coin() ? 1e9 : chaos.value(), .exposure_s = chaos.around(1.0),
                                                   .read_noise_e = chaos.coin() ? 0.0 : chaos.value(), .background_e_per_s = chaos.coin() ? 0.0 : chaos.value()});
            check_finite(instrument.image(model.flat_command()));
        });
        attempt(estimation, [&] {
            const Image image = chaos.image(24, 24, 1e-6);
            const double mean = mean_normalized_intensity(image, s.dh);
            CHECK(std::isfinite(mean));
            const ContrastCurve c = contrast_curve(image, s.dh, chaos.around(1.0), chaos.integer(-2, 6));
            for (double v : c.sigma) CHECK(!std::isnan(v));
        });

        attempt(loop, [&] {
            SimulatedInstrument instrument(model);
            PerfectEstimator estimator(s.dh);
            Efc<Tikhonov> efc(g, {1e-2});
            LoopOptions<Tikhonov> options{.iterations = chaos.integer(-1, 2), .relinearize_every = chaos.integer(-1, 1),
                                          .max_rising_iterations = chaos.integer(-1, 2), .max_rise_factor = chaos.coin() ? 0.0 : chaos.value(),
                                          .gain_backoff = chaos.around(0.5)};
            if (chaos.coin()) options.jacobian = [&](const Vector& c) { return jacobian(model, s.dh, c); };
            const auto records = run_dark_hole_loop(instrument, estimator, efc, chaos.vector(n_act), options);
            for (const auto& r : records) check_finite(r.command);
        });
    }
    optics.report("optical model, propagation, Jacobian");
    control.report("EFC");
    estimation.report("PW inversion and estimator, simulated instrument, metrics");
    loop.report("loop options and start commands");
    for (const Tally* t : {&optics, &control, &estimation, &loop}) {
        CHECK(t->rejected > 0);
        CHECK(t->accepted > 0);
    }
}

namespace {
std::string read_bytes(const fs::path& p) {
    std::ifstream in(p, std::ios::binary);
    return {std::istreambuf_iterator<char>(in), {}};
}
void write_bytes(const fs::path& p, const std::string& bytes) {
    std::ofstream out(p, std::ios::binary);
    out << bytes;
}
/// Every reader of FITS input, on one file.
void read_everything(Tally& t, const fs::path& file) {
    attempt(t, [&] { (void)read_fits(file); });
    attempt(t, [&] { (void)read_fits_image(file, 16, 16); });
    attempt(t, [&] { (void)read_fits_extensions(file); });
    attempt(t, [&] { (void)read_checkpoint(file); });
}
}  // namespace

TEST_CASE("random bytes and mutated FITS files (images, cubes, checkpoints) give FileError, never a crash") {
    const fs::path dir = test::scratch("fuzz_fits");
    Image image(16, 16);
    for (Eigen::Index i = 0; i < image.size(); ++i) image(i) = static_cast<double>(i);
    write_fits(dir / "image.fits", image, {{"WAVELEN", 1.6e-6, "m"}, {"NAME", std::string("test"), ""}});
    write_fits(dir / "cube.fits", std::vector<Image>{image, image}, {});
    LoopCheckpoint state;
    state.records.resize(2);
    state.records[1].iteration = 1;
    for (auto& r : state.records) r.command = Vector::Zero(5), r.image = image;
    state.records[1].estimate = {.field = ComplexVector::Constant(7, Complex(1, 2)), .valid = Eigen::Array<bool, Eigen::Dynamic, 1>::Constant(7, true)};
    state.command = state.best_command = Vector::Zero(5);
    write_checkpoint(dir / "checkpoint.fits", state);
    REQUIRE(read_checkpoint(dir / "checkpoint.fits").state.records.size() == 2);

    std::mt19937_64 engine(3);
    Tally random_bytes, mutated;
    const fs::path junk = dir / "junk.fits";
    for (int n = 0; n < 200; ++n) {
        std::string bytes(std::uniform_int_distribution<int>(0, 12000)(engine), '\0');
        for (char& c : bytes) c = static_cast<char>(engine());
        if (n % 4 == 0) bytes.replace(0, std::min<std::size_t>(bytes.size(), 10), "SIMPLE  = ");  // get past the first check
        write_bytes(junk, bytes);
        read_everything(random_bytes, junk);
    }
    for (const char* name : {"image.fits", "cube.fits", "checkpoint.fits"}) {
        const std::string original = read_bytes(dir / name);
        for (int n = 0; n < 150; ++n) {
            std::string bytes = original;
            switch (n % 3) {
                case 0:  // flip bytes, mostly in the headers (the first 2880-byte block of each HDU)
                    for (int k = 0; k < 1 + n % 7; ++k) {
                        const auto at = std::uniform_int_distribution<std::size_t>(0, std::min<std::size_t>(bytes.size() - 1, 2880 * (1 + n % 4)))(engine);
                        bytes[at] = static_cast<char>(engine());
                    }
                    break;
                case 1:  // truncate
                    bytes.resize(std::uniform_int_distribution<std::size_t>(0, bytes.size() - 1)(engine));
                    break;
                default: {  // a header card rewritten with a random size or type
                    const char* cards[] = {"NAXIS1  =                -16", "NAXIS2  =         2147483647", "BITPIX  =                  7",
                                           "NAXIS   =                  9", "NAXIS3  =                  0", "EXTEND  = 'yes'              "};
                    const auto card = std::uniform_int_distribution<std::size_t>(0, bytes.size() / 80 - 1)(engine);
                    const std::string text = cards[n % 6];
                    bytes.replace(card * 80, text.size(), text);
                }
            }
            write_bytes(junk, bytes);
            read_everything(mutated, junk);
        }
    }
    random_bytes.report("random bytes as FITS");
    mutated.report("mutated FITS files");
    CHECK(random_bytes.rejected > 0);
    CHECK(mutated.rejected > 0);
    CHECK(mutated.accepted > 0);  // some mutations are harmless (a changed data value)

    Tally writes;
    for (int n = 0; n < 100; ++n) {
        Chaos chaos(static_cast<std::uint64_t>(n));
        attempt(writes, [&] {
            std::vector<Image> planes;
            for (int k = 0; k < chaos.integer(0, 3); ++k) planes.push_back(chaos.image(4, 4));
            FitsHeader header;
            if (chaos.coin(0.3)) header.push_back({std::string(static_cast<std::size_t>(chaos.integer(0, 10)), 'K'), 1.0, ""});
            write_fits(dir / "written.fits", planes, header);
        });
    }
    writes.report("write_fits with random planes and keywords");
    CHECK(writes.rejected > 0);
    for (const auto& e : fs::directory_iterator(dir)) CHECK(e.path().filename().string().find(".tmp-") == std::string::npos);
}

TEST_CASE("the bad inputs the reliability issue lists are rejected with a message naming the argument") {
    const SmallModel s;
    const auto& model = s.model;
    const auto n = model.dm().actuator_count();
    Vector nan_command = model.flat_command();
    nan_command(3) = std::numeric_limits<double>::quiet_NaN();
    Image nan_pupil = s.aperture;
    nan_pupil(16, 16) = std::numeric_limits<double>::quiet_NaN();
    const Region empty(s.detector, BoolMap::Constant(24, 24, false));
    const auto probes = actuator_pokes(model.dm(), {44, 45}, 20e-9);
    const Jacobian g = jacobian(model, s.dh, model.flat_command());

    CHECK_THROWS_WITH_AS(model.normalized_intensity(Vector::Zero(n + 1)), doctest::Contains("command: expected 100 heights"), Error);
    CHECK_THROWS_WITH_AS(model.normalized_intensity(nan_command), doctest::Contains("command"), Error);
    CHECK_THROWS_WITH_AS(jacobian(model, s.dh, nan_command), doctest::Contains("command"), Error);
    CHECK_THROWS_WITH_AS(OpticalModel<LyotCoronagraph>(model.coronagraph(), nan_pupil, model.dm(), 1.6e-6),
                         doctest::Contains("OpticalModel entrance_amplitude"), Error);
    CHECK_THROWS_WITH_AS(PairwiseEstimator(model, s.dh, {probes[0], Vector::Zero(n)}), doctest::Contains("not all zero"), Error);
    CHECK_THROWS_WITH_AS(PairwiseEstimator(model, empty, probes), doctest::Contains("at least one pixel"), Error);
    CHECK_THROWS_WITH_AS(jacobian(model, empty, model.flat_command()), doctest::Contains("dark_hole"), Error);
    CHECK_THROWS_WITH_AS(Efc<TruncatedSvd>(g, {100000}), doctest::Contains("TruncatedSvd modes: expected at most the rank"), Error);
    CHECK_THROWS_WITH_AS(SimulatedInstrument(model, {.exposure_s = -1}), doctest::Contains("NoiseOptions exposure_s"), Error);
    // a Jacobian of another dark hole than the estimator's
    Efc<Tikhonov> efc(jacobian(model, annulus(s.detector, 1.5, 3.0), model.flat_command()), {1e-2});
    SimulatedInstrument instrument(model);
    PairwiseEstimator estimator(model, s.dh, probes);
    CHECK_THROWS_WITH_AS(efc.correct(estimator.estimate(instrument, model.flat_command()), model.flat_command()),
                         doctest::Contains("Efc estimate: expected"), Error);
    CHECK_THROWS_WITH_AS(efc.correct(estimator.estimate(instrument, model.flat_command()), nan_command), doctest::Contains("Efc command"), Error);
}
