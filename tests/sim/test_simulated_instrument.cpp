#include <doctest/doctest.h>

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
