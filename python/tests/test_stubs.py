"""The type stubs shipped with the package are the extension's own signatures, and mypy accepts the examples and the
tests against them."""

import importlib.util
import pathlib
import re
import subprocess
import sys

import darkhole as dh

PYTHON = pathlib.Path(__file__).resolve().parents[1]
ROOT = PYTHON.parent


def test_the_version_is_the_cmake_projects():
    found = re.search(r"project\(\s*darkhole\s+VERSION\s+([0-9.]+)", (ROOT / "CMakeLists.txt").read_text())
    assert found and dh.__version__ == found.group(1)


def test_the_stubs_are_generated_from_the_module_as_it_is_built():
    spec = importlib.util.spec_from_file_location("make_stubs", PYTHON / "tools" / "make_stubs.py")
    assert spec and spec.loader
    make_stubs = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(make_stubs)
    committed = (PYTHON / "darkhole" / "_darkhole.pyi").read_text()
    generated = make_stubs.generate()
    # a signature of the module that the committed stub does not have is named in the failure
    missing = sorted(set(generated.splitlines()) - set(committed.splitlines()))
    assert generated == committed, "run python/tools/make_stubs.py: the stub lacks " + "; ".join(missing[:5])
    assert "def run_dark_hole_loop(" in committed and "class Efc:" in committed


def test_mypy_accepts_the_examples_and_the_tests_against_the_stubs(tmp_path):
    # the stubs from the source folder (MYPYPATH), which the build copies beside the extension
    run = subprocess.run([sys.executable, "-m", "mypy", "--config-file", str(PYTHON / "mypy.ini"), "--cache-dir", str(tmp_path),
                          str(PYTHON / "darkhole"), str(ROOT / "examples" / "python"), str(PYTHON / "tests")],
                         capture_output=True, text=True, env={"MYPYPATH": str(PYTHON), "PATH": "/usr/bin:/bin"})
    assert run.returncode == 0, run.stdout + run.stderr
