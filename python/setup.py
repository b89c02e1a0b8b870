"""Builds the extension ``darkhole._darkhole`` with the repository's CMake project, for the interpreter running pip.

``pip install ./python`` (``--no-build-isolation`` to build offline with the system's setuptools). The CMake build
lives under ``python/build`` (pip builds in the source tree) or in ``DARKHOLE_CMAKE_BUILD_DIR`` if set; either is
kept between installs, so a second install recompiles only what changed. ``DARKHOLE_CMAKE_ARGS`` adds options to the CMake configuration (for instance
``-DDARKHOLE_NATIVE=OFF`` for an extension that runs on other processors than the one it was built on).
"""

import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


def project_version() -> str:
    """The version of the CMake project: darkhole.__version__ is the same string."""
    cmake = ROOT / "CMakeLists.txt"
    if not cmake.is_file():
        sys.exit(f"darkhole: {cmake} not found: install from a checkout of the repository (pip install ./python)")
    found = re.search(r"project\(\s*darkhole\s+VERSION\s+([0-9.]+)", cmake.read_text())
    if not found:
        sys.exit(f"darkhole: no `project(darkhole VERSION ...)` in {cmake}")
    return found.group(1)


class CMakeBuild(build_ext):
    """Configures the repository with only the Python module on, builds its target, and copies the module."""

    def build_extension(self, ext: Extension) -> None:
        if shutil.which("cmake") is None:
            sys.exit("darkhole: cmake not found (Debian: bash scripts/install-deps.sh, or apt-get install cmake)")
        build = Path(os.environ.get("DARKHOLE_CMAKE_BUILD_DIR") or Path(self.build_temp) / "cmake").resolve()
        build.mkdir(parents=True, exist_ok=True)
        configure = ["cmake", "-S", str(ROOT), "-B", str(build), "-DCMAKE_BUILD_TYPE=Release",
                     "-DDARKHOLE_BUILD_TESTS=OFF", "-DDARKHOLE_BUILD_EXAMPLES=OFF", "-DDARKHOLE_BUILD_BENCHMARKS=OFF", "-DDARKHOLE_BUILD_DOCS=OFF",
                     "-DDARKHOLE_BUILD_PYTHON=ON", f"-DPython3_EXECUTABLE={sys.executable}"]
        configure += shlex.split(os.environ.get("DARKHOLE_CMAKE_ARGS", ""))
        jobs = os.environ.get("CMAKE_BUILD_PARALLEL_LEVEL") or str(len(os.sched_getaffinity(0)))
        subprocess.run(configure, check=True)
        subprocess.run(["cmake", "--build", str(build), "--target", "darkhole_python", "-j", jobs], check=True)
        built = sorted((build / "python" / "darkhole").glob("_darkhole*.so"))
        if not built:
            sys.exit(f"darkhole: the build left no _darkhole*.so in {build / 'python' / 'darkhole'}")
        target = Path(self.get_ext_fullpath(ext.name))
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(built[-1], target)


setup(
    version=project_version(),
    ext_modules=[Extension("darkhole._darkhole", sources=[])],
    cmdclass={"build_ext": CMakeBuild},
    package_data={"darkhole": ["py.typed", "*.pyi"]},
)
