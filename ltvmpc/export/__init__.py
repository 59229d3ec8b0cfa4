"""Deploy a controller as C: :func:`export_c` writes an LTV-MPC controller (``solver="riccati"``) as a
self-contained C99 folder (no Python, no CasADi at run time), and :class:`ExportedController` builds such a
folder with the system C compiler and runs it behind the controller protocol, to hold it against the Python
controller. See ``docs/deploy.md``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from ..lazy import lazy_attribute

if TYPE_CHECKING:  # the same names, for type checkers
    from .loaded import ExportedController
    from .tables import export_unavailable
    from .writer import export_c

_LAZY = {"export_c": "writer", "ExportedController": "loaded", "export_unavailable": "tables"}

__all__ = ["export_c", "ExportedController", "export_unavailable"]


def __getattr__(name: str) -> Any:
    return lazy_attribute(globals(), __name__, _LAZY, name)
