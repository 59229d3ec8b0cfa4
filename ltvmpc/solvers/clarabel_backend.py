"""Native Clarabel backend: second-order cones passed as cones (no polygon approximation), persistent.

The QP is written in Clarabel's form ``A z + s = b, s in K`` with
``K = Zero(m_eq) x Nonneg(m_in + bounds) x SOC(1 + m_1) x ...``; a cone ``||F z + f|| <= e'z + d``
becomes the rows ``s = [d; f] - [-e'; -F] z``. The solver is built once per QP structure (presolve off, so
the pattern is fixed) and then updated in place with ``update(q=, A=data, b=)``, which Clarabel >= 0.9
allows; it keeps its symbolic factorisation. Interior point: no warm start.
"""

from __future__ import annotations

from typing import Any

import clarabel
import numpy as np
import scipy.sparse as sp

from ..qp import ConicQP
from .base import QPSolution, with_time_limit
from .options import apply_settings, check_names, check_setup, public_settings
from .persistent import PersistentBackend, StackedMatrix, sorted_csc

DEFAULT_SETTINGS = {"tol_gap_abs": 1e-9, "tol_gap_rel": 1e-9, "tol_feas": 1e-9, "verbose": False,
                    "presolve_enable": False}

#: Clarabel statuses accepted as a solution ("AlmostSolved" met the reduced tolerances; the controller
#: still checks the hard rows of the applied input on the nonlinear model).
ACCEPTED = {"Solved": "optimal", "AlmostSolved": "optimal_inaccurate"}


def check_settings(settings: dict) -> None:
    """Refuse, with a :class:`~ltvmpc.ConfigurationError`, a name that is not an attribute of
    ``clarabel.DefaultSettings()`` (with a did-you-mean suggestion), a value its setter rejects, and settings
    with which Clarabel refuses to set up a one-variable QP (``Bad settings``)."""
    if not settings:  # (the backend's own defaults are the solver's names and values)
        return
    check_names("clarabel", settings, public_settings(clarabel.DefaultSettings()))
    apply_settings("clarabel", clarabel.DefaultSettings(), settings)

    def trial(opts: Any) -> None:
        s = clarabel.DefaultSettings()
        for k, v in opts.items():
            setattr(s, k, v)
        s.verbose = False
        one = sp.csc_matrix(np.ones((1, 1)))
        clarabel.DefaultSolver(one, np.zeros(1), one, np.ones(1), [clarabel.NonnegativeConeT(1)], s)
        return None
    check_setup("clarabel", settings, trial)


class ClarabelConicBackend(PersistentBackend):
    """Clarabel interior-point solver on the exact conic problem (terminal ellipse as an SOC)."""

    name = "clarabel"
    native_cones = True
    warm_start = False
    description = "Clarabel native API, persistent, second-order cones exact"

    def __init__(self, polygon_facets: int = 16, **settings: Any) -> None:
        super().__init__(polygon_facets=polygon_facets, **settings)
        check_settings(settings)
        self.options = {**DEFAULT_SETTINGS, **settings}

    def _settings(self) -> Any:
        s = clarabel.DefaultSettings()
        # Clarabel's own time limit (s) from the budget; a user's time_limit setting wins
        for k, v in with_time_limit(self.options, "time_limit", self.time_budget).items():
            setattr(s, k, v)
        return s

    def _rhs(self, qp: ConicQP) -> np.ndarray:
        return np.concatenate([qp.b, qp.h, -qp.lb[self._lo], qp.ub[self._hi], self._cone_rhs])

    def _setup(self, qp: ConicQP) -> None:
        eye = sp.identity(qp.n, format="csr")
        self._lo = np.flatnonzero(np.isfinite(qp.lb))
        self._hi = np.flatnonzero(np.isfinite(qp.ub))
        blocks = [sorted_csc(qp.A), sorted_csc(qp.G), sp.csc_matrix(-eye[self._lo]), sp.csc_matrix(eye[self._hi])]
        cones = [clarabel.ZeroConeT(qp.m_eq), clarabel.NonnegativeConeT(qp.m_in + self._lo.size + self._hi.size)]
        rhs = []
        for c in qp.cones:
            blocks.append(sp.csc_matrix(sp.vstack([-sp.csr_matrix(c.e.reshape(1, -1)), -sp.csr_matrix(c.F)])))
            rhs.append(np.concatenate([[c.d], c.f]))
            cones.append(clarabel.SecondOrderConeT(1 + c.dim))
        self._cone_rhs = np.concatenate(rhs) if rhs else np.zeros(0)
        self._stack = StackedMatrix(blocks)
        self.solver = clarabel.DefaultSolver(sp.triu(qp.P, format="csc"), qp.q, self._stack.matrix(),
                                             self._rhs(qp), cones, self._settings())

    def _update(self, qp: ConicQP) -> None:
        self._stack.set_block(0, qp.A_data)
        self._stack.set_block(1, qp.G_data)
        self.solver.update(q=qp.q, A=self._stack.data(), b=self._rhs(qp))

    def _run(self, qp: ConicQP, initvals: np.ndarray | None) -> QPSolution:
        sol = self.solver.solve()
        status = str(sol.status).split(".")[-1]
        ours = ACCEPTED.get(status)
        z = np.asarray(sol.x, float) if ours else None
        info: dict[str, Any] = {"status": status}
        if z is not None and self.compute_residuals:
            # conic form A z + s = b, s in K, dual y in K*: P z + q + A'y = 0, gap = z'Pz + q'z + b'y
            A, y, b = self._stack.matrix(), np.asarray(sol.z, float), self._rhs(qp)
            primal = self.violation(qp, z)
            info["residuals"] = lambda: (float(primal), float(np.abs(qp.P @ z + qp.q + A.T @ y).max()),
                                         float(abs(z @ (qp.P @ z) + qp.q @ z + b @ y)))
        return QPSolution(z, ours or f"failed ({status})", 0.0, iterations=int(sol.iterations), info=info)
