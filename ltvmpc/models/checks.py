"""Checks of a user's model, run when a controller is built (before any long work).

:func:`check_model` evaluates the model at a few seeded sample points inside its state and input bounds
(:func:`sample_box`, also for one-sided bounds such as ``x >= 2``) and raises
:class:`~ltvmpc.exceptions.ModelError` with a message that says what to pass when

* ``step`` (or ``f``) returns the wrong number of values, or a non-finite one at a sample point;
* ``constraints`` returns a number of rows other than ``ng`` (the length of ``constraint_names``);
* a hard path row is not linear in ``u`` (the controller checks the applied input against the hard rows
  exactly, through their input Jacobian, so such a row could be accepted and violated): the row is named
  and the message says to make it soft or linear.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Sequence

import numpy as np
from numpy.typing import ArrayLike

from ..exceptions import ModelError

if TYPE_CHECKING:
    from .base import Model

#: Sample points per check, and the relative tolerance of the linearity-in-u test (finite differences of a
#: numeric model reach about 1e-8 relative; a row nonlinear in u misses by far more at these distances).
SAMPLES = 4
LINEAR_TOL = 1e-5


def sample_box(rng: np.random.Generator, lo: np.ndarray, hi: np.ndarray, center: np.ndarray,
               scale: float = 0.5, count: int | None = None) -> np.ndarray:
    """Random points inside the bounds ``lo <= v <= hi`` (each ``(n,)``, ``+-inf`` = none), for self-checks.

    ``center`` is first clipped into the bounds; each entry is then drawn uniformly from the middle ``scale``
    of its interval, ``[lo, hi]`` where both bounds are finite, ``[c - 1, c + 1]`` around the clipped centre
    ``c`` where neither is, and ``[lo, c + 1]`` or ``[c - 1, hi]`` where only one is (e.g. ``x >= 2``: the
    interval ``[2, 3]`` for a centre at 0). The interval therefore never has negative length and lies inside
    the bounds. Returns ``(n,)``, or ``(count, n)`` points with ``count``.
    """
    c = np.minimum(np.maximum(np.asarray(center, float), lo), hi)
    lo_f = np.where(np.isfinite(lo), lo, c - 1.0)
    hi_f = np.where(np.isfinite(hi), hi, c + 1.0)
    mid = 0.5 * (lo_f + hi_f)
    return mid + scale * (hi_f - lo_f) * rng.uniform(-0.5, 0.5, lo.size if count is None else (count, lo.size))


def _vector(value: ArrayLike, n: int, what: str, model: Model) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    if a.shape != (n,):
        raise ModelError(f"{type(model).__name__}.{what} returned shape {a.shape}, expected ({n},)")
    return a


def check_model(model: Model, operating_point: Sequence[ArrayLike] | None = None, seed: int = 7) -> None:
    """Raise :class:`~ltvmpc.exceptions.ModelError` for the defects listed in the module docstring."""
    from .base import has_continuous_dynamics
    nx, nu, nd, ng = model.nx, model.nu, model.nd, model.ng
    rng = np.random.default_rng(seed)
    x_c, u_c, d_c = (np.asarray(v, float) for v in (operating_point if operating_point is not None
                                                    else (np.zeros(nx), np.zeros(nu), np.zeros(nd))))
    hard = np.flatnonzero(~np.asarray(model.soft_constraints, bool))
    has_f = has_continuous_dynamics(model)
    for _ in range(SAMPLES):
        x = sample_box(rng, model.x_lb, model.x_ub, x_c)
        u1, u2 = (sample_box(rng, model.u_lb, model.u_ub, u_c) for _ in range(2))
        d = d_c + 0.1 * rng.standard_normal(nd)
        if has_f:
            _vector(model.f(x, u1, d), nx, "f(x, u, d)", model)
        xn = _vector(model.step(x, u1, d), nx, "step(x, u, d)", model)
        if not np.isfinite(xn).all():
            raise ModelError(f"{type(model).__name__}.step returned non-finite values {xn.tolist()} at x={x.tolist()}, "
                             f"u={u1.tolist()}")
        g = np.asarray(model.constraints(x, u1, d), dtype=float)
        if g.shape != (ng,):
            raise ModelError(
                f"{type(model).__name__}.constraints returned {g.size} rows, but the model declares ng = {ng} "
                f"(constraint_names={model.constraint_names!r}); pass constraint_names with one name per row "
                f"(and soft_constraints to make rows soft)")
        if not hard.size:
            continue
        g1, _, Gu = model.constraint_jacobians(x, u1, d)
        g2 = np.asarray(model.constraints(x, u2, d), dtype=float)
        pred = np.asarray(g1, float) + np.asarray(Gu, float) @ (u2 - u1)
        err = np.abs(g2 - pred)[hard]
        scale = 1.0 + np.abs(g2[hard]) + np.abs(np.asarray(g1, float)[hard])
        bad = np.flatnonzero(err > LINEAR_TOL * scale)
        if bad.size:
            r = int(hard[bad[0]])
            raise ModelError(
                f"{type(model).__name__}: hard path row {r} ({model.constraint_names[r]!r}) is not linear in u "
                f"(at x={np.round(x, 6).tolist()} its first-order model in u misses by {err[bad[0]]:.3g}); hard rows "
                f"are checked exactly through their input Jacobian, so make this row soft (soft_constraints) or "
                f"write it linear in u")
