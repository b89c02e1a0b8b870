#include <doctest/doctest.h>

#include <cmath>
#include <random>

#include "darkhole/darkhole.hpp"
#include "sphere_fixture.hpp"

using namespace darkhole;

namespace {
namespace ekf_test {

/// A linear bench: the field at the dark hole's pixels is E₀ + G·u (G over every actuator), its images |E|² plus
/// Gaussian noise of a fixed σ; the rest of the detector dark.
struct LinearBench {
    FocalGrid grid{2.0, 4, 4};
    std::vector<Eigen::Index> pixels{1, 4, 6, 9, 14};
    ComplexVector e0;
    Eigen::MatrixXcd g;
    double sigma;
    std::mt19937_64 random{5};
    std::normal_distribution<double> normal{0.0, 1.0};

    [[nodiscard]] const FocalGrid& focal_grid() const { return grid; }
    [[nodiscard]] ComplexVector field(const Vector& u) const { return e0 + g * u.cast<Complex>(); }
    Image image(const Vector& u) {
        Image im = Image::Zero(grid.rows(), grid.cols());
        const ComplexVector e = field(u);
        for (std::size_t p = 0; p < pixels.size(); ++p) im(pixels[p]) = std::norm(e(static_cast<Eigen::Index>(p))) + sigma * normal(random);
        return im;
    }
    [[nodiscard]] Region region() const {
        BoolMap map = BoolMap::Constant(grid.rows(), grid.cols(), false);
        for (Eigen::Index p : pixels) map(p) = true;
        return {grid, map};
    }
    [[nodiscard]] Jacobian jacobian() const {
        Jacobian j;
        j.matrix = g;
        j.actuators = {0, 1, 2, 3};
        j.actuator_count = 4;
        j.pixels = pixels;
        j.command = Vector::Zero(4);
        return j;
    }
};

ComplexVector random_field(Eigen::Index n, unsigned seed, double scale) {
    std::mt19937 random(seed);
    std::normal_distribution<double> normal(0.0, scale);
    ComplexVector v(n);
    for (Eigen::Index k = 0; k < n; ++k) v(k) = Complex(normal(random), normal(random));
    return v;
}

}  // namespace ekf_test
}  // namespace

TEST_CASE("the EKF is the Kalman filter written out over the whole state, step by step") {
    using namespace ekf_test;
    LinearBench bench;
    bench.e0 = random_field(5, 1, 1e-4);
    bench.g = random_field(20, 2, 1e4).reshaped(5, 4);  // field per metre: 1e-9 m moves it by 1e-5
    const double peak_photons = 1e9, read_noise = 3.0;
    const double model_error = 0.2;
    const EkfOptions options{.dither_m = 2e-9, .dither_seed = 3, .drift_m_per_sqrt_image = 0.5e-9, .model_error = model_error,
                             .peak_photons = peak_photons, .read_noise_e = read_noise};
    bench.sigma = 1e-9;
    EkfEstimator ekf(bench.jacobian(), bench.region(), options);
    FieldEstimate start{bench.e0 + random_field(5, 9, 5e-5), Eigen::Array<bool, Eigen::Dynamic, 1>::Constant(5, true)};
    Vector command = Vector::Zero(4);
    ekf.start(start, command, 0.5);

    // the filter over the 10-dimensional state [Re E₁, Im E₁, …, Re E₅, Im E₅], with dense matrices and an inverse
    const int n = 5, m = 2 * n;
    Eigen::VectorXd x(m);
    for (int p = 0; p < n; ++p) x(2 * p) = start.field(p).real(), x(2 * p + 1) = start.field(p).imag();
    double mean = 0;
    for (int p = 0; p < n; ++p) mean += std::norm(start.field(p)) / n;
    Eigen::MatrixXd P = Eigen::MatrixXd::Zero(m, m);
    for (int p = 0; p < n; ++p) P(2 * p, 2 * p) = P(2 * p + 1, 2 * p + 1) = 0.25 * (std::norm(start.field(p)) + mean);
    Eigen::MatrixXd Gr(m, 4);  // the field change per metre, stacked as the state
    for (int p = 0; p < n; ++p) Gr.row(2 * p) = bench.g.row(p).real(), Gr.row(2 * p + 1) = bench.g.row(p).imag();
    // the drift's covariance per pixel (the filter keeps no correlation between pixels)
    Eigen::MatrixXd Q = Eigen::MatrixXd::Zero(m, m);
    const Eigen::MatrixXd full = 0.25e-18 * Gr * Gr.transpose();
    for (int p = 0; p < n; ++p) Q.block(2 * p, 2 * p, 2, 2) = full.block(2 * p, 2 * p, 2, 2);
    Vector previous = command;
    double worst_field = 0, worst_covariance = 0;
    for (int k = 1; k <= 6; ++k) {
        command(k % 4) += 1e-9 * (k % 2 ? 1 : -1);  // a controller's step
        const FieldEstimate e = ekf.estimate(bench, command);
        const Eigen::VectorXd d = e.commands.front() - command;
        CHECK(d.norm() > 0);  // dithered
        // predict: the controller's step, the drift and the model's error on the step
        const Eigen::VectorXd step = command - previous;
        x += Gr * step;
        P += Q;
        // the model's error, independent per actuator: each actuator's response off by ε of itself
        const Eigen::MatrixXd abs2 = bench.g.cwiseAbs2();
        const Eigen::VectorXd step_variance = abs2 * step.cwiseAbs2();
        for (int p = 0; p < n; ++p) {
            const double model = 0.5 * model_error * model_error * step_variance(p);
            P(2 * p, 2 * p) += model, P(2 * p + 1, 2 * p + 1) += model;
        }
        previous = command;
        // update by the image taken with the dither, z = x + G·d
        const Eigen::VectorXd gd = Gr * d, z = x + gd, dither_variance = abs2 * d.cwiseAbs2();
        const Image& y = e.images.front();
        Eigen::MatrixXd H = Eigen::MatrixXd::Zero(n, m);
        Eigen::VectorXd h(n), r(n);
        for (int p = 0; p < n; ++p) {
            H(p, 2 * p) = 2 * z(2 * p), H(p, 2 * p + 1) = 2 * z(2 * p + 1);
            const Eigen::Matrix2d block = P.block(2 * p, 2 * p, 2, 2);
            const double z2 = z.segment(2 * p, 2).squaredNorm();
            h(p) = z2 + block.trace();  // the expected |z|² (second order)
            r(p) = h(p) / peak_photons + std::pow(read_noise / peak_photons, 2) + 2 * model_error * model_error * dither_variance(p) * z2 +
                   2 * (block * block).trace();
        }
        const Eigen::MatrixXd S = H * P * H.transpose() + Eigen::MatrixXd(r.asDiagonal());
        const Eigen::MatrixXd K = P * H.transpose() * S.inverse();
        Eigen::VectorXd innovation(n);
        for (int p = 0; p < n; ++p) innovation(p) = y(bench.pixels[static_cast<std::size_t>(p)]) - h(p);
        x += K * innovation;
        P = (Eigen::MatrixXd::Identity(m, m) - K * H) * P;
        // compare the state, the estimate (both at the controller's command) and the covariance
        const EkfState& s = ekf.state();
        for (int p = 0; p < n; ++p) {
            const Complex expected(x(2 * p), x(2 * p + 1));
            worst_field = std::max({worst_field, std::abs(s.field(p) - expected) / std::abs(expected), std::abs(e.field(p) - expected) / std::abs(expected)});
            const double pscale = P.block(2 * p, 2 * p, 2, 2).norm();
            worst_covariance = std::max({worst_covariance, std::abs(s.covariance(p, 0) - P(2 * p, 2 * p)) / pscale,
                                         std::abs(s.covariance(p, 1) - P(2 * p, 2 * p + 1)) / pscale,
                                         std::abs(s.covariance(p, 2) - P(2 * p + 1, 2 * p + 1)) / pscale});
        }
        CHECK(P.block(0, 2, 2, m - 2).norm() < 1e-12 * P.norm());  // block-diagonal stays block-diagonal
    }
    MESSAGE("EKF against the written-out filter over 6 steps: field ", worst_field, ", covariance ", worst_covariance, " relative");
    CHECK(worst_field < 1e-10);
    CHECK(worst_covariance < 1e-10);
    CHECK(ekf.state().steps == 6);
}

TEST_CASE("the EKF's dither is zero-mean on the active actuators, reproducible, and the size dither_for_intensity asks") {
    using namespace ekf_test;
    LinearBench bench;
    bench.e0 = random_field(5, 1, 1e-4);
    bench.g = random_field(20, 2, 1e4).reshaped(5, 4);
    Jacobian j = bench.jacobian();
    j.actuators = {0, 2, 3};  // actuator 1 dead
    j.matrix = bench.g(Eigen::all, std::vector<int>{0, 2, 3});
    const double target = 1e-8;
    const double sigma = dither_for_intensity(j, target);
    EkfEstimator ekf(j, bench.region(), {.dither_m = sigma, .peak_photons = 1e8});
    double intensity = 0, sum = 0, sum2 = 0;
    const int draws = 4000;
    for (int k = 1; k <= draws; ++k) {
        const Vector d = ekf.dither(k);
        CHECK(d(1) == 0.0);
        sum += d.sum() / 3, sum2 += d.squaredNorm() / 3;
        intensity += (j.matrix * Vector(d(std::vector<int>{0, 2, 3})).cast<Complex>()).squaredNorm() / 5;
    }
    CHECK((ekf.dither(17) - ekf.dither(17)).norm() == 0.0);
    CHECK((ekf.dither(17) - ekf.dither(18)).norm() > 0.0);
    MESSAGE("dither mean ", sum / draws / sigma, " σ, rms ", std::sqrt(sum2 / draws) / sigma, " σ, intensity ", intensity / draws / target, " of the target");
    CHECK(std::abs(sum / draws) < 4 * sigma / std::sqrt(3.0 * draws));
    CHECK(std::sqrt(sum2 / draws) == doctest::Approx(sigma).epsilon(0.03).scale(0));
    CHECK(intensity / draws == doctest::Approx(target).epsilon(0.05).scale(0));
}

TEST_CASE("the EKF converges on a drifting SPHERE bench from an estimate 100 % off") {
    const test::DugDarkHole dug_hole;
    const auto& [bench, model, dark_hole, truth, command] = dug_hole;
    PerfectEstimator perfect(dark_hole);
    const double dug = mean_normalized_intensity(truth.normalized_intensity(command), dark_hole);
    MESSAGE("dark hole before maintenance ", dug);
    REQUIRE(dug < 1e-6);
    // the model's Jacobian where the dark hole was dug (at the flat DM its dither prediction is off by a third)
    const Jacobian jacobian = darkhole::jacobian(model, dark_hole, command);

    const double drift = 0.1e-9, photons = 1e10;
    SimulatedInstrument instrument(truth, {.peak_photons_per_second = photons, .exposure_s = 1.0, .seed = 3},
                                   {.actuator_m_per_sqrt_image = drift, .seed = 4});
    EkfEstimator ekf(jacobian, dark_hole, {.dither_m = dither_for_intensity(jacobian, dug), .drift_m_per_sqrt_image = drift, .peak_photons = photons});
    // the start 100 % off: the true field plus as much again, at a random phase per pixel
    FieldEstimate start = perfect.estimate(instrument, command);
    std::mt19937 random(8);
    std::uniform_real_distribution<double> phase(0.0, 2 * pi);
    for (Eigen::Index p = 0; p < start.field.size(); ++p) start.field(p) += std::abs(start.field(p)) * std::polar(1.0, phase(random));
    const double start_error = estimation_error(start, instrument.true_field(command), dark_hole).relative;
    CHECK(start_error == doctest::Approx(1.0).epsilon(1e-12).scale(0));  // every pixel off by its own field's amplitude
    ekf.start(start, command, 1.0);
    std::vector<double> errors;
    for (int k = 0; k < 60; ++k) {
        const FieldEstimate e = ekf.estimate(instrument, command);  // open loop: the field drifts, the filter follows
        // Σ|x − E|²/Σ|E|², the square of estimation_error's relative error
        errors.push_back(std::pow(estimation_error(e, instrument.true_field(command), dark_hole).relative, 2));
    }
    // the model misses the bench's aberrations: its dither fields are ~20 % off, which bounds the filter's error
    int converged = -1;
    for (int k = 0; k < 60 && converged < 0; ++k)
        if (errors[static_cast<std::size_t>(k)] < 0.3) converged = k + 1;
    double late = 0;
    for (int k = 40; k < 60; ++k) late += errors[static_cast<std::size_t>(k)] / 20;
    MESSAGE("estimate error after 1, 5, 20, 60 images: ", errors[0], ", ", errors[4], ", ", errors[19], ", ", errors[59],
            "; below 30 % after ", converged, " images; mean over images 41-60 ", late);
    CHECK(converged > 0);
    CHECK(late < 0.25);
}

TEST_CASE("the EKF refuses what it cannot filter") {
    using namespace ekf_test;
    LinearBench bench;
    bench.e0 = random_field(5, 1, 1e-4);
    bench.g = random_field(20, 2, 1e4).reshaped(5, 4);
    CHECK_THROWS_WITH_AS(EkfEstimator(bench.jacobian(), bench.region(), {}), doctest::Contains("EkfOptions peak_photons"), Error);
    CHECK_THROWS_WITH_AS(EkfEstimator(bench.jacobian(), bench.region(), {.dither_m = -1, .peak_photons = 1}), doctest::Contains("EkfOptions dither_m"), Error);
    EkfEstimator ekf(bench.jacobian(), bench.region(), {.peak_photons = 1e8});
    bench.sigma = 0;
    CHECK_THROWS_WITH_AS((void)ekf.estimate(bench, Vector::Zero(4)), doctest::Contains("a started filter"), Error);
    FieldEstimate wrong{ComplexVector::Zero(3), Eigen::Array<bool, Eigen::Dynamic, 1>::Constant(3, true)};
    CHECK_THROWS_WITH_AS(ekf.start(wrong, Vector::Zero(4)), doctest::Contains("EkfEstimator::start estimate"), Error);
    FieldEstimate right{bench.e0, Eigen::Array<bool, Eigen::Dynamic, 1>::Constant(5, true)};
    CHECK_THROWS_WITH_AS(ekf.start(right, Vector::Zero(3)), doctest::Contains("EkfEstimator::start command"), Error);
}

TEST_CASE("over a band each sub-band's filter is the one-wavelength EKF of its camera, its Jacobian and its share of the photons") {
    const auto bench = test::small_sphere(sphere::Source::internal, 64, 48);
    const auto model = bench.aplc_model();
    const Region dark_hole = test::small_half_dark_hole(model.focal_grid());
    const Band band = Band::with_wavelengths(model.wavelength_m(), 0.1, 2, 4);
    const PolychromaticModel<LyotCoronagraph> ideal(model, band), truth(model.with_aberrations(sphere::paper_aberrations(bench)), band);
    const Vector command = model.flat_command();
    const std::vector<double> weights = sub_band_weights(band);
    const Jacobian stacked = band_jacobian(ideal, dark_hole, command, weights);
    const double photons = 1e9, drift = 0.2e-9;
    const EkfOptions options{.dither_uncertainty = 4, .drift_m_per_sqrt_image = drift, .model_error = 0.25, .peak_photons = photons};
    BandEkfEstimator band_ekf(stacked, band, dark_hole, options);
    REQUIRE(band_ekf.sub_band_count() == 2);
    // the same filters built apart: each sub-band's own Jacobian at its centre wavelength, its camera's photons
    std::vector<EkfEstimator> apart;
    for (std::size_t b = 0; b < 2; ++b) {
        EkfOptions o = options;
        o.peak_photons = photons * band.sub_bands()[b].weight();
        apart.emplace_back(jacobian(ideal.sub_band_model(b), dark_hole.on(ideal.sub_band_model(b).focal_grid()), command), dark_hole, o);
    }
    const NoiseOptions noise{.peak_photons_per_second = photons, .exposure_s = 1.0, .seed = 3};
    const DriftOptions drifting{.actuator_m_per_sqrt_image = drift, .seed = 4};
    BroadbandInstrument camera(truth, BandCamera::per_sub_band, noise, drifting), twin(truth, BandCamera::per_sub_band, noise, drifting);
    BandPerfectEstimator perfect(dark_hole, weights);
    const FieldEstimate start = perfect.estimate(camera, command);
    band_ekf.start(start, command, 0.5);
    for (std::size_t b = 0; b < 2; ++b) apart[b].start(sub_band_estimate(start, b, weights), command, 0.5);
    std::vector<double> errors;
    for (int k = 1; k <= 8; ++k) {
        const FieldEstimate e = band_ekf.estimate(camera, command);
        REQUIRE(e.sub_band_images.size() == 1);
        REQUIRE(e.sub_band_images.front().size() == 2);
        // the science frame is the whole band's light: the sub-band images weighted by their light
        CHECK((e.images.front() - weighted_by_sub_band(band, e.sub_band_images.front())).abs().maxCoeff() == 0);
        // by hand: one dither for both (the larger rms either filter asks for), each filter its own camera's image
        const double rms = std::max(apart[0].dither_rms(), apart[1].dither_rms());
        const Vector d = apart[0].dither(k, rms);
        CHECK((e.commands.front() - (command + d)).norm() <= 1e-12 * d.norm());  // the rms from the filters apart, equal to rounding
        const std::vector<Image> images = twin.images(command + d);
        for (std::size_t b = 0; b < 2; ++b) {
            const ComplexVector mine = apart[b].update(images[b], command, d);
            const ComplexVector theirs = sub_band_estimate(e, b, weights).field;
            CHECK((theirs - mine).norm() <= 1e-12 * mine.norm());
            CHECK((band_ekf.sub_band(b).state().covariance - apart[b].state().covariance).norm() <= 1e-12 * apart[b].state().covariance.norm());
        }
        errors.push_back(detail::band_estimation_error(e, camera, command, dark_hole, weights));
    }
    MESSAGE("band EKF estimate error after 1, 4, 8 exposures: ", errors[0], ", ", errors[3], ", ", errors[7]);
    const EkfState state = band_ekf.state();
    CHECK(state.steps == 8);
    CHECK(state.field.size() == 2 * dark_hole.count());
    // a restored state gives the same next estimate as the filter that kept it
    BandEkfEstimator restored(stacked, band, dark_hole, options);
    restored.restore(state);
    BroadbandInstrument again(truth, BandCamera::per_sub_band, noise, drifting);
    again.resume_after(camera.images_taken());
    CHECK((restored.estimate(again, command).field - band_ekf.estimate(camera, command).field).norm() == 0);
    // refusals, by name
    Jacobian one_band = stacked;
    one_band.matrix = stacked.matrix.topRows(dark_hole.count());
    one_band.pixels.resize(static_cast<std::size_t>(dark_hole.count()));
    CHECK_THROWS_WITH_AS(BandEkfEstimator(one_band, band, dark_hole, options), doctest::Contains("BandEkfEstimator jacobian"), Error);
    BroadbandInstrument one_camera(truth, BandCamera::broadband, noise);
    CHECK_THROWS_WITH_AS((void)restored.estimate(one_camera, command), doctest::Contains("BandEkfEstimator instrument"), Error);
    BandEkfEstimator unstarted(stacked, band, dark_hole, options);
    CHECK_THROWS_WITH_AS((void)unstarted.estimate(camera, command), doctest::Contains("a started filter"), Error);
}

TEST_CASE("the aberrations' process noise is the field change a bench whose aberrations drift shows image by image") {
    const auto bench = test::small_sphere(sphere::Source::internal, 64, 48);
    const auto model = bench.aplc_model();
    const Region dark_hole = test::small_half_dark_hole(model.focal_grid());
    const auto truth = model.with_aberrations(sphere::paper_aberrations(bench));
    const Vector command = model.flat_command();
    const DriftOptions drift{.wavefront_m_per_sqrt_image = 0.1e-9, .log_amplitude_per_sqrt_image = 2e-4};
    const Eigen::MatrixX3d q = aberration_process_noise(truth, dark_hole, command, drift.wavefront_m_per_sqrt_image,
                                                        drift.log_amplitude_per_sqrt_image, drift.power_law, 32);
    // measured apart: the true field's change from one image to the next on the simulated bench (its own screens)
    SimulatedInstrument instrument(truth, {}, drift);
    const std::vector<Eigen::Index> pixels = dark_hole.indices();
    Field before = instrument.true_field(command);
    double measured = 0;
    const int images = 32;
    for (int k = 0; k < images; ++k) {
        (void)instrument.image(command);
        const Field after = instrument.true_field(command);
        for (const Eigen::Index p : pixels) measured += std::norm(after(p) - before(p)) / images;
        before = after;
    }
    const double predicted = (q.col(0) + q.col(2)).sum();
    MESSAGE("mean |ΔE|² per image over the dark hole: predicted ", predicted / static_cast<double>(pixels.size()), ", measured ",
            measured / static_cast<double>(pixels.size()));
    CHECK(predicted == doctest::Approx(measured).epsilon(0.3).scale(0));
    // without a drift, none; the filter takes it as process noise, and refuses one of another shape
    CHECK(aberration_process_noise(truth, dark_hole, command, 0.0, 0.0).norm() == 0.0);
    EkfEstimator ekf(jacobian(model, dark_hole, command), dark_hole, {.peak_photons = 1e9});
    const Eigen::MatrixX3d actuators_only = ekf.process_noise();
    ekf.add_process_noise(q);
    CHECK((ekf.process_noise() - actuators_only - q).norm() == 0.0);
    CHECK_THROWS_WITH_AS(ekf.add_process_noise(q.topRows(3)), doctest::Contains("EkfEstimator::add_process_noise"), Error);
}
