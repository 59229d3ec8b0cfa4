"""Safe inputs: the input closest to a candidate that meets the hard constraints at the current state.

Used whenever the QP solve cannot be trusted. Hard constraints are the input box (within the rate bound of
the previous input, when there is one) and the hard path rows, linear in ``u`` at the current state:
``Gu u <= h``. :func:`safe_input` solves the small projection QP

    minimise ||u - u_c||^2   subject to   lb <= u <= ub,  Gu u <= h

exactly with DAQP (a dense active-set solver; ``nu`` variables). Where no input meets the rows within the
box it returns the least-violating one instead (the rows relaxed by slacks with a large L1 weight) and says
so. The returned input is always finite and inside the box.
"""

from __future__ import annotations

import numpy as np

#: Weight of the rows' slacks in the least-violating problem (per unit of row violation), against the unit
#: weight of the distance to the candidate.
VIOLATION_WEIGHT = 1e6
_INF = 1e30  # DAQP's infinity for absent bounds
_FEASIBLE_TOL = 1e-9


def _box(lb: np.ndarray, ub: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.maximum(np.asarray(lb, float), -_INF), np.minimum(np.asarray(ub, float), _INF)


def safe_input(u: np.ndarray, lb: np.ndarray, ub: np.ndarray, Gu: np.ndarray | None = None,
               h: np.ndarray | None = None) -> tuple[np.ndarray, bool]:
    """``(u_safe (nu,), feasible)``: the point of ``{lb <= u <= ub, Gu u <= h}`` nearest to ``u`` (shapes
    ``(nu,)``, ``(m, nu)``, ``(m,)``), or, when that set is empty, the least-violating input in the box
    (``feasible`` False). A NaN candidate counts as zero."""
    c = np.asarray(u, float)
    if not np.isfinite(c).all():
        c = np.nan_to_num(c, nan=0.0, posinf=0.0, neginf=0.0)
    c_box = np.minimum(np.maximum(c, lb), ub)
    if Gu is None or Gu.shape[0] == 0 or float((Gu @ c_box - h).max()) <= _FEASIBLE_TOL:
        return c_box, True  # (the nearest point of the box meets the rows: it is the answer)
    import daqp
    assert h is not None, "safe_input: rows Gu need their right-hand side h"
    lo, hi = _box(lb, ub)
    nu, m = c.size, Gu.shape[0]
    A = np.ascontiguousarray(Gu, dtype=float)
    x, _, flag, _ = daqp.solve(np.eye(nu), -c, A, np.concatenate([hi, h]), np.concatenate([lo, np.full(m, -_INF)]))
    if flag > 0 and np.isfinite(x).all() and float((Gu @ x - h).max()) <= 1e-7 * max(1.0, float(np.abs(h).max())):
        return np.clip(x, lo, hi), True
    # no input meets the rows: minimise ||u - c||^2 / 2 + w sum(s), Gu u - s <= h, s >= 0 (s tiny curvature)
    H = np.diag(np.concatenate([np.ones(nu), np.full(m, 1e-9)]))
    f = np.concatenate([-c, np.full(m, VIOLATION_WEIGHT)])
    A2 = np.hstack([A, -np.eye(m)])
    bu = np.concatenate([hi, np.full(m, _INF), h])
    bl = np.concatenate([lo, np.zeros(m), np.full(m, -_INF)])
    x2, _, flag2, _ = daqp.solve(H, f, A2, bu, bl)
    out = x2[:nu] if flag2 > 0 and np.isfinite(x2).all() else c_box
    return np.clip(out, lo, hi), False


def project_input(u: np.ndarray, lb: np.ndarray, ub: np.ndarray, Gu: np.ndarray | None = None,
                  h: np.ndarray | None = None) -> np.ndarray:
    """:func:`safe_input`'s input alone."""
    return safe_input(u, lb, ub, Gu, h)[0]
