"""Simulated plant: the true system, integrated more accurately than the Euler prediction model.

A :class:`Plant` wraps any :class:`~ltvmpc.models.Model`. With continuous dynamics ``f`` (the default when
the model defines it) it integrates ``f`` with classical RK4 over ``substeps`` sub-steps per sample, holding
the input (zero-order hold) and evaluating the disturbance at every RK4 stage time, so prediction/plant
mismatch is real. A model that gives only a discrete ``step`` is advanced by that step (the sample time
must then be the model's ``ts``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Callable

import numpy as np

from .exceptions import ConfigurationError
from .validation import positive_int

if TYPE_CHECKING:
    from .models.base import Model

INTEGRATORS = ("auto", "rk4", "step")


class Plant:
    """The true system ``dx/dt = model.f(x, u, d(t))`` (or ``x+ = model.step(x, u, d)``).

    Parameters
    ----------
    model : Model
        The true model (e.g. with a mass error); with ``rk4`` its ``ts`` is not used.
    disturbance : callable, optional
        ``t (K,) -> d (K, nd)``: the true disturbance; default zero.
    substeps : int
        RK4 sub-steps per sample (>= 1).
    integrator : str
        ``"rk4"`` (on ``f``), ``"step"`` (the model's discrete step, one per sample) or ``"auto"`` (``rk4``
        when the model defines ``f``, else ``step``).
    """

    def __init__(self, model: Model, disturbance: Callable[[np.ndarray], np.ndarray] | None = None, substeps: int = 10,
                 integrator: str = "auto"):
        from .models.base import has_continuous_dynamics
        self.model = model
        self.substeps = positive_int(substeps, "substeps")
        if integrator not in INTEGRATORS:
            raise ConfigurationError(f"integrator must be one of {', '.join(INTEGRATORS)}, got {integrator!r}")
        has_f = has_continuous_dynamics(model)
        if integrator == "rk4" and not has_f:
            raise ConfigurationError(f"integrator='rk4' needs continuous dynamics f(); {type(model).__name__} "
                                     f"defines only step(); use integrator='step'")
        self.integrator = ("rk4" if has_f else "step") if integrator == "auto" else integrator
        nd = model.nd
        self.disturbance = disturbance if disturbance is not None else (lambda t: np.zeros((np.size(t), nd)))

    def d(self, t: float) -> np.ndarray:
        """True disturbance at time ``t`` (nd,)."""
        return np.asarray(self.disturbance(np.array([t])), float).reshape(self.model.nd)

    def advance(self, x: np.ndarray, u: np.ndarray, t: float, dt: float) -> np.ndarray:
        """State at ``t + dt`` from ``x`` at ``t`` under constant input ``u``."""
        if self.integrator == "step":
            if abs(dt - self.model.ts) > 1e-12 * max(1.0, dt):
                raise ConfigurationError(f"a plant advanced by its model's step needs dt = ts = {self.model.ts}, "
                                         f"got {dt}")
            return np.asarray(self.model.step(np.asarray(x, float), u, self.d(t)), float)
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
