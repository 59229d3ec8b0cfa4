"""Persistent native ProxSuite (ProxQP, sparse) backend: ``init`` once, ``update`` and warm start each step.

ProxQP's form: ``A z = b``, ``l <= C z <= u`` with ``C = [G; polygon; I_finite]``. As on the qpsolvers path,
``primal_infeasibility_solving`` is on (ProxQP's infeasibility test gives false positives on the soft
slacks) and a "closest primal feasible" answer is kept only if :meth:`Backend.solve`'s feasibility check
passes.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import proxsuite
import scipy.sparse as sp

from ..qp import ConicQP
from .base import QPSolution
from .persistent import IterationBudget, PersistentBackend, StackedMatrix, _pattern, box_rows, deferred_lu_residuals
from .qpsolvers_backend import DEFAULT_SETTINGS

_OUT = proxsuite.proxqp.QPSolverOutput


class ProxSuiteBackend(PersistentBackend):
    """ProxSuite ProxQP native sparse API, persistent, warm-started from the shifted plan."""

    name = "proxsuite"
    warm_start = True
    description = "ProxSuite ProxQP native sparse API, persistent, warm-started (ellipse as inscribed polygon)"

    def __init__(self, polygon_facets: int = 16, **settings: Any) -> None:
        super().__init__(polygon_facets=polygon_facets, **settings)
        self.options = {**DEFAULT_SETTINGS["proxqp"], **settings}
        # ProxSuite has no time limit: an iteration limit sized from its measured time per iteration keeps it
        # within the step's budget (a run to its own limit of 10000 iterations took minutes on some QPs)
        default = proxsuite.proxqp.sparse.QP(1, 0, 0).settings.max_iter
        self._iters = IterationBudget(int(self.options.get("max_iter", default)))

    def _lu(self, qp: ConicQP) -> tuple[np.ndarray, np.ndarray]:
        ninf = np.full(qp.m_in + self._h_poly.size, -np.inf)
        return (np.concatenate([ninf, qp.lb[self._fin]]),
                np.concatenate([qp.h, self._h_poly, qp.ub[self._fin]]))

    def _setup(self, qp: ConicQP) -> None:
        G_poly, self._h_poly, _ = qp.cone_polytopes(self.polygon_facets)
        box, self._fin = box_rows(qp)
        self._Aeq = _pattern(qp.A)
        self._stack = StackedMatrix([_pattern(qp.G)] + ([G_poly] if G_poly is not None else []) + [box])
        self.solver = proxsuite.proxqp.sparse.QP(qp.n, qp.m_eq, self._stack.shape[0])
        self.solver.settings.verbose = False
        for k, v in self.options.items():
            setattr(self.solver.settings, k, v)
        l, u = self._lu(qp)
        self.solver.init(sp.csc_matrix(qp.P), qp.q, self._Aeq, qp.b, self._stack.matrix(), l, u)
        self._A_last = self._Aeq

    def _update(self, qp: ConicQP) -> None:
        self._stack.set_block(0, qp.G_data)
        A = sp.csc_matrix((qp.A_data, self._Aeq.indices, self._Aeq.indptr), shape=self._Aeq.shape)
        l, u = self._lu(qp)
        self.solver.update(g=qp.q, A=A, b=qp.b, C=self._stack.matrix(), l=l, u=u)
        self._A_last = A

    def _run(self, qp: ConicQP, initvals: np.ndarray | None) -> QPSolution:
        cap = self._iters.limit(self.remaining())
        if cap != self.solver.settings.max_iter:
            self.solver.settings.max_iter = cap
        t0 = time.perf_counter()
        if initvals is not None:
            self.solver.solve(initvals, None, None)
        else:
            self.solver.solve()
        r = self.solver.results
        self._iters.record(time.perf_counter() - t0, int(r.info.iter))
        st = r.info.status
        status = ("optimal" if st == _OUT.PROXQP_SOLVED else
                  "optimal_inaccurate" if st == _OUT.PROXQP_SOLVED_CLOSEST_PRIMAL_FEASIBLE else f"failed ({st})")
        z = np.array(r.x) if status != f"failed ({st})" else None
        if z is None and int(r.info.iter) >= cap < self._iters.default:
            status = f"failed ({st}; stopped at {cap} iterations by the {self.time_budget:g} s budget)"
        info = {}
        if z is not None and self.compute_residuals:
            l, u = self._lu(qp)
            A, C = self._A_last.copy(), self._stack.matrix()
            y = np.concatenate([np.array(r.y), np.array(r.z)])
            info["residuals"] = deferred_lu_residuals(qp.P, qp.q, lambda: sp.vstack([A, C], format="csc"),
                                                      np.concatenate([qp.b, l]), np.concatenate([qp.b, u]), z, y)
        return QPSolution(z, status, 0.0, iterations=int(r.info.iter), info=info)
