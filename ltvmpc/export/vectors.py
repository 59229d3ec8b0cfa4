"""Test vectors of an export: a short closed loop of the Python controller, recorded for ``make test``.

The loop runs the controller on its own prediction model (``model.step``) from the operating point
perturbed by a few percent of the state box (seeded), with a small disturbance forecast varying per stage
for a model with disturbances. On every other step the references are left out (``x_ref=None,
u_ref=None``: zero, which the replay passes as NULL, the C step's same default); on the others they are the
operating point held, passed explicitly. Each step's measured state, forecast, references (zeros where left
out), whether they were left out, and the input the Python controller applied are recorded.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def perturbed_start(ctrl: Any, seed: int = 0, size: float = 0.05) -> np.ndarray:
    """The operating point's state moved by ``size`` times the half-width of each finite state bound (0.1 for
    an unbounded state), with seeded random signs."""
    m = ctrl.model
    x_op = np.asarray(ctrl.operating_point[0], float)
    lb, ub = np.asarray(m.x_lb, float), np.asarray(m.x_ub, float)
    bounded = np.isfinite(lb) & np.isfinite(ub)
    half = np.where(bounded, 0.5 * np.where(bounded, ub - lb, 0.0), 0.1 / size if size else 0.0)
    sign = np.random.default_rng(seed).choice([-1.0, 1.0], m.nx)
    return x_op + size * sign * half


def record_vectors(ctrl: Any, steps: int, seed: int = 0) -> dict[str, np.ndarray]:
    """``{"x": (T, nx), "d": (T, N, nd_api), "x_ref": (T, N+1, nx), "u_ref": (T, N, nu), "u": (T, nu),
    "null": (T,)}`` (``null`` 1 where the references were left out, see the module docstring) of
    ``steps`` closed-loop steps of ``ctrl`` (see the module docstring; ``nd_api = max(nd, 1)``). The controller
    is reset before and after."""
    m, N = ctrl.model, ctrl.N
    nd = m.nd
    x_op, u_op = (np.asarray(a, float) for a in ctrl.operating_point[:2])
    d_op = np.asarray(ctrl.operating_point[2], float) if nd else np.zeros(0)
    rng = np.random.default_rng(seed)
    x = perturbed_start(ctrl, seed)
    X_ref, U_ref = np.tile(x_op, (N + 1, 1)), np.tile(u_op, (N, 1))
    Z_x, Z_u = np.zeros((N + 1, m.nx)), np.zeros((N, m.nu))
    out: dict[str, list] = {"x": [], "d": [], "x_ref": [], "u_ref": [], "u": [], "null": []}
    ctrl.reset()
    try:
        for k in range(steps):
            D = np.tile(d_op, (N, 1)) if nd else np.zeros((N, 0))
            if nd:
                D = D + 0.02 * np.sin(0.3 * (k + np.arange(N)))[:, None] * (1.0 + np.abs(d_op))
            null = k % 2 == 0
            if null:
                plan = ctrl.step(x, D if nd else None)
            else:
                plan = ctrl.step(x, D if nd else None, x_ref=X_ref, u_ref=U_ref)
            out["x"].append(x.copy())
            out["d"].append(D if nd else np.zeros((N, 1)))
            out["x_ref"].append(Z_x if null else X_ref.copy())
            out["u_ref"].append(Z_u if null else U_ref.copy())
            out["null"].append(int(null))
            out["u"].append(plan.u.copy())
            x = np.asarray(m.step(x, plan.u, D[0] if nd else np.zeros(0)), float)
            x = x + 1e-3 * rng.standard_normal(m.nx) * np.maximum(np.abs(x_op), 1e-2)
            if not np.isfinite(x).all():
                break
    finally:
        ctrl.reset()
    return {k: np.array(v) for k, v in out.items()}
