// The SPHERE half-dark-hole case (41×41 DM, 1371 live actuators in the pupil, ≈3.5 px per λ/D): the Jacobian,
// fast on 1 and 2 threads next to the one-propagation-per-actuator reference; the EFC decomposition and
// per-iteration solve next to the memory bandwidth; one loop iteration of the SPHERE example; the Jacobian
// registered on a shifted, turned detector.

#include <benchmark/benchmark.h>

#include <Eigen/SparseCore>

#include "bandwidth.hpp"
#include "darkhole/darkhole.hpp"

using namespace darkhole;

namespace {

struct SphereCase {
    sphere::Bench bench = sphere::bench();
    OpticalModel<LyotCoronagraph> model = bench.aplc_model();
    Region dark_hole = half_dark_hole(bench.detector);
    Jacobian g = jacobian(model, dark_hole, model.flat_command());
};
const SphereCase& sphere_case() {
    static const SphereCase c;
    return c;
}

void jacobian_fast(benchmark::State& state) {
    const auto& c = sphere_case();
    set_threads(static_cast<int>(state.range(0)));
    for (auto _ : state) benchmark::DoNotOptimize(jacobian(c.model, c.dark_hole, c.model.flat_command()).matrix.data());
    state.counters["threads"] = static_cast<double>(threads());
    state.counters["actuators"] = static_cast<double>(c.model.dm().active_actuators().size());
    set_threads(2);
}

// The yardstick; it also reports how far the fast Jacobian is from it (rms over the matrix, relative).
void jacobian_reference(benchmark::State& state) {
    const auto& c = sphere_case();
    set_threads(static_cast<int>(state.range(0)));
    Eigen::MatrixXcd reference;
    for (auto _ : state) {
        reference = jacobian_by_propagation(c.model, c.dark_hole, c.model.flat_command()).matrix;
        benchmark::DoNotOptimize(reference.data());
    }
    state.counters["fast_relative_difference"] = (c.g.matrix - reference).norm() / reference.norm();
    state.counters["threads"] = static_cast<double>(threads());
    set_threads(2);
}

// Complex multiply-adds of the fast method (plan and per-actuator work). Per actuator patch (p_r × p_c
// samples): its coefficients Y (r_y × r_x), the R mode coefficients, their dark-hole image (R per pixel), and
// the direct term through the dark hole's box (b_r × b_c). The plan: the mask's matrix N (r² columns through
// the m × m mask grid), its pivoted Cholesky factor, and the R mode images row by row through the open rows of
// the Lyot stop.
double jacobian_flops(const SphereCase& c, bool with_plan) {
    const auto& dm = c.model.dm();
    const JacobianPlan<LyotCoronagraph> plan(c.model, c.dark_hole);
    const double n = c.model.pupil_grid().size(), m = c.bench.fpm.area_grid().rows(), pixels = c.dark_hole.count();
    const double modes = static_cast<double>(plan.babinet_modes());
    const double ry = static_cast<double>(plan.mask_kernel_ranks().first), rx = static_cast<double>(plan.mask_kernel_ranks().second);
    const detail::Box box = detail::bounding_box(c.dark_hole);
    const double br = static_cast<double>(box.rows), bc = static_cast<double>(box.cols);
    double cmac = 0;
    for (int a : dm.active_actuators()) {
        const double pr = static_cast<double>(dm.influence(a).values.rows()), pc = static_cast<double>(dm.influence(a).values.cols());
        cmac += pr * pc * rx + ry * pr * rx + modes * ry * rx + pixels * modes;  // Babinet term
        cmac += pr * pc * bc + br * pr * bc;                                     // direct term
    }
    if (with_plan) {
        double open = 0;
        for (Eigen::Index y = 0; y < c.bench.lyot_stop.rows(); ++y) open += (c.bench.lyot_stop.row(y) != 0).any() ? 1 : 0;
        const double r2 = ry * rx;
        cmac += r2 * (ry * m * m + ry * m * rx) + 0.5 * r2 * modes * modes;
        cmac += open * (bc * n * rx + rx * modes * ry + bc * rx * modes + br * bc * modes);
    }
    return 8.0 * cmac;
}

void jacobian_fast_rate(benchmark::State& state) {
    const auto& c = sphere_case();
    set_threads(static_cast<int>(state.range(0)));
    for (auto _ : state) benchmark::DoNotOptimize(jacobian(c.model, c.dark_hole, c.model.flat_command()).matrix.data());
    state.counters["flop/s"] = benchmark::Counter(jacobian_flops(c, true), benchmark::Counter::kIsIterationInvariantRate);
    state.counters["threads"] = static_cast<double>(threads());
    set_threads(2);
}

// The plan alone (once per coronagraph and dark hole), and a re-linearisation with a plan kept from before.
void jacobian_plan(benchmark::State& state) {
    const auto& c = sphere_case();
    set_threads(static_cast<int>(state.range(0)));
    for (auto _ : state) {
        const JacobianPlan<LyotCoronagraph> plan(c.model, c.dark_hole);
        benchmark::DoNotOptimize(plan.babinet_modes());
    }
    state.counters["modes"] = static_cast<double>(JacobianPlan<LyotCoronagraph>(c.model, c.dark_hole).babinet_modes());
    set_threads(2);
}

void jacobian_relinearize(benchmark::State& state) {
    const auto& c = sphere_case();
    set_threads(static_cast<int>(state.range(0)));
    const JacobianPlan<LyotCoronagraph> plan(c.model, c.dark_hole);
    for (auto _ : state) benchmark::DoNotOptimize(plan(c.model, c.model.flat_command()).matrix.data());
    state.counters["flop/s"] = benchmark::Counter(jacobian_flops(c, false), benchmark::Counter::kIsIterationInvariantRate);
    set_threads(2);
}

void efc_decomposition(benchmark::State& state) {
    const auto& c = sphere_case();
    for (auto _ : state) {
        Efc<TruncatedSvd> efc(c.g, {700});
        benchmark::DoNotOptimize(efc.singular_values().data());
    }
}

FieldEstimate random_estimate(Eigen::Index pixels) {
    FieldEstimate e;
    e.field = ComplexVector::Random(pixels) * 1e-3;
    e.valid = Eigen::Array<bool, Eigen::Dynamic, 1>::Constant(pixels, true);
    return e;
}

// The per-iteration solve; the yardstick is the time to read a control matrix of [Re G; Im G]'s size
// (2 × pixels × actuators doubles) at the bandwidth the triad measures in the same run.
template <class R>
void efc_solve(benchmark::State& state, R regularization) {
    const auto& c = sphere_case();
    Efc<R> efc(c.g, regularization);
    const FieldEstimate e = random_estimate(c.g.matrix.rows());
    for (auto _ : state) benchmark::DoNotOptimize(efc.step(e).data());
    const double bytes = 2.0 * 8.0 * static_cast<double>(c.g.matrix.rows()) * static_cast<double>(c.g.matrix.cols());
    state.counters["control_matrix_bytes/s"] =
        benchmark::Counter(bytes, benchmark::Counter::kIsIterationInvariantRate, benchmark::Counter::kIs1024);
}

// One iteration of the SPHERE example without the Jacobian: 4 probe images, the PW estimate, the EFC solve
// and the corrected image (5 propagations of the true model).
void loop_iteration(benchmark::State& state) {
    const auto& c = sphere_case();
    SimulatedInstrument instrument(c.model.with_aberrations(sphere::paper_aberrations(c.bench)));
    PairwiseEstimator estimator(c.model, c.dark_hole, probes_below_obstruction(c.model.dm(), 0.20, 400e-9));
    Efc<TruncatedSvd> controller(c.g, {700});
    controller.use_pixels(estimator.usable());
    const Vector command = c.model.flat_command();
    for (auto _ : state) {
        const FieldEstimate e = estimator.estimate(instrument, command);
        const Correction k = controller.correct(e, command);
        benchmark::DoNotOptimize(instrument.image(k.command).data());
    }
    state.counters["propagations"] = 5;
}

// The Jacobian over a 10 % band of n sub-bands (each sub-band's own plan and columns, then the stacking), next to
// n times `jacobian_fast/2` in the same run.
void band_jacobian_fast(benchmark::State& state) {
    const auto& c = sphere_case();
    const int n = static_cast<int>(state.range(0));
    const PolychromaticModel<LyotCoronagraph> band(c.model, Band::uniform(sphere::wavelength_m, 0.10, n));
    const std::vector<double> weights = sub_band_weights(band.band());
    set_threads(2);
    for (auto _ : state) benchmark::DoNotOptimize(band_jacobian(band, c.dark_hole, c.model.flat_command(), weights).matrix.data());
    state.counters["sub_bands"] = n;
}

// A detector shifted by (0.3, −0.2) px and turned by 0.5°: the model's Jacobian over the registration's model
// region, resampled at the detector's dark-hole pixels, next to jacobian_fast on the model's own pixels.
struct RegisteredCase {
    Registration registration = [] {
        const auto& c = sphere_case();
        const DetectorPlacement p = DetectorPlacement::of(c.bench.detector).moved(0.3, -0.2, 0.5 * pi / 180);
        return Registration::of(c.model, p, half_dark_hole(p.detector_grid(c.bench.detector.rows(), c.bench.detector.cols())));
    }();
    Jacobian on_model = jacobian(sphere_case().model, registration.model_region(), sphere_case().model.flat_command());
};
const RegisteredCase& registered_case() {
    static const RegisteredCase c;
    return c;
}

void jacobian_registered(benchmark::State& state) {
    const auto& c = sphere_case();
    const auto& r = registered_case();
    set_threads(static_cast<int>(state.range(0)));
    for (auto _ : state) benchmark::DoNotOptimize(jacobian(c.model, r.registration, c.model.flat_command()).matrix.data());
    state.counters["model_region_pixels"] = static_cast<double>(r.registration.model_region().count());
    set_threads(2);
}

// The resampling alone, and the same product through Eigen's sparse-times-dense as the yardstick it replaced.
void registration_resample(benchmark::State& state) {
    const auto& r = registered_case();
    set_threads(static_cast<int>(state.range(0)));
    for (auto _ : state) benchmark::DoNotOptimize(r.registration.resample_rows(r.on_model.matrix).data());
    set_threads(2);
}

void registration_resample_sparse(benchmark::State& state) {
    const auto& r = registered_case();
    set_threads(static_cast<int>(state.range(0)));
    std::vector<Eigen::Triplet<Complex>> entries;
    const Eigen::Index pixels = r.registration.dark_hole().count();
    for (Eigen::Index p = 0; p < pixels; ++p) {
        const Eigen::VectorXd w = r.registration.weights(p);
        for (Eigen::Index i = 0; i < w.size(); ++i)
            if (w(i) != 0) entries.emplace_back(p, i, w(i));
    }
    Eigen::SparseMatrix<Complex, Eigen::RowMajor> weights(pixels, r.on_model.matrix.rows());
    weights.setFromTriplets(entries.begin(), entries.end());
    Eigen::MatrixXcd out;
    const Eigen::MatrixXcd direct = r.registration.resample_rows(r.on_model.matrix);
    for (auto _ : state) {
        out = weights * r.on_model.matrix;
        benchmark::DoNotOptimize(out.data());
    }
    state.counters["difference_from_resample_rows"] = (out - direct).norm() / direct.norm();
    set_threads(2);
}

}  // namespace

BENCHMARK(jacobian_registered)->Arg(2)->Unit(benchmark::kSecond)->Iterations(3)->UseRealTime();
BENCHMARK(registration_resample)->Arg(2)->Unit(benchmark::kSecond)->Iterations(3)->UseRealTime();
BENCHMARK(registration_resample_sparse)->Arg(2)->Unit(benchmark::kSecond)->Iterations(3)->UseRealTime();
BENCHMARK(jacobian_fast)->Arg(1)->Arg(2)->Unit(benchmark::kSecond)->Iterations(3)->UseRealTime();
BENCHMARK(jacobian_reference)->Arg(1)->Arg(2)->Unit(benchmark::kSecond)->Iterations(1)->UseRealTime();
BENCHMARK(band_jacobian_fast)->Arg(3)->Arg(5)->Arg(7)->Unit(benchmark::kSecond)->Iterations(2)->UseRealTime();
BENCHMARK(jacobian_fast_rate)->Arg(2)->Unit(benchmark::kSecond)->Iterations(2)->UseRealTime();
BENCHMARK(jacobian_plan)->Arg(1)->Arg(2)->Unit(benchmark::kSecond)->Iterations(3)->UseRealTime();
BENCHMARK(jacobian_relinearize)->Arg(1)->Arg(2)->Unit(benchmark::kSecond)->Iterations(3)->UseRealTime();
BENCHMARK(efc_decomposition)->Unit(benchmark::kSecond)->Iterations(2)->UseRealTime();
BENCHMARK_CAPTURE(efc_solve, truncated_svd_700, TruncatedSvd{700})->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK_CAPTURE(efc_solve, tikhonov_1e-2, Tikhonov{1e-2})->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(loop_iteration)->Unit(benchmark::kMillisecond)->UseRealTime();
