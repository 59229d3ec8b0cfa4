"""Solver backends, selected by name.

Names:

* ``clarabel``, ``osqp``, ``piqp``, ``proxsuite`` - persistent native backends: set up once per QP
  structure, then updated in place every step (Clarabel with exact second-order cones);
* ``daqp`` - native dense active-set backend with its workspace kept between
  steps, for the condensed formulation;
* ``riccati`` - ltvmpc's own Riccati-structured interior-point solver for the sparse formulation (C source
  compiled on first use; needs a C compiler), linear in the horizon;
* ``qpsolvers:<solver>`` - every solver qpsolvers finds installed (``qpsolvers.available_solvers``),
  called afresh each step through ``qpsolvers.solve_problem``, cones as inscribed polygons;
* plain aliases ``daqp``, ``quadprog``, ``scs``, ... - the qpsolvers path of solvers without a native backend.

:func:`get_backend` raises :class:`~ltvmpc.exceptions.SolverNotFoundError` listing the installed names.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import qpsolvers

from ..exceptions import ConfigurationError, SolverNotFoundError
from .base import Backend, QPSolution
from .clarabel_backend import ClarabelConicBackend
from .daqp_backend import DAQPBackend
from .osqp_backend import OSQPBackend
from .piqp_backend import PIQPBackend
from .proxsuite_backend import ProxSuiteBackend
from .qpsolvers_backend import QpsolversBackend
from .riccati import RiccatiBackend

#: Native persistent backends by name (each imports its solver; all are dependencies of ltvmpc).
NATIVE = {"clarabel": ClarabelConicBackend, "osqp": OSQPBackend, "piqp": PIQPBackend, "proxsuite": ProxSuiteBackend,
          "daqp": DAQPBackend, "riccati": RiccatiBackend}


@dataclass(frozen=True)
class BackendInfo:
    """What ``ltvmpc solvers`` prints about one backend name."""

    name: str
    path: str
    native_cones: bool
    warm_start: bool
    persistent: bool
    description: str


def _registry() -> dict[str, tuple[Callable[..., Backend], str | None]]:
    """name -> (factory, alias target or None). Only installed solvers are listed."""
    reg: dict[str, tuple[Callable[..., Backend], str | None]] = {}
    for name, cls in NATIVE.items():
        reg[name] = (cls, None)
    for s in qpsolvers.available_solvers:
        reg[f"qpsolvers:{s}"] = ((lambda s=s: (lambda **kw: QpsolversBackend(s, **kw)))(), None)
    aliases = {s: f"qpsolvers:{s}" for s in qpsolvers.available_solvers if s not in reg and s != "proxqp"}
    for alias, target in aliases.items():
        reg[alias] = (reg[target][0], target)
    return reg


def available_backends() -> list[str]:
    """Sorted names accepted by :func:`get_backend` on this machine."""
    return sorted(_registry())


def get_backend(name: str, **options) -> Backend:
    """Instantiate the backend called ``name`` with ``options`` (``polygon_facets`` and solver settings)."""
    reg = _registry()
    if name not in reg:
        raise SolverNotFoundError(
            f"unknown solver {name!r}; installed solvers are: {', '.join(sorted(reg))}")
    return reg[name][0](**options)


def backend_infos() -> list[BackendInfo]:
    """One :class:`BackendInfo` per name (aliases included, described by their target)."""
    out = []
    for name, (factory, target) in sorted(_registry().items()):
        try:
            b = factory()
            note = ""
        except ConfigurationError as exc:  # e.g. riccati without a C compiler: listed, with the reason
            b, note = NATIVE[name], f" [unavailable here: {exc}]"
        desc = b.description + (f" (alias of {target})" if target else "") + note
        out.append(BackendInfo(name, b.path, b.native_cones, b.warm_start, b.persistent, desc))
    return out


__all__ = ["Backend", "BackendInfo", "QPSolution", "available_backends", "backend_infos", "get_backend"]
