"""The conic QP container solved at every control step, and its conversions.

Canonical form (``z`` of size ``n``)::

    minimise    1/2 z' P z + q' z
    subject to  A z  = b                       (equality rows; dynamics and initial state)
                G z <= h                       (linear inequality rows)
                lb <= z <= ub                  (box bounds, +-inf allowed)
                || F_i z + f_i ||_2 <= e_i' z + d_i     (second-order cones)

QP-only solvers cannot take the cones; :meth:`ConicQP.to_qpsolvers` replaces each cone by an *inner*
polyhedral approximation (see :func:`inner_polytope_rows`), so feasibility is never overstated.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import qpsolvers
import scipy.sparse as sp

from .exceptions import ConfigurationError


@dataclass
class SecondOrderCone:
    """Cone ``|| F z + f ||_2 <= e' z + d``: ``F`` sparse (m, n), ``f`` (m,), ``e`` (n,), ``d`` scalar."""

    F: sp.csc_matrix
    f: np.ndarray
    e: np.ndarray
    d: float

    @property
    def dim(self) -> int:
        """Dimension of the inner vector ``F z + f``."""
        return self.F.shape[0]

    def residual(self, z: np.ndarray) -> float:
        """``||F z + f|| - (e' z + d)``: <= 0 inside the cone."""
        return float(np.linalg.norm(self.F @ z + self.f) - (self.e @ z + self.d))


def inner_polytope_rows(cone: SecondOrderCone, facets: int = 16):
    """Linear rows ``G z <= h`` of a polytope inscribed in ``cone`` (every point satisfies the cone).

    * inner dimension 2: regular ``facets``-gon with its vertices on the circle of radius ``e'z + d``
      (facet ``k``: ``n_k' (F z + f) <= cos(pi/facets) (e' z + d)``, ``n_k`` at angle ``2 pi k / facets``);
    * inner dimension m > 2: inscribed hypercube ``|w_i| <= (e'z + d) / sqrt(m)`` (``2 m`` facets).

    Returns ``G (rows, n)`` sparse, ``h (rows,)`` and the relative radial approximation error (the
    polytope contains the ball of radius ``(1 - error) (e'z + d)``).
    """
    m = cone.dim
    e = sp.csr_matrix(cone.e.reshape(1, -1))
    if m == 2:
        if int(facets) < 3:
            raise ConfigurationError(f"polygon facets must be an integer >= 3, got {facets!r}")
        k = np.arange(int(facets))
        ang = 2.0 * np.pi * k / facets
        N = np.stack([np.cos(ang), np.sin(ang)], axis=1)
        scale = np.cos(np.pi / facets)
        error = 1.0 - scale
    else:
        N = np.vstack([np.eye(m), -np.eye(m)])
        scale = 1.0 / np.sqrt(m)
        error = 1.0 - scale
    G = sp.csr_matrix(N) @ cone.F - scale * sp.vstack([e] * N.shape[0])
    h = scale * cone.d - N @ cone.f
    return sp.csc_matrix(G), h, error


@dataclass
class ConicQP:
    """One conic QP in the canonical form of this module (all matrices CSC, ``P`` symmetric full)."""

    P: sp.csc_matrix
    q: np.ndarray
    A: sp.csc_matrix
    b: np.ndarray
    G: sp.csc_matrix
    h: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    cones: list = field(default_factory=list)

    @property
    def n(self) -> int:
        """Number of decision variables."""
        return self.q.size

    def objective(self, z: np.ndarray) -> float:
        """``1/2 z' P z + q' z``."""
        return float(0.5 * z @ (self.P @ z) + self.q @ z)

    def linear_part(self, facets: int = 16):
        """``(G, h, error)`` with every cone replaced by its inner polytope rows appended to ``G``."""
        if not self.cones:
            return self.G, self.h, 0.0
        Gs, hs, errs = [self.G], [self.h], []
        for cone in self.cones:
            Gc, hc, err = inner_polytope_rows(cone, facets)
            Gs.append(Gc)
            hs.append(hc)
            errs.append(err)
        return sp.csc_matrix(sp.vstack(Gs)), np.concatenate(hs), max(errs)

    def to_qpsolvers(self, facets: int = 16) -> qpsolvers.Problem:
        """A :class:`qpsolvers.Problem` with cones replaced by inscribed polytopes."""
        G, h, _ = self.linear_part(facets)
        return qpsolvers.Problem(self.P, self.q, G, h, self.A, self.b, self.lb, self.ub)

    def violation(self, z: np.ndarray) -> float:
        """Largest violation of any constraint at ``z`` (equality, inequality, bounds, cones); 0 if feasible."""
        v = [np.abs(self.A @ z - self.b).max(initial=0.0),
             np.max(self.G @ z - self.h, initial=0.0),
             np.max(self.lb - z, initial=0.0), np.max(z - self.ub, initial=0.0)]
        v += [max(c.residual(z), 0.0) for c in self.cones]
        return float(max(v))
