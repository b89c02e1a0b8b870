"""An experiment on an instrument written in Python: a class whose image(command) returns a 2-D image, or over a band
a (sub-bands, rows, columns) cube, drives the experiment's loop (estimator, controller, calibration) and gives the
records the same experiment gives in process; its exceptions reach the caller as themselves and the checkpoint on disk
stays whole."""

from typing import Any

import numpy as np
import pytest
from astropy.io import fits

import darkhole as dh

SMALL = {"pupil_pixels": 64}
CONTROL = {"modes": 50, "iterations": 2}
# a 21 x 21 DM (SPHERE's HODM is 41 x 41): the same code at a fraction of the Jacobian's and the decompositions' cost
SMALL_DM = {"actuators_across": 21, "pitch": 0.05, "dead_actuators": []}


def small_spec(band=False, photons=1e10, calibration=False):
    optics: dict[str, Any] = dict(SMALL)
    control: dict[str, Any] = dict(CONTROL)
    if band:
        optics.update(bandwidth_fraction=0.1, wavelengths=3)
        control["subbands"] = 3
    sections: dict[str, Any] = dict(optics=optics, detector={"pixels": 48}, dm=dict(SMALL_DM), probes={"ring_radius": 7}, control=control,
                                    noise={"photons_per_second": photons})
    if calibration:
        sections["calibration"] = {"enabled": True, "iterations": 3}
    return dh.ExperimentSpec(**sections)


class PythonBench:
    """A bench written in Python: the spec's simulated bench behind a class of our own, which copies each image into a
    new numpy array (a cube over a band) and counts what it is asked; `fail_at` raises on that call."""

    def __init__(self, spec, fail_at=None):
        self.bench = spec.simulated_bench()
        self.calls = 0
        self.shapes: set[tuple[int, ...]] = set()
        self.fail_at = fail_at

    def focal_grid(self):
        return self.bench.focal_grid

    def image(self, command):
        self.calls += 1
        if self.calls == self.fail_at:
            raise CameraLost(f"the camera stopped answering at exposure {self.calls}")
        image = np.array(self.bench.image(command))
        self.shapes.add(image.shape)
        return image

    @property
    def images_taken(self):
        return self.bench.images_taken

    def resume_after(self, images):
        self.bench.resume_after(images)


class CameraLost(RuntimeError):
    pass


def same_records(a, b, rel=1e-12):
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert abs(x.mean_normalized_intensity - y.mean_normalized_intensity) <= rel * abs(y.mean_normalized_intensity)
        assert np.linalg.norm(np.asarray(x.command) - np.asarray(y.command)) <= rel * (1 + np.linalg.norm(np.asarray(y.command)))


@pytest.mark.parametrize("case", ["one wavelength", "band"])
def test_a_python_instrument_gives_the_records_of_the_run_in_process(tmp_path, case):
    spec = small_spec(band=case == "band", calibration=case == "band")
    in_process = dh.run_experiment(spec, out=tmp_path / "in_process", checkpoint=False)
    bench = PythonBench(spec)
    own = dh.run_experiment(spec, out=tmp_path / "python", checkpoint=False, instrument=bench)
    same_records(own.records, in_process.records)
    # the first image, then 2 probes x 2 signs + 1 per iteration
    assert bench.calls == 1 + 2 * 5
    expected: set[tuple[int, ...]] = {(3, 48, 48)} if case == "band" else {(48, 48)}
    assert bench.shapes == expected
    assert own.summary["intensities_from"] == "the images the bench returned"
    if case == "band":
        assert spec.camera_weights == pytest.approx(bench.bench.weights) and len(spec.camera_weights) == 3
        assert own.records[1].calibrated
        # the last image's sub-band images, as the Python cameras gave them
        with fits.open(tmp_path / "python" / "final_image_subbands.fits") as f:
            assert f[0].data.shape == (3, 48, 48)
        # the C++ bench handed over directly: the same records again
        native = dh.run_experiment(spec, out=tmp_path / "native", checkpoint=False, instrument=spec.simulated_bench())
        same_records(native.records, in_process.records, rel=0)


def test_an_exception_from_a_python_band_instrument_reaches_the_caller_and_the_checkpoint_stays_whole(tmp_path):
    spec = small_spec(band=True, photons=0)  # noiseless, so that a resumed run sends the bench the same images
    whole = dh.run_experiment(spec, out=tmp_path / "whole", instrument=PythonBench(spec))
    # exposure 9 is in iteration 2 (1: the first image; 2-6: iteration 1)
    with pytest.raises(CameraLost, match="exposure 9"):
        dh.run_experiment(spec, out=tmp_path / "broken", instrument=PythonBench(spec, fail_at=9))
    checkpoint = tmp_path / "broken" / "checkpoint.fits"
    with fits.open(checkpoint) as f:  # whole: astropy reads every extension
        assert len(f) > 1
    assert not list((tmp_path / "broken").glob("*.tmp-*"))
    resumed_bench = PythonBench(spec)
    resumed = dh.run_experiment(spec, out=tmp_path / "broken", resume=True, instrument=resumed_bench)
    same_records(resumed.records, whole.records)
    # iteration 2's 5 exposures, and the checkpoint's command sent again to a bench that may hold another
    assert resumed_bench.calls == 1 + 5


def test_a_python_instrument_that_returns_the_wrong_images_is_refused_by_name(tmp_path):
    spec = small_spec(band=True)

    class FlatCamera(PythonBench):
        def image(self, command):
            return np.array(self.bench.image(command))[0]  # one sub-band's image instead of the cube

    with pytest.raises(dh.Error, match=r"instrument.image\(command\) over the band.*one plane per sub-band camera"):
        dh.run_experiment(spec, out=tmp_path / "flat", instrument=FlatCamera(spec))

    class NotAnInstrument:
        pass

    with pytest.raises(dh.Error, match="run_experiment instrument: expected a FunctionInstrument or an object with image"):
        dh.run_experiment(spec, out=tmp_path / "none", instrument=NotAnInstrument())
    perfect = dh.ExperimentSpec(optics={**SMALL, "bandwidth_fraction": 0.1}, detector={"pixels": 48}, estimator={"kind": "perfect"})
    with pytest.raises(dh.Error, match='estimator.kind: expected "pairwise" with an instrument of your own over a band'):
        dh.run_experiment(perfect, out=tmp_path / "perfect", instrument=PythonBench(perfect))


def test_an_instruments_count_may_be_a_property_or_a_method_and_must_be_an_integer(tmp_path):
    spec = small_spec()

    class CountingMethod(PythonBench):
        def images_taken(self):  # a method where the accessor rule has a property
            return 1000 + self.calls

    run = dh.run_experiment(spec, out=tmp_path / "method", checkpoint=False, instrument=CountingMethod(spec))
    assert run.summary["images_taken"] == 1000 + 1 + 2 * 5

    class CountingInWords(PythonBench):
        images_taken = "eleven"

    with pytest.raises(dh.Error, match=r"images_taken: expected an integer count of exposures.*got an object of type str"):
        dh.run_experiment(spec, out=tmp_path / "words", checkpoint=False, instrument=CountingInWords(spec))


def test_a_python_band_camera_drives_the_band_loop_as_the_simulated_one(tmp_path):
    # the loop of the library's parts over a band: the simulated cameras called in C++, or behind a Python class that
    # returns their cubes; the same records
    spec = small_spec(band=True)
    model = spec.model()
    believed = dh.PolychromaticModel(model, spec.band)
    flat = believed.flat_command()

    def loop(instrument):
        estimator = dh.BandPairwiseEstimator(believed, spec.dark_hole, spec.probes)
        controller = dh.Efc(dh.band_jacobian(believed, spec.dark_hole, flat), spec.regularization, gain=0.5)
        return dh.run_dark_hole_loop(instrument, estimator, controller, flat, iterations=2)

    def simulated():
        return dh.BroadbandInstrument(believed.with_aberrations(spec.truth_aberrations), "per_sub_band", spec.noise)

    class Cubes:
        def __init__(self):
            self.inner = simulated()
            self.calls = 0

        @property
        def focal_grid(self):
            return self.inner.focal_grid

        def image(self, command):
            self.calls += 1
            return np.array(self.inner.image(command))

    camera = Cubes()
    same_records(loop(camera), loop(simulated()), rel=0)
    assert camera.calls == 1 + 2 * 5
    assert simulated().image(flat).shape == (3, 48, 48)
    # one sub-band's image where the band estimator needs a cube is refused by name
    class Flat(Cubes):
        def image(self, command):
            return np.array(self.inner.image(command))[1]

    with pytest.raises(dh.Error, match=r"instrument.image\(command\) over the band"):
        loop(Flat())
