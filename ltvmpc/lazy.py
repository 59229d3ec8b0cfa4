"""Names of a package loaded on first access (PEP 562 module ``__getattr__``), so that importing the package
stays cheap: the packages ``ltvmpc``, :mod:`ltvmpc.export` and :mod:`ltvmpc.uam` map each such name to the
submodule that defines it. Standard library only (it is imported by ``import ltvmpc``)."""

from __future__ import annotations

import importlib
from typing import Any, Mapping, MutableMapping


def lazy_attribute(namespace: MutableMapping[str, Any], package: str, modules: Mapping[str, str], name: str) -> Any:
    """``name`` of the package ``package`` (whose module globals are ``namespace``), imported from its submodule
    ``modules[name]`` and stored in ``namespace``, so that later accesses do not come here again. Raises the
    ``AttributeError`` a module raises for a name it has not."""
    module = modules.get(name)
    if module is None:
        raise AttributeError(f"module {package!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", package), name)
    namespace[name] = value
    return value
