"""examples/python/tutorial.ipynb runs from top to bottom in a Jupyter kernel (nbclient), at the reduced size, and its
cells' own assertions hold: the dark hole deepens in monochromatic light, over a 10 % band and with two DMs. Its
figures come out as PNG images."""
import os
import pathlib

import nbclient
import nbformat
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[3]


def test_the_tutorial_runs_and_digs_its_dark_holes(tmp_path: pathlib.Path, monkeypatch: pytest.MonkeyPatch) -> None:
    notebook = nbformat.read(ROOT / "examples" / "python" / "tutorial.ipynb", as_version=4)
    (tmp_path / "examples").symlink_to(ROOT / "examples")  # the notebook finds examples/configs above its folder
    # the kernel inherits the environment, and runs in tmp_path: the module's path must not be relative
    monkeypatch.setenv("DARKHOLE_TUTORIAL_SMALL", "1")
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(str(pathlib.Path(p).resolve()) for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p))
    monkeypatch.setenv("PYDEVD_DISABLE_FILE_VALIDATION", "1")  # the kernel's debugger warns about frozen modules otherwise
    nbclient.NotebookClient(notebook, timeout=1800, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}).execute()
    images = [output for cell in notebook.cells if cell.cell_type == "code" for output in cell.get("outputs", [])
              if "image/png" in output.get("data", {})]
    assert len(images) >= 4  # before, the loop, the band, two DMs
    errors = [output for cell in notebook.cells if cell.cell_type == "code" for output in cell.get("outputs", [])
              if output.get("output_type") == "error"]
    assert not errors
