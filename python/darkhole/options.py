"""The loop's options as one object: ``run_dark_hole_loop(instrument, estimator, controller, command, options)`` and
``resume_dark_hole_loop(..., checkpoint_file, options)`` take a :class:`LoopOptions`, and its fields may also be
given as keywords, which override the object's (``run_dark_hole_loop(..., options, iterations=3)``).
"""

from __future__ import annotations

import dataclasses
import os
from typing import Any, Callable, List, Optional, Union

from . import _darkhole


@dataclasses.dataclass
class LoopOptions:
    """What the loop does besides estimating and correcting: how long, when to re-linearise and calibrate, how to
    back off when the dark hole rises, where the checkpoint goes, and who hears of each iteration."""

    #: iterations in all (a resumed loop counts those done before it)
    iterations: int = 10
    #: recompute the Jacobian every this many iterations (0: never), through `jacobian`
    relinearize_every: int = 0
    #: a function command -> Jacobian, needed with `relinearize_every` or a calibration
    jacobian: Optional[Callable[[Any], Any]] = None
    #: iterations in a row the mean may rise before the loop returns to its best command (0: never)
    max_rising_iterations: int = 0
    #: a rise above this factor of the best mean returns at once (0: off)
    max_rise_factor: float = 0.0
    #: the gain's factor after each return to the best command
    gain_backoff: float = 0.5
    #: a FITS path rewritten (atomically) after every iteration, for resume_dark_hole_loop
    checkpoint: Optional[Union[str, os.PathLike[str]]] = None
    #: called with each IterationRecord (a copy, to keep); darkhole.progress.loop_bar draws a bar
    observer: Optional[Callable[[Any], None]] = None
    #: a ModelCalibration fitted to the loop's latest images
    calibration: Optional[Any] = None
    #: the first calibration after this iteration, then every `calibrate_every` (0: once)
    calibrate_after: int = 1
    calibrate_every: int = 0
    #: images the calibration keeps
    calibration_exposures: int = 64
    #: after each calibration the controller's Jacobian follows the calibrated model too (else only the estimator)
    calibration_relinearizes_controller: bool = True
    #: a schedule of the Tikhonov parameter (darkhole.RelaxAndBump)
    regularization: Optional[Any] = None
    #: corrections in steps through the model's field (Efc.correct_through); needs `model_field`
    model_steps: int = 1
    #: corrections repeated on the model per image, each re-linearised; needs `model_field` and `jacobian`
    model_iterations: int = 1
    #: a function command -> the model's dark-hole field in the Jacobian's rows (darkhole.model_field(model, hole))
    model_field: Optional[Callable[[Any], Any]] = None

    def keywords(self, **overrides: Any) -> dict[str, Any]:
        """The options as the extension's keywords, `overrides` (field names) taking precedence."""
        fields = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(overrides) - fields)
        if unknown:
            raise TypeError(f"LoopOptions has no field {', '.join(unknown)} (fields: {', '.join(sorted(fields))})")
        return {**{name: getattr(self, name) for name in fields}, **overrides}


def run_dark_hole_loop(instrument: Any, estimator: Any, controller: Any, command: Any, options: Optional[LoopOptions] = None,
                       **keywords: Any) -> List[_darkhole.IterationRecord]:
    """Runs PW + EFC from `command`; returns the records of iterations 0 … iterations (the extension's
    run_dark_hole_loop, whose docstring says what each option does)."""
    return _darkhole.run_dark_hole_loop(instrument, estimator, controller, command, **(options or LoopOptions()).keywords(**keywords))


def resume_dark_hole_loop(instrument: Any, estimator: Any, controller: Any, checkpoint_file: Union[str, os.PathLike[str]],
                          options: Optional[LoopOptions] = None, **keywords: Any) -> List[_darkhole.IterationRecord]:
    """Continues a loop from the checkpoint file a run wrote, up to `options.iterations` in all."""
    return _darkhole.resume_dark_hole_loop(instrument, estimator, controller, checkpoint_file,
                                           **(options or LoopOptions()).keywords(**keywords))


# The extension's description of each option, without its signature line (the wrapper has its own signature).
run_dark_hole_loop.__doc__ = (run_dark_hole_loop.__doc__ or "") + "\n\n" + (_darkhole.run_dark_hole_loop.__doc__ or "").partition("\n")[2].strip("\n")
