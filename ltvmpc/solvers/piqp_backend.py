"""Persistent native PIQP backend (sparse interior point): ``setup`` once, ``update`` values each step.

PIQP's form: ``A z = b``, ``h_l <= G z <= h_u``, ``x_l <= z <= x_u``; ``G = [G; polygon]``.
Interior-point methods gain little from a primal warm start, and PIQP's API takes none.
"""

from __future__ import annotations

import numpy as np
import piqp
import scipy.sparse as sp

from .base import QPSolution
from .persistent import PersistentBackend, StackedMatrix, _pattern, polytope_blocks
from .qpsolvers_backend import DEFAULT_SETTINGS


class PIQPBackend(PersistentBackend):
    """PIQP native sparse API, persistent (symbolic factorisation kept between steps)."""

    name = "piqp"
    warm_start = False
    description = "PIQP native sparse API, persistent (ellipse as inscribed polygon)"

    def __init__(self, polygon_facets: int = 16, **settings):
        super().__init__(polygon_facets=polygon_facets, **settings)
        self.options = {**DEFAULT_SETTINGS["piqp"], **settings}

    def _setup(self, qp):
        G_poly, self._h_poly = polytope_blocks(qp, self.polygon_facets)
        self._Aeq = _pattern(qp.A)
        self._stack = StackedMatrix([_pattern(qp.G)] + ([G_poly] if G_poly is not None else []))
        self.solver = piqp.SparseSolver()
        self.solver.settings.verbose = False
        for k, v in self.options.items():
            setattr(self.solver.settings, k, v)
        self.solver.setup(qp.P, qp.q, self._Aeq, qp.b, self._stack.matrix(), None,
                          np.concatenate([qp.h, self._h_poly]), qp.lb, qp.ub)

    def _update(self, qp):
        self._stack.set_block(0, qp.G_data)
        A = sp.csc_matrix((qp.A_data, self._Aeq.indices, self._Aeq.indptr), shape=self._Aeq.shape)
        self.solver.update(c=qp.q, A=A, b=qp.b, G=self._stack.matrix(), h_u=np.concatenate([qp.h, self._h_poly]))

    def _run(self, qp, initvals):
        status = self.solver.solve()
        ok = status == piqp.PIQP_SOLVED
        r = self.solver.result
        return QPSolution(np.array(r.x) if ok else None, "optimal" if ok else f"failed ({status})", 0.0,
                          iterations=int(r.info.iter))
