"""The cost of the Python bindings: one iteration of the paper's loop called from Python against the same call in
C++ (the `loop_call` benchmark: `run_dark_hole_loop` for one iteration), alternated in one run so that both see the
same machine.

    PYTHONPATH=build/python python3 benchmarks/python_loop.py build/benchmarks/darkhole_benchmarks
"""

import json
import pathlib
import subprocess
import tempfile
import sys
import time

import numpy as np

import darkhole as dh


class PythonCamera:
    """A Python instrument around the simulated bench: what a laboratory's own camera code costs the loop."""

    def __init__(self, inner):
        self.inner = inner

    def focal_grid(self):
        return self.inner.focal_grid

    def image(self, command):
        return np.array(self.inner.image(command))


def python_iteration_ms(instrument, estimator, controller, command, repeats):
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        dh.run_dark_hole_loop(instrument, estimator, controller, command, iterations=1)
        times.append(time.perf_counter() - start)
    return 1e3 * float(np.mean(times))


def cpp_iteration_ms(program):
    with tempfile.TemporaryDirectory() as folder:
        out = pathlib.Path(folder) / "loop.json"
        run = subprocess.run([program, "--benchmark_filter=^loop_call/", f"--benchmark_out={out}", "--benchmark_out_format=json"],
                             capture_output=True, text=True)
        if run.returncode != 0:
            sys.exit(f"{program} failed:\n{run.stderr}")
        return json.loads(out.read_text())["benchmarks"][0]["real_time"]


def main():
    program = sys.argv[1] if len(sys.argv) > 1 else "build/benchmarks/darkhole_benchmarks"
    bench = dh.sphere.bench()
    model = bench.aplc_model()
    truth = dh.SimulatedInstrument(model.with_aberrations(dh.sphere.paper_aberrations(bench)))
    hole = dh.half_dark_hole(bench.detector)
    estimator = dh.PairwiseEstimator(model, hole, dh.probes_below_obstruction(model.dm(), 0.20, 400e-9))
    controller = dh.Efc(dh.jacobian(model, hole, model.flat_command()), dh.TruncatedSvd(modes=700), gain=0.5)
    flat = model.flat_command()
    dh.run_dark_hole_loop(truth, estimator, controller, flat, iterations=1)  # the first estimate's decomposition
    rows = []
    for _ in range(3):
        cpp = cpp_iteration_ms(program)
        python = python_iteration_ms(truth, estimator, controller, flat, 10)
        camera = python_iteration_ms(PythonCamera(truth), estimator, controller, flat, 10)
        rows.append((cpp, python, camera))
        print(f"C++ {cpp:7.1f} ms   from Python {python:7.1f} ms ({python / cpp:.3f}x)   "
              f"Python camera {camera:7.1f} ms ({camera / cpp:.3f}x)", flush=True)
    cpp, python, camera = (float(np.mean(c)) for c in zip(*rows))
    print(f"mean: C++ {cpp:.1f} ms, from Python {python:.1f} ms ({python / cpp:.3f}x), Python camera {camera:.1f} ms ({camera / cpp:.3f}x)")


if __name__ == "__main__":
    main()
