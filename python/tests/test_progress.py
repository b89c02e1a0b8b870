"""Progress of the long calls: what the callables are told, that a Python exception in one reaches the caller as
itself, and the tqdm bars drawn from them."""

import io

import numpy as np
import pytest

import darkhole as dh


class Stop(Exception):
    pass


def test_a_jacobian_tells_its_columns_as_they_finish_and_is_the_same(tiny):
    model, hole = tiny["model"], tiny["hole"]
    seen: list[tuple[int, int]] = []
    g = dh.jacobian(model, hole, model.flat_command(), progress=lambda done, total: seen.append((done, total)))
    columns = g.matrix.shape[1]
    # told as each batch of columns finishes: counts that rise to all of them, of the same total
    assert seen and seen[-1] == (columns, columns)
    assert all(total == columns for _, total in seen) and all(a < b for (a, _), (b, _) in zip(seen, seen[1:]))
    assert np.array_equal(g.matrix, dh.jacobian(model, hole, model.flat_command()).matrix)
    plan_seen: list[int] = []
    dh.JacobianPlan(model, hole)(model, model.flat_command(), progress=lambda done, total: plan_seen.append(done))
    assert plan_seen[-1] == columns


def test_an_exception_in_a_progress_callable_reaches_the_caller_as_itself(tiny):
    model, hole = tiny["model"], tiny["hole"]
    calls = []

    def fail(done, total):
        calls.append(done)
        raise Stop(f"stopped at {done}")

    with pytest.raises(Stop, match="stopped at"):
        dh.jacobian(model, hole, model.flat_command(), progress=fail)
    assert len(calls) == 1  # the calls after the first exception are skipped
    calibration = dh.ModelCalibration(model, max_iterations=3)
    exposures = [(model.flat_command(), dh.SimulatedInstrument(tiny["truth_model"]).image(model.flat_command()))]
    with pytest.raises(Stop):
        calibration.calibrate(exposures, progress=lambda cost: (_ for _ in ()).throw(Stop("calibration")))


def test_a_calibration_tells_its_best_cost_after_each_evaluation(tiny):
    model = tiny["model"]
    truth = dh.SimulatedInstrument(tiny["truth_model"])
    probes = tiny["probes"]
    commands = [model.flat_command()] + [sign * p for p in probes for sign in (1, -1)]
    exposures = [(c, truth.image(c)) for c in commands]
    bar = dh.progress.cost_bar(file=io.StringIO())
    report = dh.ModelCalibration(model, max_iterations=8).calibrate(exposures, progress=bar)
    bar.close()
    assert len(bar.costs) == report.evaluations
    assert all(later <= earlier for earlier, later in zip(bar.costs, bar.costs[1:]))
    assert bar.costs[0] == pytest.approx(report.initial_cost, rel=1e-15) and bar.costs[-1] == pytest.approx(report.final_cost, rel=1e-15)


@pytest.mark.skipif(not dh.progress.available(), reason="tqdm is not installed")
def test_the_bars_draw_the_jacobian_and_the_loop(tiny):
    model, hole = tiny["model"], tiny["hole"]
    out = io.StringIO()
    bar = dh.progress.bar("Jacobian", file=out)
    g = dh.jacobian(model, hole, model.flat_command(), progress=bar)
    assert "Jacobian" in out.getvalue() and "100%" in out.getvalue() and f"{g.matrix.shape[1]}/{g.matrix.shape[1]}" in out.getvalue()
    loop_out = io.StringIO()
    kept: list[dh.IterationRecord] = []
    estimator = dh.PairwiseEstimator(model, hole, tiny["probes"])
    controller = dh.Efc(tiny["jacobian"], dh.Tikhonov(alpha=1e-2), gain=0.5)
    records = dh.run_dark_hole_loop(dh.SimulatedInstrument(tiny["truth_model"]), estimator, controller, model.flat_command(), iterations=2,
                                    observer=dh.progress.loop_bar(2, file=loop_out, then=kept.append))
    assert [r.iteration for r in kept] == [r.iteration for r in records]
    assert "dark hole" in loop_out.getvalue() and "2/2" in loop_out.getvalue() and "mean" in loop_out.getvalue()
