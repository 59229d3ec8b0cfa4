"""Safe inputs: projection of a candidate input onto the hard constraints at the current state.

Used whenever the QP solve cannot be trusted. Hard constraints are the input box and the hard path rows
(linear in ``u`` at the current state). Dykstra's alternating projection finds the nearest point of their
intersection; the result is always clipped to the box, so no input outside the bounds is ever returned.
"""

from __future__ import annotations

import numpy as np


def project_input(u: np.ndarray, lb: np.ndarray, ub: np.ndarray, Gu: np.ndarray | None = None,
                  h: np.ndarray | None = None, iterations: int = 200, tol: float = 1e-12) -> np.ndarray:
    """Nearest point to ``u`` of ``{lb <= u <= ub, Gu u <= h}`` (Dykstra); shapes ``(nu,)``, ``(m, nu)``, ``(m,)``."""
    u = np.clip(np.nan_to_num(np.asarray(u, float)), lb, ub)
    if Gu is None or Gu.shape[0] == 0 or (Gu @ u - h).max() <= tol:
        return u
    sets = [("box", None)] + [("half", i) for i in range(Gu.shape[0])]
    incr = [np.zeros_like(u) for _ in sets]
    y = u.copy()
    for _ in range(iterations):
        for k, (kind, i) in enumerate(sets):
            v = y + incr[k]
            if kind == "box":
                p = np.clip(v, lb, ub)
            else:
                a = Gu[i]
                nrm = float(a @ a)
                viol = float(a @ v - h[i])
                p = v - (viol / nrm) * a if (viol > 0 and nrm > 0) else v
            incr[k] = v - p
            y = p
        if np.all(Gu @ y <= h + tol):
            break
    return np.clip(y, lb, ub)
