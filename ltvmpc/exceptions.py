"""Exception hierarchy of ltvmpc.

Every error the library raises on purpose derives from :class:`LTVMPCError`, so a caller can catch the
whole family with one ``except``. Errors about bad arguments also derive from :class:`ValueError`, so code
written against NumPy/SciPy conventions keeps working.
"""

from __future__ import annotations


class LTVMPCError(Exception):
    """Base class of every exception raised by ltvmpc."""


class ConfigurationError(LTVMPCError, ValueError):
    """A parameter, weight or option has an invalid value (the message names it and the valid range)."""


class ShapeError(ConfigurationError):
    """An array has the wrong shape (the message names the expected shape)."""


class NonFiniteError(ConfigurationError):
    """An array holds NaN or infinity where finite numbers are required."""


class SolverNotFoundError(ConfigurationError):
    """The requested solver backend is unknown or not installed (the message lists the installed ones)."""


class ModelError(LTVMPCError):
    """A user model returned something inconsistent (for example a Jacobian of the wrong shape)."""


class ConditioningWarning(UserWarning):
    """A controller's problem data are badly conditioned (the message names the quantity, its condition number
    and the likely cause); solvers may then report failures on feasible QPs."""


class ModelFaultWarning(UserWarning):
    """A controller's step caught an exception (or a wrong shape) from the user's model and applied its safe
    fallback input instead of crashing the loop; the exception is in ``plan.status`` (shown once per controller
    until ``reset()``; ``on_model_error="raise"`` raises it instead)."""


class SolverError(LTVMPCError):
    """A backend failed in a way that could not be reported as a failed solve status."""
