"""The experiment room from Python: a shipped configuration read into an ExperimentSpec and run gives the records
`darkhole run` gives for the same file (the same C++ underneath, to the last bit), and a broken one is refused by name."""

import json
import os
import pathlib
import subprocess

import jsonschema
import pytest

import darkhole as dh

ROOT = pathlib.Path(__file__).resolve().parents[2]
CONFIGS = ROOT / "examples" / "configs"
SCHEMA = json.loads((ROOT / "docs" / "summary.schema.json").read_text())
SMALL = {"optics.pupil_pixels": 64, "detector.pixels": 64, "control.iterations": 2, "control.modes": 300}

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
    lines = []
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
