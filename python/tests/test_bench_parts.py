"""What a real bench needs, from Python: satellite spots that find the star where the detector puts it, the placement's
geometry, a bench behind files played by a Python thread (the same records as the bench in process), and command
maps."""

import math
import threading
import time

import numpy as np
import pytest
from astropy.io import fits

import darkhole as dh


def spot_image(instrument, dm, patterns):
    flat = np.zeros(dm.actuator_count)
    return sum(dh.satellite_spot_image(instrument, flat, dh.cosine_command(dm, p)) for p in patterns)


def test_satellite_spots_find_the_star_on_the_models_own_detector(tiny):
    model = tiny["model"]
    grid = model.focal_grid
    instrument = dh.SimulatedInstrument(model)
    patterns = [dh.CosinePattern(cycles=4.0, angle_rad=a, amplitude_m=5e-9) for a in (0.0, math.pi / 2)]
    m = dh.measure_satellite_spots(spot_image(instrument, model.dm(), patterns), grid, patterns)
    truth = dh.DetectorPlacement.of(grid)
    # a detector that is the model's own grid: the star on its axis pixel, its sampling, no rotation
    assert m.centre.x == pytest.approx(truth.star.x, abs=0.05)
    assert m.centre.y == pytest.approx(truth.star.y, abs=0.05)
    assert m.pixels_per_lambda_d == pytest.approx(grid.pixels_per_lambda_d, rel=0.01)
    assert abs(m.rotation_rad) < math.radians(0.2)
    assert len(m.spots) == 4 and instrument.images_taken == 6
    assert m.placement.pixels_per_lambda_d == m.pixels_per_lambda_d
    assert "SpotMeasurement(" in repr(m)


def test_the_models_own_spot_fitted_reads_a_placed_detector_back(tiny):
    model = tiny["model"]
    grid = model.focal_grid
    patterns = [dh.CosinePattern(cycles=4.0, angle_rad=a, amplitude_m=5e-9) for a in (0.0, math.pi / 2)]
    truth = dh.DetectorPlacement.of(grid).moved(0.3, -0.2, math.radians(0.5))
    placed = dh.SimulatedInstrument(dh.on_placed_detector(model, truth, grid.rows, grid.cols))
    own = spot_image(dh.SimulatedInstrument(model), model.dm(), patterns)
    m = dh.measure_satellite_spots(spot_image(placed, model.dm(), patterns), grid, patterns, model_spots=own)
    # noiseless and unaberrated: the fit is exact where the centroid reads the optics' asymmetries
    assert m.centre.x == pytest.approx(truth.star.x, abs=1e-3)
    assert m.centre.y == pytest.approx(truth.star.y, abs=1e-3)
    assert m.pixels_per_lambda_d == pytest.approx(grid.pixels_per_lambda_d, rel=1e-4)
    assert m.rotation_rad == pytest.approx(truth.rotation_rad, abs=math.radians(2e-3))
    with pytest.raises(dh.Error, match="model_spots"):
        dh.measure_satellite_spots(own, grid, patterns, model_spots=np.zeros((3, 3)))


def test_a_placement_maps_pixels_to_the_optics_by_its_rotation_and_sampling():
    placement = dh.DetectorPlacement(dh.PixelPosition(40.3, 37.8), pixels_per_lambda_d=3.5, rotation_rad=math.radians(30))
    assert placement.lambda_d(40.3, 37.8) == pytest.approx((0.0, 0.0), abs=1e-15)
    # one λ/D along the detector's columns is that direction turned back by the rotation in the optics
    x, y = placement.lambda_d(40.3 + 3.5, 37.8)
    assert (x, y) == pytest.approx((math.cos(math.radians(30)), -math.sin(math.radians(30))), rel=1e-12)
    moved = placement.moved(1.0, -2.0, 0.1)
    assert (moved.star.x, moved.star.y, moved.rotation_rad) == pytest.approx((41.3, 35.8, math.radians(30) + 0.1))
    grid = placement.detector_grid(64, 64)
    # the detector grid's axis pixel is the star's
    assert grid.x()[int(round(37.8)), int(round(40.3))] == pytest.approx((round(40.3) - 40.3) / 3.5, abs=1e-12)
    with pytest.raises(dh.Error, match="DetectorPlacement pixels_per_lambda_d"):
        dh.DetectorPlacement(dh.PixelPosition(0, 0), pixels_per_lambda_d=-1.0)


def play_bench(outbox, inbox, instrument, stop):
    """A bench in a Python thread: answers each command-<n>.fits with image-<n>.fits (n in 6 digits, SEQUENCE = n), until
    `stop`."""
    n = 1
    while not stop.is_set() and not (outbox / "stop").exists():
        command_file = outbox / f"command-{n:06d}.fits"
        if not command_file.exists():
            time.sleep(0.001)
            continue
        with fits.open(command_file) as f:
            assert int(f[0].header["SEQUENCE"]) == n
            command = np.asarray(f[0].data, dtype=np.float64).reshape(-1)
        image = instrument.image(command)
        dh.write_fits(inbox / f"image-{n:06d}.fits", image, {"SEQUENCE": n})
        n += 1


def test_a_bench_behind_files_played_in_python_gives_the_records_of_the_bench_in_process(tiny, tmp_path):
    model, truth_model, hole = tiny["model"], tiny["truth_model"], tiny["hole"]

    def loop(instrument):
        estimator = dh.PairwiseEstimator(model, hole, tiny["probes"])
        controller = dh.Efc(tiny["jacobian"], dh.TruncatedSvd(modes=60), gain=0.5)
        return dh.run_dark_hole_loop(instrument, estimator, controller, model.flat_command(), iterations=2)

    outbox, inbox = tmp_path / "outbox", tmp_path / "inbox"
    outbox.mkdir()
    inbox.mkdir()
    stop = threading.Event()
    bench = threading.Thread(target=play_bench, args=(outbox, inbox, dh.SimulatedInstrument(truth_model), stop), daemon=True)
    bench.start()
    files = dh.FileExchangeInstrument(outbox, inbox, model.focal_grid, timeout_s=30.0)
    try:
        through_files = loop(files)
    finally:
        files.stop_bench()
        stop.set()
        bench.join(timeout=10)
    in_process = loop(dh.SimulatedInstrument(truth_model))
    assert [r.mean_normalized_intensity for r in through_files] == [r.mean_normalized_intensity for r in in_process]
    assert files.images_taken == files.sequence == 1 + 2 * (2 * len(tiny["probes"]) + 1)
    # an image that never comes: the timeout, by name
    (tmp_path / "late_out").mkdir()
    (tmp_path / "late_in").mkdir()
    late = dh.FileExchangeInstrument(tmp_path / "late_out", tmp_path / "late_in", model.focal_grid, timeout_s=0.05)
    with pytest.raises(dh.Error, match="image-000001.fits: expected the bench's image within"):
        late.image(model.flat_command())
    # each DM's range in the header of a command for several DMs; heights that are not every DM's are refused
    ranged = dh.FileExchangeInstrument(tmp_path / "late_out", tmp_path / "late_in", model.focal_grid, timeout_s=0.05, dm_actuators=[3, 2])
    with pytest.raises(dh.Error, match="dm_actuators"):
        ranged.image(np.zeros(4))
    dh.write_fits(tmp_path / "late_in" / "image-000002.fits", np.zeros((model.focal_grid.rows, model.focal_grid.cols)), {"SEQUENCE": 2})
    ranged.image(np.arange(5.0) * 1e-9)
    header = fits.getheader(tmp_path / "late_out" / "command-000002.fits")
    assert [header[k] for k in ("NDM", "DM1FRST", "DM1CNT", "DM2FRST", "DM2CNT")] == [2, 0, 3, 3, 2]


def test_over_a_band_a_bench_behind_files_answers_with_a_cube_whose_spectral_axis_names_the_sub_bands(tmp_path, tiny):
    grid = tiny["model"].focal_grid
    (tmp_path / "out").mkdir()
    (tmp_path / "in").mkdir()
    centres = [1600e-9, 1650e-9, 1700e-9]
    files = dh.FileExchangeInstrument(tmp_path / "out", tmp_path / "in", grid, timeout_s=5.0, wavelengths=centres)
    cube = np.stack([np.full((grid.rows, grid.cols), 1e-6 * (b + 1)) for b in range(3)])

    def answer(n, first, step, ctype="WAVE"):
        # written by astropy, as a bench's own software would: the FITS spectral axis, plane k at CRVAL3 + (k - CRPIX3) CDELT3
        header = fits.Header({"SEQUENCE": n, "CTYPE3": ctype, "CUNIT3": "m", "CRPIX3": 1.0, "CRVAL3": first, "CDELT3": step})
        fits.PrimaryHDU(cube, header=header).writeto(tmp_path / "in" / f"image-{n:06d}.fits")

    answer(1, 1600e-9, 50e-9)
    got = files.image(np.zeros(5))
    assert got.shape == (3, grid.rows, grid.cols)
    np.testing.assert_array_equal(got, cube)
    answer(2, 1550e-9, 50e-9)  # other sub-bands
    with pytest.raises(dh.Error, match=r"image-000002.fits CRVAL3, CDELT3: expected the sub-bands' centre wavelengths 1600.0+ 1650.0+ 1700.0+ nm"):
        files.image(np.zeros(5))
    answer(3, 1600e-9, 50e-9, ctype="FREQ")
    with pytest.raises(dh.Error, match="image-000003.fits CTYPE3: expected 'WAVE'"):
        files.image(np.zeros(5))


def test_a_command_map_is_its_matrix_and_offset_and_reads_from_fits(tmp_path):
    rng = np.random.default_rng(5)
    matrix, offset = rng.standard_normal((7, 5)), rng.standard_normal(7)
    heights = rng.standard_normal(5)
    mapped = dh.LinearCommandMap(matrix, offset)
    np.testing.assert_allclose(mapped(heights), matrix @ heights + offset, rtol=1e-14, atol=1e-14)
    assert (mapped.heights, mapped.outputs) == (5, 7)
    dh.write_fits(tmp_path / "map.fits", matrix)
    read = dh.read_command_map(tmp_path / "map.fits", 5)
    np.testing.assert_array_equal(read.matrix, matrix)
    with pytest.raises(dh.Error, match="NAXIS1 = 6"):
        dh.read_command_map(tmp_path / "map.fits", 6)
    with pytest.raises(dh.Error, match="LinearCommandMap heights"):
        mapped(np.zeros(4))


def test_two_dms_in_one_plane_act_as_one_and_a_dm_out_of_it_is_propagated(tiny):
    model = tiny["model"]
    grid = dh.PupilGrid(64, 8.0)
    geometry = dh.DmGeometry(actuators_across=13, pitch=1.0 / 12.0)
    pupil = dh.circular_aperture(grid)
    stop = dh.lyot_stop(grid, 0.96, 0.20, 0.0)
    ones = np.ones_like(pupil)
    dm = dh.DeformableMirror(grid, geometry)

    def two(distance_m):
        return dh.OpticalModel(grid, model.focal_grid, pupil, ones, stop, 2.15, [dh.PlacedDm(dm, 0.0), dh.PlacedDm(dm, distance_m)],
                               beam_diameter_m=0.04)

    in_plane = two(0.0)
    assert in_plane.dm_count == 2 and in_plane.actuator_count == 2 * model.actuator_count
    poke = np.zeros(model.actuator_count)
    poke[6 * 13 + 4] = 20e-9
    zero = np.zeros(model.actuator_count)
    # heights on either DM of one plane: the one-DM model's field for them (two constructions of the same bench)
    one = model.detector_field(poke)
    for command in (np.concatenate([poke, zero]), np.concatenate([zero, poke])):
        np.testing.assert_allclose(in_plane.detector_field(command), one, rtol=0, atol=1e-12 * np.abs(one).max())
    # 0.3 m after the pupil on a 40 mm beam the second DM's phase also turns into amplitude: another field
    out = two(0.3)
    assert out.dm_distance_m(1) == 0.3 and out.beam_diameter_m == 0.04
    far = out.detector_field(np.concatenate([zero, poke]))
    assert np.abs(far - one).max() > 1e-3 * np.abs(one).max()
    assert "PlacedDm(" in repr(dh.PlacedDm(dm, 0.3))


def test_a_registration_resamples_the_models_fields_at_a_placed_detectors_pixels(tiny):
    model, truth, hole, probes = tiny["model"], tiny["truth_model"], tiny["hole"], tiny["probes"]
    grid = model.focal_grid
    flat = model.flat_command()
    # on a detector that is the model's own grid each detector pixel reads its own model pixel: the Jacobian, the
    # estimator and the calibration over the registration are those over the dark hole, to the last bit
    own = dh.DetectorPlacement.of(grid)
    registration = dh.Registration.of(model, own, hole)
    assert registration.dark_hole.count == hole.count and registration.taps == 8
    assert np.array_equal(dh.jacobian(model, registration, flat).matrix, dh.jacobian(model, hole, flat).matrix)
    instrument = dh.SimulatedInstrument(truth)
    assert np.array_equal(dh.PairwiseEstimator(model, registration, probes).estimate(instrument, flat).field,
                          dh.PairwiseEstimator(model, hole, probes).estimate(instrument, flat).field)
    coverable = dh.Registration.coverable_region(grid, own, grid)
    assert 0 < coverable.count < grid.rows * grid.cols  # the stencils' margin is left out
    exposures = [(c, truth.normalized_intensity(c)) for c in [flat] + [flat + p for p in probes]]
    basis = dh.CalibrationBasis.finer_than(model.dm(), model.entrance_amplitude)
    options = dh.CalibrationOptions(max_iterations=5)
    registered = dh.ModelCalibration(model, basis, dh.Registration.of(model, own, coverable), options)
    on_region = dh.ModelCalibration(model, basis, options=options, fit_region=coverable)
    assert registered.calibrate(exposures).final_cost == on_region.calibrate(exposures).final_cost
    assert np.array_equal(registered.coefficients, on_region.coefficients)
    # shifted by (0.3, -0.2) px and turned by 0.5 degrees: resample and its adjoint are adjoint, and the registered
    # Jacobian is the derivative of the resampled model field
    placement = own.moved(0.3, -0.2, math.radians(0.5))
    detector_hole = dh.half_dark_hole(placement.detector_grid(48, 48), inner_edge=2.85, depth=3.0, width=8.0)
    placed = dh.Registration.of(model, placement, detector_hole)
    rng = np.random.default_rng(1)
    f = rng.standard_normal((grid.rows, grid.cols)) + 1j * rng.standard_normal((grid.rows, grid.cols))
    v = rng.standard_normal(detector_hole.count) + 1j * rng.standard_normal(detector_hole.count)
    assert np.vdot(placed.resample(f), v) == pytest.approx(np.vdot(f, placed.resample_adjoint(v)), rel=1e-12)
    g = dh.jacobian(model, placed, flat)
    step = np.zeros(model.actuator_count)
    step[g.actuators] = 1e-11 * rng.standard_normal(len(g.actuators))
    change = placed.resample(model.detector_field(flat + step)) - placed.resample(model.detector_field(flat))
    # first order in a 1e-4 rad step: the rest is of its order
    assert np.linalg.norm(g.matrix @ step[g.actuators] - change) < 1e-3 * np.linalg.norm(change)
    # the loop's hooks over a registration give its Jacobian and field
    assert np.array_equal(dh.relinearization(model, placed)(flat).matrix, g.matrix)
    assert np.array_equal(dh.model_field(model, placed)(flat), placed.resample(model.detector_field(flat)))
    assert "Registration(pixels=" in repr(placed)
    with pytest.raises(dh.Error, match="Registration.resample model_field: expected an array of shape"):
        placed.resample(np.zeros((3, 3), dtype=complex))


class RawBench:
    """A camera that sends raw counts: the simulation's image times the peak rate and each pixel's gain, plus the background,
    over the exposure; one hot pixel."""

    def __init__(self, truth, peak_rate, gain, background, exposure_s, hot):
        self.simulation = dh.SimulatedInstrument(truth)
        self.focal_grid = truth.focal_grid
        self.peak_rate, self.gain, self.background, self.exposure_s, self.hot = peak_rate, gain, background, exposure_s, hot

    def image(self, command):
        counts = (self.simulation.image(command) * self.peak_rate * self.gain + self.background) * self.exposure_s
        counts[self.hot] = 1e30
        return counts

    @property
    def images_taken(self):
        return self.simulation.images_taken


def tiny_loop(tiny, instrument):
    model, hole, probes = tiny["model"], tiny["hole"], tiny["probes"]
    estimator = dh.PairwiseEstimator(model, hole, probes)
    controller = dh.Efc(tiny["jacobian"], dh.TruncatedSvd(60), gain=0.5)
    controller.use_pixels(estimator.usable)
    return dh.run_dark_hole_loop(instrument, estimator, controller, model.flat_command(), dh.LoopOptions(iterations=2))


def assert_same_records(records, reference, rel):
    assert len(records) == len(reference)
    for a, b in zip(records, reference):
        assert a.mean_normalized_intensity == pytest.approx(b.mean_normalized_intensity, rel=rel)


def test_calibration_frames_turn_a_cameras_raw_counts_into_the_loops_normalised_intensity(tiny):
    truth = tiny["truth_model"]
    grid = truth.focal_grid
    shape = (grid.rows, grid.cols)
    rng = np.random.default_rng(2)
    background, gain = 5.0 + rng.random(shape), 0.9 + 0.2 * rng.random(shape)
    hot = (3, 4)  # far outside the dark hole
    bad = np.zeros(shape)
    bad[hot] = 1
    peak_rate, exposure = 2e8, 0.5
    # the off-axis PSF through a 1e-3 neutral density: its brightest pixel is the peak rate times the model's brightest-pixel share
    psf = truth.off_axis_psf()
    frame = (psf * peak_rate * 1e-3 * gain + background) * 0.1
    frame[hot] = 1e30
    peak = dh.DetectorCalibration.measure_peak(frame, 0.1, 1e-3, psf.max(), background, gain, bad)
    assert peak.counts_per_second == pytest.approx(peak_rate, rel=1e-12)
    calibration = dh.DetectorCalibration(background, peak, gain, bad)
    camera = dh.CountingCamera(RawBench(truth, peak_rate, gain, background, exposure, hot), exposure)
    instrument = dh.CalibratedInstrument(camera, calibration)
    flat = truth.flat_command()
    image, expected = instrument.image(flat), dh.SimulatedInstrument(truth).image(flat)
    assert np.isnan(image[hot]) and np.isnan(calibration.normalize(camera.raw_image(flat), exposure)[hot])
    good = bad == 0
    assert np.allclose(image[good], expected[good], rtol=1e-10, atol=1e-14)
    assert instrument.images_taken == camera.images_taken == 2
    # the loop over the calibrated camera takes the same images as over the simulation: the same records
    assert_same_records(tiny_loop(tiny, instrument), tiny_loop(tiny, dh.SimulatedInstrument(truth)), rel=1e-9)
    assert "CalibratedInstrument(" in repr(instrument) and "DetectorCalibration(" in repr(calibration) and "CountingCamera(" in repr(camera)
    with pytest.raises(dh.Error, match="CalibratedInstrument calibration: expected frames of the camera's shape"):
        dh.CalibratedInstrument(camera, dh.DetectorCalibration(np.zeros((4, 4)), peak))
    with pytest.raises(dh.Error, match="CalibratedInstrument camera: expected a CountingCamera or an object with raw_image"):
        dh.CalibratedInstrument(RawBench(truth, peak_rate, gain, background, exposure, hot), calibration)
    with pytest.raises(dh.Error, match="DetectorCalibration flat: expected a positive response on every good pixel"):
        dh.DetectorCalibration(background, peak, np.zeros(shape))
    with pytest.raises(dh.Error, match="measure_peak transmission"):
        dh.DetectorCalibration.measure_peak(frame, 0.1, 0.0, 1.0, background)


class SlopeBench:
    """Hardware that takes its own commands (mapped = matrix · heights + offset) and images the truth at the heights they mean."""

    def __init__(self, truth, matrix, offset):
        self.simulation = dh.SimulatedInstrument(truth)
        self.focal_grid = truth.focal_grid
        self.matrix, self.offset = matrix, offset

    def image(self, mapped):
        return self.simulation.image(np.linalg.solve(self.matrix, mapped - self.offset))


def test_a_mapped_instrument_sends_the_hardware_its_own_commands(tiny):
    truth = tiny["truth_model"]
    n = truth.actuator_count
    rng = np.random.default_rng(3)
    matrix, offset = 2.0 * np.eye(n) + 0.01 * rng.standard_normal((n, n)), 1e-7 * rng.standard_normal(n)
    instrument = dh.MappedInstrument(SlopeBench(truth, matrix, offset), dh.LinearCommandMap(matrix, offset))
    assert instrument.map.heights == n and instrument.images_taken == 0
    assert_same_records(tiny_loop(tiny, instrument), tiny_loop(tiny, dh.SimulatedInstrument(truth)), rel=1e-9)
    assert instrument.images_taken > 0 and "MappedInstrument(" in repr(instrument)
    with pytest.raises(dh.Error, match="LinearCommandMap heights"):
        instrument.image(np.zeros(n + 1))


def test_a_model_on_a_placed_detector_images_as_the_exact_transform_and_a_registered_estimate_reads_it(tiny):
    model, probes = tiny["truth_model"], tiny["probes"]
    grid, flat = model.focal_grid, model.flat_command()
    own = dh.DetectorPlacement.of(grid)
    mft = model.detector_field(flat)
    same = dh.on_placed_detector(model, own, grid.rows, grid.cols)
    assert np.abs(same.detector_field(flat) - mft).max() < 1e-12 * np.abs(mft).max()
    # turned counter-clockwise by 90 degrees about the array centre: detector pixel (row, col) sees the model's (N - 1 - col, row)
    quarter = dh.on_placed_detector(model, own.moved(0.0, 0.0, math.pi / 2), grid.rows, grid.cols).detector_field(flat)
    assert np.abs(quarter - mft[::-1, :].T).max() < 1e-12 * np.abs(mft).max()
    # shifted by (0.3, -0.2) px and turned by 0.5 degrees: the estimate through the registration reads the placed detector's field
    placement = own.moved(0.3, -0.2, math.radians(0.5))
    placed = dh.on_placed_detector(model, placement, 48, 48)
    bench = dh.SimulatedInstrument(placed)
    assert isinstance(bench.truth, dh.PlacedDetectorModel) and placed.placement.rotation_rad == pytest.approx(math.radians(0.5))
    hole = dh.half_dark_hole(placement.detector_grid(48, 48), inner_edge=2.85, depth=3.0, width=8.0)
    registration = dh.Registration.of(model, placement, hole)
    estimate = dh.PairwiseEstimator(model, registration, probes).estimate(bench, flat)
    true = bench.true_field(flat).flatten(order="F")[registration.dark_hole.indices()]
    usable = np.asarray(estimate.valid)
    error = np.linalg.norm(estimate.field[usable] - true[usable]) / np.linalg.norm(true[usable])
    assert usable.mean() > 0.9 and error < 1e-2
    with pytest.raises(dh.Error, match="on_placed_detector rows/cols"):
        dh.on_placed_detector(model, own, 0, 48)


def test_a_charge_2_vortex_and_four_quadrants_cancel_a_clear_circular_pupil_and_an_odd_charge_does_not():
    grid, detector = dh.PupilGrid(128, 8.0), dh.FocalGrid(3.0, 96)
    pupil, stop = dh.circular_aperture(grid), dh.lyot_stop(grid, 0.95, 0.0, 0.0)
    ring = dh.annulus(detector, 3.0, 15.0)
    dm = dh.DmGeometry(actuators_across=13, pitch=1.0 / 12.0)

    def leak(fpm):
        model = dh.PhaseMaskModel(grid, detector, pupil, stop, fpm, dm)
        assert repr(model.fpm) == repr(fpm)
        return dh.mean_normalized_intensity(model.normalized_intensity(model.flat_command()), ring)

    vortex, odd, quadrants = leak(dh.VortexMask(2)), leak(dh.VortexMask(1)), leak(dh.FourQuadrantMask())
    assert vortex < 1e-8 and quadrants < 1e-6 and odd > 1e3 * vortex
    with pytest.raises(dh.Error, match="PhaseMaskModel fpm: expected a darkhole.VortexMask or a darkhole.FourQuadrantMask"):
        dh.PhaseMaskModel(grid, detector, pupil, stop, 2.15, dm)


def test_over_a_band_each_sub_bands_registration_reads_the_placed_detector_at_that_wavelength(tiny):
    model, probes = tiny["truth_model"], tiny["probes"]
    grid, flat = model.focal_grid, model.flat_command()
    band = dh.PolychromaticModel(model, dh.Band.uniform(model.wavelength_m, 0.10, 3))
    placement = dh.DetectorPlacement.of(grid).moved(0.3, -0.2, math.radians(0.5))
    hole = dh.half_dark_hole(placement.detector_grid(48, 48), inner_edge=2.85, depth=3.0, width=8.0)
    registrations = dh.sub_band_registrations(band, placement, hole)
    assert len(registrations) == 3
    # the truth at each sub-band's wavelength built here: that wavelength's model on the detector at its own sampling
    ratios = [band.sub_band_model(b).wavelength_m / model.wavelength_m for b in range(3)]
    truths = [dh.on_placed_detector(band.sub_band_model(b), placement.at_wavelength_ratio(ratios[b]), 48, 48) for b in range(3)]
    assert truths[2].placement.pixels_per_lambda_d == pytest.approx(ratios[2] * placement.pixels_per_lambda_d, rel=1e-14)
    pixels = hole.indices()
    for b in range(3):
        exact = truths[b].detector_field(flat).flatten(order="F")[pixels]
        resampled = registrations[b].resample(band.sub_band_model(b).detector_field(flat))
        assert np.linalg.norm(resampled - exact) < 1e-4 * np.linalg.norm(exact)

    class PlacedCameras:
        """A camera per sub-band on the placed detector: a cube of the sub-bands' images."""

        focal_grid = placement.detector_grid(48, 48)

        def image(self, command):
            return np.stack([t.normalized_intensity(command) for t in truths])

    estimate = dh.BandPairwiseEstimator(band, hole, registrations, probes).estimate(PlacedCameras(), flat)
    weights = dh.sub_band_weights(band.band)
    true = np.concatenate([math.sqrt(weights[b]) * truths[b].detector_field(flat).flatten(order="F")[pixels] for b in range(3)])
    usable = np.asarray(estimate.valid)
    assert usable.mean() > 0.9
    assert np.linalg.norm(estimate.field[usable] - true[usable]) < 1e-2 * np.linalg.norm(true[usable])
    g = dh.band_jacobian(band, registrations, flat)
    assert g.matrix.shape[0] == 3 * len(pixels)
    assert np.abs(dh.relinearization(band, registrations)(flat).matrix - g.matrix).max() <= 1e-12 * np.abs(g.matrix).max()
    assert np.abs(dh.model_field(band, registrations)(flat) - true).max() < 1e-4 * np.abs(true).max()
    calibration = dh.ModelCalibration(band, registrations, dh.CalibrationBasis.finer_than(model.dm(), model.entrance_amplitude, 2))
    assert calibration.cameras == 3
    with pytest.raises(dh.Error, match="band_jacobian registrations"):
        dh.band_jacobian(band, registrations[:2], flat)
