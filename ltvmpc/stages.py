"""Stage-wise data of one horizon problem: the representation every formulation and backend reads.

At every control step the model is linearised along a trajectory ``(Xbar, Ubar)``; the result, stage by
stage (``k = 0 .. N-1``), is

* dynamics ``x_{k+1} = A_k x_k + B_k u_k + c_k``,
* path rows ``C_k x_k + D_k u_k <= d_k`` (the model's ``g(x, u, d) <= 0`` linearised at stage ``k``),
* optionally terminal rows ``C_N x_N + D_N u_{N-1} <= d_N`` (the path rows at the terminal state, with the
  last input held),

plus the measured state ``x0`` and the references of the cost (:class:`References`). That is
:class:`StageData`, in the spirit of HPIPM's ``ocp_qp``. Its constant part (weights, bounds, which rows
are soft, the terminal set) lives in :class:`~ltvmpc.problem.HorizonQP`, which turns the two into the
sparse QP; :class:`~ltvmpc.problem.Condensed` turns them into the condensed one.

:func:`linearize_stages` computes :class:`StageData` in NumPy from the model's ``linearize_all`` and
``constraint_jacobians``; :class:`~ltvmpc.compiled.CompiledStep` computes the same arrays in one compiled
CasADi function. The NumPy path is the reference the tests check the compiled one against.
"""

from __future__ import annotations

from dataclasses import dataclass

from typing import TYPE_CHECKING, Any, Callable, Sequence

import numpy as np
from numpy.typing import ArrayLike

from .exceptions import NonFiniteError, ShapeError

if TYPE_CHECKING:
    from .models.base import Model


class StageData:
    """One step's values of the horizon problem (see the module docstring).

    ``N`` stages, ``Nr = N`` or ``N + 1`` row blocks (with terminal rows), ``ng`` rows per block.

    Attributes
    ----------
    x0 : array (nx,)
        Measured (initial) state.
    A, B, c : arrays (N, nx, nx), (N, nx, nu), (N, nx)
        Affine dynamics per stage, ``x_{k+1} = A_k x_k + B_k u_k + c_k``.
    C, D, d : arrays (Nr, ng, nx), (Nr, ng, nu), (Nr, ng)
        Linearised path rows ``C_k x + D_k u <= d_k``; block ``N`` (when present) acts on ``x_N`` and
        ``u_{N-1}``. Row units are those of the model's ``g``.
    flat : array or None
        ``[A, B, c, C, D, d]`` flattened (row-major) into one vector. The compiled evaluation produces only
        this vector, and the arrays above are views of it made on first use (``views``, a function of
        ``flat`` returning the six arrays).
    """

    __slots__ = ("x0", "flat", "_arrays", "_views", "rows0")

    def __init__(self, x0: np.ndarray, A: np.ndarray | None = None, B: np.ndarray | None = None,
                 c: np.ndarray | None = None, C: np.ndarray | None = None, D: np.ndarray | None = None,
                 d: np.ndarray | None = None, *, flat: np.ndarray | None = None,
                 views: Callable[[np.ndarray], Sequence[np.ndarray]] | None = None,
                 rows0: tuple[np.ndarray, np.ndarray] | None = None):
        self.x0 = x0
        self.flat = flat
        self._views = views
        #: stage 0's rows at ``x0`` as ``(Gu (ng, nu), h (ng,))`` with ``Gu u <= h``, when the producer
        #: computed them (``None``: :meth:`~ltvmpc.problem.HorizonQP.stage0_rows` computes them)
        self.rows0 = rows0
        # (per step on the compiled path: one test, not six; the six arrays are given together or not at all)
        self._arrays: tuple[np.ndarray, ...] | None = (
            None if A is None else (A, B, c, C, D, d))  # type: ignore[assignment]
        if A is None and (flat is None or views is None):
            raise ValueError("StageData needs the six arrays, or flat and views")

    def _get(self, i: int) -> np.ndarray:
        if self._arrays is None:
            assert self._views is not None and self.flat is not None  # (checked at construction)
            self._arrays = tuple(self._views(self.flat))
        return self._arrays[i]

    A = property(lambda self: self._get(0), doc="Dynamics matrices (N, nx, nx).")
    B = property(lambda self: self._get(1), doc="Input matrices (N, nx, nu).")
    c = property(lambda self: self._get(2), doc="Affine terms (N, nx).")
    C = property(lambda self: self._get(3), doc="Row state coefficients (Nr, ng, nx).")
    D = property(lambda self: self._get(4), doc="Row input coefficients (Nr, ng, nu).")
    d = property(lambda self: self._get(5), doc="Row right-hand sides (Nr, ng).")

    def flat_values(self) -> np.ndarray:
        """``[A, B, c, C, D, d]`` flattened (row-major) into one vector."""
        if self.flat is None:
            self.flat = np.concatenate([self._get(i).reshape(-1) for i in range(6)])
        return self.flat


def first_stage(ref: ArrayLike | None, n: int) -> np.ndarray | None:
    """Stage 0 of a reference given as ``(n,)`` (held) or ``(K, n)`` (one row per stage); None stays None."""
    if ref is None:
        return None
    a = np.asarray(ref, float)
    return a.reshape(n) if a.ndim <= 1 else a[0]


def linearize_stages(model: Model, x0: np.ndarray, Xbar: np.ndarray, Ubar: np.ndarray, D: np.ndarray,
                     terminal_rows: bool = False) -> StageData:
    """:class:`StageData` of ``model`` along ``Xbar (N+1, nx)`` (``Xbar[N]`` used by terminal rows only),
    ``Ubar (N, nu)``, ``D (N, nd)``, from ``x0 (nx,)``. The rows' right-hand side is
    ``d = Gx xbar + Gu ubar - g`` (first-order expansion of ``g <= 0``)."""
    N = Ubar.shape[0]
    A, B, c, g, Gx, Gu = model.linearize_all(Xbar[:N], Ubar, D)
    d = np.einsum("jri,ji->jr", Gx, Xbar[:N]) + np.einsum("jri,ji->jr", Gu, Ubar) - g
    if terminal_rows:
        # (the batch form checks the shapes the model returns: a ModelError names a wrong one)
        gs, Gxs, Gus = model.constraint_jacobians_batch(Xbar[N:N + 1], Ubar[N - 1:N], D[N - 1:N])
        gN, GxN, GuN = gs[0], Gxs[0], Gus[0]
        Gx = np.concatenate([Gx, GxN[None]])
        Gu = np.concatenate([Gu, GuN[None]])
        d = np.concatenate([d, (GxN @ Xbar[N] + GuN @ Ubar[N - 1] - gN)[None]])
    return StageData(np.asarray(x0, float), A, B, c, Gx, Gu, d)


def constant_stages(model: Any, N: int, terminal_rows: bool) -> tuple[StageData, tuple[np.ndarray,
                                                                                    np.ndarray] | None]:
    """A :class:`~ltvmpc.models.LinearModel`'s stage data over ``N`` stages with zero disturbance (its arrays do
    not depend on the trajectory, so they are built once), and its disturbance terms ``(E (N, nx, nd), F (ng,
    nd))`` when ``nd > 0`` (else None): ``E_k d_k`` and ``-F d_k`` are added per step."""
    nx, nu = model.nx, model.nu
    E = model.stacked(N)[3]  # (raises for per-stage matrices of another length)
    data = linearize_stages(model, np.zeros(nx), np.zeros((N + 1, nx)), np.zeros((N, nu)), np.zeros((N, model.nd)),
                            terminal_rows)
    data.flat_values()
    return data, ((E, model.F) if model.nd else None)


@dataclass
class References:
    """The cost's references of one step, validated (see :meth:`from_user`).

    Attributes
    ----------
    x : array (N+1, nx)
        State reference per stage (``x[N]`` is the terminal cost's and the terminal ellipse's centre).
    u : array (N, nu)
        Input reference per stage.
    u_prev : array (nu,)
        Input applied before this step (``u_{-1}`` of the input-rate terms).
    zero : bool
        True when ``x`` and ``u`` are all zero (the fast path of the cost vector).
    """

    x: np.ndarray
    u: np.ndarray
    u_prev: np.ndarray
    zero: bool = False

    @staticmethod
    def stack(value: ArrayLike | None, name: str, rows: int, size: int) -> np.ndarray | None:
        """``value`` as ``(rows, size)`` from ``None`` (returns None), ``(size,)`` (held) or ``(rows, size)``;
        raises :class:`ShapeError` / :class:`NonFiniteError` naming ``name``."""
        if value is None:
            return None
        a = np.asarray(value, dtype=float)
        if a.shape == (size,) or (size == 1 and a.ndim == 0):
            a = np.broadcast_to(a.reshape(1, size), (rows, size))
        elif a.shape != (rows, size):
            raise ShapeError(f"{name} must have shape ({size},) or ({rows}, {size}), got {a.shape}")
        if not np.isfinite(a).all():
            raise NonFiniteError(f"{name} must be finite, got {a.tolist()}")
        return a
