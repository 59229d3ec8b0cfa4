"""Simulated plant: the continuous dynamics integrated more accurately than the Euler prediction model.

The plant uses its own model instance (e.g. with a mass error) and integrates ``f`` with classical RK4
over ``substeps`` sub-steps per sample, holding the input (zero-order hold) and evaluating the
disturbance at every RK4 stage time, so prediction/plant mismatch is real.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from .validation import positive_int


class Plant:
    """Continuous-time plant ``dx/dt = model.f(x, u, d(t))``.

    Parameters
    ----------
    model : Model
        Model whose ``f`` is the true dynamics (its ``ts`` is not used).
    disturbance : callable, optional
        ``t (K,) -> d (K, nd)``: the true disturbance; default zero.
    substeps : int
        RK4 sub-steps per sample (>= 1).
    """

    def __init__(self, model, disturbance: Callable[[np.ndarray], np.ndarray] | None = None, substeps: int = 10):
        self.model = model
        self.substeps = positive_int(substeps, "substeps")
        nd = model.nd
        self.disturbance = disturbance if disturbance is not None else (lambda t: np.zeros((np.size(t), nd)))

    def d(self, t: float) -> np.ndarray:
        """True disturbance at time ``t`` (nd,)."""
        return np.asarray(self.disturbance(np.array([t])), float).reshape(self.model.nd)

    def advance(self, x: np.ndarray, u: np.ndarray, t: float, dt: float) -> np.ndarray:
        """State at ``t + dt`` from ``x`` at ``t`` under constant input ``u`` (RK4, ``substeps`` steps)."""
        h = dt / self.substeps
        ts = t + h * np.arange(self.substeps)
        stage_t = np.concatenate([ts, ts + 0.5 * h, ts + h])
        dd = np.asarray(self.disturbance(stage_t), float).reshape(3, self.substeps, self.model.nd)
        f = self.model.f
        x = np.asarray(x, float).copy()
        for i in range(self.substeps):
            d0, dm, d1 = dd[0, i], dd[1, i], dd[2, i]
            k1 = f(x, u, d0)
            k2 = f(x + 0.5 * h * k1, u, dm)
            k3 = f(x + 0.5 * h * k2, u, dm)
            k4 = f(x + h * k3, u, d1)
            x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return x
