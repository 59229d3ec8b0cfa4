"""Deprecated: moved to :mod:`ltvmpc.uam.model` (the paper's UAM case is its own package, :mod:`ltvmpc.uam`).

Importing this module warns (:class:`DeprecationWarning`) and re-exports the names from their new place.
"""

import warnings

warnings.warn("ltvmpc.models.uam_pipe moved to ltvmpc.uam.model; import from ltvmpc.uam.model (the old path "
              "will be removed)", DeprecationWarning, stacklevel=2)

from ..uam.model import NORMAL_FORCE_MODELS, UAMParams, UAMPipeModel  # noqa: E402

__all__ = ["NORMAL_FORCE_MODELS", "UAMParams", "UAMPipeModel"]
