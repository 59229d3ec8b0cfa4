"""Record the states a closed loop visits, and replay them through any controller (same states, same order)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ltvmpc.timing import replay_interleaved as interleaved
from ltvmpc.simulation import forecast
from ltvmpc.uam import run_uam, uam_controller, uam_scenario
from ltvmpc.uam.wind import Wind


@dataclass
class Trace:
    """Measured states ``y (K, nx)`` at times ``t (K,)`` of one closed loop, and the scenario's wind."""

    y: np.ndarray
    t: np.ndarray
    wind: Wind
    ts: float
    wind_knowledge: str

    def forecasts(self, horizon: int) -> np.ndarray:
        """Wind forecast ``(K, horizon, 1)`` at every recorded time."""
        f = lambda t: self.wind.force(t).reshape(-1, 1)
        return np.stack([forecast(f, tk, horizon, self.ts, self.wind_knowledge) for tk in self.t])


def record(case: int = 2, solver: str = "piqp", seed: int = 0, duration: float = 10.0, theta0_deg: float = 25.0,
           ts: float = 0.02, horizon: int = 7) -> Trace:
    """Run one reference closed loop and keep the measurements it fed its controller."""
    sc = uam_scenario(case, theta0_deg=theta0_deg, duration=duration, seed=seed, ts=ts)
    res = run_uam(uam_controller(case, solver=solver, horizon=horizon, ts=ts), sc)
    p = sc.params
    return Trace(res.y.copy(), res.t.copy(), Wind(sc.wind, seed=seed, sample_time=ts, C_d=p.C_d, rho=p.rho),
                 ts, sc.wind_knowledge)


class StepTooSlow(RuntimeError):
    """A replayed step took longer than the replay's ``max_step_s``: the replay stopped there."""

    def __init__(self, step: int, seconds: float, limit: float):
        super().__init__(f"step {step} took {seconds:.2f} s (limit {limit:g} s)")
        self.step, self.seconds, self.limit = step, seconds, limit


def replay(controller: Any, trace: Trace, steps: int | None = None,
           max_step_s: float | None = None) -> tuple[np.ndarray, np.ndarray, int]:
    """Step ``controller`` through the recorded states; returns ``(total (K,), solve (K,), failures)`` in s.

    With ``max_step_s``, a step that takes longer raises :class:`StepTooSlow` and the replay stops (a solver
    that needs seconds per step would otherwise hold a benchmark for an hour)."""
    K = trace.y.shape[0] if steps is None else min(steps, trace.y.shape[0])
    D = trace.forecasts(controller.horizon)[:K]
    controller.reset()
    total, solve, fails = np.empty(K), np.empty(K), 0
    for k in range(K):
        plan = controller.step(trace.y[k], D[k])
        total[k], solve[k] = plan.times["total"], plan.times["solve"]
        fails += bool(plan.fallback)
        if max_step_s is not None and total[k] > max_step_s:
            raise StepTooSlow(k, float(total[k]), max_step_s)
    return total, solve, fails


def replay_interleaved(controllers: dict, trace: Trace, steps: int | None = None, block: int = 25,
                       breakdown: dict | None = None) -> dict:
    """Step every controller through the recorded states *interleaved* in blocks of ``block`` states
    (:func:`ltvmpc.timing.replay_interleaved`); every controller sees the forecast for its own horizon.
    Returns ``{name: (total, solve, failures)}`` (seconds per state); a dict passed as ``breakdown``
    receives ``{name: {"linearize": (K,), "assemble": (K,)}}``."""
    K = trace.y.shape[0] if steps is None else min(steps, trace.y.shape[0])
    by_horizon = {}
    for c in controllers.values():
        if c.horizon not in by_horizon:
            D = trace.forecasts(c.horizon)[:K]
            by_horizon[c.horizon] = [(trace.y[k], D[k]) for k in range(K)]
    calls = {n: by_horizon[c.horizon] for n, c in controllers.items()}
    return interleaved(controllers, calls, block=block, breakdown=breakdown)
