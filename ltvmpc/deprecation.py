"""Names that moved: resolved at their old place through a module ``__getattr__`` (PEP 562), with a
:class:`DeprecationWarning` naming the new import path.

The new module is imported only when a moved name is asked for, so importing the old module loads nothing
of the new one (the generic core stays free of the UAM case, :mod:`ltvmpc.uam`).
"""

from __future__ import annotations

import importlib
import inspect
import warnings
from typing import Any


def moved(old_module: str, name: str, new_module: str) -> Any:
    """``new_module.name``, after a :class:`DeprecationWarning` saying that ``old_module.name`` moved there.

    Called from the old module's ``__getattr__``; the warning points at the line that asked for the name. A
    ``from package import name`` asks twice: the import system first probes the name (``hasattr`` in
    ``importlib._bootstrap._handle_fromlist``), then the statement reads it; only the read warns, so the line
    warns once."""
    here = inspect.currentframe()  # (here; its f_back the old module's __getattr__, whose f_back asked)
    caller = here.f_back.f_back if here is not None and here.f_back is not None else None
    if caller is not None and caller.f_code.co_name == "_handle_fromlist" and caller.f_globals.get("__name__") == "importlib._bootstrap":
        return getattr(importlib.import_module(new_module), name)
    warnings.warn(f"{old_module}.{name} moved to {new_module}.{name}; import it with "
                  f"`from {new_module} import {name}` (the old path will be removed)",
                  DeprecationWarning, stacklevel=3)
    return getattr(importlib.import_module(new_module), name)
