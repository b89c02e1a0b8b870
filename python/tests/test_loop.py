"""The loop from Python: the issue's snippet as written, the same records as the C++ program, Python instruments."""

import dataclasses
import json
import os
import pathlib
import re
import subprocess

import numpy as np
import pytest

import darkhole as dh

CONFIGS = pathlib.Path(__file__).resolve().parents[2] / "examples" / "configs"


def test_the_snippet_as_written_digs():
    bench = dh.sphere.bench()
    model = bench.aplc_model()
    truth = dh.SimulatedInstrument(model.with_aberrations(dh.sphere.paper_aberrations(bench)))
    hole = dh.half_dark_hole(bench.detector)
    estimator = dh.PairwiseEstimator(model, hole, dh.probes_below_obstruction(model.dm(), 0.20, 400e-9))
    controller = dh.Efc(dh.jacobian(model, hole, model.flat_command()), dh.TruncatedSvd(modes=700), gain=0.5)
    records = dh.run_dark_hole_loop(truth, estimator, controller, model.flat_command(), iterations=3)
    means = [r.mean_normalized_intensity for r in records]
    print(means)
    assert [r.iteration for r in records] == [0, 1, 2, 3]
    assert all(later < earlier for earlier, later in zip(means, means[1:]))


def test_python_and_cpp_give_the_same_records(tmp_path):
    program = os.environ.get("DARKHOLE_PROGRAM")
    if program is None:
        pytest.skip("DARKHOLE_PROGRAM (the darkhole program) is not set")
    # 64 pupil pixels: the same code at a quarter of the cost of 128 (this test runs under the sanitizers too)
    bench = dh.sphere.bench(pupil_pixels=64)
    model = bench.aplc_model()
    truth = dh.SimulatedInstrument(model.with_aberrations(dh.sphere.paper_aberrations(bench)))
    hole = dh.half_dark_hole(bench.detector)
    estimator = dh.PairwiseEstimator(model, hole, dh.probes_below_obstruction(model.dm(), 0.20, 400e-9))
    controller = dh.Efc(dh.jacobian(model, hole, model.flat_command()), dh.TruncatedSvd(modes=700), gain=0.5)
    records = dh.run_dark_hole_loop(truth, estimator, controller, model.flat_command(), iterations=3, max_rising_iterations=2)
    # the paper's experiment as the darkhole program reads it from its shipped configuration
    subprocess.run([program, "run", str(CONFIGS / "sphere_paper.toml"), "--set", "optics.pupil_pixels=64", "--set",
                    "control.iterations=3", "--no-cache", "--quiet", "--out", str(tmp_path / "cpp")], check=True)
    summary = json.loads((tmp_path / "cpp" / "summary.json").read_text())
    cpp = [it["mean_normalized_intensity"] for it in summary["iterations"]]
    python = [r.mean_normalized_intensity for r in records]
    assert len(cpp) == len(python) == 4
    for a, b in zip(python, cpp):
        assert abs(a - b) <= 1e-12 * abs(b), (python, cpp)
    # at 64 pixels iteration 3 rises and the guard returns to the best command (a guarded loop never ends above
    # its best): in both
    assert [it.get("reverted", False) for it in summary["iterations"]] == [r.reverted for r in records]


class NoisyCamera:
    """A laboratory-style instrument in plain numpy: wraps a simulated bench and adds its own Gaussian noise."""

    def __init__(self, truth_model, sigma, seed=3, fail_at=None):
        self.inner = dh.SimulatedInstrument(truth_model)
        self.grid = truth_model.focal_grid
        self.rng = np.random.default_rng(seed)
        self.sigma = sigma
        self.images = 0
        self.fail_at = fail_at

    def focal_grid(self):
        return self.grid

    def image(self, command):
        self.images += 1
        if self.fail_at is not None and self.images == self.fail_at:
            raise RuntimeError("camera lost its connection")
        clean = self.inner.image(command)
        return clean + self.rng.normal(0.0, self.sigma, clean.shape)


def test_a_numpy_instrument_drives_the_loop(tiny):
    camera = NoisyCamera(tiny["truth_model"], sigma=1e-9)
    estimator = dh.PairwiseEstimator(tiny["truth_model"], tiny["hole"], tiny["probes"])
    controller = dh.Efc(tiny["jacobian"], dh.Tikhonov(alpha=1e-2), gain=0.5)
    seen = []
    records = dh.run_dark_hole_loop(camera, estimator, controller, tiny["model"].flat_command(), iterations=3,
                                    observer=lambda r: seen.append(r.iteration))
    assert seen == [0, 1, 2, 3]
    # 1 image to start, then per iteration 4 probe images and the corrected image
    assert camera.images == 1 + 3 * 5
    print([r.mean_normalized_intensity for r in records])
    assert records[-1].mean_normalized_intensity < 0.2 * records[0].mean_normalized_intensity  # measured 0.08
    # the records' arrays are read-only views of the images the loop saw
    assert records[-1].image.shape == (48, 48)
    assert not records[-1].image.flags.writeable


def test_an_exception_in_the_instrument_reaches_the_caller_and_leaves_no_half_written_checkpoint(tiny, tmp_path):
    checkpoint = tmp_path / "checkpoint.fits"
    estimator = dh.PairwiseEstimator(tiny["truth_model"], tiny["hole"], tiny["probes"])
    controller = dh.Efc(tiny["jacobian"], dh.Tikhonov(alpha=1e-2), gain=0.5)
    # image 8: the second iteration's third probe image, after the first iteration's checkpoint was written
    camera = NoisyCamera(tiny["truth_model"], sigma=0.0, fail_at=8)
    with pytest.raises(RuntimeError, match="camera lost its connection"):
        dh.run_dark_hole_loop(camera, estimator, controller, tiny["model"].flat_command(), iterations=3, checkpoint=str(checkpoint))
    # what is on disk is the whole checkpoint of iteration 1, nothing else: it resumes
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.fits"]
    camera = NoisyCamera(tiny["truth_model"], sigma=0.0)
    resumed = dh.resume_dark_hole_loop(camera, estimator, controller, str(checkpoint), iterations=3)
    assert [r.iteration for r in resumed] == [0, 1, 2, 3]
    assert camera.images == 2 * 5


def test_the_perfect_estimator_needs_a_true_field(tiny):
    estimator = dh.PerfectEstimator(tiny["hole"])
    truth = dh.SimulatedInstrument(tiny["truth_model"])
    command = np.full(tiny["model"].actuator_count, 1e-9)
    estimate = estimator.estimate(truth, command)
    field = truth.true_field(command)
    rows = tiny["detector"].rows
    expected = np.array([field[p % rows, p // rows] for p in tiny["hole"].indices()])
    assert np.array_equal(estimate.field, expected)
    with pytest.raises(dh.Error, match="true_field"):
        estimator.estimate(NoisyCamera(tiny["truth_model"], 0.0), command)


def test_what_python_callbacks_are_given_is_theirs_to_keep(tiny):
    kept_commands: list[np.ndarray] = []
    kept_records: list[dh.IterationRecord] = []

    class Logging(NoisyCamera):
        def image(self, command):
            kept_commands.append(command)
            return super().image(command)

    camera = Logging(tiny["truth_model"], sigma=0.0)
    estimator = dh.PairwiseEstimator(tiny["truth_model"], tiny["hole"], tiny["probes"])
    controller = dh.Efc(tiny["jacobian"], dh.Tikhonov(alpha=1e-2), gain=0.5)
    records = dh.run_dark_hole_loop(camera, estimator, controller, tiny["model"].flat_command(), iterations=2,
                                    observer=kept_records.append)
    # long after the loop has moved on, the kept arrays and records still hold what they were given
    assert [r.iteration for r in kept_records] == [0, 1, 2]
    for kept, returned in zip(kept_records, records):
        assert np.array_equal(kept.command, returned.command) and np.array_equal(kept.image, returned.image)
    assert np.array_equal(kept_commands[0], np.zeros(tiny["model"].actuator_count))
    assert np.array_equal(kept_commands[-1], records[-1].command)
    plus = kept_commands[1] - kept_commands[0]  # the first probe image's command: flat + the first probe
    assert np.array_equal(plus, tiny["probes"][0])


def test_the_loop_learns_the_instrument_from_its_own_images(tiny):
    # the controller's model knows nothing of the aberrations; calibrating after iterations 1 and 2 teaches it
    # (measured: estimate error 10-12 % without, 0.2-0.4 % after the first calibration)
    model, truth_model = tiny["model"], tiny["truth_model"]
    flat = model.flat_command()
    plan = dh.JacobianPlan(model, tiny["hole"])
    truth_field = dh.SimulatedInstrument(truth_model).true_field

    def run(calibrate):
        calibration = dh.ModelCalibration(model, max_iterations=40) if calibrate else None
        believed = lambda: calibration.model if calibration else model  # noqa: E731
        estimator = dh.PairwiseEstimator(model, tiny["hole"], tiny["probes"], dh.PairwiseOptions(follow_dm=True))
        controller = dh.Efc(dh.jacobian(model, tiny["hole"], flat), dh.Tikhonov(alpha=1e-2), gain=0.5)
        records = dh.run_dark_hole_loop(dh.SimulatedInstrument(truth_model), estimator, controller, flat, iterations=3,
                                        jacobian=lambda c: plan(believed(), c), calibration=calibration, calibrate_after=1,
                                        calibrate_every=1)
        errors = [dh.estimation_error(r.estimate, truth_field(records[k - 1].command), tiny["hole"]).relative
                  for k, r in enumerate(records) if k > 0]
        return records, errors, calibration

    plain, plain_errors, _ = run(False)
    learned, learned_errors, calibration = run(True)
    print("errors without", plain_errors, "with", learned_errors)
    assert [r.calibrated for r in learned] == [False, True, True, False]
    assert not any(r.calibrated for r in plain)
    # after the first calibration the estimate is better than the ideal model's, and the model's aberrations approach
    # the truth's (phase in the pupil, against the ideal model's zero)
    assert max(learned_errors[1:]) < 0.5 * min(plain_errors[1:])
    true_phase = truth_model.aberrations.phase
    fitted = calibration.model.aberrations.phase
    inside = dh.circular_aperture(model.pupil_grid, 0.9) > 0.5
    assert np.sqrt(np.mean((fitted - true_phase)[inside] ** 2)) < 0.5 * np.sqrt(np.mean(true_phase[inside] ** 2))


def test_pixel_weights_solve_the_weighted_efc_problem(tiny):
    """Efc with pixel_weights takes the step numpy computes for min Σ w·|E + G·Δa|² + (α·s_max)²·|Δa|² (s_max of the
    weighted Jacobian), and that step leaves less weighted residual than the unweighted one."""
    estimate = dh.PerfectEstimator(tiny["hole"]).estimate(dh.SimulatedInstrument(tiny["truth_model"]), tiny["model"].flat_command())
    g = np.asarray(tiny["jacobian"].matrix)
    e = np.asarray(estimate.field)
    radius = tiny["detector"].radius().flatten(order="F")[np.asarray(tiny["hole"].indices())]
    weights = np.where(radius < 4.0, 3.0, 1.0) * (1.0 + 0.5 * np.cos(np.arange(len(e))))  # a ring ×3, and uneven
    alpha = 1e-2

    def stacked(w):  # the real-stacked weighted Jacobian [Re; Im](√w·G), as EFC decomposes it
        weighted_g = np.sqrt(w)[:, None] * g
        return np.vstack([weighted_g.real, weighted_g.imag])

    def s_max(w):
        return np.linalg.svd(stacked(w), compute_uv=False)[0]

    def expected(w):
        gw = stacked(w)
        x = np.concatenate([(np.sqrt(w) * e).real, (np.sqrt(w) * e).imag])
        return -np.linalg.solve(gw.T @ gw + (alpha * s_max(w)) ** 2 * np.eye(g.shape[1]), gw.T @ x)

    weighted = dh.Efc(tiny["jacobian"], dh.Tikhonov(alpha), gain=1.0, pixel_weights=weights).step(estimate)
    plain = dh.Efc(tiny["jacobian"], dh.Tikhonov(alpha), gain=1.0).step(estimate)
    assert np.linalg.norm(weighted - expected(weights)) <= 1e-10 * np.linalg.norm(expected(weights))
    assert np.linalg.norm(plain - expected(np.ones_like(weights))) <= 1e-10 * np.linalg.norm(plain)

    def cost(step):
        return np.sum(weights * np.abs(e + g @ step) ** 2) + (alpha * s_max(weights)) ** 2 * step @ step

    assert cost(weighted) < cost(plain)
    # the inner ring, weighted 3×, is left darker than the unweighted step leaves it
    inner = radius < 4.0
    assert np.sum(np.abs(e + g @ weighted)[inner] ** 2) < np.sum(np.abs(e + g @ plain)[inner] ** 2)


def test_a_calibration_searched_first_on_a_coarser_model_hands_its_maps_on(tiny):
    # the same bench on a pupil grid of half the pixels: with no refinement the two-step calibration ends where the
    # coarse calibration alone ends (the same coefficients on the same functions), and a refinement can only lower its cost
    model, truth_model = tiny["model"], tiny["truth_model"]
    grid = dh.PupilGrid(32, 8.0)
    coarse = dh.OpticalModel(grid, tiny["detector"], dh.circular_aperture(grid), dh.lyot_stop(grid, 0.96, 0.20, 0.0), 2.15,
                             dh.DmGeometry(actuators_across=13, pitch=1.0 / 12.0))
    flat = model.flat_command()
    exposures = [(c, truth_model.normalized_intensity(c)) for c in [flat] + [flat + p for p in tiny["probes"]] + [flat - p for p in tiny["probes"]]]
    alone = dh.ModelCalibration(coarse, max_iterations=5)
    alone_report = alone.calibrate(exposures)
    for refine in (0, 4):
        two_step = dh.ModelCalibration(model, max_iterations=5, refine_iterations=refine)
        two_step.search_first_on(coarse)
        report = two_step.calibrate(exposures)
        assert report.coarse_iterations == alone_report.iterations
        assert report.iterations <= refine
        assert report.stop.startswith("coarse search")
        if refine == 0:  # the coarse maps themselves: kept
            assert report.coarse_kept
            assert np.array_equal(two_step.coefficients, alone.coefficients)
    # a coarse model of another pupil is refused, naming what was expected
    other = dh.PupilGrid(32, 4.0)
    wrong = dh.OpticalModel(other, tiny["detector"], dh.circular_aperture(other), dh.lyot_stop(other, 0.96, 0.20, 0.0), 2.15,
                            dh.DmGeometry(actuators_across=13, pitch=1.0 / 12.0))
    with pytest.raises(dh.Error, match="CalibrationBasis::on_grid grid"):
        two_step.search_first_on(wrong)


def test_probe_images_propagated_as_patches_fit_as_whole_propagations(tiny):
    # the same exposures fitted with every probe image a patch of the flat image, and with none: the same search (a
    # probe is a patch where its influence covers at most a ninth of the pupil grid: SPHERE's 41 actuators here)
    grid = dh.PupilGrid(64, 8.0)
    model = dh.OpticalModel(grid, tiny["detector"], dh.circular_aperture(grid), dh.lyot_stop(grid, 0.96, 0.20, 0.0), 2.15,
                            dh.DmGeometry(actuators_across=41, pitch=0.025))
    truth_model = model.with_aberrations(tiny["truth_model"].aberrations)
    flat = model.flat_command()
    probes = dh.probes_below_obstruction(model.dm(), 0.20, 100e-9)
    exposures = [(c, truth_model.normalized_intensity(c)) for c in [flat] + [flat + p for p in probes] + [flat - p for p in probes]]
    reports = {}
    for mode in ("always", "never"):
        calibration = dh.ModelCalibration(model, max_iterations=5, patch_propagation=mode)
        reports[mode] = (calibration.calibrate(exposures), calibration.coefficients)
    assert reports["always"][0].patch_exposures == len(exposures) - 1
    assert reports["never"][0].patch_exposures == 0
    assert reports["always"][0].final_cost == pytest.approx(reports["never"][0].final_cost, rel=1e-9)
    np.testing.assert_allclose(reports["always"][1], reports["never"][1], rtol=0, atol=1e-9 * np.abs(reports["never"][1]).max())
    with pytest.raises(dh.Error, match="CalibrationOptions patch_propagation"):
        dh.ModelCalibration(model, patch_propagation="sometimes")


def test_a_calibration_that_leaves_the_controller_alone_needs_no_jacobian_function(tiny):
    model = tiny["model"]
    flat = model.flat_command()

    def run(relinearizes):
        calibration = dh.ModelCalibration(model, max_iterations=5)
        estimator = dh.PairwiseEstimator(model, tiny["hole"], tiny["probes"], dh.PairwiseOptions(follow_dm=True))
        controller = dh.Efc(dh.jacobian(model, tiny["hole"], flat), dh.Tikhonov(alpha=1e-2), gain=0.5)
        return dh.run_dark_hole_loop(dh.SimulatedInstrument(tiny["truth_model"]), estimator, controller, flat, iterations=2,
                                     calibration=calibration, calibration_relinearizes_controller=relinearizes), calibration

    records, calibration = run(False)
    assert [r.calibrated for r in records] == [False, True, False]
    assert np.any(calibration.coefficients != 0)
    with pytest.raises(dh.Error, match="LoopOptions jacobian"):
        run(True)


def test_adjoint_efc_takes_the_tikhonov_step_without_a_jacobian_and_drives_the_loop(tiny):
    """AdjointEfc's step is numpy's min Σ w·|E + G·Δa|² + (α·s_max)²·|Δa|² on the Jacobian (to the fast Jacobian's own
    accuracy), and the loop takes it as it takes an Efc."""
    model, truth_model, hole = tiny["model"], tiny["truth_model"], tiny["hole"]
    flat = model.flat_command()
    estimate = dh.PerfectEstimator(hole).estimate(dh.SimulatedInstrument(truth_model), flat)
    g, e, alpha = np.asarray(tiny["jacobian"].matrix), np.asarray(estimate.field), 1e-2
    gr = np.vstack([g.real, g.imag])
    x = np.concatenate([e.real, e.imag])
    s_max = np.linalg.svd(gr, compute_uv=False)[0]
    expected = -np.linalg.solve(gr.T @ gr + (alpha * s_max) ** 2 * np.eye(g.shape[1]), gr.T @ x)
    adjoint = dh.AdjointEfc(truth_model, hole, dh.Tikhonov(alpha), gain=1.0)
    step = adjoint.step(estimate, flat)
    print(np.linalg.norm(step - expected) / np.linalg.norm(expected), adjoint.last_solve)
    assert np.linalg.norm(step - expected) <= 1e-6 * np.linalg.norm(expected)
    assert abs(adjoint.last_solve.largest_singular_value / s_max - 1) < 1e-9
    assert "AdjointEfc(alpha=0.01" in repr(adjoint)

    controller = dh.AdjointEfc(model, hole, dh.Tikhonov(alpha), gain=0.5)
    estimator = dh.PairwiseEstimator(model, hole, tiny["probes"])
    records = dh.run_dark_hole_loop(dh.SimulatedInstrument(truth_model), estimator, controller, flat, iterations=3)
    means = [r.mean_normalized_intensity for r in records]
    assert all(later < earlier for earlier, later in zip(means, means[1:])), means
    with pytest.raises(dh.Error, match="AdjointEfc pixel_weights"):
        dh.AdjointEfc(model, hole, dh.Tikhonov(alpha), pixel_weights=np.ones(3))


def test_loop_options_are_the_loops_keywords_with_the_same_defaults(tiny):
    # the defaults the extension declares, read from its signature, are the object's
    signature = (dh._darkhole.run_dark_hole_loop.__doc__ or "").splitlines()[0]
    declared = dict(re.findall(r"(\w+): \w+ = ([^,)]+)", signature.split("*,")[1]))
    options = dh.LoopOptions()
    assert sorted(declared) == sorted(f.name for f in dataclasses.fields(options))
    for name, text in declared.items():
        assert repr(getattr(options, name)) == text, name
    # the object and the keywords run the same loop; a keyword overrides the object's field
    model, hole = tiny["model"], tiny["hole"]

    def run(*args, **keywords):
        estimator = dh.PairwiseEstimator(model, hole, tiny["probes"])
        controller = dh.Efc(tiny["jacobian"], dh.Tikhonov(alpha=1e-2), gain=0.5)
        return [r.mean_normalized_intensity for r in
                dh.run_dark_hole_loop(dh.SimulatedInstrument(tiny["truth_model"]), estimator, controller, model.flat_command(), *args, **keywords)]

    by_keywords = run(iterations=2, max_rise_factor=3.0)
    assert run(dh.LoopOptions(iterations=2, max_rise_factor=3.0)) == by_keywords
    assert run(dh.LoopOptions(iterations=5, max_rise_factor=3.0), iterations=2) == by_keywords
    with pytest.raises(TypeError, match="LoopOptions has no field iteration"):
        run(dh.LoopOptions(), iteration=2)


def test_option_objects_and_keywords_configure_the_same_controller_and_calibration(tiny):
    """Efc, AdjointEfc and ModelCalibration take their options as one object; a keyword given as well takes precedence
    over the object's field. Results are classes: a CalibrationReport and an EstimationError."""
    g, flat = tiny["jacobian"], tiny["model"].flat_command()
    estimate = dh.PerfectEstimator(tiny["hole"]).estimate(dh.SimulatedInstrument(tiny["truth_model"]), flat)
    options = dh.EfcOptions(gain=0.3, step_limit_m=2e-9)
    by_object = dh.Efc(g, dh.Tikhonov(1e-2), options)
    by_keywords = dh.Efc(g, dh.Tikhonov(1e-2), gain=0.3, step_limit_m=2e-9)
    np.testing.assert_array_equal(by_object.correct(estimate, flat).command, by_keywords.correct(estimate, flat).command)
    overridden = dh.Efc(g, dh.Tikhonov(1e-2), options, gain=0.6)
    assert (overridden.options.gain, overridden.options.step_limit_m) == (0.6, 2e-9) and options.gain == 0.3
    with pytest.raises(dh.Error, match="EfcOptions gain"):
        dh.Efc(g, dh.Tikhonov(1e-2), dh.EfcOptions(gain=3.0))
    with pytest.raises(dh.Error, match="EfcOptions dms"):
        dh.Efc(g, dh.Tikhonov(1e-2), dh.EfcOptions(dms=[dh.DmControlOptions(), dh.DmControlOptions()]))
    adjoint = dh.AdjointEfc(tiny["model"], tiny["hole"], dh.Tikhonov(1e-2), options, stroke_limit_m=1e-7)
    assert (adjoint.options.gain, adjoint.options.stroke_limit_m) == (0.3, 1e-7)

    calibration = dh.ModelCalibration(tiny["model"], options=dh.CalibrationOptions(max_iterations=4, patch_propagation="never"), refine_iterations=3)
    assert (calibration.options.max_iterations, calibration.options.patch_propagation, calibration.options.refine_iterations) == (4, "never", 3)
    exposures = [(c, tiny["truth_model"].normalized_intensity(c)) for c in [flat] + [flat + p for p in tiny["probes"]]]
    report = calibration.calibrate(exposures)
    assert isinstance(report, dh.CalibrationReport) and report.exposures == len(exposures) and 1 <= report.iterations <= 4
    assert report.final_cost <= report.initial_cost and report.patch_exposures == 0
    np.testing.assert_array_equal(report.coefficients, calibration.coefficients)
    assert repr(report).startswith("CalibrationReport(final_cost=")
    with pytest.raises(dh.Error, match="CalibrationOptions patch_propagation"):
        dh.CalibrationOptions(patch_propagation="sometimes")

    error = dh.estimation_error(estimate, tiny["truth_model"].detector_field(flat), tiny["hole"])
    assert isinstance(error, dh.EstimationError) and error.relative == pytest.approx(0.0, abs=1e-12)
    assert error.global_gain == pytest.approx(1.0, abs=1e-12)


def test_a_calibration_basis_is_an_object_whose_project_is_the_adjoint_of_its_map(tiny):
    model = tiny["model"]
    support = (model.entrance_amplitude > 0).astype(np.float64)
    basis = dh.CalibrationBasis.finer_than(model.dm(), support, refinement=2)
    rng = np.random.default_rng(3)
    c = rng.standard_normal(len(basis))
    image = rng.standard_normal((model.pupil_grid.size, model.pupil_grid.size))
    # <map(c), image> = <c, project(image)>: two computations of the same number
    assert np.sum(basis.map(c) * image) == pytest.approx(np.dot(c, basis.project(image)), rel=1e-12)
    assert basis.size == len(basis) and basis.grid.pixels_across == model.pupil_grid.pixels_across
    assert "CalibrationBasis(size=" in repr(basis)
    # the object and its name give the same calibration
    flat = model.flat_command()
    exposures = [(a, tiny["truth_model"].normalized_intensity(a)) for a in [flat] + [flat + p for p in tiny["probes"]]]
    by_object = dh.ModelCalibration(model, basis, max_iterations=5)
    by_name = dh.ModelCalibration(model, "fine", max_iterations=5)
    assert len(by_object.basis) == len(by_name.basis) == len(basis)
    by_object.calibrate(exposures)
    by_name.calibrate(exposures)
    np.testing.assert_array_equal(by_object.coefficients, by_name.coefficients)
    with pytest.raises(dh.Error, match='ModelCalibration basis: expected a CalibrationBasis, or "fine", "dm" or "pixels"'):
        dh.ModelCalibration(model, "zernike")
    pixels = dh.CalibrationBasis.pixels(model.pupil_grid, support)
    assert len(pixels) == int(np.count_nonzero(support))
    options = dh.CalibrationOptions()
    options.prior = "power_law"
    assert options.prior == "power_law"
    with pytest.raises(dh.Error, match="CalibrationOptions prior"):
        options.prior = "flat"


def test_adaptive_probes_follow_the_dark_hole_in_the_loop_and_over_a_band(tiny):
    """FALCO's rule from Python: the scale computed here from I0 read off an estimator of the same model, the loop's records following it."""
    nominal = dh.PairwiseEstimator(tiny["truth_model"], tiny["hole"], tiny["probes"]).nominal_probe_intensity
    # a reference that puts the 20 nm probes at half height for a dark hole of 1e-4 (this bench's first ones: 5e-5 to 2e-5)
    reference = (0.25 * nominal) ** 2 / 1e-4
    options = dh.PairwiseOptions(adaptive=dh.AdaptiveProbes(enabled=True, reference=reference, min_scale=0.05))
    estimator = dh.PairwiseEstimator(tiny["truth_model"], tiny["hole"], tiny["probes"], options)
    controller = dh.Efc(tiny["jacobian"], dh.Tikhonov(alpha=1e-2), gain=0.5)
    instrument = dh.SimulatedInstrument(tiny["truth_model"])
    records = dh.run_dark_hole_loop(instrument, estimator, controller, tiny["model"].flat_command(), iterations=3)
    for before, r in zip(records, records[1:]):
        expected = min(1.0, max(0.05, np.sqrt(np.sqrt(before.mean_normalized_intensity * reference) / nominal)))
        assert r.probe_scale == pytest.approx(expected, rel=1e-12)
    assert records[-1].probe_scale < records[1].probe_scale < 1.0  # the probes shrank as the dark hole deepened
    assert estimator.probe_scale == records[-1].probe_scale
    # over a band: one scale for every sub-band, from the probes' intensity weighted by the band's light
    band = dh.PolychromaticModel(tiny["truth_model"], dh.Band.uniform(tiny["model"].wavelength_m, 0.10, 3))
    fixed = dh.BandPairwiseEstimator(band, tiny["hole"], tiny["probes"])
    adaptive = dh.BandPairwiseEstimator(band, tiny["hole"], tiny["probes"], options)
    light = np.array(band.band.weights)
    nominal_band = float(np.sum(light / light.sum() * [fixed.sub_band(b).nominal_probe_intensity for b in range(3)]))
    adaptive.follow_intensity(1e-5)
    assert adaptive.probe_scale == pytest.approx(np.sqrt(np.sqrt(1e-5 * reference) / nominal_band), rel=1e-12)
    assert all(adaptive.sub_band(b).probe_scale == adaptive.probe_scale for b in range(3))
