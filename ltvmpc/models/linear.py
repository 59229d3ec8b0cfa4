"""Linear models given by matrices: ``x+ = A x + B u + E d + c``, rows ``C x + D u + F d <= h``.

A :class:`LinearModel` is a :class:`~ltvmpc.models.Model` like any other (bounds, soft rows, names,
operating point, the NMPC reference), so everything that takes a model takes it. Its point is speed: its
stage data does not depend on the trajectory, so :class:`~ltvmpc.LTVMPC` builds it once, at construction,
and per step only the measured state, the references, the disturbance forecast (when ``nd > 0``) and the
warm start change. There is nothing to relinearise, and one QP per step is exact (``iterations=1``).

Time-varying prediction models are given as per-stage arrays: ``A (N, nx, nx)``, ``B (N, nx, nu)``,
``c (N, nx)``, ``E (N, nx, nd)`` describe stage ``k`` of every horizon (for example a non-uniform time grid
along the horizon); the controller's horizon must then be ``N``. The plant (:meth:`LinearModel.step`) uses
stage 0.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
from numpy.typing import ArrayLike

from ..exceptions import ConfigurationError, ModelError, ShapeError
from ..validation import all_finite
from .base import Model


def _matrix(value: ArrayLike, name: str, rows: int, cols: int, stages: int | None) -> np.ndarray:
    """``value`` as a new array (a copy: the caller may reuse its buffer) of shape ``(rows, cols)`` or
    ``(stages, rows, cols)`` (``stages`` None: either, any length)."""
    a = np.array(value, float)
    if a.ndim == 1 and cols == 1:
        a = a.reshape(rows, 1) if a.size == rows else a
    ok = (a.ndim == 2 and a.shape == (rows, cols)) or (a.ndim == 3 and a.shape[1:] == (rows, cols)
                                                       and a.shape[0] >= 1 and (stages is None or a.shape[0] == stages))
    if not ok:
        want = f"({rows}, {cols})" + ("" if stages == 0 else f" or (N, {rows}, {cols})")
        raise ShapeError(f"{name} must have shape {want}, got {a.shape}")
    if not all_finite(a):
        raise ConfigurationError(f"{name} must be finite, got non-finite entries")
    return a


class LinearModel(Model):
    """Discrete linear (affine) model ``x+ = A x + B u + E d + c`` with optional path rows
    ``C x + D u + F d <= h``.

    Parameters
    ----------
    A : array (nx, nx) or (N, nx, nx)
        State matrix (per stage for a time-varying prediction model).
    B : array (nx, nu) or (N, nx, nu)
        Input matrix.
    ts : float
        Sample time (s).
    u_lb, u_ub : array (nu,)
        Input bounds (finite or +-inf).
    c : array (nx,) or (N, nx), optional
        Affine term; default 0.
    E : array (nx, nd) or (N, nx, nd), optional
        Disturbance matrix; default none (``nd = 0``).
    C, D : arrays (ng, nx), (ng, nu), optional
        Path rows ``C x + D u + F d <= h``, imposed at every stage. Default none.
    h : array (ng,), optional
        Right-hand side of the rows (required with ``C`` or ``D``).
    F : array (ng, nd), optional
        Disturbance coefficients of the rows; default 0.
    **kwargs
        ``x_lb``, ``x_ub``, names, ``soft_constraints``, ``soft_state_bounds``, ``operating_point``: as for
        :class:`~ltvmpc.models.Model`. ``constraint_names`` defaults to ``row0, row1, ...``.

    Every matrix is copied at construction: changing an array passed in afterwards changes nothing.
    """

    def __init__(self, A: ArrayLike, B: ArrayLike, ts: float, u_lb: ArrayLike, u_ub: ArrayLike, *,
                 c: ArrayLike | None = None, E: ArrayLike | None = None, C: ArrayLike | None = None,
                 D: ArrayLike | None = None, h: ArrayLike | None = None, F: ArrayLike | None = None,
                 constraint_names: Sequence[str] | None = None, **kwargs: Any) -> None:
        A0 = np.asarray(A, float)
        if A0.ndim not in (2, 3) or A0.shape[-1] != A0.shape[-2]:
            raise ShapeError(f"A must have shape (nx, nx) or (N, nx, nx), got {A0.shape}")
        nx = A0.shape[-1]
        B0 = np.asarray(B, float)
        if B0.ndim not in (2, 3) or B0.shape[-2] != nx:
            raise ShapeError(f"B must have shape ({nx}, nu) or (N, {nx}, nu) (A has nx = {nx}), got {B0.shape}")
        nu = B0.shape[-1]
        stages = {a.shape[0] for a in (A0, B0) if a.ndim == 3}
        self.A = _matrix(A0, "A", nx, nx, None)
        self.B = _matrix(B0, "B", nx, nu, None)
        if E is None:
            nd = 0
            self.E = np.zeros((nx, 0))
        else:
            E0 = np.asarray(E, float)
            if E0.ndim not in (2, 3) or E0.shape[-2] != nx:
                raise ShapeError(f"E must have shape ({nx}, nd) or (N, {nx}, nd), got {E0.shape}")
            nd = E0.shape[-1]
            self.E = _matrix(E0, "E", nx, nd, None)
            if self.E.ndim == 3:
                stages.add(self.E.shape[0])
        if c is None:
            self.c = np.zeros(nx)
        else:
            c0 = np.asarray(c, float)
            if not ((c0.ndim == 1 and c0.shape == (nx,)) or (c0.ndim == 2 and c0.shape[1] == nx)):
                raise ShapeError(f"c must have shape ({nx},) or (N, {nx}), got {c0.shape}")
            if not all_finite(c0):
                raise ConfigurationError("c must be finite, got non-finite entries")
            self.c = c0.copy()
            if c0.ndim == 2:
                stages.add(c0.shape[0])
        if len(stages) > 1:
            raise ShapeError(f"per-stage A, B, c and E must have the same number of stages, got {sorted(stages)}")
        #: stages of a time-varying prediction model (``None`` for an LTI model)
        self.stages: int | None = stages.pop() if stages else None
        if C is None and D is None:
            if h is not None or F is not None:
                raise ConfigurationError("h and F describe path rows C x + D u + F d <= h; pass C or D too")
            ng = 0
            self.C, self.D, self.h, self.F = np.zeros((0, nx)), np.zeros((0, nu)), np.zeros(0), np.zeros((0, nd))
        else:
            if h is None:
                raise ConfigurationError("path rows C x + D u <= h need h (ng,)")
            h0 = np.asarray(h, float).reshape(-1)
            ng = h0.size
            self.h = h0.copy()
            self.C = np.zeros((ng, nx)) if C is None else _matrix(C, "C", ng, nx, 0)
            self.D = np.zeros((ng, nu)) if D is None else _matrix(D, "D", ng, nu, 0)
            self.F = np.zeros((ng, nd)) if F is None else _matrix(F, "F", ng, nd, 0)
            if not all_finite(h0):
                raise ConfigurationError(f"h must be finite, got {h0}")
        names = list(constraint_names) if constraint_names is not None else [f"row{i}" for i in range(ng)]
        if len(names) != ng:
            raise ShapeError(f"constraint_names must have {ng} entries (one per row of h), got {len(names)}")
        super().__init__(nx=nx, nu=nu, nd=nd, ts=ts, u_lb=u_lb, u_ub=u_ub, constraint_names=names, **kwargs)

    @classmethod
    def from_statespace(cls, sys: Any, ts: float | None = None, *, u_lb: ArrayLike, u_ub: ArrayLike,
                        **kwargs: Any) -> LinearModel:
        """A model from a ``control.StateSpace``: a continuous one discretised at ``ts`` by zero-order hold, a
        discrete one at its ``dt``; see :func:`ltvmpc.models.interop.from_statespace` for the arguments."""
        from .interop import from_statespace
        return from_statespace(sys, ts, u_lb=u_lb, u_ub=u_ub, **kwargs)

    def stage(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(A_k, B_k, c_k, E_k)`` of stage ``k`` (the same for every ``k`` of an LTI model)."""
        pick = lambda a, nd: a[k] if a.ndim == nd else a
        return pick(self.A, 3), pick(self.B, 3), pick(self.c, 2), pick(self.E, 3)

    def stacked(self, N: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(A (N, nx, nx), B (N, nx, nu), c (N, nx), E (N, nx, nd))`` over a horizon of ``N`` stages; raises
        :class:`~ltvmpc.exceptions.ConfigurationError` when a time-varying model has another length."""
        if self.stages is not None and self.stages != N:
            raise ConfigurationError(f"this LinearModel has per-stage matrices for {self.stages} stages; the horizon "
                                     f"must be {self.stages}, got {N}")
        tile = lambda a, nd: np.array(a, float) if a.ndim == nd else np.repeat(a[None], N, axis=0)
        return tile(self.A, 3), tile(self.B, 3), tile(self.c, 2), tile(self.E, 3)

    # ----------------------------------------------------------------------------- numeric
    def step(self, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        A, B, c, E = self.stage(0)
        x, u = np.asarray(x, float), np.asarray(u, float)
        out = A @ x + B @ u + c
        return out + E @ np.asarray(d, float) if self.nd else out

    def linearize(self, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        A, B, c, E = self.stage(0)
        return A.copy(), B.copy(), (c + E @ np.asarray(d, float)) if self.nd else c.copy()

    def linearize_batch(self, X: np.ndarray, U: np.ndarray, D: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        N = X.shape[0]
        A, B, c, E = self.stacked(N)
        if self.nd:
            c = c + np.einsum("kij,kj->ki", E, np.asarray(D, float))
        return A, B, c

    def constraints(self, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        g = self.C @ np.asarray(x, float) + self.D @ np.asarray(u, float) - self.h
        return g + self.F @ np.asarray(d, float) if self.nd else g

    def constraint_jacobians(self, x: np.ndarray, u: np.ndarray,
                             d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.constraints(x, u, d), self.C.copy(), self.D.copy()

    def constraint_jacobians_batch(self, X: np.ndarray, U: np.ndarray,
                                   D: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        N = X.shape[0]
        g = X @ self.C.T + U @ self.D.T - self.h
        if self.nd:
            g = g + np.asarray(D, float) @ self.F.T
        return g, np.repeat(self.C[None], N, axis=0), np.repeat(self.D[None], N, axis=0)

    # ----------------------------------------------------------------------------- symbolic (NMPC)
    def step_symbolic(self, x: Any, u: Any, d: Any, ops: Any) -> list:
        if self.stages is not None:
            raise ModelError("a LinearModel with per-stage matrices has no single discrete step; the NMPC reference "
                             "and the compiled evaluation need one (LTVMPC uses its stage data directly)")
        A, B, c, E = self.stage(0)
        return [sum(A[i, j] * x[j] for j in range(self.nx)) + sum(B[i, j] * u[j] for j in range(self.nu))
                + sum(E[i, j] * d[j] for j in range(self.nd)) + c[i] for i in range(self.nx)]

    def constraints_symbolic(self, x: Any, u: Any, d: Any, ops: Any) -> list:
        return [sum(self.C[r, j] * x[j] for j in range(self.nx)) + sum(self.D[r, j] * u[j] for j in range(self.nu))
                + sum(self.F[r, j] * d[j] for j in range(self.nd)) - self.h[r] for r in range(self.ng)]
