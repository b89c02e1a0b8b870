"""darkhole: pair-wise probing and electric field conjugation for coronagraph dark holes.

The estimator, the controller and the loop are the C++ library's (header-only, templated), compiled into
``darkhole._darkhole``. Arrays cross the boundary as numpy arrays: images and fields are 2-D ``float64`` /
``complex128`` arrays with row = y and column = x, commands 1-D ``float64`` arrays of heights in metres.
Inputs are copied (and checked: a wrong dtype, shape or a NaN raises :class:`darkhole.Error`, a
``ValueError``); results are new arrays, except the attributes of records, Jacobians and estimates, which
are read-only views into the object that holds them.

Any object with ``image(command)`` and ``focal_grid`` (a property or a method) is an instrument: :func:`run_dark_hole_loop` calls it
from the C++ loop, so a laboratory's own camera and DM code drives the loop unchanged.

A whole experiment (a band, two DMs, phase masks, centring, a bench behind files) is a configuration file of the
``darkhole`` program: ``spec = ExperimentSpec.from_toml("examples/configs/sphere_deep.toml", set={"control.iterations":
5})``, then ``run_experiment(spec, out="out/deep")`` runs it as ``darkhole run`` does and returns its records.
"""

from ._darkhole import *  # noqa: F401,F403
from ._darkhole import Error, __version__, sphere  # noqa: F401
from . import progress  # noqa: F401
from .options import LoopOptions, resume_dark_hole_loop, run_dark_hole_loop  # noqa: F401  (the loop takes options objects)

__all__ = [name for name in dir() if not name.startswith("_")]
