"""Shared machinery of the persistent native backends (OSQP, PIQP, ProxSuite, Clarabel).

A persistent backend is set up once for a QP *structure* (see :attr:`ltvmpc.qp.ConicQP.structure`) and then
only updated in place: new values of ``q``, ``A``, ``b``, ``G``, ``h`` are written into the solver, which
keeps its symbolic factorisation. :class:`StackedMatrix` maps the QP's fixed-pattern CSC data arrays into
the solver's own stacked matrix with one NumPy gather, so no sparse matrix is built per step.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np
import scipy.sparse as sp

from ..qp import ConicQP
from .base import Backend, QPSolution


def sorted_csc(parts_or_matrix: Any) -> sp.csc_matrix:
    """A new CSC matrix with sorted indices from a matrix (sparse or dense) or from a QP's CSC parts
    ``(data, indices, indptr, shape)``: the fixed sparsity pattern a persistent backend sets up once."""
    m = (parts_or_matrix if sp.issparse(parts_or_matrix) or isinstance(parts_or_matrix, np.ndarray)
         else ConicQP.csc_from_parts(parts_or_matrix))
    m = sp.csc_matrix(m)
    m.sort_indices()
    return m


class StackedMatrix:
    """Vertical stack of CSC blocks with fixed patterns; :meth:`data` returns the stack's CSC data.

    ``blocks`` are CSC matrices (their values are the initial/constant values; a block's pattern may
    contain explicit zeros). ``data(i, values)`` semantics: pass the new data arrays of the variable blocks
    in block order through :meth:`set_block`, then read :meth:`data`.
    """

    def __init__(self, blocks: list):
        blocks = [sp.csc_matrix(b) for b in blocks]
        sizes = [b.nnz for b in blocks]
        self.offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        coded = []
        for b, off in zip(blocks, self.offsets[:-1]):
            c = sp.csc_matrix((np.arange(off + 1, off + b.nnz + 1, dtype=float), b.indices, b.indptr), shape=b.shape)
            coded.append(c)
        M = sp.csc_matrix(sp.vstack(coded, format="csc"))
        M.sort_indices()
        if M.nnz != self.offsets[-1]:
            raise AssertionError("stacked pattern lost entries")
        self.perm = M.data.astype(np.int64) - 1
        self.indices, self.indptr, self.shape = M.indices.copy(), M.indptr.copy(), M.shape
        self._vals = np.concatenate([b.data for b in blocks]) if blocks else np.zeros(0)

    def set_block(self, i: int, data: np.ndarray) -> None:
        """Replace the values of block ``i`` (same pattern, CSC order)."""
        self._vals[self.offsets[i]:self.offsets[i + 1]] = data

    def data(self) -> np.ndarray:
        """CSC data of the stacked matrix, in its own pattern order."""
        return self._vals[self.perm]

    def matrix(self) -> sp.csc_matrix:
        """The stacked matrix with the current values."""
        return sp.csc_matrix((self.data(), self.indices, self.indptr), shape=self.shape)


def box_rows(qp: ConicQP) -> tuple[sp.csc_matrix, np.ndarray]:
    """Identity rows of the finite bounds: ``(I_fin csc, indices)``."""
    fin = np.flatnonzero(np.isfinite(qp.lb) | np.isfinite(qp.ub))
    return sp.csc_matrix(sp.identity(qp.n, format="csr")[fin]), fin


class IterationBudget:
    """An iteration limit that keeps a solver without a time limit of its own (PIQP, ProxSuite) within the
    backend's remaining time budget: the remaining time over the measured seconds per iteration (the largest
    of the last few solves, so a slow period does not make the limit optimistic), never above ``default``
    and never below ``floor``. Before any solve has been measured the limit is ``default``."""

    def __init__(self, default: int, floor: int = 20) -> None:
        self.default, self.floor = int(default), int(floor)
        self._per_iter: list[float] = []
        self._warm: list[float] = []

    def limit(self, remaining: float) -> int:
        """The iteration limit for a solve that may take ``remaining`` seconds."""
        if not self._per_iter or not np.isfinite(remaining):
            return self.default
        k = int(remaining / max(self._per_iter))
        return max(self.floor, min(self.default, k))

    def seconds_per_iteration(self) -> float | None:
        """The median measured seconds per iteration of the last few solves (None before any; the median,
        because a structure's first solve also pays the solver's setup)."""
        return float(np.median(self._per_iter)) if self._per_iter else None

    def warm_seconds_per_iteration(self) -> float | None:
        """As :meth:`seconds_per_iteration`, over the solves recorded with ``cold=False`` only (None before
        any)."""
        return float(np.median(self._warm)) if self._warm else None

    def record(self, seconds: float, iterations: int, cold: bool = False) -> None:
        """Measure a finished solve: ``seconds`` of wall time for ``iterations`` iterations; ``cold`` for a
        solve whose rate is no measure of the later ones (a solver's first solve after its setup)."""
        if iterations > 0 and seconds > 0:
            self._per_iter = (self._per_iter + [seconds / iterations])[-5:]
            if not cold:
                self._warm = (self._warm + [seconds / iterations])[-5:]


class PersistentBackend(Backend):
    """Backend that sets up its solver once per QP structure and updates values in place afterwards."""

    path = "native"
    persistent = True

    def __init__(self, polygon_facets: int = 16, **settings: Any) -> None:
        super().__init__(polygon_facets=polygon_facets, **settings)
        self._structure = None
        self._P = None
        self.setups = 0

    def reset(self) -> None:
        self._structure = None

    def _solve(self, qp: ConicQP, initvals: np.ndarray | None) -> QPSolution:
        if qp.structure is None or qp.structure is not self._structure or qp.P is not self._P:
            self._setup(qp)
            self._setup_checker(qp)
            self._structure, self._P = qp.structure, qp.P
            self.setups += 1
        else:
            self._update(qp)
        return self._run(qp, initvals)

    def _setup_checker(self, qp: ConicQP) -> None:
        """Rows ``[A; G; polygon]`` (polygon only for QP-only backends) for the fast feasibility check."""
        G_poly, self._chk_h_poly = ((None, np.zeros(0)) if self.native_cones
                                    else qp.cone_polytopes(self.polygon_facets)[:2])  # type: tuple[Any, np.ndarray]
        self._chk = StackedMatrix([sorted_csc(qp.A), sorted_csc(qp.G)] + ([G_poly] if G_poly is not None else []))

    def violation(self, qp: ConicQP, z: np.ndarray) -> float:
        """Largest row violation of ``z`` (same value as the generic check, without building the QP's matrices)."""
        if qp.structure is None or self._structure is not qp.structure:
            return super().violation(qp, z)
        self._chk.set_block(0, qp.A_data)
        self._chk.set_block(1, qp.G_data)
        r = sp.csc_matrix((self._chk.data(), self._chk.indices, self._chk.indptr), shape=self._chk.shape) @ z
        me = qp.m_eq
        v = max(np.abs(r[:me] - qp.b).max(initial=0.0),
                np.max(r[me:] - np.concatenate([qp.h, self._chk_h_poly]), initial=0.0),
                np.max(qp.lb - z, initial=0.0), np.max(z - qp.ub, initial=0.0))
        if self.native_cones:
            v = max([v] + [c.residual(z) for c in qp.cones])
        return float(v)

    def _setup(self, qp: ConicQP) -> None:
        raise NotImplementedError

    def _update(self, qp: ConicQP) -> None:
        raise NotImplementedError

    def _run(self, qp: ConicQP, initvals: np.ndarray | None) -> QPSolution:
        raise NotImplementedError


def lu_residuals(P: Any, q: np.ndarray, M: Any, l: np.ndarray, u: np.ndarray, z: np.ndarray,
                 y: np.ndarray) -> tuple[float, float, float]:
    """qpsolvers-style residuals of ``min 1/2 z'Pz + q'z  s.t.  l <= M z <= u`` at primal ``z``, dual ``y``.

    ``y > 0`` multiplies the upper bound, ``y < 0`` the lower one. Returns ``(primal, dual, gap)``:
    ``primal = ||M z - proj_[l,u](M z)||_inf``, ``dual = ||P z + q + M' y||_inf``,
    ``gap = |z'Pz + q'z + u'y+ + l'y-|`` (infinite bounds carry zero multipliers).
    """
    Mz = M @ z
    primal = float(np.max(np.maximum(Mz - u, l - Mz), initial=0.0))
    dual = float(np.abs(P @ z + q + M.T @ y).max(initial=0.0))
    yp, ym = np.maximum(y, 0.0), np.minimum(y, 0.0)
    sup = np.where(yp > 0, u, 0.0) @ yp + np.where(ym < 0, l, 0.0) @ ym
    gap = float(abs(z @ (P @ z) + q @ z + sup))
    return primal, dual, gap


def deferred_lu_residuals(P: Any, q: np.ndarray, M: Any, l: np.ndarray, u: np.ndarray, z: np.ndarray,
                          y: np.ndarray) -> Callable[[], tuple[float, float, float]]:
    """A callable computing :func:`lu_residuals` later; ``M`` is a matrix, CSC parts, or a callable."""
    def evaluate() -> tuple[float, float, float]:
        mat = M() if callable(M) else (ConicQP.csc_from_parts(M) if isinstance(M, tuple) else M)
        return lu_residuals(P, q, mat, l, u, z, y)
    return evaluate
