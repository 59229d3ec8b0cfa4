"""The paper's closed-loop experiments: :class:`UAMScenario` (one run, fully determined by its fields),
:func:`uam_scenario` (a validated one, with the case's defaults) and :func:`run_uam` (simulate a controller
on it: the true plant with the scenario's mass, wind and noise).

Wind knowledge (how the controller learns the disturbance over its horizon, :func:`ltvmpc.simulate`'s
``disturbance``):

* ``preview`` - exact future force from the wind model at the horizon's sample times (the paper's assumption);
* ``hold`` - the current force, held constant over the horizon;
* ``observer`` - nothing: an extended Kalman filter estimates the lumped disturbance (wind and model
  error) from the noisy measurements, filters the state, and an offset-free input target is used
  (:mod:`ltvmpc.observer`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..exceptions import ConfigurationError
from ..plant import Plant
from ..simulation import check_wind_knowledge, simulate
from ..validation import positive, positive_int
from .model import UAMParams, UAMPipeModel
from .presets import CASE_PLANT, OBSERVER_SETTINGS, THETA0_LIMIT_DEG
from .result import UAMResult
from .wind import Wind, WindParams

if TYPE_CHECKING:
    from ..controller import Controller


@dataclass(frozen=True)
class UAMScenario:
    """One closed-loop experiment of the paper's system (fully determined by its fields).

    ``case`` 1 or 2; ``theta0_deg`` initial tilt (deg, within [-30, 30]); ``duration`` (s); ``seed`` (wind and
    noise); ``wind_knowledge``; ``mass_factor`` plant mass / nominal; ``noise_std`` measurement noise std
    (rad and rad/s); ``substeps`` RK4 sub-steps per sample; ``ts`` sample time (s).
    """

    case: int = 1
    theta0_deg: float = 25.0
    duration: float = 10.0
    seed: int = 0
    wind_knowledge: str = "preview"
    mass_factor: float = 1.0
    noise_std: float = 0.0
    substeps: int = 10
    ts: float = 0.02
    wind: WindParams | None = None
    params: UAMParams | None = None

    def as_dict(self) -> dict:
        """Plain fields for JSON (wind and params summarised by name)."""
        d = asdict(self)
        d.pop("wind")
        d.pop("params")
        d["plant_normal_force"] = getattr(self.params, "normal_force", None)
        return d


def uam_scenario(case: int = 1, theta0_deg: float = 25.0, duration: float = 10.0, seed: int = 0,
                 wind_knowledge: str = "preview", ts: float = 0.02, mass_factor: float | None = None,
                 noise_std: float | None = None, substeps: int = 10, wind: WindParams | None = None,
                 params: UAMParams | None = None) -> UAMScenario:
    """Validated :class:`UAMScenario`; ``mass_factor``/``noise_std`` default to the case's values."""
    if case not in CASE_PLANT:
        raise ConfigurationError(f"case must be 1 or 2, got {case!r}")
    th = float(theta0_deg)
    if not np.isfinite(th) or abs(th) > THETA0_LIMIT_DEG:
        raise ConfigurationError(
            f"theta0 must lie in [-{THETA0_LIMIT_DEG:g}, {THETA0_LIMIT_DEG:g}] deg (the paper's state set X), got {theta0_deg!r}")
    check_wind_knowledge(wind_knowledge)
    mf = CASE_PLANT[case]["mass_factor"] if mass_factor is None else positive(mass_factor, "mass_factor")
    ns = CASE_PLANT[case]["noise_std"] if noise_std is None else positive(noise_std, "noise_std", strict=False)
    return UAMScenario(case=int(case), theta0_deg=th, duration=positive(duration, "duration (s)"),
                       seed=int(seed), wind_knowledge=wind_knowledge, mass_factor=mf, noise_std=ns,
                       substeps=positive_int(substeps, "substeps"), ts=positive(ts, "ts (s)"),
                       wind=wind if wind is not None else WindParams(),
                       params=params if params is not None else UAMParams())


def run_uam(controller: Controller, scenario: UAMScenario, progress: bool = False,
            metadata: dict | None = None, shadow: Controller | None = None) -> UAMResult:
    """Simulate ``controller`` on the UAM ``scenario`` (true plant with the scenario's mass and wind); the
    result's :meth:`~UAMResult.summary` and :meth:`~UAMResult.plot` are the paper's."""
    p = scenario.params
    if p is None:
        raise ConfigurationError("the scenario has no UAMParams; make it with uam_scenario()")
    if abs(controller.model.ts - scenario.ts) > 1e-12:
        raise ConfigurationError(f"controller ts {controller.model.ts} differs from scenario ts {scenario.ts}")
    wind = Wind(scenario.wind, seed=scenario.seed, sample_time=scenario.ts, C_d=p.C_d, rho=p.rho)
    plant_model = UAMPipeModel(p.with_mass(scenario.mass_factor), ts=scenario.ts, no_slip_margin=0.0)
    plant = Plant(plant_model, lambda t: wind.force(t).reshape(-1, 1), substeps=scenario.substeps)
    if scenario.wind_knowledge == "observer" and not hasattr(controller, "ekf"):
        from ..controller import ControllerBase
        from ..observer import DisturbanceEKF, OffsetFreeController
        if not isinstance(controller, ControllerBase):
            raise ConfigurationError(f"wind_knowledge='observer' wraps an LTVMPC or NMPC, got {type(controller).__name__}")
        ekf = DisturbanceEKF(controller.model, meas_std=max(scenario.noise_std, 1e-6), **OBSERVER_SETTINGS)
        controller = OffsetFreeController(controller, ekf)
    meta = {"solver": getattr(controller, "solver_name", type(controller).__name__),
            "backend": getattr(controller, "solver_name", type(controller).__name__),
            "horizon": controller.horizon, "sigma": getattr(controller, "sigma", None),
            "beta": getattr(controller, "beta", None),
            "normal_force": getattr(getattr(controller.model, "params", None), "normal_force", None),
            **scenario.as_dict(), **(metadata or {})}
    steps = max(1, int(round(scenario.duration / scenario.ts)))
    res = simulate(controller, plant, [np.deg2rad(scenario.theta0_deg), 0.0], steps,
                   disturbance=scenario.wind_knowledge, noise_std=scenario.noise_std,
                   seed=scenario.seed + 1_000_003, margins=plant_model.margins,
                   margin_violation=UAMPipeModel.margin_violation, metadata=meta, progress=progress,
                   shadow=shadow)
    return UAMResult.from_result(res)
