"""Models: the :class:`Model` interface, linear models, models from python-control and CasADi, and the paper's
UAM-on-a-pipe system."""

from .base import Model
from .casadi_model import CasadiModel, from_casadi
from .interop import IOSystemModel, StateSpaceModel, from_iosys, from_statespace, to_iosystem
from .linear import LinearModel
from .uam_pipe import UAMParams, UAMPipeModel

__all__ = ["CasadiModel", "IOSystemModel", "LinearModel", "Model", "StateSpaceModel", "UAMParams", "UAMPipeModel",
           "from_casadi", "from_iosys", "from_statespace", "to_iosystem"]
