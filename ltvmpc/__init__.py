"""ltvmpc - fast linear-time-varying MPC of constrained nonlinear systems on sparse conic QPs.

Main entry points: :class:`LTVMPC` (the controller), :class:`NMPC` (the nonlinear reference),
:class:`Model` (bring your own system), :class:`Plant` and :func:`simulate` (closed loops with references),
:func:`available_backends` (installed solver names). The paper's case (the UAM on a pipe, its wind, scenarios,
campaign and figure) is the subpackage :mod:`ltvmpc.uam`, which the core never imports.

The names are loaded on first access (PEP 562 module ``__getattr__``), so ``import ltvmpc`` stays cheap:
NumPy, SciPy, the solver packages, CasADi, python-control and matplotlib are imported only by the parts
that use them.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from .exceptions import (ConditioningWarning, ConfigurationError, LTVMPCError, ModelError, ModelFaultWarning,
                         NonFiniteError, ShapeError, SolverError, SolverNotFoundError)

__version__ = "0.1.0"

#: public name -> submodule that defines it
_LAZY = {
    "LTVMPC": "controller", "Plan": "controller", "NMPC": "nmpc", "Plant": "plant", "simulate": "simulation",
    "SimulationResult": "result", "References": "stages", "StageData": "stages", "Model": "models",
    "LinearModel": "models", "CasadiModel": "models", "to_iosystem": "models",
    "available_backends": "solvers", "get_backend": "solvers", "ExportedController": "export",
}
#: names that moved to :mod:`ltvmpc.uam`: still resolved here, with a DeprecationWarning naming the new path
_MOVED = {"UAMParams": "ltvmpc.uam", "UAMPipeModel": "ltvmpc.uam", "Wind": "ltvmpc.uam", "WindParams": "ltvmpc.uam"}

if TYPE_CHECKING:  # the same names, for type checkers and IDEs
    from .controller import LTVMPC, Plan
    from .export import ExportedController
    from .models import CasadiModel, LinearModel, Model, to_iosystem
    from .nmpc import NMPC
    from .plant import Plant
    from .result import SimulationResult
    from .simulation import simulate
    from .solvers import available_backends, get_backend
    from .stages import References, StageData


def __getattr__(name: str) -> Any:
    if name in _MOVED:  # (not cached: every old-path access warns)
        from .deprecation import moved
        return moved(__name__, name, _MOVED[name])
    from .lazy import lazy_attribute
    return lazy_attribute(globals(), __name__, _LAZY, name)  # (stored: later accesses skip this function)


def __dir__() -> list[str]:
    return sorted(__all__)


__all__ = ["LTVMPC", "NMPC", "Plan", "Plant", "simulate", "SimulationResult", "StageData", "References", "Model",
           "LinearModel", "CasadiModel", "to_iosystem", "ExportedController",
           "available_backends", "get_backend", "LTVMPCError",
           "ConfigurationError", "ConditioningWarning", "ShapeError", "NonFiniteError", "SolverNotFoundError", "ModelError",
           "SolverError", "ModelFaultWarning", "__version__"]
