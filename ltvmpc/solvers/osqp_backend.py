"""Persistent native OSQP backend: ``setup`` once, then ``update(q, l, u, Ax)`` and warm start each step.

OSQP's form ``l <= A z <= u``: ``A = [A_eq; G; polygon; I_finite]``. The cones become the inscribed polygon.
A solve that does not converge is retried with the settings in
:data:`ltvmpc.solvers.qpsolvers_backend.RETRY_SETTINGS` on a fresh solver (rare; recorded in
``info["retries"]``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import osqp
import scipy.sparse as sp

from ..qp import ConicQP
from .base import QPSolution, with_time_limit
from .options import check_names, check_setup
from .persistent import PersistentBackend, StackedMatrix, sorted_csc, box_rows, deferred_lu_residuals
from .qpsolvers_backend import DEFAULT_SETTINGS, RETRY_SETTINGS


#: Names ``OSQP.update_settings`` takes besides the fields of its ``OSQPSettings``: two it translates into
#: fields, and two old names it still accepts (with a DeprecationWarning).
_EXTRA_NAMES = ("solver_type", "cg_preconditioner", "polish", "warm_start")


def known_settings() -> list[str]:
    """The setting names OSQP takes: the fields of the installed OSQP's ``OSQPSettings`` (as
    ``OSQP.update_settings`` reads them) and :data:`_EXTRA_NAMES`."""
    fields = [k for k in osqp.OSQP().ext.OSQPSettings.__dict__ if not k.startswith("_")]
    return sorted({*fields, *_EXTRA_NAMES})


def check_settings(settings: dict) -> None:
    """Refuse, with a :class:`~ltvmpc.ConfigurationError`, a name OSQP does not know (with a did-you-mean
    suggestion) and a value that its settings' setters or ``setup``'s validation rejects (on a one-variable
    QP)."""
    if not settings:  # (the backend's own defaults are the solver's names and values)
        return
    check_names("osqp", settings, known_settings())
    one = sp.csc_matrix(np.ones((1, 1)))

    def trial(opts: Any) -> str | None:
        solver = osqp.OSQP()
        try:
            solver.setup(one, np.zeros(1), one, -np.ones(1), np.ones(1), **{**opts, "verbose": False})
        except osqp.OSQPException as exc:  # (its argument is OSQP's error code)
            code = exc.args[0] if exc.args else None
            names = {int(v): k for k, v in solver.ext.osqp_error_type.__members__.items()}
            return names.get(code, f"OSQPException {code}") if isinstance(code, int) else str(exc)
        return None
    check_setup("osqp", settings, trial)


class OSQPBackend(PersistentBackend):
    """OSQP native API, persistent (factorisation structure kept), primal/dual warm start."""

    name = "osqp"
    warm_start = True
    description = "OSQP native API, persistent, warm-started (ellipse as inscribed polygon)"

    def __init__(self, polygon_facets: int = 16, **settings: Any) -> None:
        super().__init__(polygon_facets=polygon_facets, **settings)
        check_settings(settings)
        self.options = {**DEFAULT_SETTINGS["osqp"], "warm_starting": True, "verbose": False, **settings}

    def _bounds(self, qp: ConicQP) -> tuple[np.ndarray, np.ndarray]:
        ninf = np.full(qp.m_in + self._h_poly.size, -np.inf)
        l = np.concatenate([qp.b, ninf, qp.lb[self._fin]])
        u = np.concatenate([qp.b, qp.h, self._h_poly, qp.ub[self._fin]])
        return l, u

    def _setup(self, qp: ConicQP) -> None:
        G_poly, self._h_poly, _ = qp.cone_polytopes(self.polygon_facets)
        box, self._fin = box_rows(qp)
        blocks = [sorted_csc(qp.A), sorted_csc(qp.G)] + ([G_poly] if G_poly is not None else []) + [box]
        self._stack = StackedMatrix(blocks)
        self._Pu = sp.triu(qp.P, format="csc")
        self._q, (self._l, self._u) = qp.q, self._bounds(qp)
        self.solver = osqp.OSQP()
        self.solver.setup(P=self._Pu, q=qp.q, A=self._stack.matrix(), l=self._l, u=self._u,
                          **with_time_limit(self.options, "time_limit", self.time_budget))

    def _update(self, qp: ConicQP) -> None:
        self._stack.set_block(0, qp.A_data)
        self._stack.set_block(1, qp.G_data)
        self._q, (self._l, self._u) = qp.q, self._bounds(qp)
        self.solver.update(q=self._q, l=self._l, u=self._u, Ax=self._stack.data())

    def _run(self, qp: ConicQP, initvals: np.ndarray | None) -> QPSolution:
        if initvals is not None:
            self.solver.warm_start(x=initvals)
        res = self.solver.solve(raise_error=False)
        retries = 0
        attempts = [str(res.info.status)]
        if res.info.status_val != osqp.SolverStatus.OSQP_SOLVED:
            for extra in RETRY_SETTINGS["osqp"]:
                left = self.remaining()
                if left <= 0:  # the budget is spent: the chain stops here
                    attempts.append(f"budget of {self.time_budget:g} s spent")
                    break
                retries += 1
                tmp = osqp.OSQP()
                tmp.setup(self._Pu, q=self._q, A=self._stack.matrix(), l=self._l, u=self._u,
                          **with_time_limit({**self.options, **extra}, "time_limit", left))
                res = tmp.solve(raise_error=False)
                attempts.append(f"{extra}: {res.info.status}")
                if res.info.status_val == osqp.SolverStatus.OSQP_SOLVED:
                    break
        ok = res.info.status_val == osqp.SolverStatus.OSQP_SOLVED
        # OSQP's prim_res is ||A z - proj_[l,u](A z)||_inf on the unscaled problem: the row violation itself
        info: dict[str, Any] = {"retries": retries, "objective": float(res.info.obj_val)}
        if ok and retries == 0:
            info["violation"] = float(res.info.prim_res)
        if ok and self.compute_residuals:
            M = (self._stack.data(), self._stack.indices, self._stack.indptr, self._stack.shape)
            info["residuals"] = deferred_lu_residuals(qp.P, self._q, M, self._l, self._u, np.array(res.x),
                                                      np.array(res.y))
        # a failure names every attempt of the retry chain (the fallback's cause, hence failure_causes, shows it)
        return QPSolution(np.array(res.x) if ok else None, "optimal" if ok else f"failed ({'; '.join(attempts)})",
                          0.0, iterations=int(res.info.iter), info=info)
