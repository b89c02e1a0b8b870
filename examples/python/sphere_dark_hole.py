"""The SPHERE dark-hole experiment from Python (Potier et al. 2020, internal source, half dark hole below the star):
the shipped examples/configs/sphere_paper.toml (the paper's two 400 nm pokes, EFC with 700 modes and gain 0.5, on a
bench whose 70 nm rms phase and 8 % amplitude aberrations the controller's model does not know) read into an
ExperimentSpec and run by run_experiment, as `darkhole run` runs it. Writes the run's images and summary.json, and a
figure of the images before and after with the 1σ contrast curves.

    PYTHONPATH=build/python python3 examples/python/sphere_dark_hole.py --out out/python
"""

import argparse
import pathlib

import matplotlib

matplotlib.use("Agg")  # files only: no display needed
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import darkhole as dh  # noqa: E402


CONFIG = pathlib.Path(__file__).resolve().parents[1] / "configs" / "sphere_paper.toml"


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", type=pathlib.Path, default=CONFIG, help="the experiment (default examples/configs/sphere_paper.toml)")
    parser.add_argument("--iterations", type=int, default=10, help="loop iterations (default 10)")
    parser.add_argument("--pupil-pixels", type=int, default=256, help="samples across the pupil (default 256)")
    parser.add_argument("--seed", type=int, default=1, help="seed of the aberrations (default 1)")
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("out/python_sphere_dark_hole"), help="output folder")
    args = parser.parse_args()

    spec = dh.ExperimentSpec.from_toml(args.config, set={"control.iterations": args.iterations,
                                                         "optics.pupil_pixels": args.pupil_pixels, "aberrations.seed": args.seed})
    print(spec, flush=True)
    result = dh.run_experiment(spec, out=args.out, checkpoint=False, report=lambda line: print(line, flush=True))
    records, hole = result.records, spec.dark_hole

    first, last = records[0], min(records, key=lambda r: r.mean_normalized_intensity)
    detector = hole.grid
    half = 0.5 * detector.cols / detector.pixels_per_lambda_d
    extent = [-half, half, -half, half]  # λ/D; row = y (origin at the bottom), column = x
    optics = spec.description["model"]["optics"]
    mas_per_lambda_d = optics["wavelength_m"] / optics["diameter_m"] * 180 / np.pi * 3600e3
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6))
    for ax, record, title in ((axes[0], first, "before PW + EFC"), (axes[1], last, f"after iteration {last.iteration}")):
        shown = ax.imshow(np.log10(np.maximum(record.image, 1e-10)), origin="lower", extent=extent, vmin=-9, vmax=-3, cmap="inferno")
        ax.contour(hole.map.astype(float), levels=[0.5], colors="cyan", linewidths=0.6, origin="lower", extent=extent)
        ax.set(title=title, xlabel="x [λ/D]", ylabel="y [λ/D]")
        fig.colorbar(shown, ax=ax, label="log10 normalised intensity")
    for record, label in ((first, "before"), (last, f"iteration {last.iteration}")):
        curve = dh.contrast_curve(record.image, hole)
        axes[2].semilogy(curve.separation_mas(mas_per_lambda_d), curve.sigma, marker="o", label=label)
    axes[2].axhline(1e-6, color="grey", linestyle=":", label="1e-6")
    axes[2].set(title="1σ contrast in the dark hole", xlabel="separation [mas]", ylabel="azimuthal standard deviation")
    axes[2].legend()
    fig.tight_layout()
    figure = args.out / "sphere_dark_hole.png"
    fig.savefig(figure, dpi=110)
    print(f"mean normalised intensity {first.mean_normalized_intensity:.3e} before, {last.mean_normalized_intensity:.3e} "
          f"at iteration {last.iteration}; figure {figure}, the run's images and summary.json in {args.out}")


if __name__ == "__main__":
    main()
