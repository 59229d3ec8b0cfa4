"""Persistent native PIQP backend (sparse interior point): ``setup`` once, ``update`` values each step.

PIQP's form: ``A z = b``, ``h_l <= G z <= h_u``, ``x_l <= z <= x_u``; ``G = [G; polygon]``.
Interior-point methods gain little from a primal warm start, and PIQP's API takes none.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import piqp
import scipy.sparse as sp

from ..qp import ConicQP
from .base import QPSolution
from .options import apply_settings, check_names, check_setup, public_settings
from .persistent import IterationBudget, PersistentBackend, StackedMatrix, sorted_csc, deferred_lu_residuals
from .qpsolvers_backend import DEFAULT_SETTINGS


def check_settings(settings: dict) -> None:
    """Refuse, with a :class:`~ltvmpc.ConfigurationError`, a name that is not an attribute of PIQP's settings
    object (with a did-you-mean suggestion), a value its setter rejects, and settings that PIQP reports as
    invalid (``PIQP_INVALID_SETTINGS``, e.g. a negative tolerance) on a one-variable QP."""
    if not settings:  # (the backend's own defaults are the solver's names and values)
        return
    check_names("piqp", settings, public_settings(piqp.SparseSolver().settings))
    apply_settings("piqp", piqp.SparseSolver().settings, settings)
    one = sp.csc_matrix(np.ones((1, 1)))

    def trial(opts: Any) -> str | None:
        solver = piqp.SparseSolver()
        for k, v in opts.items():
            setattr(solver.settings, k, v)
        solver.settings.verbose = False
        solver.setup(one, np.zeros(1), None, None, one, None, np.ones(1), None, None)
        status = solver.solve()
        return str(status) if status == piqp.PIQP_INVALID_SETTINGS else None
    check_setup("piqp", settings, trial)


class PIQPBackend(PersistentBackend):
    """PIQP native sparse API, persistent (symbolic factorisation kept between steps)."""

    name = "piqp"
    warm_start = False
    description = "PIQP native sparse API, persistent (ellipse as inscribed polygon)"

    def __init__(self, polygon_facets: int = 16, **settings: Any) -> None:
        super().__init__(polygon_facets=polygon_facets, **settings)
        check_settings(settings)
        self.options = {**DEFAULT_SETTINGS["piqp"], **settings}
        # PIQP has no time limit: an iteration limit sized from its measured time per iteration keeps it within
        # the step's budget (its own max_iter, 250 by default, stays the upper bound)
        self._iters = IterationBudget(int(self.options.get("max_iter", piqp.SparseSolver().settings.max_iter)))

    def _setup(self, qp: ConicQP) -> None:
        G_poly, self._h_poly, _ = qp.cone_polytopes(self.polygon_facets)
        self._Aeq = sorted_csc(qp.A)
        self._stack = StackedMatrix([sorted_csc(qp.G)] + ([G_poly] if G_poly is not None else []))
        self.solver = piqp.SparseSolver()
        self.solver.settings.verbose = False
        for k, v in self.options.items():
            setattr(self.solver.settings, k, v)
        self.solver.setup(qp.P, qp.q, self._Aeq, qp.b, self._stack.matrix(), None,
                          np.concatenate([qp.h, self._h_poly]), qp.lb, qp.ub)
        self._A_last = self._Aeq

    def _update(self, qp: ConicQP) -> None:
        self._stack.set_block(0, qp.G_data)
        A = sp.csc_matrix((qp.A_data, self._Aeq.indices, self._Aeq.indptr), shape=self._Aeq.shape)
        self.solver.update(c=qp.q, A=A, b=qp.b, G=self._stack.matrix(), h_u=np.concatenate([qp.h, self._h_poly]))
        self._A_last = A

    def _run(self, qp: ConicQP, initvals: np.ndarray | None) -> QPSolution:
        cap = self._iters.limit(self.remaining())
        if cap != self.solver.settings.max_iter:
            self.solver.settings.max_iter = cap
        t0 = time.perf_counter()
        status = self.solver.solve()
        ok = status == piqp.PIQP_SOLVED
        r = self.solver.result
        self._iters.record(time.perf_counter() - t0, int(r.info.iter))
        if not ok and int(r.info.iter) >= cap < self._iters.default:
            status = f"{status}; stopped at {cap} iterations by the {self.time_budget:g} s budget"
        info = {}
        if ok and self.compute_residuals:
            hu = np.concatenate([qp.h, self._h_poly])
            l = np.concatenate([qp.b, np.full(hu.size, -np.inf), qp.lb])
            u = np.concatenate([qp.b, hu, qp.ub])
            # PIQP: P x + c + A'y + G'(z_u - z_l) + (z_bu - z_bl) = 0
            y = np.concatenate([np.array(r.y), np.array(r.z_u) - np.array(r.z_l),
                                np.array(r.z_bu) - np.array(r.z_bl)])
            A, G = self._A_last.copy(), self._stack.matrix()
            M = lambda: sp.vstack([A, G, sp.identity(qp.n)], format="csc")
            info["residuals"] = deferred_lu_residuals(qp.P, qp.q, M, l, u, np.array(r.x), y)
        return QPSolution(np.array(r.x) if ok else None, "optimal" if ok else f"failed ({status})", 0.0,
                          iterations=int(r.info.iter), info=info)
