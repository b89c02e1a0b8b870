#include <doctest/doctest.h>

#include <cmath>

#include "darkhole/sim/broadband_instrument.hpp"
#include "darkhole/sim/simulated_instrument.hpp"
#include "sphere_fixture.hpp"

using namespace darkhole;

TEST_CASE("noiseless images are the truth's normalised intensity") {
    const auto bench = test::small_sphere();
    const auto truth = bench.aplc_model().with_aberrations(sphere::paper_aberrations(bench));
    SimulatedInstrument instrument(truth);
    const Vector a = truth.flat_command();
    CHECK((instrument.image(a) - truth.normalized_intensity(a)).abs().maxCoeff() == 0.0);
}

TEST_CASE("photon and read noise have Poisson and Gaussian statistics, reproducibly") {
    const auto bench = test::small_sphere();
    const auto truth = bench.aplc_model().with_aberrations(sphere::paper_aberrations(bench));
    const NoiseOptions noise{.peak_photons_per_second = 1e9, .exposure_s = 0.83, .read_noise_e = 5.0,
                             .background_e_per_s = 20.0, .seed = 11};
    SimulatedInstrument a(truth, noise), b(truth, noise);
    const Vector flat = truth.flat_command();
    const Image expected = truth.normalized_intensity(flat);
    const int images = 200;
    Image sum = Image::Zero(expected.rows(), expected.cols()), sum2 = sum;
    for (int i = 0; i < images; ++i) {
        const Image im = a.image(flat);
        sum += im;
        sum2 += im.square();
    }
    CHECK((b.image(flat) - SimulatedInstrument(truth, noise).image(flat)).abs().maxCoeff() == 0.0);  // same seed
    const double scale = noise.peak_photons_per_second * noise.exposure_s;
    const Image mean = sum / images;
    const Image variance = sum2 / images - mean.square();
    // per pixel: var = (I·scale + background·t + read²) / scale²
    const Image model_variance =
        (expected * scale + noise.background_e_per_s * noise.exposure_s + noise.read_noise_e * noise.read_noise_e) / (scale * scale);
    const double mean_bias = ((mean - expected) / model_variance.sqrt()).mean();  // ~N(0, 1/√(images·pixels))
    const double variance_ratio = (variance / model_variance).mean();
    MESSAGE("mean bias ", mean_bias, " σ, variance ratio ", variance_ratio);
    CHECK(std::abs(mean_bias) < 0.05);
    CHECK(variance_ratio == doctest::Approx(1.0).epsilon(0.03).scale(0));
}

TEST_CASE("simulated instrument rejects bad noise settings") {
    const auto truth = test::small_sphere().aplc_model();
    CHECK_THROWS_WITH_AS(SimulatedInstrument(truth, {.exposure_s = -1}), doctest::Contains("exposure_s"), Error);
    CHECK_THROWS_WITH_AS(SimulatedInstrument(truth, {.peak_photons_per_second = -5}), doctest::Contains("peak_photons"), Error);
    CHECK_THROWS_WITH_AS(SimulatedInstrument(truth, {.read_noise_e = 3}), doctest::Contains("positive flux"), Error);
    CHECK_THROWS_WITH_AS(SimulatedInstrument(truth, {.peak_photons_per_second = 1, .read_noise_e = -3}), doctest::Contains("read_noise_e"), Error);
}

TEST_CASE("the actuators drift as a random walk of the rate asked, and a resumed instrument drifts the same way") {
    const auto bench = test::small_sphere();
    const auto truth = bench.aplc_model();
    const DriftOptions drift{.actuator_m_per_sqrt_image = 0.3e-9, .seed = 9};
    SimulatedInstrument a(truth, {}, drift), b(truth, {}, drift);
    const Vector flat = truth.flat_command();
    // after n images each height has moved by σ√n rms; the steps of images 1…n are independent
    const int n = 64;
    for (int i = 0; i < n; ++i) (void)a.image(flat);
    const double rms = std::sqrt(a.drift().squaredNorm() / static_cast<double>(a.drift().size()));
    const double expected = drift.actuator_m_per_sqrt_image * std::sqrt(n);
    MESSAGE("drift after ", n, " images: ", rms * 1e9, " nm rms for ", expected * 1e9, " nm expected");
    // 1681 actuators: the rms is within a few per cent of σ√n
    CHECK(rms == doctest::Approx(expected).epsilon(0.06).scale(0));
    // the image and the true field are of the drifted command
    const Field drifted = truth.detector_field(flat + a.drift());
    CHECK((a.true_field(flat) - drifted).abs().maxCoeff() == 0.0);
    const Image next = a.image(flat);  // one more step first, then exposed
    CHECK((next - truth.normalized_intensity(flat + a.drift())).abs().maxCoeff() == 0.0);
    // a second instrument resumed after the same images has the same drift, and the next image is the same
    b.resume_after(a.images_taken());
    CHECK((b.drift() - a.drift()).norm() == 0.0);
    CHECK((b.image(flat) - a.image(flat)).abs().maxCoeff() == 0.0);
    // going back recomputes it
    SimulatedInstrument c(truth, {}, drift);
    c.resume_after(3);
    b.resume_after(3);
    CHECK((b.drift() - c.drift()).norm() == 0.0);
    CHECK(c.drift().norm() > 0.0);
    CHECK_THROWS_WITH_AS(SimulatedInstrument(truth, {}, {.actuator_m_per_sqrt_image = -1.0}), doctest::Contains("DriftOptions actuator_m_per_sqrt_image"), Error);
}

namespace {

/// The mean of (s(x + r) − s(x))² over the pairs of pupil pixels `r` apart along the rows: the structure function.
double structure_function(const Image& screen, const Image& pupil, int r) {
    double sum = 0;
    long pairs = 0;
    for (Eigen::Index c = 0; c + r < screen.cols(); ++c)
        for (Eigen::Index row = 0; row < screen.rows(); ++row)
            if (pupil(row, c) > 0 && pupil(row, c + r) > 0) sum += std::pow(screen(row, c + r) - screen(row, c), 2), ++pairs;
    return sum / static_cast<double>(pairs);
}

}  // namespace

TEST_CASE("the entrance aberrations drift by steps of the rms and PSD asked, on one wavelength and over a band, and resume the same way") {
    const auto bench = test::small_sphere(sphere::Source::internal, 64, 48);
    const auto model = bench.aplc_model();
    const auto truth = model.with_aberrations(sphere::paper_aberrations(bench));
    const DriftOptions drift{.seed = 9, .wavefront_m_per_sqrt_image = 0.2e-9, .log_amplitude_per_sqrt_image = 1e-4};
    const Image pupil = (truth.entrance_amplitude() > 0).cast<double>();
    const double weight = pupil.sum();
    const auto mean = [&](const Image& m) { return (pupil * m).sum() / weight; };
    const auto rms = [&](const Image& m) { return std::sqrt((pupil * (m - mean(m)).square()).sum() / weight); };
    SimulatedInstrument a(truth, {}, drift);
    const Vector flat = truth.flat_command();
    (void)a.image(flat);
    // one step: the rms asked, over the pupil, with no piston
    const double phase_step = 2 * pi / truth.wavelength_m() * drift.wavefront_m_per_sqrt_image;
    CHECK(rms(a.aberration_drift().phase) == doctest::Approx(phase_step).epsilon(1e-12).scale(0));
    CHECK(rms(a.aberration_drift().log_amplitude) == doctest::Approx(drift.log_amplitude_per_sqrt_image).epsilon(1e-12).scale(0));
    CHECK(std::abs(mean(a.aberration_drift().phase)) < 1e-12 * phase_step);
    // the images and the true field are of the truth with its aberrations drifted
    for (int k = 0; k < 4; ++k) (void)a.image(flat);
    const Aberrations& base = truth.aberrations();
    const auto drifted = truth.with_aberrations(
        {.log_amplitude = base.log_amplitude + a.aberration_drift().log_amplitude, .phase = base.phase + a.aberration_drift().phase});
    CHECK((a.true_field(flat) - drifted.detector_field(flat)).abs().maxCoeff() == 0.0);
    // resumed after the same images, the same drift and the same next image; going back draws it again
    SimulatedInstrument b(truth, {}, drift);
    b.resume_after(a.images_taken());
    CHECK((b.aberration_drift().phase - a.aberration_drift().phase).abs().maxCoeff() == 0.0);
    CHECK((b.image(flat) - a.image(flat)).abs().maxCoeff() == 0.0);
    b.resume_after(2);
    SimulatedInstrument c(truth, {}, drift);
    (void)c.image(flat), (void)c.image(flat);
    CHECK((b.aberration_drift().log_amplitude - c.aberration_drift().log_amplitude).abs().maxCoeff() == 0.0);

    // the steps' PSD ∝ |f|^-2: their structure function as that of the library's own power-law screens, drawn apart
    AberrationDrift walk(drift, truth.pupil_grid(), pupil, truth.wavelength_m());
    const int draws = 60;
    double steps_2 = 0, steps_8 = 0, screens_2 = 0, screens_8 = 0;
    Image before = walk.at(0).phase;
    for (int k = 1; k <= draws; ++k) {
        const Image after = walk.at(k).phase;
        steps_2 += structure_function(after - before, pupil, 2), steps_8 += structure_function(after - before, pupil, 8);
        before = after;
        const Image s = phase_aberration(truth.pupil_grid(), pupil, drift.wavefront_m_per_sqrt_image, truth.wavelength_m(),
                                         {.power_law = 2.0, .seed = static_cast<std::uint64_t>(100 + k)});
        screens_2 += structure_function(s, pupil, 2), screens_8 += structure_function(s, pupil, 8);
    }
    MESSAGE("structure function D(8 px)/D(2 px): drift steps ", steps_8 / steps_2, ", power-law screens ", screens_8 / screens_2);
    CHECK(steps_8 / steps_2 == doctest::Approx(screens_8 / screens_2).epsilon(0.15).scale(0));
    CHECK(steps_2 / draws == doctest::Approx(screens_2 / draws).epsilon(0.25).scale(0));

    // over a band: each wavelength's model sees the drift as at_wavelength sees aberrations given at the reference
    const Band band = Band::with_wavelengths(model.wavelength_m(), 0.1, 2, 4);
    BroadbandInstrument cameras(PolychromaticModel<LyotCoronagraph>(truth, band), BandCamera::per_sub_band, {}, drift);
    for (int k = 0; k < 3; ++k) (void)cameras.images(flat);
    const std::vector<Image> seen = cameras.images(flat);
    SimulatedInstrument same_walk(truth, {}, drift);
    same_walk.resume_after(4);
    const Aberrations& d = same_walk.aberration_drift();
    CHECK((cameras.aberration_drift().phase - d.phase).abs().maxCoeff() == 0.0);
    const PolychromaticModel<LyotCoronagraph> rebuilt(truth.with_aberrations({.log_amplitude = base.log_amplitude + d.log_amplitude,
                                                                              .phase = base.phase + d.phase}), band);
    const std::vector<Image> expected = rebuilt.sub_band_intensities(flat);
    for (std::size_t s = 0; s < 2; ++s) CHECK((seen[s] - expected[s]).abs().maxCoeff() <= 1e-12 * expected[s].maxCoeff());
    CHECK_THROWS_WITH_AS(SimulatedInstrument(truth, {}, {.wavefront_m_per_sqrt_image = -1.0}), doctest::Contains("DriftOptions wavefront_m_per_sqrt_image"),
                         Error);
    CHECK_THROWS_WITH_AS(SimulatedInstrument(truth, {}, {.power_law = 11}), doctest::Contains("DriftOptions power_law"), Error);
}
