"""Native DAQP backend (dual active-set, dense): one ``daqp.Model`` workspace kept between steps.

DAQP (a dependency of ltvmpc) solves dense QPs,
so it suits the condensed formulation (``LTVMPC(formulation="condensed")``); a sparse QP is densified,
with its equality rows as DAQP equality constraints. Form: ``blower <= [I; G; polygon; A] z <= bupper``
(the leading identity rows are DAQP's simple bounds). For QPs without equality rows (condensed) the
workspace is kept while the dimensions stay the same and updated in place (``Model.update``), which keeps
DAQP's working set from the previous step as its starting point (warm start of the active set); any failed
step (a failed setup, a failed solve, an exception, a rejected solution) drops it, so the next step sets up a
new workspace. QPs with equality rows (sparse) go to ``daqp.solve`` afresh each step with the primal warm
start: daqp 0.11's ``Model`` returned exitflag -2 on them where ``daqp.solve`` succeeds.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..qp import ConicQP
from .base import Backend, QPSolution, with_time_limit
from .options import check_names, check_setup
from .qpsolvers_backend import DEFAULT_SETTINGS

_INF = 1e30  # DAQP's infinity


def check_settings(settings: dict) -> None:
    """Refuse, with a :class:`~ltvmpc.ConfigurationError`, a name that is not a key of ``daqp.Model().settings``
    (with a did-you-mean suggestion) and a value that DAQP's settings or ``daqp.solve`` reject (both ways the
    backend passes them: a workspace's settings, and the keywords of ``daqp.solve``)."""
    if not settings:  # (the backend's own defaults are the solver's names and values)
        return
    import daqp
    check_names("daqp", settings, daqp.Model().settings)

    def trial(opts: Any) -> None:
        model = daqp.Model()
        model.settings = {**model.settings, **opts}
        daqp.solve(np.ones((1, 1)), np.zeros(1), np.zeros((0, 1)), np.ones(1), -np.ones(1), **opts)
        return None
    check_setup("daqp", settings, trial)


class DAQPBackend(Backend):
    """DAQP native API (``daqp.Model``), workspace reused across steps, active-set warm start."""

    name = "daqp"
    path = "native"
    persistent = True
    warm_start = True
    description = "DAQP native API (dense active set), workspace kept, warm active set (ellipse as polygon)"

    def __init__(self, polygon_facets: int = 16, **settings: Any) -> None:
        import daqp
        super().__init__(polygon_facets=polygon_facets, **settings)
        check_settings(settings)
        self._daqp = daqp
        self.options = {**DEFAULT_SETTINGS.get("daqp", {}), **settings}
        self.reset()

    def reset(self) -> None:
        self._model: Any = None  # daqp.Model of the current structure
        self._shape: tuple[int, int, int] | None = None
        self._bound_key: tuple | None = None

    def solve(self, qp: ConicQP, initvals: np.ndarray | None = None) -> QPSolution:
        """:meth:`Backend.solve`; after any failure (a failed setup or solve, an exception, a solution outside
        the feasibility tolerance) the workspace is dropped, so that the next step sets up afresh from the
        next QP instead of updating a workspace DAQP left unusable or with a bad working set."""
        sol = super().solve(qp, initvals)
        if not sol.ok:
            self.reset()
        return sol

    def _bounds(self, qp: ConicQP, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(bupper, blower)``: simple bounds (clipped to DAQP's infinity), rows ``G``, equality rows."""
        n, m_in, m_eq = qp.n, h.size, qp.m_eq
        key = (qp.lb, qp.ub, n, m_in, m_eq)  # the arrays themselves are kept, so identity is meaningful
        old = self._bound_key
        if old is None or old[0] is not qp.lb or old[1] is not qp.ub or old[2:] != key[2:]:
            # the bound vectors of a QP family are shared arrays: the clipped copy is built once
            bu, bl = np.empty(n + m_in + m_eq), np.empty(n + m_in + m_eq)
            np.minimum(qp.ub, _INF, out=bu[:n])
            np.maximum(qp.lb, -_INF, out=bl[:n])
            bl[n:n + m_in] = -_INF
            self._bound_key, self._bu, self._bl = key, bu, bl
        bu, bl = self._bu.copy(), self._bl.copy()
        bu[n:n + m_in] = h
        if m_eq:
            bu[n + m_in:] = bl[n + m_in:] = qp.b
        return bu, bl

    def _solve(self, qp: ConicQP, initvals: np.ndarray | None) -> QPSolution:
        G, h, _ = qp.linear_part(self.polygon_facets)
        dense = lambda M: M.toarray() if hasattr(M, "toarray") else np.asarray(M)
        n, m_in, m_eq = qp.n, h.size, qp.m_eq
        A = np.ascontiguousarray(dense(G)) if not m_eq else np.vstack([dense(G), dense(qp.A)])
        bu, bl = self._bounds(qp, h)
        H = dense(qp.P)
        shape = (n, m_in, m_eq)
        if m_eq or not hasattr(self._daqp, "Model"):  # (older daqp releases have no Model either)
            # daqp 0.11's Model returns exitflag -2 on the sparse QP with equality rows where daqp.solve
            # succeeds, so QPs with equality rows are solved afresh (primal warm start only)
            sense = np.zeros(n + m_in + m_eq, dtype=np.int32)
            sense[n + m_in:] = 5
            x, fval, flag, info = self._daqp.solve(H, qp.q, A, bu, bl, sense, primal_start=initvals,
                                                   **with_time_limit(self.options, "time_limit", self.time_budget))
        elif self._model is None or shape != self._shape:
            self.reset()
            model = self._daqp.Model()
            # (setup fails, exitflag < 0 and no workspace, where its presolve finds a row no point meets, e.g.
            # a zero row with a negative right-hand side, or on bounds beyond DAQP's infinity; a solve of that
            # model raises "Model has not been set up")
            setup = model.setup(H, qp.q, A, bu, bl, np.zeros(n + m_in, dtype=np.int32), primal_start=initvals)
            flag = int(setup[0] if isinstance(setup, tuple) else setup)
            if flag < 0:
                return QPSolution(None, f"failed (setup exitflag {flag})", 0.0)
            opts = with_time_limit(self.options, "time_limit", self.time_budget)
            if opts:  # the settings property returns a copy: assign the whole dict
                model.settings = {**model.settings, **opts}
            self._model, self._shape = model, shape
            x, fval, flag, info = self._model.solve()
        else:
            # (A without rows stays out: daqp 0.11's update indexes its first row, an IndexError)
            self._model.update(H=H, f=qp.q, A=A if A.shape[0] else None, bupper=bu, blower=bl)
            x, fval, flag, info = self._model.solve()
        if flag < 1:
            return QPSolution(None, f"failed (exitflag {flag})", 0.0, iterations=int(info.get("iterations", 0)))
        x = np.array(x, float)
        # the feasibility check of Backend.solve, on the rows DAQP was given (same value as the generic check)
        r = A @ x - bu[n:]
        viol = max(float(r[:m_in].max(initial=0.0)), float((x - qp.ub).max(initial=0.0)),
                   float((qp.lb - x).max(initial=0.0)))
        if m_eq:
            viol = max(viol, float(np.abs(r[m_in:]).max()))
        sol = QPSolution(x, "optimal", 0.0, iterations=int(info.get("iterations", 0)),
                         info={"objective": float(fval), "violation": viol})
        if self.compute_residuals:
            lam = np.array(info["lam"], float)
            P, q = H, qp.q
            def residuals() -> tuple[float, float, float]:
                M = np.vstack([np.eye(n), A])
                Mz = M @ x
                primal = float(np.max(np.maximum(Mz - bu, bl - Mz), initial=0.0))
                dual = float(np.abs(P @ x + q + M.T @ lam).max(initial=0.0))
                lp, lm = np.maximum(lam, 0.0), np.minimum(lam, 0.0)
                gap = float(abs(x @ (P @ x) + q @ x + bu @ lp + bl @ lm))
                return primal, dual, gap
            sol.info["residuals"] = residuals
        return sol
