"""Models: the :class:`Model` interface and the paper's UAM-on-a-pipe system."""

from .base import Model
from .linear import LinearModel
from .uam_pipe import UAMParams, UAMPipeModel

__all__ = ["LinearModel", "Model", "UAMParams", "UAMPipeModel"]
