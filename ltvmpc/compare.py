"""Deprecated: moved to :mod:`ltvmpc.uam.compare` (the paper's UAM case is its own package, :mod:`ltvmpc.uam`).

Importing this module warns (:class:`DeprecationWarning`) and re-exports the names from their new place.
"""

import warnings

warnings.warn("ltvmpc.compare moved to ltvmpc.uam.compare; import from ltvmpc.uam.compare (the old path "
              "will be removed)",
              DeprecationWarning, stacklevel=2)

from .uam.compare import compare, save_comparison  # noqa: E402

__all__ = ["compare", "save_comparison"]
