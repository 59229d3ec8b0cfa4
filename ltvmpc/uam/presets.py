"""The paper's two cases as presets: weights, plant errors, and the controllers built from them.

* case 1: wind only (exact model otherwise);
* case 2: wind + plant mass ``1.1 x`` nominal + seeded Gaussian measurement noise (std 1e-4 rad, rad/s).

:func:`uam_controller` is the :class:`~ltvmpc.LTVMPC` of a case (the paper's weights on the nominal
:class:`~ltvmpc.uam.UAMPipeModel`), :func:`uam_nmpc` the :class:`~ltvmpc.NMPC` reference on the same problem.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from ..exceptions import ConfigurationError
from .model import UAMParams, UAMPipeModel

if TYPE_CHECKING:
    from ..controller import LTVMPC
    from ..nmpc import NMPC

#: Paper section 4: weights per case (``Q`` on ``[theta, theta_dot]``, ``R`` on ``[F_T, tau_2, tau_3]``).
CASE_WEIGHTS = {
    1: {"Q": np.diag([0.5, 0.04]), "R": np.diag([0.1, 0.2, 0.2])},
    2: {"Q": np.diag([0.4, 0.03]), "R": np.diag([0.08, 0.2, 0.5])},
}
#: Plant mass factor (plant mass / nominal) and measurement-noise std (rad, rad/s) per case.
CASE_PLANT = {1: {"mass_factor": 1.0, "noise_std": 0.0}, 2: {"mass_factor": 1.1, "noise_std": 1e-4}}

#: The disturbance observer of the ``observer`` wind knowledge (:class:`~ltvmpc.observer.DisturbanceEKF`), sized
#: for the wind force: random walk 0.05 N per step, initial std 5 N (the wind's peak force is about 5 N); the
#: measurement std is the scenario's noise (floored at 1e-6).
OBSERVER_SETTINGS = {"disturbance_std": 0.05, "d0_std": 5.0}

#: The paper's state set ``|theta| <= 30 deg``: initial tilts must lie inside it (deg).
THETA0_LIMIT_DEG = 30.0


def _uam_setup(case: int, ts: float, Q: ArrayLike | None, R: ArrayLike | None, params: UAMParams | None,
               no_slip_margin: float) -> tuple[UAMPipeModel, np.ndarray, np.ndarray]:
    """The nominal model and the case's (or the given) weights; refuses an unknown case."""
    if case not in CASE_WEIGHTS:
        raise ConfigurationError(f"case must be 1 or 2, got {case!r}")
    w = CASE_WEIGHTS[case]
    model = UAMPipeModel(params, ts=ts, no_slip_margin=no_slip_margin)
    return model, np.asarray(w["Q"] if Q is None else Q, float), np.asarray(w["R"] if R is None else R, float)


def uam_controller(case: int = 1, solver: str = "clarabel", horizon: int = 7, ts: float = 0.02,
                   sigma: float = 1.0, beta: float | None = 1.1, Q: ArrayLike | None = None,
                   R: ArrayLike | None = None, params: UAMParams | None = None, no_slip_margin: float = 0.01,
                   **kwargs: Any) -> LTVMPC:
    """:class:`~ltvmpc.LTVMPC` for the UAM with the paper's case weights (nominal model).

    ``sigma`` defaults to 1 (the LQR terminal cost); the paper's 0.15 makes the loop stall at 5-11 deg
    (see the docs' UAM case study). Extra keyword arguments go to :class:`~ltvmpc.LTVMPC`.
    """
    from ..controller import LTVMPC
    model, Q, R = _uam_setup(case, ts, Q, R, params, no_slip_margin)
    return LTVMPC(model, horizon=horizon, Q=Q, R=R, sigma=sigma, beta=beta, solver=solver, **kwargs)


def uam_nmpc(case: int = 1, horizon: int = 7, ts: float = 0.02, sigma: float = 1.0, beta: float | None = 1.1,
             Q: ArrayLike | None = None, R: ArrayLike | None = None, params: UAMParams | None = None,
             no_slip_margin: float = 0.01, **kwargs: Any) -> NMPC:
    """:class:`~ltvmpc.nmpc.NMPC` reference for the UAM, same problem as :func:`uam_controller`."""
    from ..nmpc import NMPC
    model, Q, R = _uam_setup(case, ts, Q, R, params, no_slip_margin)
    return NMPC(model, horizon=horizon, Q=Q, R=R, sigma=sigma, beta=beta, **kwargs)
