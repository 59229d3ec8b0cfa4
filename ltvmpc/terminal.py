"""Terminal ingredients: LQR terminal weight from the discrete algebraic Riccati equation.

``P`` solves ``A'PA - P - A'PB (R + B'PB)^-1 B'PA + Q = 0`` for the model's discrete step linearised at an
operating point ``(x, u, d)`` (an equilibrium: for a hovering quadrotor, the hover thrust); it is computed
with python-control's ``dlqr`` (never a hand-written iteration). With the paper's case-1 weights, at the
origin, ``P ~= [[21.5, 3.35], [3.35, 0.80]]``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Sequence

import numpy as np
from numpy.typing import ArrayLike

from .exceptions import ConfigurationError, ModelError

if TYPE_CHECKING:
    from .models.base import Model


def operating_point_of(model: Model, operating_point: Sequence[ArrayLike] | None = None
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(x (nx,), u (nu,), d (nd,))``: ``operating_point`` if given (``(x, u)`` or ``(x, u, d)``), else the
    model's :attr:`~ltvmpc.models.Model.operating_point`, else the origin."""
    from .models.base import check_operating_point
    if operating_point is not None:
        return check_operating_point(operating_point, model.nx, model.nu, model.nd)
    own = getattr(model, "operating_point", None)
    if own is not None:
        return own
    return np.zeros(model.nx), np.zeros(model.nu), np.zeros(model.nd)


def _linearized(model: Model, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    A, B, _ = model.linearize(x, u, d)
    nx, nu = model.nx, model.nu
    if np.shape(A) != (nx, nx) or np.shape(B) != (nx, nu):
        raise ModelError(f"{type(model).__name__}.linearize returned A of shape {np.shape(A)}, expected ({nx}, {nx}), "
                         f"and B of shape {np.shape(B)}, expected ({nx}, {nu})")
    return np.asarray(A, float), np.asarray(B, float)


def lqr_terminal(model: Model, Q: np.ndarray, R: np.ndarray, x_ref: np.ndarray | None = None,
                 u_ref: np.ndarray | None = None, d_ref: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(P (nx, nx), K (nu, nx))``: DARE solution and LQR gain (``u = u_ref - K (x - x_ref)``).

    The model is linearised at ``(x_ref, u_ref, d_ref)`` (default all zeros). Raises
    :class:`~ltvmpc.exceptions.ConfigurationError` naming the point (and saying how to pass ``P``) if the
    DARE has no stabilising solution there.
    """
    x = np.zeros(model.nx) if x_ref is None else np.asarray(x_ref, float)
    u = np.zeros(model.nu) if u_ref is None else np.asarray(u_ref, float)
    d = np.zeros(model.nd) if d_ref is None else np.asarray(d_ref, float)
    A, B = _linearized(model, x, u, d)
    import control  # python-control: imported on first use (it pulls in matplotlib)
    try:
        K, P, _ = control.dlqr(A, B, Q, R)
    except Exception as exc:  # python-control raises several types for unsolvable DAREs
        raise ConfigurationError(
            f"the DARE for the terminal weight has no stabilising solution at the operating point x={x.tolist()}, "
            f"u={u.tolist()}, d={d.tolist()} ({exc}); pass operating_point=(x, u) at an equilibrium of the model "
            f"(e.g. the hover thrust), or a terminal weight P=(nx, nx) array, which skips the DARE") from exc
    P = np.asarray(P, float)
    return 0.5 * (P + P.T), np.asarray(K, float)


def lqr_gain(model: Model, P: np.ndarray, R: np.ndarray, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
    """The one-step LQR gain ``K = (R + B'PB)^-1 B'PA`` (nu, nx) of a given terminal weight ``P`` at ``(x, u,
    d)``; no DARE is solved (``R`` positive definite makes the system solvable for any ``P >= 0``)."""
    A, B = _linearized(model, x, u, d)
    return np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)


def ellipse_level(P: np.ndarray, x: np.ndarray) -> float:
    """``x' P x``: the terminal-set level of state ``x`` (inside the ellipse when <= beta)."""
    x = np.asarray(x, float)
    return float(x @ P @ x)
