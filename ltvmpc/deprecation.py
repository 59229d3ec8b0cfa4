"""Names that moved: resolved at their old place through a module ``__getattr__`` (PEP 562), with a
:class:`DeprecationWarning` naming the new import path.

The new module is imported only when a moved name is asked for, so importing the old module loads nothing
of the new one (the generic core stays free of the UAM case, :mod:`ltvmpc.uam`).
"""

from __future__ import annotations

import importlib
import warnings
from typing import Any


def moved(old_module: str, name: str, new_module: str) -> Any:
    """``new_module.name``, after a :class:`DeprecationWarning` saying that ``old_module.name`` moved there.

    Called from the old module's ``__getattr__``; the warning points at the line that asked for the name."""
    warnings.warn(f"{old_module}.{name} moved to {new_module}.{name}; import it with "
                  f"`from {new_module} import {name}` (the old path will be removed)",
                  DeprecationWarning, stacklevel=3)
    return getattr(importlib.import_module(new_module), name)
