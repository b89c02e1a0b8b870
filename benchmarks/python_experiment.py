"""The cost of a bench written in Python: the shipped experiments run with their images from a Python class (the
spec's simulated bench behind it, a numpy copy of every image or cube) against the same run on the simulation in C++,
alternated in one process so that both see the same machine. The cost per loop iteration is the mean of the records'
`seconds` (estimation, control, calibration and images; the Jacobian before the loop is not in it).

    PYTHONPATH=build/python python3 benchmarks/python_experiment.py [--iterations 3] [--repeats 2] [case ...]

Cases: one_wavelength (sphere_internal_half.toml, the main job), band (sphere_band_10_calibrated.toml: 10 %, 5
sub-band cameras, calibrated), two_dms (sphere_internal_full_two_dms.toml). Prints a JSON line per case.
"""

import argparse
import json
import pathlib
import statistics
import tempfile
import time

import numpy as np

import darkhole as dh

ROOT = pathlib.Path(__file__).resolve().parents[1]
CASES = {
    "one_wavelength": "sphere_internal_half.toml",
    "band": "sphere_band_10_calibrated.toml",
    "two_dms": "sphere_internal_full_two_dms.toml",
}


class PythonBench:
    """The spec's simulated bench behind a Python class: what a laboratory's own camera code costs the loop."""

    def __init__(self, spec):
        self.bench = spec.simulated_bench()

    def focal_grid(self):
        return self.bench.focal_grid

    def image(self, command):
        return np.array(self.bench.image(command))


def per_iteration_seconds(result):
    return statistics.fmean(r.seconds for r in result.records[1:])


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--iterations", type=int, default=3, help="loop iterations per run (default 3)")
    parser.add_argument("--repeats", type=int, default=2, help="runs of each front-end per case, alternated (default 2)")
    parser.add_argument("cases", nargs="*", default=list(CASES), choices=list(CASES))
    args = parser.parse_args()
    for case in args.cases:
        spec = dh.ExperimentSpec.from_toml(ROOT / "examples" / "configs" / CASES[case], set={"control.iterations": args.iterations})
        times: dict[str, list[tuple[float, float, float]]] = {"cpp": [], "python": []}
        with tempfile.TemporaryDirectory() as folder:
            for repeat in range(args.repeats):
                for front in ("cpp", "python") if repeat % 2 == 0 else ("python", "cpp"):
                    start = time.perf_counter()
                    result = dh.run_experiment(spec, out=pathlib.Path(folder) / front, checkpoint=False,
                                               instrument=PythonBench(spec) if front == "python" else spec.simulated_bench())
                    times[front].append((per_iteration_seconds(result), time.perf_counter() - start,
                                         result.records[-1].mean_normalized_intensity))
        cpp = statistics.fmean(t[0] for t in times["cpp"])
        python = statistics.fmean(t[0] for t in times["python"])
        print(json.dumps({"case": case, "config": CASES[case], "iterations": args.iterations, "repeats": args.repeats,
                          "cpp_seconds_per_iteration": cpp, "python_seconds_per_iteration": python, "ratio": python / cpp,
                          "final_measured_mean": [t[2] for t in times["cpp"] + times["python"]]}), flush=True)


if __name__ == "__main__":
    main()
