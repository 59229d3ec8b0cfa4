"""Deprecated: moved to :mod:`ltvmpc.uam.wind` (the paper's UAM case is its own package, :mod:`ltvmpc.uam`).

Importing this module warns (:class:`DeprecationWarning`) and re-exports the names from their new place.
"""

import warnings

warnings.warn("ltvmpc.wind moved to ltvmpc.uam.wind; import from ltvmpc.uam.wind (the old path "
              "will be removed)",
              DeprecationWarning, stacklevel=2)

from .uam.wind import Wind, WindParams  # noqa: E402

__all__ = ["Wind", "WindParams"]
