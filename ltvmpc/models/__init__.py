"""Models: the :class:`Model` interface and the paper's UAM-on-a-pipe system."""

from .base import Model
from .uam_pipe import UAMParams, UAMPipeModel

__all__ = ["Model", "UAMParams", "UAMPipeModel"]
