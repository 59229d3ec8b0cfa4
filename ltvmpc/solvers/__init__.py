"""Solver backends, selected by name.

Names:

* ``clarabel``, ``osqp``, ``piqp``, ``proxsuite`` - persistent native backends: set up once per QP
  structure, then updated in place every step (Clarabel with exact second-order cones);
* ``daqp`` - native dense active-set backend with its workspace kept between
  steps, for the condensed formulation;
* ``riccati`` - ltvmpc's own Riccati-structured interior-point solver for the sparse formulation (C source
  compiled when the controller is built; needs a C compiler), linear in the horizon;
* ``qpsolvers:<solver>`` - every solver qpsolvers finds installed (``qpsolvers.available_solvers``),
  called afresh each step through ``qpsolvers.solve_problem``, cones as inscribed polygons;
* plain aliases ``daqp``, ``quadprog``, ``scs``, ... - the qpsolvers path of solvers without a native backend.

:func:`get_backend` raises :class:`~ltvmpc.exceptions.SolverNotFoundError` listing the installed names.
"""

from __future__ import annotations

from dataclasses import dataclass
import importlib
from typing import Any, Callable

from ..exceptions import ConfigurationError, SolverNotFoundError
from .base import Backend, QPSolution

#: Native persistent backends by name -> (module, class). A backend's module imports its solver package, so it
#: is imported only when that backend is first asked for (``import ltvmpc`` loads no solver package).
NATIVE_PATHS = {"clarabel": ("clarabel_backend", "ClarabelConicBackend"), "osqp": ("osqp_backend", "OSQPBackend"),
                "piqp": ("piqp_backend", "PIQPBackend"), "proxsuite": ("proxsuite_backend", "ProxSuiteBackend"),
                "daqp": ("daqp_backend", "DAQPBackend"), "riccati": ("riccati", "RiccatiBackend")}

#: qpsolvers solver names that the project's ``solvers`` extra installs; named in the error for a missing one.
EXTRA_SOLVERS = {"quadprog": "quadprog", "scs": "scs", "highs": "highspy"}


def native_class(name: str) -> type[Backend]:
    """The backend class of native backend ``name`` (imports its module, and so its solver, on first use)."""
    module, cls = NATIVE_PATHS[name]
    return getattr(importlib.import_module(f"{__name__}.{module}"), cls)


def _qpsolvers_names() -> list[str]:
    import qpsolvers  # imports scipy.sparse.linalg and probes every solver package: only when asked

    return list(qpsolvers.available_solvers)


def _qpsolvers_factory(solver: str) -> Callable[..., Backend]:
    def make(**kw: Any) -> Backend:
        from .qpsolvers_backend import QpsolversBackend

        return QpsolversBackend(solver, **kw)
    return make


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
    for name in NATIVE_PATHS:
        reg[name] = ((lambda name=name: (lambda **kw: native_class(name)(**kw)))(), None)
    installed = _qpsolvers_names()
    for s in installed:
        reg[f"qpsolvers:{s}"] = (_qpsolvers_factory(s), None)
    aliases = {s: f"qpsolvers:{s}" for s in installed if s not in reg and s != "proxqp"}
    for alias, target in aliases.items():
        reg[alias] = (reg[target][0], target)
    return reg


def available_backends() -> list[str]:
    """Sorted names accepted by :func:`get_backend` on this machine."""
    return sorted(_registry())


def get_backend(name: str, **options: Any) -> Backend:
    """Instantiate the backend called ``name`` with ``options`` (``polygon_facets`` and solver settings).

    Raises :class:`~ltvmpc.SolverNotFoundError` naming the installed solvers, and for a solver of the
    ``solvers`` extra that is not installed, the command that installs it.
    """
    reg = _registry()
    if name not in reg:
        bare = name.removeprefix("qpsolvers:")
        hint = ""
        if bare in EXTRA_SOLVERS:
            hint = (f"; {bare!r} is not installed: pip install \"ltvmpc[solvers]\" (or pip install "
                    f"{EXTRA_SOLVERS[bare]}) installs it")
        raise SolverNotFoundError(
            f"unknown solver {name!r}{hint}; installed solvers are: {', '.join(sorted(reg))}")
    return reg[name][0](**options)


def backend_infos() -> list[BackendInfo]:
    """One :class:`BackendInfo` per name (aliases included, described by their target)."""
    out = []
    for name, (factory, target) in sorted(_registry().items()):
        b: Backend | type[Backend]
        try:
            b = factory()
            note = ""
        except ConfigurationError as exc:  # e.g. riccati without a C compiler: listed, with the reason
            b, note = native_class(name), f" [unavailable here: {exc}]"
        desc = b.description + (f" (alias of {target})" if target else "") + note
        out.append(BackendInfo(name, b.path, b.native_cones, b.warm_start, b.persistent, desc))
    return out


__all__ = ["Backend", "BackendInfo", "QPSolution", "available_backends", "backend_infos", "get_backend"]
