"""ltvmpc - fast linear-time-varying MPC of constrained nonlinear systems on sparse conic QPs.

Main entry points: :class:`LTVMPC` (the controller), :class:`NMPC` (the nonlinear reference),
:class:`~ltvmpc.models.Model` (bring your own system), :class:`Plant` and :func:`simulate` (closed loops
with references), :class:`UAMPipeModel` (the paper's system), :func:`available_backends` (installed
solver names).
"""

from .controller import LTVMPC, Plan
from .nmpc import NMPC
from .plant import Plant
from .simulation import simulate
from .stages import References, StageData
from .exceptions import (ConfigurationError, LTVMPCError, ModelError, NonFiniteError, ShapeError,
                         SolverError, SolverNotFoundError)
from .models import Model, UAMParams, UAMPipeModel
from .solvers import available_backends, get_backend
from .wind import Wind, WindParams

__version__ = "0.1.0"

__all__ = ["LTVMPC", "NMPC", "Plan", "Plant", "simulate", "StageData", "References", "Model", "UAMParams", "UAMPipeModel", "Wind", "WindParams",
           "available_backends", "get_backend", "LTVMPCError", "ConfigurationError", "ShapeError",
           "NonFiniteError", "SolverNotFoundError", "ModelError", "SolverError", "__version__"]
