"""The capability matrix from Python: every cell `darkhole run` ran under CTest (examples/darkhole/tests/
capability_matrix.cmake), read into an ExperimentSpec with the same overrides and run through run_experiment, gives the
records `darkhole run` wrote (1e-12); behind files, with its own `darkhole simulate-bench`. A refused cell raises
darkhole.Error with the message the program printed. DARKHOLE_MATRIX names the folder of the CTest cells."""

import json
import os
import pathlib
import re
import subprocess
import tomllib

import jsonschema
import pytest

import darkhole as dh

ROOT = pathlib.Path(__file__).resolve().parents[3]
SCHEMA = json.loads((ROOT / "docs" / "summary.schema.json").read_text())
MATRIX = os.environ.get("DARKHOLE_MATRIX", "")
ALL_CELLS = sorted(p.name for p in pathlib.Path(MATRIX).glob("test_darkhole_matrix_*")) if MATRIX else []
# DARKHOLE_MATRIX_PART "k/n": every n-th cell from the k-th, so that n tests share the cells
PART, PARTS = (int(v) for v in os.environ.get("DARKHOLE_MATRIX_PART", "1/1").split("/"))
# The cells with calibration: each runs its calibration-off twin's loop and the calibration besides (the C++ cells run
# every cell). Behind files only the APLC ones (in one wavelength and over the band): the exchange from Python is the
# program's (the C++ cells run every files cell against its in-process twin), and each such cell costs a second process.
IN_PYTHON = [c for c in ALL_CELLS if "calibration_on" in c and (not c.endswith("_files") or "_aplc_" in c)]
CELLS = [c for i, c in enumerate(IN_PYTHON) if (i + i // PARTS) % PARTS == PART - 1]  # a cell behind files and one in process in turn


def assignments(cell: pathlib.Path) -> list[str]:
    """The cell's `--set` assignments, section.key=value."""
    return [line for line in (cell / "overrides.txt").read_text().splitlines() if line]


def overrides(lines: list[str]) -> dict:
    """`--set` assignments as the keywords of ExperimentSpec.from_toml (values parsed as TOML)."""
    return {line.split("=", 1)[0]: tomllib.loads("v = " + line.split("=", 1)[1])["v"] for line in lines}


def test_the_matrix_ran():
    if not MATRIX:
        pytest.skip("DARKHOLE_MATRIX (the CTest cells' folder) is not set")
    assert len(ALL_CELLS) == 32


@pytest.mark.parametrize("name", CELLS)
def test_a_cell_from_python_gives_the_records_of_darkhole_run(tmp_path, name):
    cell = pathlib.Path(MATRIX) / name
    config, lines = cell / "cell.toml", assignments(cell)
    sets = overrides(lines)
    files = name.endswith("_files")
    if files:
        (tmp_path / "outbox").mkdir()
        (tmp_path / "inbox").mkdir()
        sets |= {"instrument.outbox": str(tmp_path / "outbox"), "instrument.inbox": str(tmp_path / "inbox")}
    if (cell / "refuse.txt").exists():
        with pytest.raises(dh.Error) as refused:
            dh.ExperimentSpec.from_toml(config, set=sets)
        assert re.search((cell / "refuse.txt").read_text(), str(refused.value))
        return
    spec = dh.ExperimentSpec.from_toml(config, set=sets)
    bench = None
    if files:
        bench = subprocess.Popen([os.environ["DARKHOLE_PROGRAM"], "simulate-bench", str(config), "--outbox", str(tmp_path / "outbox"),
                                  "--inbox", str(tmp_path / "inbox"), "--timeout", "120", *[a for line in lines for a in ("--set", line)]])
    try:
        # the cells' Jacobian cache: the model's Jacobian as the program computed it, bit for bit
        result = dh.run_experiment(spec, out=tmp_path / "out", checkpoint=False, cache_dir=pathlib.Path(MATRIX) / "matrix_jacobian_cache")
    finally:
        if bench is not None:
            assert bench.wait(timeout=120) == 0
    cpp = json.loads((cell / "out" / "summary.json").read_text())
    jsonschema.validate(result.summary, SCHEMA)
    expected = [it["measured_mean_normalized_intensity"] for it in cpp["iterations"]]
    python = [r.mean_normalized_intensity for r in result.records]
    assert len(python) == len(expected) == 3
    for a, b in zip(python, expected):
        assert abs(a - b) <= 1e-12 * abs(b)
    assert ("calibration" in result.summary) == ("calibration" in cpp)
