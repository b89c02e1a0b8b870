#include <doctest/doctest.h>

#include <cmath>
#include <limits>

#include "darkhole/darkhole.hpp"
#include "sphere_fixture.hpp"

using namespace darkhole;

TEST_CASE("EFC over a band minimises the weighted sum over sub-bands: the normal equations solved independently") {
    const auto bench = test::small_sphere();
    const auto reference = bench.aplc_model().with_aberrations(sphere::paper_aberrations(bench));
    const PolychromaticModel<LyotCoronagraph> model(reference, Band::uniform(sphere::wavelength_m, 0.1, 2));
    const Region dark_hole = test::small_half_dark_hole(bench.detector);
    const std::vector<double> weights = sub_band_weights(model.band(), {3.0, 1.0});
    CHECK(weights == std::vector<double>{0.75, 0.25});
    const Jacobian g = band_jacobian(model, dark_hole, model.flat_command(), weights);
    const Eigen::Index n = dark_hole.count();
    REQUIRE(g.matrix.rows() == 2 * n);
    // each block is its sub-band's own Jacobian times √w
    const auto& m1 = model.sub_band_model(1);
    const Jacobian g1 = jacobian(m1, dark_hole.on(m1.focal_grid()), model.flat_command());
    CHECK((g.matrix.bottomRows(n) - std::sqrt(0.25) * g1.matrix).cwiseAbs().maxCoeff() == 0.0);
    // the loop's hook keeps a plan per sub-band: the same Jacobian around another command, to the rounding of the threads
    const Vector moved = Vector::Constant(model.dm().actuator_count(), 3e-9);
    const auto relinearize = band_relinearization(model, dark_hole, weights);
    const Jacobian direct = band_jacobian(model, dark_hole, moved, weights), planned = relinearize(moved);
    CHECK(planned.pixels == direct.pixels);
    CHECK(planned.command == moved);
    CHECK((planned.matrix - direct.matrix).norm() <= 1e-12 * direct.matrix.norm());
    CHECK((relinearize(moved).matrix - planned.matrix).norm() <= 1e-12 * direct.matrix.norm());  // the kept plans, called again

    // rings given in λ/D at the reference wavelength pick the same detector pixels in every sub-band, whose own
    // λ/D differs by 10 %: each block of the band's row weights is the reference grid's weights
    const std::vector<RadialWeight> rings = {{0.0, 4.0, 3.0}, {6.0, 7.0, 2.0}};
    const Vector row_weights = band_radial_weights(model, dark_hole, rings);
    REQUIRE(row_weights.size() == 2 * n);
    const Vector on_reference = radial_weights(dark_hole, rings);
    CHECK(row_weights.head(n) == on_reference);
    CHECK(row_weights.tail(n) == on_reference);
    CHECK((on_reference.array() == 3.0).count() > 0);
    CHECK((on_reference.array() == 2.0).count() > 0);
    // on a sub-band's own sampling without the rescaling, the outer ring would hold other pixels
    CHECK(radial_weights(dark_hole.on(m1.focal_grid()), rings) != on_reference);

    // fields of the two sub-bands, each weighted as its rows are
    std::vector<ComplexVector> fields;
    FieldEstimate estimate{ComplexVector(2 * n), Eigen::Array<bool, Eigen::Dynamic, 1>::Constant(2 * n, true)};
    for (std::size_t b = 0; b < 2; ++b) {
        const auto& m = model.sub_band_model(b);
        const Field f = m.detector_field(model.flat_command());
        ComplexVector e(n);
        const auto pixels = dark_hole.indices();
        for (Eigen::Index p = 0; p < n; ++p) e(p) = f(pixels[static_cast<std::size_t>(p)]);
        fields.push_back(e);
        estimate.field.segment(static_cast<Eigen::Index>(b) * n, n) = std::sqrt(weights[b]) * e;
    }
    const double alpha = 1e-2;
    Efc<Tikhonov> efc(g, {alpha}, {.gain = 1.0});
    const Vector step = efc.step(estimate);

    // Σ_b w_b‖E_b + G_b·Δa‖² + (α·s_max)²‖Δa‖² over real Δa: (Σ w_b Re(G_bᴴG_b) + (α·s_max)²)·Δa = −Σ w_b Re(G_bᴴE_b)
    Eigen::MatrixXd normal = Eigen::MatrixXd::Zero(g.matrix.cols(), g.matrix.cols());
    Vector rhs = Vector::Zero(g.matrix.cols());
    for (std::size_t b = 0; b < 2; ++b) {
        const auto& m = model.sub_band_model(b);
        const Jacobian gb = jacobian(m, dark_hole.on(m.focal_grid()), model.flat_command());
        normal += weights[b] * (gb.matrix.adjoint() * gb.matrix).real();
        rhs -= weights[b] * (gb.matrix.adjoint() * fields[b]).real();
    }
    const double s_max = std::sqrt(Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd>(normal, Eigen::EigenvaluesOnly).eigenvalues().maxCoeff());
    normal.diagonal().array() += std::pow(alpha * s_max, 2);
    const Vector expected = normal.ldlt().solve(rhs);
    MESSAGE("step ", step.norm(), " m against ", expected.norm(), " m from the normal equations");
    CHECK((step - expected).norm() <= 1e-8 * expected.norm());
}

TEST_CASE("over a 10 % band the band's step beats the centre wavelength's on the band's objective, and its loop digs") {
    // The controller's model knows the aberrations: what is compared is the band, not the calibration.
    const auto bench = test::small_sphere();
    const auto model = bench.aplc_model().with_aberrations(sphere::paper_aberrations(bench, 3));
    const Region dark_hole = test::small_half_dark_hole(bench.detector);
    const Band band = Band::uniform(sphere::wavelength_m, 0.1, 3, 3);
    const PolychromaticModel<LyotCoronagraph> truth(model, band);
    const std::vector<double> weights = sub_band_weights(band);
    const Eigen::Index n = dark_hole.count();
    const auto pixels = dark_hole.indices();

    // One step from the true sub-band fields. With the same absolute Tikhonov weight λ², the band's step minimises
    // J(Δa) = Σ_b w_b‖E_b + G_b·Δa‖² + λ²‖Δa‖², so no other step, the centre wavelength's included, does better.
    const Vector flat = model.flat_command();
    std::vector<Jacobian> g;
    std::vector<ComplexVector> fields;
    FieldEstimate stacked{ComplexVector(3 * n), Eigen::Array<bool, Eigen::Dynamic, 1>::Constant(3 * n, true)};
    for (std::size_t b = 0; b < 3; ++b) {
        const auto& m = truth.sub_band_model(b);
        g.push_back(jacobian(m, dark_hole.on(m.focal_grid()), flat));
        const Field f = m.detector_field(flat);
        ComplexVector e(n);
        for (Eigen::Index p = 0; p < n; ++p) e(p) = f(pixels[static_cast<std::size_t>(p)]);
        stacked.field.segment(static_cast<Eigen::Index>(b) * n, n) = std::sqrt(weights[b]) * e;
        fields.push_back(std::move(e));
    }
    Efc<Tikhonov> band_efc(stack_sub_bands(g, weights), {1e-2}, {.gain = 1.0});
    const double lambda = 1e-2 * band_efc.singular_values()(0);
    Efc<Tikhonov> centre_efc(g[1], {1e-2}, {.gain = 1.0});
    // Tikhonov's α is relative to the largest singular value: give the centre the same absolute λ
    centre_efc.set_regularization(Tikhonov{lambda / centre_efc.singular_values()(0)});
    const Vector band_step = band_efc.step(stacked);
    const Vector centre_step = centre_efc.step({fields[1], Eigen::Array<bool, Eigen::Dynamic, 1>::Constant(n, true)});
    const auto objective = [&](const Vector& step) {
        double j = lambda * lambda * step.squaredNorm();
        for (std::size_t b = 0; b < 3; ++b) j += weights[b] * (fields[b] + g[b].matrix * step.cast<Complex>()).squaredNorm();
        return j;
    };
    MESSAGE("band objective: ", objective(band_step), " for the band's step, ", objective(centre_step), " for the centre's, ",
            objective(Vector::Zero(band_step.size())), " for none");
    CHECK(objective(band_step) < objective(centre_step));
    CHECK(objective(band_step) < objective(0.9 * band_step));
    CHECK(objective(band_step) < objective(1.1 * band_step));

    // The loop: three sub-band images per exposure, three estimates, one step over the band.
    BroadbandInstrument<LyotCoronagraph> ifs(truth, BandCamera::per_sub_band);
    const std::vector<Vector> probes = probes_on_ring(model.dm(), 6, 12, 60e-9);
    BandPairwiseEstimator band_estimator(truth, dark_hole, probes);
    Efc<Tikhonov> loop_efc(band_jacobian(truth, dark_hole, flat, band_estimator.weights()), {1e-2}, {.gain = 0.8});
    loop_efc.use_pixels(band_estimator.usable());
    const auto records = run_dark_hole_loop(ifs, band_estimator, loop_efc, flat, LoopOptions<Tikhonov>{.iterations = 6});
    MESSAGE("broadband dark-hole mean over the band's loop: ", records.front().mean_normalized_intensity, " to ",
            records.back().mean_normalized_intensity);
    CHECK(records.back().mean_normalized_intensity < 1e-2 * records.front().mean_normalized_intensity);
    CHECK(ifs.images_taken() == 1 + 6 * (2 * 6 + 1));  // every exposure gives all three sub-band images at once
    for (const IterationRecord& r : records) CHECK(r.valid_fraction <= 1.0);  // of the sub-bands' pixels, not of 3× the dark hole
}

namespace band_probing_test {

/// The dark hole's pixels of a detector field.
ComplexVector at(const Field& f, const std::vector<Eigen::Index>& pixels) {
    ComplexVector v(static_cast<Eigen::Index>(pixels.size()));
    for (std::size_t p = 0; p < pixels.size(); ++p) v(static_cast<Eigen::Index>(p)) = f(pixels[p]);
    return v;
}

}  // namespace band_probing_test

TEST_CASE("broadband probing: over one model it is the pair-wise estimator bit for bit; over a band it inverts the band's own sum exactly") {
    using band_probing_test::at;
    const auto bench = test::small_sphere();
    const auto model = bench.aplc_model();
    const Region dark_hole = test::small_half_dark_hole(bench.detector);
    const auto pixels = dark_hole.indices();
    const Eigen::Index n = dark_hole.count();
    const std::vector<Vector> probes = probes_on_ring(model.dm(), 4, 12, 50e-9);
    const auto aberrated = model.with_aberrations(sphere::paper_aberrations(bench, 2));

    // one model of weight 1: the same probe fields and the same estimate, to the last bit
    const PairwiseEstimator<LyotCoronagraph> mono(model, dark_hole, probes), one({model}, {1.0}, dark_hole, probes);
    CHECK((mono.probe_fields() - one.probe_fields()).cwiseAbs().maxCoeff() == 0.0);
    std::vector<Image> images;
    for (const Vector& p : probes)
        for (const double sign : {1.0, -1.0}) images.push_back(aberrated.normalized_intensity(sign * p));
    const FieldEstimate a = mono.estimate_from(images), b = one.estimate_from(images);
    CHECK((a.field - b.field).cwiseAbs().maxCoeff() == 0.0);
    CHECK((a.valid == b.valid).all());
    // a one-sub-band band is the same again
    const PolychromaticModel<LyotCoronagraph> narrow(model, Band::monochromatic(sphere::wavelength_m));
    const BroadbandPairwiseEstimator<LyotCoronagraph> narrow_estimator(narrow, dark_hole, probes);
    CHECK((narrow_estimator.estimate_from(images).field - a.field).cwiseAbs().maxCoeff() == 0.0);

    // Over a 20 % band of 3 sub-bands, images made by hand: a field E the same at every wavelength, plus each
    // sub-band model's own probe response E_b(±ψ) − E_b(0), summed with the sub-bands' light. Then
    // I⁺ − I⁻ = Σ_b w_b·4·Re[(E + Q_b)·conj(P_b)] holds exactly, and the estimator must return E.
    const PolychromaticModel<LyotCoronagraph> poly(model, Band::uniform(sphere::wavelength_m, 0.2, 3));
    const BroadbandPairwiseEstimator<LyotCoronagraph> broadband(poly, dark_hole, probes);
    const ComplexVector field = at(aberrated.detector_field(model.flat_command()), pixels);
    std::vector<Image> band_images;
    for (const Vector& p : probes)
        for (const double sign : {1.0, -1.0}) {
            Image image = Image::Zero(bench.detector.rows(), bench.detector.cols());
            for (std::size_t s = 0; s < 3; ++s) {
                const auto& m = poly.sub_band_model(s);
                const ComplexVector response = at(m.detector_field(sign * p), pixels) - at(m.detector_field(model.flat_command()), pixels);
                for (Eigen::Index q = 0; q < n; ++q)
                    image(pixels[static_cast<std::size_t>(q)]) += poly.band().sub_bands()[s].weight() * std::norm(field(q) + response(q));
            }
            band_images.push_back(image);
        }
    const FieldEstimate e = broadband.estimate_from(band_images);
    REQUIRE(e.field.size() == 3 * n);
    const std::vector<double>& w = broadband.weights();
    double error = 0, norm = 0;
    for (std::size_t s = 0; s < 3; ++s)
        for (Eigen::Index q = 0; q < n; ++q)
            if (e.valid(static_cast<Eigen::Index>(s) * n + q)) {
                error += std::norm(e.field(static_cast<Eigen::Index>(s) * n + q) / std::sqrt(w[s]) - field(q));
                norm += std::norm(field(q));
            }
    MESSAGE("broadband probing over 20 %: relative error ", std::sqrt(error / norm), " on ", e.valid_count(), " of ", 3 * n, " values");
    CHECK(e.valid_count() > 0.9 * 3 * n);
    CHECK(std::sqrt(error / norm) < 1e-9);
    // the monochromatic estimator at the centre, on the same images, does not (its probe model is one wavelength's)
    const FieldEstimate centre = PairwiseEstimator<LyotCoronagraph>(poly.sub_band_model(1), dark_hole, probes).estimate_from(band_images);
    CHECK(estimation_error(centre, aberrated.detector_field(model.flat_command()), dark_hole).relative > 1e-4);
}

TEST_CASE("the band's perfect estimator: each sub-band's true field at its centre, weighted by √w") {
    using band_probing_test::at;
    const auto bench = test::small_sphere();
    const auto model = bench.aplc_model().with_aberrations(sphere::paper_aberrations(bench));
    const Region dark_hole = test::small_half_dark_hole(bench.detector);
    const PolychromaticModel<LyotCoronagraph> poly(model, Band::uniform(sphere::wavelength_m, 0.1, 2, 2));
    BroadbandInstrument<LyotCoronagraph> camera(poly, BandCamera::broadband);
    const std::vector<double> weights = sub_band_weights(poly.band(), {1.0, 3.0});
    const BandPerfectEstimator perfect(dark_hole, weights);
    const Vector command = Vector::Constant(model.dm().actuator_count(), 2e-9);
    const FieldEstimate e = perfect.estimate(camera, command);
    const Eigen::Index n = dark_hole.count();
    for (std::size_t b = 0; b < 2; ++b) {
        const ComplexVector truth = at(poly.sub_band_model(b).detector_field(command), dark_hole.indices());
        // two propagations of the same field: equal to the rounding of their threads' sums
        CHECK((e.field.segment(static_cast<Eigen::Index>(b) * n, n) - std::sqrt(weights[b]) * truth).norm() <= 1e-12 * std::sqrt(weights[b]) * truth.norm());
    }
    CHECK(camera.images_taken() == 0);  // it reads the simulation, takes no image
    // and `sub_band_estimate` takes each sub-band's own field back out of the stack
    for (std::size_t b = 0; b < 2; ++b) {
        const ComplexVector truth = at(poly.sub_band_model(b).detector_field(command), dark_hole.indices());
        const FieldEstimate own = sub_band_estimate(e, b, weights);
        REQUIRE(own.field.size() == n);
        CHECK((own.field - truth).norm() <= 1e-12 * truth.norm());
        CHECK(own.valid.all());
    }
}

TEST_CASE("sub_band_estimate: one sub-band's values and flags out of a stacked estimate, or a clear error") {
    FieldEstimate stacked;
    stacked.field = ComplexVector(6);
    stacked.field << Complex(1, 2), Complex(3, 4), Complex(5, 6), Complex(7, 8), Complex(9, 10), Complex(11, 12);
    stacked.valid = Eigen::Array<bool, Eigen::Dynamic, 1>(6);
    stacked.valid << true, false, true, true, true, false;
    const std::vector<double> weights = {0.25, 0.25, 0.5};
    const FieldEstimate middle = sub_band_estimate(stacked, 1, weights);
    REQUIRE(middle.field.size() == 2);
    CHECK(middle.field(0) == Complex(10, 12));  // (5 + 6i) / √0.25
    CHECK(middle.field(1) == Complex(14, 16));
    CHECK(middle.valid(0));
    CHECK(middle.valid(1));
    CHECK_FALSE(sub_band_estimate(stacked, 2, weights).valid(1));
    CHECK_THROWS_WITH_AS(sub_band_estimate(stacked, 3, weights), doctest::Contains("sub_band_estimate sub-band"), Error);
    CHECK_THROWS_WITH_AS(sub_band_estimate(stacked, 0, {0.0, 0.5, 0.5}), doctest::Contains("sub_band_estimate weights"), Error);
    CHECK_THROWS_WITH_AS(sub_band_estimate(stacked, 0, {0.2, 0.2, 0.2, 0.4}), doctest::Contains("sub_band_estimate stacked"), Error);
}

TEST_CASE("adaptive probes over a band: one scale for every sub-band, by the rule on the probes' intensity weighted by the band's light") {
    const auto bench = test::small_sphere();
    const auto model = bench.aplc_model();
    const PolychromaticModel<LyotCoronagraph> poly(model, Band::uniform(sphere::wavelength_m, 0.1, 3));
    const Region dark_hole = test::small_half_dark_hole(bench.detector);
    const std::vector<Vector> probes = probes_below_obstruction(model.dm(), 0.20, 20e-9);
    // control weights other than the light's: the rule weighs by the light, as the dark hole's mean does
    BandPairwiseEstimator adaptive(poly, dark_hole, probes, {.adaptive = {.enabled = true, .reference = 1e-5, .min_scale = 0.05}}, {0.7, 0.2, 0.1});
    // I₀ from estimators with the given heights: each sub-band's mean probe intensity, weighted by its share of the light
    const BandPairwiseEstimator fixed(poly, dark_hole, probes);
    double light = 0, nominal = 0;
    for (const SubBand& sub : poly.band().sub_bands()) light += sub.weight();
    for (std::size_t b = 0; b < 3; ++b)
        nominal += poly.band().sub_bands()[b].weight() / light * fixed.sub_band(b).probe_fields().cwiseAbs2().mean();
    const double mean = 1e-10, expected = std::sqrt(std::sqrt(mean * 1e-5) / nominal);
    REQUIRE(expected > 0.05);
    REQUIRE(expected < 1.0);
    CHECK(adaptive.probe_scale() == 1.0);
    adaptive.follow_intensity(mean);
    CHECK(adaptive.probe_scale() == doctest::Approx(expected).epsilon(1e-12).scale(0));
    for (std::size_t b = 0; b < 3; ++b) {
        CHECK(adaptive.sub_band(b).probe_scale() == adaptive.probe_scale());
        CHECK((adaptive.sub_band(b).probes()[1] - expected * probes[1]).norm() <= 1e-12 * probes[1].norm());
        // the probe fields recomputed at the new heights: a 20 nm poke (0.15 rad) is nearly linear, its intensity as the height squared
        CHECK(adaptive.sub_band(b).probe_fields().cwiseAbs2().mean() ==
              doctest::Approx(expected * expected * fixed.sub_band(b).probe_fields().cwiseAbs2().mean()).epsilon(0.01).scale(0));
    }
    adaptive.follow_intensity(std::numeric_limits<double>::quiet_NaN());
    CHECK(adaptive.probe_scale() == doctest::Approx(expected).epsilon(1e-12).scale(0));
    adaptive.follow_intensity(1e-20);
    CHECK(adaptive.probe_scale() == 0.05);
    BandPairwiseEstimator off(poly, dark_hole, probes);
    off.follow_intensity(mean);
    CHECK(off.probe_scale() == 1.0);
    PairwiseEstimator single(model, dark_hole, probes);
    CHECK_THROWS_WITH_AS(single.set_probe_scale(0.0), doctest::Contains("set_probe_scale"), Error);
}

TEST_CASE("band control and estimation refuse bad input with a message naming the argument") {
    const auto bench = test::small_sphere();
    const auto model = bench.aplc_model();
    const PolychromaticModel<LyotCoronagraph> poly(model, Band::uniform(sphere::wavelength_m, 0.1, 2));
    const Region dark_hole = test::small_half_dark_hole(bench.detector);
    CHECK_THROWS_WITH_AS(sub_band_weights(poly.band(), {1.0}), doctest::Contains("sub-band weights"), Error);
    CHECK_THROWS_WITH_AS(sub_band_weights(poly.band(), {0.0, 0.0}), doctest::Contains("at least one positive weight"), Error);
    CHECK_THROWS_WITH_AS(sub_band_weights(poly.band(), {-1.0, 2.0}), doctest::Contains("non-negative"), Error);
    CHECK_THROWS_WITH_AS(band_jacobian(poly, dark_hole, model.flat_command(), {1.0}), doctest::Contains("band_jacobian weights"), Error);
    CHECK_THROWS_WITH_AS(stack_sub_bands({}, {}), doctest::Contains("stack_sub_bands jacobians"), Error);
    CHECK_THROWS_WITH_AS(band_relinearization(poly, dark_hole, {1.0}), doctest::Contains("band_relinearization weights"), Error);
    const Jacobian j = jacobian(model, dark_hole, model.flat_command());
    Jacobian moved = j;
    moved.command(3) = 1e-9;
    CHECK_THROWS_WITH_AS(stack_sub_bands({j, moved}, {0.5, 0.5}), doctest::Contains("same DM command"), Error);
    const std::vector<Vector> probes = probes_on_ring(model.dm(), 4, 12, 50e-9);
    CHECK_THROWS_WITH_AS(BandPairwiseEstimator(poly, dark_hole.on(FocalGrid(2.0, 64)), probes), doctest::Contains("BandPairwiseEstimator dark_hole"),
                         Error);
    CHECK_THROWS_WITH_AS(BroadbandPairwiseEstimator(poly, dark_hole, probes, {.adaptive = {.enabled = true}}),
                         doctest::Contains("BroadbandPairwiseEstimator options"), Error);
    CHECK_THROWS_WITH_AS(PairwiseEstimator<LyotCoronagraph>({model, model}, {0.5, 0.6}, dark_hole, probes), doctest::Contains("summing to 1"), Error);
    CHECK_THROWS_WITH_AS(PairwiseEstimator<LyotCoronagraph>({model, model}, {1.0}, dark_hole, probes), doctest::Contains("PairwiseEstimator weights"), Error);
    CHECK_THROWS_WITH_AS(PairwiseEstimator<LyotCoronagraph>({}, {}, dark_hole, probes), doctest::Contains("at least one model"), Error);
    BroadbandPairwiseEstimator<LyotCoronagraph> broadband(poly, dark_hole, probes);
    PairwiseEstimator<LyotCoronagraph> band_models = broadband.broadband();
    CHECK_THROWS_WITH_AS(band_models.set_model_aberrations({}), doctest::Contains("set_model_aberrations"), Error);
    CHECK_THROWS_WITH_AS(BandPerfectEstimator(dark_hole, {}), doctest::Contains("BandPerfectEstimator weights"), Error);
    const BandPairwiseEstimator estimator(poly, dark_hole, probes);
    const Image blank = Image::Zero(64, 64);
    CHECK_THROWS_WITH_AS((void)estimator.estimate_from(std::vector<std::vector<Image>>(8, {blank})),
                         doctest::Contains("BandPairwiseEstimator exposure"), Error);
}
