# The package re-exports the extension's names (python/darkhole/__init__.py); their stubs are in _darkhole.pyi.
from ._darkhole import *
from ._darkhole import Error as Error, __version__ as __version__, sphere as sphere
from . import progress as progress
from .options import LoopOptions as LoopOptions, resume_dark_hole_loop as resume_dark_hole_loop, run_dark_hole_loop as run_dark_hole_loop
