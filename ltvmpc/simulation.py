"""Closed-loop simulation: controller + plant + disturbance forecast + measurement noise, with logging.

:func:`simulate` is generic: any controller with ``step(x, d, x_ref=, u_ref=) -> Plan``, any
:class:`~ltvmpc.plant.Plant` (so any model), with references that change every step.
:func:`uam_scenario` and :func:`uam_controller` build the paper's two cases:

* case 1: wind only (exact model otherwise);
* case 2: wind + plant mass ``1.1 x`` nominal + seeded Gaussian measurement noise (std 1e-4 rad, rad/s).

Wind knowledge (how the controller learns the disturbance over its horizon):

* ``preview`` - exact future force from the wind model at the horizon's sample times (the paper's assumption);
* ``hold`` - the current force, held constant over the horizon;
* ``observer`` - nothing: an extended Kalman filter estimates the lumped disturbance (wind and model
  error) from the noisy measurements, filters the state, and an offset-free input target is used
  (:mod:`ltvmpc.observer`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any, Callable

import numpy as np
from numpy.typing import ArrayLike

from .exceptions import ConfigurationError, ShapeError
from .plant import Plant
from .result import SimulationResult
from .stages import first_stage
from .validation import as_vector, positive, positive_int

if TYPE_CHECKING:
    from .controller import LTVMPC, Controller
    from .models import UAMParams, UAMPipeModel
    from .nmpc import NMPC
    from .wind import WindParams

WIND_KNOWLEDGE = ("preview", "hold", "observer")

#: Paper section 4: weights per case.
CASE_WEIGHTS = {
    1: {"Q": np.diag([0.5, 0.04]), "R": np.diag([0.1, 0.2, 0.2])},
    2: {"Q": np.diag([0.4, 0.03]), "R": np.diag([0.08, 0.2, 0.5])},
}
#: Plant mass factor and measurement-noise std per case.
CASE_PLANT = {1: {"mass_factor": 1.0, "noise_std": 0.0}, 2: {"mass_factor": 1.1, "noise_std": 1e-4}}

THETA0_LIMIT_DEG = 30.0


def check_wind_knowledge(mode: str) -> str:
    """``mode`` if it is one of :data:`WIND_KNOWLEDGE`, else a :class:`ConfigurationError` listing them."""
    if mode not in WIND_KNOWLEDGE:
        raise ConfigurationError(f"unknown wind knowledge {mode!r}; valid modes are {', '.join(WIND_KNOWLEDGE)}")
    return mode


def forecast(disturbance: Callable[[np.ndarray], np.ndarray], t: float, horizon: int, ts: float,
             mode: str) -> np.ndarray | None:
    """Disturbance forecast ``(horizon, nd)`` at time ``t`` for wind-knowledge ``mode`` (None for
    ``"observer"``: the controller estimates the disturbance itself)."""
    if mode == "preview":
        return np.asarray(disturbance(t + ts * np.arange(horizon)), float).reshape(horizon, -1)
    if mode == "hold":
        d0 = np.asarray(disturbance(np.array([t])), float).reshape(1, -1)
        return np.repeat(d0, horizon, axis=0)
    check_wind_knowledge(mode)
    return None  # observer: the controller estimates the disturbance itself


def _reference_source(reference: ArrayLike | Callable | None, N: int, nx: int) -> Callable[[int, float], tuple]:
    """``k, t -> (x_ref, u_ref)`` from :func:`simulate`'s ``reference`` argument."""
    if reference is None:
        return lambda k, t: (None, None)
    if callable(reference):
        def call(k: int, t: float) -> tuple:
            out = reference(t)
            if isinstance(out, tuple):
                if len(out) != 2:
                    raise ConfigurationError(f"reference(t) must return x_ref or (x_ref, u_ref), got a tuple of "
                                             f"{len(out)}")
                return out
            return out, None
        return call
    R = np.asarray(reference, float)
    if R.shape == (nx,):
        return lambda k, t: (R, None)
    if R.ndim == 2 and R.shape[1] == nx and R.shape[0] >= 1:
        last = R.shape[0] - 1
        return lambda k, t: (R[np.minimum(np.arange(k, k + N + 1), last)], None)
    raise ShapeError(f"reference must be None, a callable t -> (x_ref, u_ref), an array ({nx},) or a state "
                     f"trajectory (K, {nx}) sampled at the sample times, got shape {R.shape}")


def _forecaster(disturbance: str | Callable | None, plant: Plant, N: int, ts: float,
                nd: int) -> Callable[[float], np.ndarray | None]:
    """``t -> (N, nd) forecast or None`` from :func:`simulate`'s ``disturbance`` argument."""
    if disturbance is None:
        disturbance = "preview" if nd else "none"
    if callable(disturbance):
        return disturbance
    if disturbance == "none":
        return lambda t: None
    check_wind_knowledge(disturbance)
    return lambda t: forecast(plant.disturbance, t, N, ts, disturbance)


def simulate(controller: Controller, plant: Plant, x0: ArrayLike, steps: int, *,
             reference: ArrayLike | Callable | None = None, disturbance: str | Callable | None = None,
             noise_std: float | ArrayLike = 0.0, seed: int = 0, margins: Callable | None = None,
             margin_violation: Callable | None = None, metadata: dict | None = None,
             progress: bool = False, shadow: Controller | None = None,
             u_prev: ArrayLike | None = None, y_reference: ArrayLike | Callable | None = None) -> SimulationResult:
    """Run ``controller`` against ``plant`` from ``x0`` for ``steps`` control steps.

    Parameters
    ----------
    controller
        Object with ``model`` (its ``ts`` is the sample time), ``horizon``, ``reset()`` and
        ``step(x, d, x_ref=..., u_ref=...) -> Plan`` (:class:`~ltvmpc.LTVMPC`, :class:`~ltvmpc.NMPC`).
    plant : Plant
        True system, advanced between samples.
    x0 : array (nx,)
        True initial state.
    steps : int
        Number of control steps (the run lasts ``steps * ts`` seconds).
    reference : optional
        ``None`` (regulate to zero), an array ``(nx,)`` (a held state reference), a state trajectory
        ``(K, nx)`` sampled at the sample times (each step sees rows ``k .. k+N``, the last row held past
        the end), or a callable ``t -> x_ref`` or ``t -> (x_ref, u_ref)`` with ``x_ref`` ``(nx,)`` or ``(N+1,
        nx)`` and ``u_ref`` ``(nu,)``, ``(N, nu)`` or None, evaluated at each step's time ``t`` (s).
    disturbance : optional
        What the controller is told of the plant's disturbance over its horizon: ``"preview"`` (the exact
        future values, the default when the model has disturbances), ``"hold"`` (the current value held),
        ``"observer"`` or ``"none"`` (nothing), or a callable ``t -> (N, nd)`` forecast.
    noise_std : float or array (nx,)
        Std of the additive Gaussian measurement noise per state (state units).
    seed : int
        Seed of the measurement noise generator (runs are reproducible).
    margins : callable, optional
        ``(x, u, d) -> (nm,)`` constraint margins evaluated on the true plant state each step.
    margin_violation : callable, optional
        ``margins (K, nm) -> (K,)`` violation (<= 0 when satisfied).
    metadata : dict, optional
        Stored in the result and its JSON summary; ``model`` (the model's class name) and ``solver`` (the
        controller's backend) are added unless given.
    progress : bool
        Show a tqdm progress bar.
    shadow : controller, optional
        Solved on every measurement the loop sees, never applied; its inputs and step times are stored in
        ``result.u_shadow`` and ``result.shadow_times`` (open-loop comparison on the same states).
    u_prev : array (nu,), optional
        The input applied before the first step (for the controller's ``R_delta`` and ``du_max``, and the
        shadow's), e.g. the input the plant is running on when the loop starts. Default the controller's
        own (``u_ref[0]``, else the operating point's input). Later steps use the input applied before them.
    y_reference : array (ny,) or (N, ny), or callable ``t -> y_ref``, optional
        Output reference passed to every step (and the shadow's) as ``y_ref`` (a controller with an output
        cost, ``W=``).

    A model with outputs (``ny > 0``) has them recorded on the true plant, ``result.outputs (K, ny)``, with
    the stage-0 output reference ``result.y_ref (K, ny)`` (NaN where none was given).

    Returns a :class:`~ltvmpc.result.SimulationResult` with the references recorded next to the states and
    inputs and ``hard_violation`` measured on the true plant.
    """
    model = controller.model
    ts = model.ts
    nx = model.nx
    N = controller.horizon
    x = as_vector(x0, "x0", nx)
    steps = positive_int(steps, "steps")
    std = np.broadcast_to(np.asarray(noise_std, float), (nx,)).copy()
    if np.any(~np.isfinite(std)) or np.any(std < 0):
        raise ConfigurationError(f"noise_std must be finite and >= 0, got {noise_std!r}")
    u_first = None if u_prev is None else as_vector(u_prev, "u_prev", model.nu)
    ref_at = _reference_source(reference, N, nx)
    fc = _forecaster(disturbance, plant, N, ts, model.nd)
    rng = np.random.default_rng(seed)
    meta = {"model": type(model).__name__, "solver": getattr(controller, "solver_name", None), **(metadata or {})}
    res = SimulationResult.allocate(model, steps, meta)
    # which state bounds the controller keeps soft (drawn apart from the hard ones)
    res.bounds["x_soft"] = np.asarray(getattr(controller, "soft_state_bounds", model.soft_state_bounds), bool)
    controller.reset()
    if shadow is not None:
        shadow.reset()
        u_shadow = res.u_shadow = np.full_like(res.u, np.nan)
        shadow_times = res.shadow_times = np.zeros(steps)
    iterator = range(steps)
    if progress:
        from tqdm import tqdm
        iterator = tqdm(iterator, desc=f"simulate {res.metadata.get('solver', '')}".strip(), unit="step",
                        leave=False)
    for k in iterator:
        t = k * ts
        y = x + std * rng.standard_normal(nx)
        D = fc(t)
        x_ref, u_ref = ref_at(k, t)
        first: dict[str, Any] = {"u_prev": u_first} if k == 0 and u_first is not None else {}  # (only when given: the call as before)
        if y_reference is not None:  # (only when given: the call as before)
            first["y_ref"] = y_reference(t) if callable(y_reference) else y_reference
        plan = controller.step(y, D, x_ref=x_ref, u_ref=u_ref, **first)
        if shadow is not None:
            sp = shadow.step(y, D, x_ref=x_ref, u_ref=u_ref, **first)
            u_shadow[k], shadow_times[k] = sp.u, sp.times.get("total", 0.0)
        d_true = plant.d(t)
        res.record(k, t, x, y, plan, d_true, margins(x, plan.u, d_true) if margins is not None else None)
        res.record_reference(k, first_stage(x_ref, nx), first_stage(u_ref, model.nu))
        res.hard_violation[k] = hard_violation(controller, x, plan.u, d_true)
        if model.ny:
            res.record_outputs(k, model.outputs(x, plan.u, d_true), first_stage(first.get("y_ref"), model.ny))
        x = plant.advance(x, plan.u, t, ts)
        if not np.isfinite(x).all():
            raise ConfigurationError(f"plant state diverged to {x} at t = {t + ts:.3f} s")
    res.finish(x, margin_violation)
    return res


def hard_violation(controller: Controller, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> float:
    """Largest violation of the controller's hard constraints by the true state ``x`` and the applied input
    ``u``: the input box, the hard state bounds and the hard path rows (in their own units; 0 if met)."""
    m = controller.model
    v = max(float(np.max(m.u_lb - u, initial=0.0)), float(np.max(u - m.u_ub, initial=0.0)))
    hard = ~np.asarray(getattr(controller, "soft_state_bounds", m.soft_state_bounds), bool)
    if hard.any():
        v = max(v, float(np.max((m.x_lb - x)[hard], initial=0.0)), float(np.max((x - m.x_ub)[hard], initial=0.0)))
    rows = ~np.asarray(m.soft_constraints, bool)
    if rows.any():
        v = max(v, float(np.max(np.asarray(m.constraints(x, u, d), float)[rows], initial=0.0)))
    return v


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
    from .models import UAMParams
    from .wind import WindParams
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


def _uam_setup(case: int, ts: float, Q: ArrayLike | None, R: ArrayLike | None, params: UAMParams | None,
               no_slip_margin: float) -> tuple[UAMPipeModel, np.ndarray, np.ndarray]:
    from .models import UAMPipeModel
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
    from .controller import LTVMPC
    model, Q, R = _uam_setup(case, ts, Q, R, params, no_slip_margin)
    return LTVMPC(model, horizon=horizon, Q=Q, R=R, sigma=sigma, beta=beta, solver=solver, **kwargs)


def uam_nmpc(case: int = 1, horizon: int = 7, ts: float = 0.02, sigma: float = 1.0, beta: float | None = 1.1,
             Q: ArrayLike | None = None, R: ArrayLike | None = None, params: UAMParams | None = None,
             no_slip_margin: float = 0.01, **kwargs: Any) -> NMPC:
    """:class:`~ltvmpc.nmpc.NMPC` reference for the UAM, same problem as :func:`uam_controller`."""
    from .nmpc import NMPC
    model, Q, R = _uam_setup(case, ts, Q, R, params, no_slip_margin)
    return NMPC(model, horizon=horizon, Q=Q, R=R, sigma=sigma, beta=beta, **kwargs)


def run_uam(controller: Controller, scenario: UAMScenario, progress: bool = False,
            metadata: dict | None = None, shadow: Controller | None = None) -> SimulationResult:
    """Simulate ``controller`` on the UAM ``scenario`` (true plant with the scenario's mass and wind)."""
    from .models import UAMPipeModel
    from .wind import Wind
    p = scenario.params
    if p is None:
        raise ConfigurationError("the scenario has no UAMParams; make it with uam_scenario()")
    if abs(controller.model.ts - scenario.ts) > 1e-12:
        raise ConfigurationError(f"controller ts {controller.model.ts} differs from scenario ts {scenario.ts}")
    wind = Wind(scenario.wind, seed=scenario.seed, sample_time=scenario.ts, C_d=p.C_d, rho=p.rho)
    plant_model = UAMPipeModel(p.with_mass(scenario.mass_factor), ts=scenario.ts, no_slip_margin=0.0)
    plant = Plant(plant_model, lambda t: wind.force(t).reshape(-1, 1), substeps=scenario.substeps)
    if scenario.wind_knowledge == "observer" and not hasattr(controller, "ekf"):
        from .controller import ControllerBase
        from .observer import DisturbanceEKF, OffsetFreeController
        if not isinstance(controller, ControllerBase):
            raise ConfigurationError(f"wind_knowledge='observer' wraps an LTVMPC or NMPC, got {type(controller).__name__}")
        controller = OffsetFreeController(controller, DisturbanceEKF(controller.model,
                                                                     meas_std=max(scenario.noise_std, 1e-6)))
    meta = {"solver": getattr(controller, "solver_name", type(controller).__name__),
            "backend": getattr(controller, "solver_name", type(controller).__name__),
            "horizon": controller.horizon, "sigma": getattr(controller, "sigma", None),
            "beta": getattr(controller, "beta", None),
            "normal_force": getattr(getattr(controller.model, "params", None), "normal_force", None),
            **scenario.as_dict(), **(metadata or {})}
    steps = max(1, int(round(scenario.duration / scenario.ts)))
    return simulate(controller, plant, [np.deg2rad(scenario.theta0_deg), 0.0], steps,
                    disturbance=scenario.wind_knowledge, noise_std=scenario.noise_std,
                    seed=scenario.seed + 1_000_003, margins=plant_model.margins,
                    margin_violation=UAMPipeModel.margin_violation, metadata=meta, progress=progress,
                    shadow=shadow)
