"""numpy at the boundary: conventions, views and copies, and bad input refused as darkhole.Error by name."""

import numpy as np
import pytest

import darkhole as dh


def test_error_is_a_value_error_with_the_librarys_message(small):
    assert issubclass(dh.Error, ValueError)
    with pytest.raises(dh.Error, match=r"^darkhole: annulus radii: expected 0 <= inner < outer"):
        dh.annulus(small["bench"].detector, 3.0, 2.0)


@pytest.mark.parametrize("bad, message", [
    (np.zeros(10), "expected 1681 values, got 10"),
    (np.zeros(1681, dtype=np.float32), "expected a float64 array, got dtype float32"),
    (np.zeros(1681, dtype=np.int64), "expected a float64 array, got dtype int64"),
    (np.zeros((41, 41)), "expected an array of 1 dimension, got 2 dimensions"),
    (np.full(1681, np.nan), "expected finite values"),
    ("flat", "expected a float64 array"),
])
def test_bad_commands_are_refused_by_name(small, bad, message):
    with pytest.raises(dh.Error, match="OpticalModel.normalized_intensity command: " + message):
        small["model"].normalized_intensity(bad)


def test_bad_images_from_a_python_instrument_are_refused_by_name(tiny):
    class WrongShape:
        def focal_grid(self):
            return tiny["detector"]

        def image(self, command):
            return np.zeros((3, 3))

    class NotFinite(WrongShape):
        def image(self, command):
            return np.full((48, 48), np.nan)

    estimator = dh.PairwiseEstimator(tiny["model"], tiny["hole"], tiny["probes"])
    controller = dh.Efc(tiny["jacobian"], dh.TruncatedSvd(modes=10))
    flat = tiny["model"].flat_command()
    with pytest.raises(dh.Error, match=r"instrument.image\(command\): expected an array of shape \(48, 48\), got shape \(3, 3\)"):
        dh.run_dark_hole_loop(WrongShape(), estimator, controller, flat, iterations=1)
    with pytest.raises(dh.Error, match=r"instrument.image\(command\): expected finite values"):
        dh.run_dark_hole_loop(NotFinite(), estimator, controller, flat, iterations=1)
    with pytest.raises(dh.Error, match="instrument: expected a SimulatedInstrument or an object with image"):
        dh.run_dark_hole_loop(object(), estimator, controller, flat, iterations=1)
    with pytest.raises(dh.Error, match="run_dark_hole_loop command: expected finite values"):
        dh.run_dark_hole_loop(dh.SimulatedInstrument(tiny["model"]), estimator, controller, np.full(flat.shape, np.inf), iterations=1)
    with pytest.raises(dh.Error, match="Efc pixel_weights: expected"):
        dh.Efc(tiny["jacobian"], dh.TruncatedSvd(modes=10), pixel_weights=np.ones(3))
    with pytest.raises(dh.Error, match="Efc regularization: expected a TruncatedSvd or a Tikhonov"):
        dh.Efc(tiny["jacobian"], 700)
    with pytest.raises(dh.Error, match="TruncatedSvd modes: expected at most the rank"):
        dh.Efc(tiny["jacobian"], dh.TruncatedSvd(modes=100000))


def test_images_are_row_y_column_x(small):
    # an off-axis source would need a tilt; the DM's own grid is the check: poke an actuator right of centre and
    # its surface moves at positive x (column), not y (row)
    dm = small["model"].dm()
    command = np.zeros(dm.actuator_count)
    across = dm.actuators_across
    command[(across // 2) * across + across // 2 + 10] = 1e-8  # row = middle, column = middle + 10
    surface = dm.surface(command)
    grid = small["model"].pupil_grid
    row, col = np.unravel_index(np.argmax(surface), surface.shape)
    assert grid.x()[row, col] > 0.2 and abs(grid.y()[row, col]) < 0.02
    # the focal grid's x runs along columns, y along rows
    detector = small["bench"].detector
    assert np.all(np.diff(detector.x()[0, :]) > 0) and np.all(np.diff(detector.y()[:, 0]) > 0)


def test_region_vectors_follow_column_major_indices(small):
    hole = small["hole"]
    mask = hole.map
    rows = mask.shape[0]
    indices = hole.indices()
    assert len(indices) == hole.count == int(mask.sum())
    assert all(mask[i % rows, i // rows] for i in indices)
    assert indices == sorted(indices)


def test_views_are_read_only_and_results_are_new_arrays(small):
    g = small["jacobian"]
    assert g.matrix.dtype == np.complex128 and not g.matrix.flags.writeable
    assert g.matrix.shape == (small["hole"].count, len(g.actuators))
    image = small["model"].normalized_intensity(small["model"].flat_command())
    image[0, 0] = 42.0  # a new array, the caller's to change
    again = small["model"].normalized_intensity(small["model"].flat_command())
    assert again[0, 0] != 42.0


def test_jacobian_plan_equals_the_jacobian(small):
    plan = dh.JacobianPlan(small["model"], small["hole"])
    command = np.full(small["model"].actuator_count, 2e-9)
    planned = plan(small["model"], command)
    direct = dh.jacobian(small["model"], small["hole"], command)
    assert np.linalg.norm(planned.matrix - direct.matrix) <= 1e-12 * np.linalg.norm(direct.matrix)


def test_fits_round_trip(tmp_path, small):
    image = small["model"].normalized_intensity(small["model"].flat_command())
    path = tmp_path / "psf.fits"
    dh.write_fits(str(path), image, {"WAVELEN": 1.667e-6, "OBJECT": "star"})
    assert np.array_equal(dh.read_fits_image(str(path)), image)
    with pytest.raises(dh.Error, match="psf_missing.fits"):
        dh.read_fits_image(str(tmp_path / "psf_missing.fits"))


def test_metrics_agree_with_numpy(small):
    image = small["model"].with_aberrations(dh.sphere.paper_aberrations(small["bench"])).normalized_intensity(small["model"].flat_command())
    hole = small["hole"]
    assert dh.mean_normalized_intensity(image, hole) == pytest.approx(image[hole.map].mean(), rel=1e-12)
    curve = dh.contrast_curve(image, hole)
    r = hole.grid.radius()
    inner = hole.map & (r >= 3.0) & (r < 4.0)
    k = curve.separation_lambda_d.index(3.5)
    assert curve.sigma[k] == pytest.approx(image[inner].std(ddof=1), rel=1e-10)


def test_a_model_built_from_maps_is_the_sphere_model(small):
    bench = small["bench"]
    # the bench's own maps, given back as numpy arrays: a transposed or flipped map would change the images
    dead = [8 * 41 + 14, 11 * 41 + 29, 19 * 41 + 6, 27 * 41 + 34, 32 * 41 + 12, 35 * 41 + 24]
    model = dh.OpticalModel(bench.pupil_grid, bench.detector, np.array(bench.pupil * bench.apodizer), np.array(bench.lyot_stop),
                            dh.sphere.fpm_radius_lambda_d, dh.DmGeometry(dead=dead), dh.sphere.wavelength_m)
    command = np.zeros(model.actuator_count)
    command[20 * 41 + 27] = 5e-9  # an asymmetric poke
    ours, theirs = model.normalized_intensity(command), small["model"].normalized_intensity(command)
    assert np.max(np.abs(ours - theirs)) <= 1e-12 * np.max(theirs)
    mirrored = np.array(bench.lyot_stop)[::-1, :].copy()
    other = dh.OpticalModel(bench.pupil_grid, bench.detector, np.array(bench.pupil * bench.apodizer), mirrored, dh.sphere.fpm_radius_lambda_d,
                            dh.DmGeometry(dead=dead))
    assert np.max(np.abs(other.normalized_intensity(command) - theirs)) > 1e-6 * np.max(theirs)
    with pytest.raises(dh.Error, match=r"OpticalModel lyot_stop: expected an array of shape \(128, 128\)"):
        dh.OpticalModel(bench.pupil_grid, bench.detector, np.array(bench.pupil), np.ones((4, 4)), 2.15)


def test_every_public_class_has_a_repr_that_names_it(small):
    classes = [v for n, v in vars(dh).items() if isinstance(v, type) and not n.startswith("_") and not issubclass(v, BaseException)]
    classes.append(dh.sphere.Bench)
    assert len(classes) > 20
    assert [c.__name__ for c in classes if "__repr__" not in vars(c)] == []
    # option objects read back as themselves
    for options in (dh.PairwiseOptions(max_condition=12.5, follow_dm=True, outlier_factor=4.0,
                                       adaptive=dh.AdaptiveProbes(enabled=True, reference=1e-7, min_scale=0.2)), dh.Tikhonov(0.02), dh.TruncatedSvd(modes=300),
                    dh.EfcOptions(gain=0.3, step_limit_m=5e-9, dms=[dh.DmControlOptions(weight=2.0), dh.DmControlOptions(stroke_limit_m=1e-6)]),
                    dh.CalibrationOptions(max_iterations=7, saturation=0.5, patch_propagation="never", fit_log_amplitude=False)):
        names = ("PairwiseOptions", "AdaptiveProbes", "Tikhonov", "TruncatedSvd", "EfcOptions", "DmControlOptions", "CalibrationOptions")
        again = eval(repr(options), {name: getattr(dh, name) for name in names})
        assert repr(again) == repr(options) and type(again) is type(options)
    g = small["jacobian"]
    assert repr(g) == f"Jacobian(pixels={g.matrix.shape[0]}, active_actuators={g.matrix.shape[1]}, actuator_count={g.actuator_count}, dms=1)"
    assert repr(small["hole"]) == f"Region(pixels={small['hole'].count}, rows=128, cols=128)"
    controller = dh.Efc(g, dh.Tikhonov(0.01), gain=0.4)
    assert repr(controller).startswith("Efc(regularization=Tikhonov(alpha=0.01), gain=0.4")
    assert repr(small["model"]).startswith("OpticalModel(wavelength_m=1.667e-06, pupil_pixels=128")
