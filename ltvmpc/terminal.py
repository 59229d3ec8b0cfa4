"""Terminal ingredients: LQR terminal weight from the discrete algebraic Riccati equation.

``P`` solves ``A'PA - P - A'PB (R + B'PB)^-1 B'PA + Q = 0`` for the Euler model linearised at the target
``(x_ref, u_ref, d)``; it is computed with python-control's ``dlqr`` (never a hand-written iteration).
With the paper's case-1 weights, ``P ~= [[21.5, 3.35], [3.35, 0.80]]``.
"""

from __future__ import annotations

import control
import numpy as np

from .exceptions import ConfigurationError, ModelError


def lqr_terminal(model, Q: np.ndarray, R: np.ndarray, x_ref=None, u_ref=None, d_ref=None):
    """Return ``(P (nx, nx), K (nu, nx))``: DARE solution and LQR gain (``u = u_ref - K (x - x_ref)``).

    The model is linearised at ``(x_ref, u_ref, d_ref)`` (default all zeros: no wind).
    Raises :class:`~ltvmpc.exceptions.ConfigurationError` if the linearisation is not stabilisable.
    """
    x = np.zeros(model.nx) if x_ref is None else np.asarray(x_ref, float)
    u = np.zeros(model.nu) if u_ref is None else np.asarray(u_ref, float)
    d = np.zeros(model.nd) if d_ref is None else np.asarray(d_ref, float)
    A, B, _ = model.linearize(x, u, d)
    nx, nu = model.nx, model.nu
    if np.shape(A) != (nx, nx) or np.shape(B) != (nx, nu):
        raise ModelError(f"{type(model).__name__}.linearize returned A of shape {np.shape(A)}, expected ({nx}, {nx}), "
                         f"and B of shape {np.shape(B)}, expected ({nx}, {nu})")
    try:
        K, P, _ = control.dlqr(A, B, Q, R)
    except Exception as exc:  # python-control raises several types for unsolvable DAREs
        raise ConfigurationError(f"the DARE has no stabilising solution at x={x}, u={u}: {exc}") from exc
    P = np.asarray(P, float)
    return 0.5 * (P + P.T), np.asarray(K, float)


def ellipse_level(P: np.ndarray, x: np.ndarray) -> float:
    """``x' P x``: the terminal-set level of state ``x`` (inside the ellipse when <= beta)."""
    x = np.asarray(x, float)
    return float(x @ P @ x)
