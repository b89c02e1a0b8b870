"""The experiment room from Python: a shipped configuration read into an ExperimentSpec and run gives the records
`darkhole run` gives for the same file (the same C++ underneath, to the last bit), and a broken one is refused by name."""

import json
import math
import os
import pathlib
import subprocess
import tomllib

import jsonschema
import numpy as np
import pytest
from astropy.io import fits

import darkhole as dh

ROOT = pathlib.Path(__file__).resolve().parents[2]
CONFIGS = ROOT / "examples" / "configs"
SCHEMA = json.loads((ROOT / "docs" / "summary.schema.json").read_text())
# a 21 x 21 DM (SPHERE's HODM is 41 x 41): the same code at a fraction of the Jacobian's and the decompositions' cost
SMALL = {"optics.pupil_pixels": 64, "detector.pixels": 64, "control.iterations": 2, "control.modes": 150, "dm[1].actuators_across": 21,
         "dm[1].pitch": 0.05, "dm[1].dead_actuators": [], "probes.ring_radius": 7}

# one wavelength with the main job's calibration (the band, two DMs, the vortex and the file bench: tests/matrix)
CASES = {"main_job": ("sphere_internal_half.toml", {"calibration.iterations": 5})}


@pytest.mark.parametrize("case", sorted(CASES))
def test_run_experiment_gives_the_records_of_darkhole_run(tmp_path, case):
    program = os.environ.get("DARKHOLE_PROGRAM")
    if program is None:
        pytest.skip("DARKHOLE_PROGRAM (the darkhole program) is not set")
    config, extra = CASES[case]
    overrides = {**SMALL, **extra}
    spec = dh.ExperimentSpec.from_toml(CONFIGS / config, set=overrides)
    assert spec.iterations == 2 and "ExperimentSpec" in repr(spec)
    lines: list[str] = []
    result = dh.run_experiment(spec, out=tmp_path / "python", checkpoint=False, report=lines.append)
    assert any(line.startswith("iteration  2") for line in lines)
    sets = []
    for key, value in overrides.items():
        sets += ["--set", f"{key}={json.dumps(value)}"]
    subprocess.run([program, "run", str(CONFIGS / config), *sets, "--no-cache", "--no-checkpoint", "--quiet", "--out",
                    str(tmp_path / "cpp")], check=True)
    cpp_summary = json.loads((tmp_path / "cpp" / "summary.json").read_text())
    # one summary.json, whichever front-end wrote it
    jsonschema.validate(cpp_summary, SCHEMA)
    jsonschema.validate(result.summary, SCHEMA)
    jsonschema.validate(json.loads((tmp_path / "python" / "summary.json").read_text()), SCHEMA)
    cpp = cpp_summary["iterations"]
    python = [r.mean_normalized_intensity for r in result.records]
    assert len(python) == len(cpp) == 3
    for a, b in zip(python, (it["measured_mean_normalized_intensity"] for it in cpp)):
        assert abs(a - b) <= 1e-12 * abs(b)
    assert result.summary["final_mean_normalized_intensity"] == pytest.approx(cpp[-1]["mean_normalized_intensity"], rel=1e-12)
    assert result.summary["final_mean_normalized_intensity"] < result.summary["initial_mean_normalized_intensity"]
    assert (tmp_path / "python" / "summary.json").exists() and (tmp_path / "python" / "final_image.fits").exists()
    check_fits_with_astropy(tmp_path / "python", CONFIGS / config, overrides)


def check_fits_with_astropy(out, config, overrides):
    """The outputs read by astropy (another FITS reader than ours) hold their data and the keywords the guide lists,
    with values computed here from the configuration."""
    config = tomllib.loads(config.read_text())
    wavelength_m = config["optics"]["wavelength_nm"] * 1e-9
    mas_per_pixel = config["detector"]["mas_per_pixel"]
    lambda_d_mas = wavelength_m / config["optics"]["diameter_m"] * 180 / math.pi * 3600e3
    pixels, iterations = overrides["detector.pixels"], overrides["control.iterations"]
    with fits.open(out / "final_image.fits") as final, fits.open(out / "images.fits") as images:
        header = final[0].header
        assert header["WAVELEN"] == pytest.approx(wavelength_m, rel=1e-12)
        assert header["PIXSCALE"] == pytest.approx(mas_per_pixel, rel=1e-12)
        assert header["PIXSCLLD"] == pytest.approx(mas_per_pixel / lambda_d_mas, rel=1e-9)
        assert header["NORMALIZ"] == "peak of off-axis PSF" and len(header["CFGHASH"]) == 16
        assert images[0].header["CFGHASH"] == header["CFGHASH"]
        assert final[0].data.shape == (pixels, pixels)
        assert images[0].data.shape == (iterations + 1, pixels, pixels)
        # row = y in both readers, and the last plane of the series is the final image
        assert np.array_equal(final[0].data, dh.read_fits_image(out / "final_image.fits"))
        assert np.array_equal(images[0].data[-1], final[0].data)
    with fits.open(out / "estimated_fields.fits") as fields, fits.open(out / "dm_surfaces.fits") as surfaces:
        assert fields[0].data.shape == (2 * iterations, pixels, pixels)  # real and imaginary planes per iteration
        assert surfaces[0].header["BUNIT"].strip() == "nm" and surfaces[0].data.shape[0] == iterations + 1


def test_the_schema_refuses_a_summary_that_breaks_it():
    summary = {"configuration": {}, "iterations": [{"iteration": 0}]}
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(summary, SCHEMA)


def test_a_broken_configuration_is_refused_by_name(tmp_path):
    with pytest.raises(dh.Error, match=r"control\.iterations: expected a non-negative iteration count"):
        dh.ExperimentSpec.from_toml(CONFIGS / "sphere_paper.toml", set={"control.iterations": -1})
    with pytest.raises(dh.Error, match=r"control\.gain"):
        dh.ExperimentSpec.from_toml(CONFIGS / "sphere_paper.toml", set={"control.gain": float("inf")})
    with pytest.raises(dh.Error, match="a readable TOML configuration file"):
        dh.ExperimentSpec.from_toml(tmp_path / "absent.toml")


SMALL_SECTIONS: dict[str, dict[str, float]] = {"optics": {"pupil_pixels": 64}, "detector": {"pixels": 48}, "dm": {"actuators_across": 21, "pitch": 0.05},
                                               "control": {"iterations": 1, "modes": 50}}


def test_a_spec_from_keywords_is_the_spec_of_the_same_file(tmp_path):
    config = tmp_path / "small.toml"
    config.write_text("[optics]\npupil_pixels = 64\n[detector]\npixels = 48\n[dm]\nactuators_across = 21\npitch = 0.05\n[control]\niterations = 1\nmodes = 50\n")
    from_file = dh.ExperimentSpec.from_toml(config)
    from_keywords = dh.ExperimentSpec(**SMALL_SECTIONS)
    assert from_keywords.config == {k: dict(v) for k, v in SMALL_SECTIONS.items()}
    assert from_keywords.dark_hole.count == from_file.dark_hole.count > 0
    a = dh.run_experiment(from_file, out=tmp_path / "file", checkpoint=False).records
    b = dh.run_experiment(from_keywords, out=tmp_path / "keywords", checkpoint=False).records
    assert [r.mean_normalized_intensity for r in a] == [r.mean_normalized_intensity for r in b]
    with pytest.raises(dh.Error, match=r"optics: expected a dict of the section's keys"):
        dh.ExperimentSpec(optics=64)
    with pytest.raises(dh.Error, match=r"optics\.pupil_pixel: expected one of the keys"):
        dh.ExperimentSpec(optics={"pupil_pixel": 64})


def test_a_spec_is_edited_key_by_key_and_checked_each_time():
    spec = dh.ExperimentSpec(**SMALL_SECTIONS)
    spec.set("control.iterations", 3)
    assert spec.iterations == 3 and spec.config["control"]["iterations"] == 3
    with pytest.raises(dh.Error, match=r"control\.iterations: expected a non-negative iteration count"):
        spec.set("control.iterations", -1)
    assert spec.iterations == 3  # unchanged by the refused value
    # a second DM out of the pupil needs the beam's diameter first; then it is there, with the default geometry
    with pytest.raises(dh.Error, match=r"optics\.beam_diameter_m"):
        spec.set("dm[2].distance_m", 0.6)
    assert "DMs" not in repr(spec)
    spec.set("optics.beam_diameter_m", 0.04)
    spec.set("dm[2].distance_m", 0.6)
    assert "2 DMs" in repr(spec) and len(spec.config["dm"]) == 2
    before = spec.dark_hole.count
    spec.set("dark_hole.depth_lambda_d", 3.0)  # what follows from a key follows it (the 48-pixel detector reaches 6.9 λ/D)
    assert 0 < spec.dark_hole.count < before


def test_maintenance_runs_from_python_and_spends_no_image_on_estimation(tmp_path):
    # [maintenance] from Python: the same experiment room; the EKF alone (no references), 12 images after 2 iterations
    spec = dh.ExperimentSpec.from_toml(CONFIGS / "sphere_maintenance.toml",
                                       set={**SMALL, "detector.pixels": 48, "maintenance.images": 12, "maintenance.average_from": 4,
                                            "maintenance.references": False, "maintenance.flux_scan": []})
    result = dh.run_experiment(spec, out=tmp_path / "out", checkpoint=False)
    jsonschema.validate(result.summary, SCHEMA)
    runs = result.summary["maintenance"]["runs"]
    assert [r["method"] for r in runs] == ["ekf"]
    assert runs[0]["estimation_images"] == 0 and runs[0]["science_images"] == 12
    # the held dark hole stays near the dug one (2 iterations at 64 pupil pixels), far from the start's
    assert runs[0]["mean_dark_hole"] < 0.1 * result.records[0].mean_normalized_intensity
    assert (tmp_path / "out" / "maintenance.csv").read_text().count("\n") == 1 + 12
