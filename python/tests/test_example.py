"""examples/python/sphere_dark_hole.py runs and writes its figure and its FITS image."""

import os
import pathlib
import subprocess
import sys

import darkhole as dh

EXAMPLE = pathlib.Path(__file__).resolve().parents[2] / "examples" / "python" / "sphere_dark_hole.py"


def test_the_python_example_writes_its_figure_and_image(tmp_path):
    out = tmp_path / "out"
    run = subprocess.run([sys.executable, str(EXAMPLE), "--iterations", "1", "--pupil-pixels", "64", "--out", str(out)],
                         check=True, capture_output=True, text=True, env=dict(os.environ))
    assert "iteration  1" in run.stdout
    assert (out / "sphere_dark_hole.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    image = dh.read_fits_image(str(out / "final_image.fits"))
    assert image.shape == (128, 128)
