"""An experiment of the `darkhole` program written in Python from the library's parts: the model, the simulated
bench (one camera, or one per sub-band), pair-wise probing (per sub-band over a band), the Jacobian (stacked over the
band), EFC with its pixel weights, the regularisation's schedule, corrections through the model's field, and the
model calibration with its coarse search, all taken from a configuration file and driven by `run_dark_hole_loop`.
Its records equal those of `darkhole run` on the same file (tested to 1e-12; on this machine they agree to the last
bit).

    PYTHONPATH=build/python python3 examples/python/experiment_from_parts.py examples/configs/sphere_band_10_calibrated.toml \
        --set optics.pupil_pixels=64 --set control.iterations=4

Both policies are parts here: the Lyot/APLC model (an opaque focal-plane mask) and the phase-mask model (a vortex or
four quadrants, `ExperimentSpec.model` gives the one the file names). The model calibration and the band are bound for the
Lyot/APLC policy; a calibrated or broadband phase-mask experiment runs through `darkhole.run_experiment`.
"""

from __future__ import annotations

import argparse
import json
from typing import Any, List

import darkhole as dh


def run_from_parts(spec: dh.ExperimentSpec) -> List[dh.IterationRecord]:
    """The loop `darkhole run` runs for `spec` (simulated, in process), assembled here from the bound parts."""
    if spec.control["method"] != "efc" or spec.control["estimator"] != "pairwise":
        raise ValueError("this example assembles pair-wise probing and EFC with a Jacobian ([control] method = \"efc\")")
    # an OpticalModel or a PhaseMaskModel: the estimator, the Jacobian and the loop take both; the band and the
    # calibration the first
    model: Any = spec.model()
    hole = spec.dark_hole
    if isinstance(model, dh.PhaseMaskModel) and (spec.calibration["enabled"] or spec.band.sub_band_count > 1):
        raise ValueError("this example calibrates and spans a band with the Lyot/APLC model; run such a phase-mask experiment with "
                         "darkhole.run_experiment")
    control, schedule = spec.control, spec.calibration
    flat = model.flat_command()
    over_band = spec.band.sub_band_count > 1
    calibration = None
    if over_band:
        if spec.control["estimator_mode"] != "per_subband":
            raise ValueError("this example assembles a camera per sub-band ([estimator] mode = \"per_subband\")")
        believed = dh.PolychromaticModel(model, spec.band)
        bench: Any = dh.BroadbandInstrument(believed.with_aberrations(spec.truth_aberrations), "per_sub_band", spec.noise)
        estimator: Any = dh.BandPairwiseEstimator(believed, hole, spec.probes, spec.pairwise_options)
        jacobian = dh.band_jacobian(believed, hole, flat)
        if schedule["enabled"]:
            calibration = dh.ModelCalibration(believed, spec.calibration_basis(model), spec.calibration_options, schedule["sub_band_model"])
            coarse = spec.coarse_model(model)
            if coarse is not None:
                calibration.search_first_on(dh.PolychromaticModel(coarse, spec.band), schedule["sub_band_model"],
                                            single_precision=schedule["search_precision"] == "single")
        linearized: Any = calibration.band_model if calibration else believed
    else:
        bench = dh.SimulatedInstrument(model.with_aberrations(spec.truth_aberrations), spec.noise)
        estimator = dh.PairwiseEstimator(model, hole, spec.probes, spec.pairwise_options)
        jacobian = dh.jacobian(model, hole, flat)
        if schedule["enabled"]:
            calibration = dh.ModelCalibration(model, spec.calibration_basis(model), options=spec.calibration_options)
            coarse = spec.coarse_model(model)
            if coarse is not None:
                calibration.search_first_on(coarse, single_precision=schedule["search_precision"] == "single")
        linearized = calibration.model if calibration else model
    options = spec.efc_options
    if spec.spatial_weights:
        options.pixel_weights = (dh.band_radial_weights(believed, hole, spec.spatial_weights) if over_band
                                 else dh.radial_weights(hole, spec.spatial_weights))
    controller = dh.Efc(jacobian, spec.regularization, options)
    controller.use_pixels(estimator.usable)
    loop = dh.LoopOptions(iterations=control["iterations"], relinearize_every=control["relinearize_every"],
                          max_rising_iterations=control["max_rising"], max_rise_factor=control["max_rise_factor"],
                          jacobian=dh.relinearization(linearized, hole), model_field=dh.model_field(linearized, hole),
                          model_steps=control["model_steps"], model_iterations=control["model_iterations"])
    if control["relax_and_bump"]:
        loop.regularization = dh.RelaxAndBump(alpha0=spec.regularization.alpha)
    if calibration is not None:
        loop.calibration = calibration
        loop.calibrate_after, loop.calibrate_every = schedule["after"], schedule["every"]
        loop.calibration_exposures = schedule["exposures"]
        loop.calibration_relinearizes_controller = schedule["relinearize_controller"]
    return dh.run_dark_hole_loop(bench, estimator, controller, flat, loop)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("config", help="a configuration of the darkhole program (examples/configs/)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="overrides, as the program's --set")
    args = parser.parse_args()
    overrides = {}
    for item in args.set:
        key, _, value = item.partition("=")
        overrides[key] = json.loads(value) if value[:1] in "0123456789-[{tf" else value
    spec = dh.ExperimentSpec.from_toml(args.config, set=overrides)
    for record in run_from_parts(spec):
        print(f"iteration {record.iteration:2d}  mean normalised intensity {record.mean_normalized_intensity:.3e}"
              f"{'  [model calibrated]' if record.calibrated else ''}{'  [reverted]' if record.reverted else ''}")


if __name__ == "__main__":
    main()
