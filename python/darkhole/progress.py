"""Progress of darkhole's long calls, drawn with tqdm (``tqdm.auto``: a text bar in a terminal, a widget in a notebook)
when it is installed, and nothing when it is not.

    g = dh.jacobian(model, hole, command, progress=dh.progress.bar("Jacobian"))
    report = calibration.calibrate(exposures, progress=dh.progress.cost_bar("calibration"))
    records = dh.run_dark_hole_loop(..., iterations=10, observer=dh.progress.loop_bar(10))

Each function returns the callable the C++ call takes; the bar closes when its count is complete (a Jacobian's
columns, a loop's iterations) or, for a calibration, when ``close()`` is called on the callable.
"""

from __future__ import annotations

from typing import Any, Callable, Optional

try:
    from tqdm.auto import tqdm as _tqdm
except ImportError:  # tqdm is optional: without it the callables do nothing
    _tqdm = None


def available() -> bool:
    """Whether tqdm is installed (the bars are drawn)."""
    return _tqdm is not None


class _Bar:
    def __init__(self, description: str, total: Optional[int], unit: str, **tqdm_options: Any) -> None:
        self._bar = _tqdm(desc=description, total=total, unit=unit, **tqdm_options) if _tqdm is not None else None
        self.count = 0

    def advance_to(self, count: int, postfix: Optional[str] = None) -> None:
        if self._bar is not None:
            self._bar.update(count - self.count)
            if postfix is not None:
                self._bar.set_postfix_str(postfix, refresh=False)
        self.count = count

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


class JacobianBar:
    """``progress=`` for ``jacobian`` and ``JacobianPlan``: told (columns done, columns)."""

    def __init__(self, description: str = "Jacobian", **tqdm_options: Any) -> None:
        self._description, self._options = description, tqdm_options
        self._bar: Optional[_Bar] = None

    def __call__(self, done: int, total: int) -> None:
        if self._bar is None:
            self._bar = _Bar(self._description, total, "column", **self._options)
        self._bar.advance_to(done)
        if done == total:
            self._bar.close()


class CostBar:
    """``progress=`` for ``ModelCalibration.calibrate``: told the best cost after each evaluation of the cost."""

    def __init__(self, description: str = "calibration", **tqdm_options: Any) -> None:
        self._bar = _Bar(description, None, "evaluation", **tqdm_options)
        self.costs: list[float] = []

    def __call__(self, best_cost: float) -> None:
        self.costs.append(best_cost)
        self._bar.advance_to(len(self.costs), f"cost {best_cost:.4g}")

    def close(self) -> None:
        self._bar.close()


class LoopBar:
    """``observer=`` for ``run_dark_hole_loop``: told each iteration's record (iteration 0 is the starting image)."""

    def __init__(self, iterations: int, description: str = "dark hole", then: Optional[Callable[[Any], None]] = None,
                 **tqdm_options: Any) -> None:
        self._bar = _Bar(description, iterations, "iteration", **tqdm_options)
        self._iterations, self._then = iterations, then

    def __call__(self, record: Any) -> None:
        self._bar.advance_to(record.iteration, f"mean {record.mean_normalized_intensity:.3g}")
        if record.iteration >= self._iterations:
            self._bar.close()
        if self._then is not None:
            self._then(record)


def bar(description: str = "Jacobian", **tqdm_options: Any) -> JacobianBar:
    """A bar of a Jacobian's columns."""
    return JacobianBar(description, **tqdm_options)


def cost_bar(description: str = "calibration", **tqdm_options: Any) -> CostBar:
    """A count of a calibration's evaluations, with the best cost so far."""
    return CostBar(description, **tqdm_options)


def loop_bar(iterations: int, description: str = "dark hole", then: Optional[Callable[[Any], None]] = None,
             **tqdm_options: Any) -> LoopBar:
    """A bar of a loop's iterations, with the mean normalised intensity; `then` is called with each record too."""
    return LoopBar(iterations, description, then, **tqdm_options)
