"""Shared benches: the SPHERE bench at 128 pupil pixels, and a tiny Lyot bench (64 pixels, a 13 × 13 DM) for the
tests that need a loop or a controller but not SPHERE's numbers (a 1371-actuator decomposition costs seconds under
the sanitizers; 121 actuators cost nothing)."""

import numpy as np
import pytest

import darkhole as dh


@pytest.fixture(scope="session")
def small():
    """A 128-pixel SPHERE bench, its APLC model, the true model with the paper's aberrations, the half dark hole."""
    bench = dh.sphere.bench(pupil_pixels=128)
    model = bench.aplc_model()
    truth_model = model.with_aberrations(dh.sphere.paper_aberrations(bench))
    hole = dh.half_dark_hole(bench.detector)
    probes = dh.probes_below_obstruction(model.dm(), 0.20, 400e-9)
    g = dh.jacobian(model, hole, model.flat_command())
    return {"bench": bench, "model": model, "truth_model": truth_model, "hole": hole, "probes": probes, "jacobian": g}


@pytest.fixture(scope="session")
def tiny():
    """A Lyot bench of 64 pupil pixels with a 13 × 13 DM, a half dark hole of 3 × 8 λ/D (inside the DM's reach of 6 λ/D), smooth aberrations
    (0.05 rad and 2 % rms in a few sinusoids) known to the model, so the loop digs fast."""
    grid = dh.PupilGrid(64, 8.0)
    detector = dh.FocalGrid(3.5, 48)
    pupil = dh.circular_aperture(grid)
    stop = dh.lyot_stop(grid, 0.96, 0.20, 0.0)
    model = dh.OpticalModel(grid, detector, pupil, stop, 2.15, dh.DmGeometry(actuators_across=13, pitch=1.0 / 12.0))
    x, y = grid.x(), grid.y()
    phase = 0.05 * np.sqrt(2) * (np.sin(2 * np.pi * (3 * x + 1 * y) + 0.3) + np.cos(2 * np.pi * (-2 * x + 4 * y)))
    log_amplitude = 0.02 * np.sqrt(2) * np.cos(2 * np.pi * (4 * x - 3 * y) + 1.1)
    truth_model = model.with_aberrations(dh.Aberrations(log_amplitude * pupil, phase * pupil))
    hole = dh.half_dark_hole(detector, inner_edge=2.85, depth=3.0, width=8.0)
    probes = dh.probes_below_obstruction(model.dm(), 0.20, 20e-9)
    return {"model": model, "truth_model": truth_model, "hole": hole, "probes": probes,
            "jacobian": dh.jacobian(truth_model, hole, model.flat_command()), "detector": detector}
