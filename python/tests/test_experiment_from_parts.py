"""An experiment written in Python from the library's parts (examples/python/experiment_from_parts.py) gives the
records of the same experiment run by the C++ experiment room: over a calibrated band, with two DMs, through a vortex,
and in one wavelength with the calibration's coarse search."""

import importlib.util
import pathlib
from typing import Any

import numpy as np
import pytest

import darkhole as dh

ROOT = pathlib.Path(__file__).resolve().parents[2]
CONFIGS = ROOT / "examples" / "configs"
_spec = importlib.util.spec_from_file_location("experiment_from_parts", ROOT / "examples" / "python" / "experiment_from_parts.py")
assert _spec is not None and _spec.loader is not None
parts = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(parts)

# a 21 x 21 DM (SPHERE's HODM is 41 x 41): the same code at a fraction of the decompositions' cost
SMALL_DM: dict[str, Any] = {"dm[1].actuators_across": 21, "dm[1].pitch": 0.05, "dm[1].dead_actuators": [], "probes.ring_radius": 7}
CASES: dict[str, tuple[str, dict[str, Any]]] = {
    # 3 sub-band cameras, calibrated after iteration 1, two corrections per image in 3 steps each through the calibrated band's field
    "band": ("sphere_band_10_calibrated.toml", {"optics.pupil_pixels": 48, "detector.pixels": 64, "optics.wavelengths": 3, "optics.sampling_check": False,
                                                "control.subbands": 3, "control.iterations": 2, "control.model_iterations": 2, "calibration.iterations": 3,
                                                **SMALL_DM}),
    # two DMs, Tikhonov relaxed and bumped (the band re-linearises through the same hook)
    "two_dms": ("sphere_internal_full_two_dms.toml", {"optics.pupil_pixels": 48, "control.iterations": 2, "control.relinearize_every": 0,
                                                      "dm[2].actuators_across": 21, "dm[2].pitch": 0.05, "dark_hole.width_lambda_d": 16, **SMALL_DM}),
    # a vortex (the phase-mask policy): a laboratory bench's clear pupil, Tikhonov relaxed and bumped; the Kilo-DM made
    # 21 x 21 and the dark hole 3-9 λ/D inside the 10 λ/D it controls
    "vortex": ("lab_vortex_half.toml", {"optics.pupil_pixels": 48, "detector.pixels": 72, "control.iterations": 2, "dark_hole.depth_lambda_d": 6,
                                        "dark_hole.width_lambda_d": 12, **SMALL_DM, "probes.ring_radius": 6}),
    # the main job: spatial weights, the calibration searched first on the pupil binned to half its pixels
    "main_job": ("sphere_internal_half.toml", {"optics.pupil_pixels": 96, "calibration.search_pupil_pixels": 48,
                                               "control.iterations": 2, "calibration.iterations": 5, "calibration.every": 1, "control.modes": 200, **SMALL_DM}),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_the_experiment_from_its_parts_gives_the_records_of_the_experiment_room(tmp_path, case):
    config, overrides = CASES[case]
    spec = dh.ExperimentSpec.from_toml(CONFIGS / config, set=overrides)
    room = dh.run_experiment(spec, out=tmp_path / "room", checkpoint=False).records
    from_parts = parts.run_from_parts(spec)
    assert len(from_parts) == len(room) == spec.iterations + 1
    for a, b in zip(from_parts, room):
        assert abs(a.mean_normalized_intensity - b.mean_normalized_intensity) <= 1e-12 * b.mean_normalized_intensity
        assert np.linalg.norm(np.asarray(a.command) - np.asarray(b.command)) <= 1e-12 * (1 + np.linalg.norm(np.asarray(b.command)))
        assert (a.calibrated, a.reverted) == (b.calibrated, b.reverted)
    assert room[-1].mean_normalized_intensity < room[0].mean_normalized_intensity
    if spec.calibration["enabled"]:
        assert any(r.calibrated for r in room)
