"""Native Clarabel backend: second-order cones passed as cones (no polygon approximation).

The QP is written in Clarabel's form ``A z + s = b, s in K`` with
``K = Zero(m_eq) x Nonneg(m_in + bounds) x SOC(1 + m_1) x ...``; a cone
``||F z + f|| <= e'z + d`` becomes the rows ``s = [d; f] - [-e'; -F] z``.
"""

from __future__ import annotations

import clarabel
import numpy as np
import scipy.sparse as sp

from ..qp import ConicQP
from .base import Backend, QPSolution

DEFAULT_SETTINGS = {"tol_gap_abs": 1e-9, "tol_gap_rel": 1e-9, "tol_feas": 1e-9, "verbose": False}

#: Clarabel statuses accepted as a solution ("AlmostSolved" met the reduced tolerances; the controller
#: still checks the hard rows of the applied input on the nonlinear model).
ACCEPTED = {"Solved": "optimal", "AlmostSolved": "optimal_inaccurate"}


class ClarabelConicBackend(Backend):
    """Clarabel interior-point solver on the exact conic problem (terminal ellipse as an SOC)."""

    name = "clarabel"
    native_cones = True
    warm_start = False
    persistent = False
    path = "native"
    description = "Clarabel native API, second-order cones exact"

    def __init__(self, polygon_facets: int = 16, **settings):
        super().__init__(polygon_facets=polygon_facets, **settings)
        self.options = dict(DEFAULT_SETTINGS)
        self.options.update(settings)

    def _settings(self):
        s = clarabel.DefaultSettings()
        for k, v in self.options.items():
            setattr(s, k, v)
        return s

    @staticmethod
    def conic_data(qp: ConicQP):
        """``(P_upper, q, A, b, cones)`` of ``qp`` in Clarabel's form."""
        n = qp.n
        eye = sp.identity(n, format="csr")
        lo = np.flatnonzero(np.isfinite(qp.lb))
        hi = np.flatnonzero(np.isfinite(qp.ub))
        blocks = [qp.A, qp.G, -eye[lo], eye[hi]]
        rhs = [qp.b, qp.h, -qp.lb[lo], qp.ub[hi]]
        cones = [clarabel.ZeroConeT(qp.A.shape[0]),
                 clarabel.NonnegativeConeT(qp.G.shape[0] + lo.size + hi.size)]
        for c in qp.cones:
            blocks.append(sp.vstack([-sp.csr_matrix(c.e.reshape(1, -1)), -c.F]))
            rhs.append(np.concatenate([[c.d], c.f]))
            cones.append(clarabel.SecondOrderConeT(1 + c.dim))
        A = sp.csc_matrix(sp.vstack(blocks))
        return sp.triu(qp.P, format="csc"), qp.q, A, np.concatenate(rhs), cones

    def _solve(self, qp: ConicQP, initvals) -> QPSolution:
        P, q, A, b, cones = self.conic_data(qp)
        solver = clarabel.DefaultSolver(P, q, A, b, cones, self._settings())
        sol = solver.solve()
        status = str(sol.status).split(".")[-1]
        ours = ACCEPTED.get(status)
        z = np.asarray(sol.x, float) if ours else None
        return QPSolution(z, ours or f"failed ({status})", 0.0, iterations=int(sol.iterations),
                          info={"status": status})
