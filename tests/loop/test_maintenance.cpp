#include <doctest/doctest.h>

#include <cmath>

#include "darkhole/darkhole.hpp"
#include "sphere_fixture.hpp"

using namespace darkhole;

namespace {
namespace maintenance_test {

/// The mean over the records after the first `skip` images of the true dark hole at each step's controller command
/// (without the dither), on `instrument` as it was then.
struct TrueMean {
    const Region* dark_hole;
    long skip;
    double sum = 0;
    int count = 0;
    template <class I>
    void add(const I& instrument, const MaintenanceRecord& r) {
        if (r.images <= skip || r.command.size() == 0) return;
        sum += mean_normalized_intensity(Image(instrument.true_field(r.command).abs2()), *dark_hole);
        ++count;
    }
    [[nodiscard]] double mean() const { return sum / count; }
};

}  // namespace maintenance_test
}  // namespace

TEST_CASE("an EKF holds a drifting dark hole far below the open loop, spending no image on estimation") {
    using namespace maintenance_test;
    const test::DugDarkHole dug;
    const auto& [bench, model, dark_hole, truth, command] = dug;
    SimulatedInstrument settle(truth);
    PerfectEstimator perfect(dark_hole);
    const Jacobian jacobian = darkhole::jacobian(model, dark_hole, command);

    const long images = 90, skip = 30;
    const double drift = 0.3e-9, photons = 1e9;
    const NoiseOptions noise{.peak_photons_per_second = photons, .exposure_s = 1.0, .seed = 3};
    const DriftOptions drifting{.actuator_m_per_sqrt_image = drift, .seed = 4};
    const auto maintain = [&](auto& estimator, int every, long* estimation_images) {
        SimulatedInstrument instrument(truth, noise, drifting);
        Efc<Tikhonov> efc(jacobian, Tikhonov{1e-1}, {.gain = 0.5});
        TrueMean mean{&dark_hole, skip};
        const auto records = run_maintenance(instrument, estimator, efc, command, {.images = images, .estimate_every = every},
                                             [&](const MaintenanceRecord& r) { mean.add(instrument, r); });
        CHECK(records.back().images == images);
        CHECK(instrument.images_taken() == images);
        *estimation_images = 0;
        for (const auto& r : records) *estimation_images += r.estimation_images;
        return mean.mean();
    };
    long spent = 0;
    const double open = maintain(perfect, 0, &spent);
    const double ideal = maintain(perfect, 1, &spent);
    EkfEstimator ekf(jacobian, dark_hole,
                     {.dither_uncertainty = 4, .drift_m_per_sqrt_image = drift, .model_error = 0.25, .peak_photons = photons});
    ekf.start(perfect.estimate(settle, command), command, 0.1);
    long ekf_spent = -1;
    const double kept = maintain(ekf, 1, &ekf_spent);
    PairwiseEstimator pairwise(model, dark_hole, probes_on_ring(model.dm(), 4, 10, 20e-9));
    long probe_spent = 0;
    const double reprobed = maintain(pairwise, 10, &probe_spent);
    MESSAGE("mean dark hole over images ", skip + 1, "-", images, " under ", drift * 1e9, " nm/sqrt(image): open loop ", open, ", perfect ",
            ideal, ", EKF ", kept, " (", ekf_spent, " images on estimation), pair-wise every 10 steps ", reprobed, " (", probe_spent, ")");
    CHECK(ekf_spent == 0);
    // a re-probe every 10 steps is 8 probe images and 10 science images: 5 start in 90 images (the 5th at image 72)
    CHECK(probe_spent == 40);
    CHECK(ideal < open / 20);
    CHECK(kept < open / 5);
    CHECK(kept > ideal);  // it cannot beat the truth
}

TEST_CASE("maintenance refuses what it cannot run") {
    const auto bench = test::small_sphere();
    const auto model = bench.aplc_model();
    const Region dark_hole = test::small_half_dark_hole(model.focal_grid());
    SimulatedInstrument instrument(model);
    PerfectEstimator perfect(dark_hole);
    Efc<Tikhonov> efc(jacobian(model, dark_hole, model.flat_command()), Tikhonov{1e-2});
    const Vector flat = model.flat_command();
    CHECK_THROWS_WITH_AS((void)run_maintenance(instrument, perfect, efc, flat, MaintenanceOptions{.images = 0}), doctest::Contains("MaintenanceOptions images"), Error);
    CHECK_THROWS_WITH_AS((void)run_maintenance(instrument, perfect, efc, flat, MaintenanceOptions{.estimate_every = -1}), doctest::Contains("MaintenanceOptions estimate_every"),
                         Error);
    Vector bad = flat;
    bad(0) = std::nan("");
    CHECK_THROWS_WITH_AS((void)run_maintenance(instrument, perfect, efc, bad, MaintenanceOptions{}), doctest::Contains("run_maintenance command"), Error);
}

TEST_CASE("maintenance resumed from a checkpoint takes the images of the run that never stopped, drift and filter state included") {
    const auto bench = test::small_sphere();
    const auto model = bench.aplc_model();
    const Region dark_hole = test::small_half_dark_hole(model.focal_grid());
    const auto truth = model.with_aberrations(sphere::paper_aberrations(bench));
    const Jacobian jacobian = darkhole::jacobian(model, dark_hole, model.flat_command());
    const Vector flat = model.flat_command();
    const NoiseOptions noise{.peak_photons_per_second = 1e9, .exposure_s = 1.0, .seed = 3};
    const DriftOptions drift{.actuator_m_per_sqrt_image = 0.3e-9, .seed = 4};
    const EkfOptions options{.dither_uncertainty = 4, .drift_m_per_sqrt_image = 0.3e-9, .model_error = 0.25, .peak_photons = 1e9};
    SimulatedInstrument exact(truth);
    const FieldEstimate start = PerfectEstimator(dark_hole).estimate(exact, flat);
    struct Run {
        SimulatedInstrument<LyotCoronagraph> instrument;
        EkfEstimator ekf;
        Efc<Tikhonov> efc;
    };
    const auto fresh = [&] {
        Run r{SimulatedInstrument(truth, noise, drift), EkfEstimator(jacobian, dark_hole, options), Efc<Tikhonov>(jacobian, Tikhonov{1e-1}, {.gain = 0.5})};
        r.ekf.start(start, flat, 0.25);
        return r;
    };
    std::optional<MaintenanceCheckpoint> at_11;
    Run whole = fresh();
    MaintenanceOptions o{.images = 24};
    o.checkpoint = [&](const MaintenanceCheckpoint& c) {
        if (c.step() == 11) at_11 = c;
    };
    const auto uninterrupted = run_maintenance(whole.instrument, whole.ekf, whole.efc, flat, o);
    REQUIRE(at_11);
    CHECK(at_11->images_taken == 11);
    REQUIRE(at_11->filter);
    Run resumed = fresh();
    o.checkpoint = {};
    int seen = 0;
    const auto records = resume_maintenance(resumed.instrument, resumed.ekf, resumed.efc, *at_11, o, [&](const MaintenanceRecord&) { ++seen; });
    REQUIRE(records.size() == uninterrupted.size());
    CHECK(seen == 24);
    double worst = 0;
    for (std::size_t i = 0; i < records.size(); ++i) {
        CHECK(records[i].mean_normalized_intensity == uninterrupted[i].mean_normalized_intensity);
        worst = std::max(worst, (records[i].science_command - uninterrupted[i].science_command).norm());
    }
    CHECK(worst == 0.0);
    CHECK((resumed.instrument.drift() - whole.instrument.drift()).norm() == 0.0);
    CHECK((resumed.ekf.state().field - whole.ekf.state().field).norm() == 0.0);
    CHECK((resumed.ekf.state().covariance - whole.ekf.state().covariance).norm() == 0.0);
    // a checkpoint of an EKF run without its filter state is refused
    MaintenanceCheckpoint broken = *at_11;
    broken.filter.reset();
    Run again = fresh();
    CHECK_THROWS_WITH_AS((void)resume_maintenance(again.instrument, again.ekf, again.efc, broken, o), doctest::Contains("MaintenanceCheckpoint filter"), Error);
}
