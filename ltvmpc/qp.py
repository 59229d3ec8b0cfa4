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

import functools
from dataclasses import dataclass

from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.sparse as sp

from .exceptions import ConfigurationError

if TYPE_CHECKING:
    import qpsolvers


@dataclass
class SecondOrderCone:
    """Cone ``|| F z + f ||_2 <= e' z + d``: ``F`` (m, n) sparse or dense, ``f`` (m,), ``e`` (n,), ``d`` scalar."""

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

    def polytope(self, facets: int = 16) -> tuple[np.ndarray, np.ndarray]:
        """Cached :func:`inner_polytope_rows` of this cone (the rows are constant for a constant cone)."""
        cache = self.__dict__.setdefault("_poly_cache", {})
        if facets not in cache:
            cache[facets] = inner_polytope_rows(self, facets)
        return cache[facets]


@functools.lru_cache(maxsize=32)
def polytope_normals(m: int, facets: int) -> tuple[np.ndarray, float]:
    """Unit facet normals ``(rows, m)`` and the radius scale of the inscribed polytope (see below)."""
    if m == 2:
        if facets < 3:
            raise ConfigurationError(f"polygon facets must be an integer >= 3, got {facets!r}")
        ang = 2.0 * np.pi * np.arange(facets) / facets
        N = np.stack([np.cos(ang), np.sin(ang)], axis=1)
        scale = float(np.cos(np.pi / facets))
    else:
        N = np.vstack([np.eye(m), -np.eye(m)])
        scale = 1.0 / float(np.sqrt(m))
    N.setflags(write=False)
    return N, scale


def inner_polytope_rows(cone: SecondOrderCone, facets: int = 16) -> tuple[Any, np.ndarray, float]:
    """Linear rows ``G z <= h`` of a polytope inscribed in ``cone`` (every point satisfies the cone).

    * inner dimension 2: regular ``facets``-gon with its vertices on the circle of radius ``e'z + d``
      (facet ``k``: ``n_k' (F z + f) <= cos(pi/facets) (e' z + d)``, ``n_k`` at angle ``2 pi k / facets``);
    * inner dimension m > 2: inscribed hypercube ``|w_i| <= (e'z + d) / sqrt(m)`` (``2 m`` facets).

    Returns ``G (rows, n)`` (sparse, or dense when ``cone.F`` is a NumPy array), ``h (rows,)`` and the
    relative radial approximation error (the polytope contains the ball of radius ``(1 - error) (e'z + d)``).
    """
    N, scale = polytope_normals(cone.dim, int(facets))
    error = 1.0 - scale
    h = scale * cone.d - N @ cone.f
    if isinstance(cone.F, np.ndarray):
        return N @ cone.F - scale * cone.e[None, :], h, error
    e = sp.csr_matrix(cone.e.reshape(1, -1))
    G = sp.csr_matrix(N) @ cone.F - scale * sp.vstack([e] * N.shape[0])
    return sp.csc_matrix(G), h, error


def _dense(M: Any) -> np.ndarray:
    """``M`` as a NumPy array (sparse matrices converted)."""
    return M.toarray() if sp.issparse(M) else np.asarray(M)


class ConicQP:
    """One conic QP in the canonical form of this module.

    ``P`` is a symmetric (full, not triangular) sparse matrix. ``A`` and ``G`` are given either as scipy
    CSC matrices or as a tuple of CSC parts ``(data, indices, indptr, shape)`` (a condensed QP, :attr:`dense`, has
    NumPy arrays for ``P``, ``A``, ``G`` and its cones' ``F`` instead; the parts' data may be a callable that
    computes it on first use); parts are materialised as matrices only when :attr:`A` / :attr:`G` is read, so a persistent backend can copy ``A_data``/``G_data`` straight
    into its solver without any matrix being built. ``structure`` identifies the fixed sparsity pattern
    (the :class:`~ltvmpc.problem.HorizonQP` that built it; ``None`` if unknown): two QPs with the same
    non-None structure have identical patterns of ``P``, ``A``, ``G`` and identical cones.
    """

    def __init__(self, P: Any, q: np.ndarray, A: Any, b: np.ndarray, G: Any, h: np.ndarray, lb: np.ndarray,
                 ub: np.ndarray, cones: list | None = None, structure: Any = None) -> None:
        self.P, self.q, self.b, self.h, self.lb, self.ub = P, q, b, h, lb, ub
        self.cones = list(cones or [])
        self.structure = structure
        # (data, indices, indptr, shape) parts come as a tuple; anything else is a whole matrix
        self._A: Any
        self._A_parts: Any
        self._G: Any
        self._G_parts: Any
        self._A, self._A_parts = (None, A) if type(A) is tuple else (A, None)
        self._G, self._G_parts = (None, G) if type(G) is tuple else (G, None)

    @staticmethod
    def csc_from_parts(parts: Any) -> sp.csc_matrix:
        """The CSC matrix of parts ``(data, indices, indptr, shape)`` (``data`` an array, already evaluated)."""
        data, indices, indptr, shape = parts
        return sp.csc_matrix((data, indices, indptr), shape=shape)

    #: ``[StageData.flat, x0, constants]`` of a horizon QP whose parts are gathered from it (see
    #: :meth:`~ltvmpc.problem.HorizonQP.assemble`); a backend may read the stage values straight from it
    stage_values: np.ndarray | None = None

    def _resolved(self, name: str) -> Any:
        """CSC parts ``name`` ("_A_parts" or "_G_parts") with a lazily computed data array evaluated."""
        parts = self.__dict__[name]
        if callable(parts[0]):  # (data is computed on first use: a backend that reads stage values skips it)
            parts = (parts[0](),) + parts[1:]
            self.__dict__[name] = parts
        return parts

    @property
    def A(self) -> sp.csc_matrix:
        """Equality matrix (CSC)."""
        if self._A is None:
            self._A = self.csc_from_parts(self._resolved("_A_parts"))
        return self._A

    @A.setter
    def A(self, value: Any) -> None:
        self._A, self._A_parts = value, None

    @property
    def G(self) -> sp.csc_matrix:
        """Inequality matrix (CSC)."""
        if self._G is None:
            self._G = self.csc_from_parts(self._resolved("_G_parts"))
        return self._G

    @G.setter
    def G(self, value: Any) -> None:
        self._G, self._G_parts = value, None

    @property
    def A_data(self) -> np.ndarray:
        """CSC data of ``A`` in its fixed pattern order."""
        return self._A.data if self._A is not None else self._resolved("_A_parts")[0]

    @property
    def G_data(self) -> np.ndarray:
        """CSC data of ``G`` in its fixed pattern order."""
        return self._G.data if self._G is not None else self._resolved("_G_parts")[0]

    @property
    def n(self) -> int:
        """Number of decision variables."""
        return self.q.size

    @property
    def m_eq(self) -> int:
        """Number of equality rows."""
        return self.b.size

    @property
    def m_in(self) -> int:
        """Number of linear inequality rows (cones excluded)."""
        return self.h.size

    def objective(self, z: np.ndarray) -> float:
        """``1/2 z' P z + q' z``."""
        return float(0.5 * z @ (self.P @ z) + self.q @ z)

    def cone_polytopes(self, facets: int = 16) -> tuple[Any, np.ndarray, float]:
        """``(G_poly, h_poly, error)``: the inner polytope rows of every cone stacked (``G_poly`` None when
        there are no cones). Constant for a constant set of cones (cached per cone)."""
        if not self.cones:
            return None, np.zeros(0), 0.0
        parts = [c.polytope(facets) for c in self.cones]
        G = (np.vstack([p[0] for p in parts]) if isinstance(parts[0][0], np.ndarray)
             else sp.csc_matrix(sp.vstack([p[0] for p in parts])))
        return G, np.concatenate([p[1] for p in parts]), max(p[2] for p in parts)

    def linear_part(self, facets: int = 16) -> tuple[Any, np.ndarray, float]:
        """``(G, h, error)`` with every cone replaced by its inner polytope rows appended to ``G`` (computed
        once per QP and facet count: a QP is not modified after it is built)."""
        cache = self.__dict__.setdefault("_linear_cache", {})
        if facets not in cache:
            cache[facets] = self._linear_part(facets)
        return cache[facets]

    def cached_linear_part(self, facets: int) -> tuple[Any, np.ndarray, float] | None:
        """:meth:`linear_part` for ``facets`` when it was computed or supplied already, else None (nothing is
        computed: for a check that has a cheaper way without it)."""
        return self.__dict__.get("_linear_cache", {}).get(int(facets))

    def set_linear_part(self, facets: int, G: np.ndarray, h: np.ndarray, error: float) -> None:
        """Supply :meth:`linear_part` for ``facets`` when the polytope rows were computed elsewhere (the
        compiled condensed step writes them with the rest of the QP); ``G (m + rows, n)``, ``h (m + rows,)``
        must start with this QP's own ``G, h``."""
        self.__dict__.setdefault("_linear_cache", {})[int(facets)] = (G, h, float(error))

    def _linear_part(self, facets: int) -> tuple[Any, np.ndarray, float]:
        if self.cones and isinstance(self.G, np.ndarray) and all(isinstance(c.F, np.ndarray) for c in self.cones):
            return self._dense_linear_part(facets)
        G_poly, h_poly, err = self.cone_polytopes(facets)
        if G_poly is None:
            return self.G, self.h, 0.0
        if isinstance(self.G, np.ndarray):
            return np.vstack([self.G, _dense(G_poly)]), np.concatenate([self.h, h_poly]), err
        return sp.csc_matrix(sp.vstack([self.G, G_poly])), np.concatenate([self.h, h_poly]), err

    def _dense_linear_part(self, facets: int) -> tuple[Any, np.ndarray, float]:
        """:meth:`linear_part` of a dense QP, written straight into one array (same rows as the general path)."""
        m, n = self.G.shape
        blocks = [polytope_normals(c.dim, int(facets)) for c in self.cones]
        rows = m + sum(N.shape[0] for N, _ in blocks)
        G, h = np.empty((rows, n)), np.empty(rows)
        G[:m], h[:m] = self.G, self.h
        r, err = m, 0.0
        for c, (N, scale) in zip(self.cones, blocks):
            k = N.shape[0]
            np.matmul(N, c.F, out=G[r:r + k])
            G[r:r + k] -= scale * c.e
            h[r:r + k] = scale * c.d - N @ c.f
            r, err = r + k, max(err, 1.0 - scale)
        return G, h, err

    #: True for condensed QPs: dense content, handed to qpsolvers as NumPy arrays (dense solver backends).
    dense = False

    def to_qpsolvers(self, facets: int = 16, dense: bool | None = None) -> qpsolvers.Problem:
        """A :class:`qpsolvers.Problem` with cones replaced by inscribed polytopes (no equality rows: None).

        ``dense`` hands qpsolvers NumPy arrays (dense solvers, or dense backends of ProxQP/PIQP); default
        :attr:`dense`.
        """
        import qpsolvers  # imported on first use: it probes every installed solver package

        G, h, _ = self.linear_part(facets)
        A, b = (self.A, self.b) if self.m_eq else (None, None)
        if self.dense if dense is None else dense:
            P, G, A = _dense(self.P), _dense(G), None if A is None else _dense(A)
            return qpsolvers.Problem(P, self.q, G, h, A, b, self.lb, self.ub)
        to_sparse = lambda M: M if M is None or sp.issparse(M) else sp.csc_matrix(M)
        return qpsolvers.Problem(to_sparse(self.P), self.q, to_sparse(G), h, to_sparse(A), b, self.lb, self.ub)

    def violation(self, z: np.ndarray) -> float:
        """Largest violation of any constraint at ``z`` (equality, inequality, bounds, cones); 0 if feasible."""
        v = self.linear_violation(z, self.G, self.h)
        return max([v] + [c.residual(z) for c in self.cones])

    def linear_violation(self, z: np.ndarray, G: Any, h: np.ndarray) -> float:
        """Largest violation at ``z`` of the equality rows, the bounds and ``G z <= h`` (cones not included)."""
        v = max(np.max(G @ z - h, initial=0.0), np.max(self.lb - z, initial=0.0), np.max(z - self.ub, initial=0.0))
        if self.b.size:
            v = max(v, np.abs(self.A @ z - self.b).max())
        return float(v)

    def copy(self) -> "ConicQP":
        """Shallow copy (arrays shared) that can be modified field by field."""
        return ConicQP(self.P, self.q, self.A, self.b, self.G, self.h, self.lb, self.ub, self.cones, None)
