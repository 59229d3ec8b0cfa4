"""Closed-loop simulation: controller + plant + disturbance forecast + measurement noise, with logging.

:func:`simulate` is generic: any controller with ``step(x, d, x_ref=, u_ref=) -> Plan``, any
:class:`~ltvmpc.plant.Plant` (so any model), with references that change every step. (The paper's UAM
scenarios and presets are in :mod:`ltvmpc.uam`.)

Disturbance knowledge (how the controller learns the plant's disturbance over its horizon,
:data:`WIND_KNOWLEDGE`):

* ``preview`` - the exact future values of the plant's disturbance at the horizon's sample times;
* ``hold`` - the current value, held constant over the horizon;
* ``observer`` - nothing: the controller estimates the disturbance itself (e.g. an
  :class:`~ltvmpc.observer.OffsetFreeController`, :mod:`ltvmpc.observer`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Callable

import numpy as np
from numpy.typing import ArrayLike

from .exceptions import ConfigurationError, ShapeError
from .plant import Plant
from .result import SimulationResult
from .stages import first_stage
from .validation import as_vector, positive_int

if TYPE_CHECKING:
    from .controller import Controller

#: The disturbance-knowledge modes of :func:`simulate` besides ``"none"`` and a callable forecast.
WIND_KNOWLEDGE = ("preview", "hold", "observer")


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


#: names that moved to :mod:`ltvmpc.uam` (still resolved here, with a DeprecationWarning)
_MOVED = {name: "ltvmpc.uam" for name in ("UAMScenario", "uam_scenario", "uam_controller", "uam_nmpc", "run_uam",
                                          "CASE_WEIGHTS", "CASE_PLANT", "THETA0_LIMIT_DEG")}


def __getattr__(name: str) -> Any:
    if name in _MOVED:
        from .deprecation import moved
        return moved(__name__, name, _MOVED[name])
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
