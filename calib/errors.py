"""The project's errors: the one module that defines them (``calib`` and ``omnisfm`` both use it).

``InputError`` is bad user input (a file, an option, a value): its message is one line naming
the problem, and the command line maps it to exit status 2. Anything else that escapes a command
is a bug in the project (exit status 1).
"""

from __future__ import annotations

__all__ = ["InputError", "DegenerateTargetError"]


class InputError(ValueError):
    """Bad user input; the message is one line that names the problem."""


class DegenerateTargetError(InputError):
    """The target points do not determine the calibration: for the lifted DLT (Puig et al. 2011,
    Sect. 4.1) they lie on one quadric (one or two planes, a sphere...)."""
