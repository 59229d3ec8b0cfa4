"""The paper's natural-wind model (eqs. 1-6) and its drag force, seeded and vectorised over time.

``V(t) = a1 V_c(t) + a2 V_p(t) + a3 V_g(t) + a4 V_r(t)`` (m/s) and ``F_D = 0.5 C_d rho V^2`` (N).

The random component draws ``R(-1, 1)`` afresh at every sample of a grid of period ``sample_time`` (the
control sample time by default) from ``numpy.random.default_rng(seed)``; between grid points it is held.
The same seed gives the same wind, whatever order or batch size the times are asked in.

Model note: the paper states ``a1 + ... + a4 = 1`` but prints weights summing to 1.3; the printed weights
are the default (they reproduce the paper's "about 5 N" peak force) and are not renormalised.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from ..exceptions import ConfigurationError
from ..validation import positive


@dataclass(frozen=True)
class WindParams:
    """Wind parameters; defaults are the paper's (speeds m/s, times s, w_r rad/s, phi_r rad)."""

    K_c: float = 10.0
    V_pmax: float = 4.0
    t_1: float = 1.0
    T_p: float = 3.0
    V_gmax: float = 3.0
    t_g1: float = 1.0
    t_g2: float = 3.0
    V_rmax: float = 2.0
    t_r1: float = 2.0
    t_r2: float = 5.0
    w_r: float = 3.0
    phi_r: float = 0.0
    weights: tuple = (0.3, 0.3, 0.3, 0.4)

    def __post_init__(self) -> None:
        if len(self.weights) != 4 or not np.all(np.isfinite(self.weights)):
            raise ConfigurationError(f"WindParams.weights must be 4 finite numbers, got {self.weights!r}")
        if self.T_p <= 0:
            raise ConfigurationError(f"WindParams.T_p must be > 0 s, got {self.T_p!r}")
        if self.t_g2 <= self.t_g1:
            raise ConfigurationError(f"WindParams.t_g2 must exceed t_g1, got {self.t_g2!r} <= {self.t_g1!r}")

    @classmethod
    def calm(cls) -> "WindParams":
        """No wind at all (every weight zero)."""
        return cls(weights=(0.0, 0.0, 0.0, 0.0))


class Wind:
    """Seeded wind speed and drag force as functions of time.

    Parameters
    ----------
    params : WindParams
        Wind parameters (default: the paper's).
    seed : int
        Seed of the random component.
    sample_time : float
        Period (s) at which the random factor ``R(-1, 1)`` is redrawn.
    C_d, rho : float
        Drag coefficient times area (m^2) and air density (kg/m^3) of the drag force.
    """

    _CHUNK = 4096

    def __init__(self, params: WindParams | None = None, seed: int = 0, sample_time: float = 0.02,
                 C_d: float = 0.33982, rho: float = 1.1053):
        self.params = params if params is not None else WindParams()
        self.seed = int(seed)
        self.sample_time = positive(sample_time, "sample_time (s)")
        self.C_d = positive(C_d, "C_d", strict=False)
        self.rho = positive(rho, "rho", strict=False)
        self._rng = np.random.default_rng(self.seed)
        self._R = np.empty(0)

    def _random_factors(self, idx: np.ndarray) -> np.ndarray:
        need = int(idx.max()) + 1 if idx.size else 0
        while self._R.size < need:
            self._R = np.concatenate([self._R, self._rng.uniform(-1.0, 1.0, self._CHUNK)])
        return self._R[idx]

    def components(self, t: ArrayLike) -> np.ndarray:
        """The four wind speeds ``[V_c, V_p, V_g, V_r]`` (m/s) at times ``t``; shape ``t.shape + (4,)``."""
        p = self.params
        t = np.asarray(t, dtype=float)
        vc = np.where(t >= 0.0, p.K_c, 0.0)
        in_gust = (t >= p.t_1) & (t <= p.t_1 + p.T_p)
        vp = np.where(in_gust, 0.5 * p.V_pmax * (1.0 - np.cos(2.0 * np.pi * (t - p.t_1) / p.T_p)), 0.0)
        vg = np.where(t < p.t_g1, 0.0,
                      np.where(t < p.t_g2, p.V_gmax * (1.0 - (p.t_g2 - t) / (p.t_g2 - p.t_g1)), p.V_gmax))
        in_rand = (t > p.t_r1) & (t < p.t_r2)
        idx = np.floor(np.maximum(t, 0.0) / self.sample_time + 1e-9).astype(np.int64)
        R = self._random_factors(idx.ravel()).reshape(t.shape)
        vr = np.where(in_rand, p.V_rmax * R * np.cos(p.w_r * t + p.phi_r), 0.0)
        return np.stack([vc, vp, vg, vr], axis=-1)

    def speed(self, t: ArrayLike) -> np.ndarray:
        """Weighted wind speed ``V(t)`` (m/s), same shape as ``t``."""
        return self.components(t) @ np.asarray(self.params.weights, dtype=float)

    def force(self, t: ArrayLike) -> np.ndarray:
        """Drag force ``F_D(t) = 0.5 C_d rho V(t)^2`` (N), same shape as ``t``."""
        v = self.speed(t)
        return 0.5 * self.C_d * self.rho * v * v
