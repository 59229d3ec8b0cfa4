"""Models: the :class:`Model` interface, linear models, and models from python-control and CasADi.

(The paper's UAM-on-a-pipe system moved to :mod:`ltvmpc.uam`; ``ltvmpc.models.UAMPipeModel`` and
``UAMParams`` still resolve, with a DeprecationWarning.)"""

from __future__ import annotations

from typing import Any

from .base import Model
from .casadi_model import CasadiModel, from_casadi
from .interop import IOSystemModel, StateSpaceModel, from_iosys, from_statespace, to_iosystem
from .linear import LinearModel

#: names that moved to :mod:`ltvmpc.uam` (resolved on access, with a DeprecationWarning)
_MOVED = {"UAMParams": "ltvmpc.uam", "UAMPipeModel": "ltvmpc.uam"}


def __getattr__(name: str) -> Any:
    if name in _MOVED:
        from ..deprecation import moved
        return moved(__name__, name, _MOVED[name])
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["CasadiModel", "IOSystemModel", "LinearModel", "Model", "StateSpaceModel", "from_casadi", "from_iosys",
           "from_statespace", "to_iosystem"]
