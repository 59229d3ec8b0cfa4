"""The paper's tilt metrics and the UAM run summary (the JSON the CLI's ``simulate --case`` writes).

Every function takes a :class:`~ltvmpc.result.SimulationResult` of the UAM (state 0 is the tilt
``theta`` in rad); angles are reported in degrees, times in seconds. A run is *stabilised* when the tilt
ends within the settling band (:data:`SETTLE_BAND_DEG`, over the last second) and never left the state set
``|theta| <= 30 deg`` on the way.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ..result import stats_ms

if TYPE_CHECKING:
    from ..result import SimulationResult

#: Half-width of the settling band of the tilt (deg): the paper's "stabilised" criterion.
SETTLE_BAND_DEG = 0.3


def final_tilt_deg(res: SimulationResult, window: float = 1.0) -> float:
    """max ``|x[:, 0]|`` (deg) over the last ``window`` seconds of true states."""
    tt = res.t_states
    sel = tt >= tt[-1] - window - 1e-9
    return float(np.rad2deg(np.abs(res.x[sel, 0]).max()))


def settling_time(res: SimulationResult, band_deg: float = SETTLE_BAND_DEG) -> float | None:
    """First time (s) after which ``|theta|`` stays below ``band_deg``; None if it never settles."""
    outside = np.flatnonzero(np.rad2deg(np.abs(res.x[:, 0])) >= band_deg)
    tt = res.t_states
    if outside.size == 0:
        return 0.0
    last = outside[-1]
    return None if last == tt.size - 1 else float(tt[last + 1])


def tilt_exit(res: SimulationResult) -> tuple[float, float] | None:
    """``(t, |theta|)`` (s, deg) at the first true state whose ``|x[:, 0]|`` exceeds the model's bound on
    state 0 (the paper's state set ``|theta| <= pi/6``); None if it stays inside, or if the model gives that
    state no finite bound."""
    ub = res.bounds.get("x_ub")
    lb = res.bounds.get("x_lb")
    if ub is None or lb is None or not (np.isfinite(ub[0]) and np.isfinite(lb[0])):
        return None
    out = np.flatnonzero((res.x[:, 0] > ub[0] + 1e-9) | (res.x[:, 0] < lb[0] - 1e-9))
    if out.size == 0:
        return None
    k = int(out[0])
    return float(res.t_states[k]), float(np.rad2deg(abs(res.x[k, 0])))


def uam_summary(res: SimulationResult) -> dict:
    """The UAM run's JSON summary (keys documented in the README): the scenario (``solver``, ``case``,
    ``horizon``, ``ts``, ``theta0_deg``, ``duration``), ``final_tilt_deg``, ``stabilised``,
    ``left_state_set``, ``settling_time_s``, ``max_margin_violation`` (the four margins g1..g4 on the true
    plant, <= 0 when met), ``solver_failures``, ``steps``, ``max_slack``, the step, solve, linearise and
    assemble times (ms: median, p99, max), ``failure_causes`` and ``settings`` (the rest of the metadata)."""
    fails = sum(1 for f in res.fallback if f)
    out = {k: res.metadata.get(k) for k in ("solver", "case", "horizon", "ts", "theta0_deg", "duration")}
    exit_ = tilt_exit(res)
    final = final_tilt_deg(res)
    out.update({
        "final_tilt_deg": final,
        # stabilised: the tilt ends within the settling band and never left the state set on the way
        "stabilised": bool(final < SETTLE_BAND_DEG and exit_ is None),
        "left_state_set": None if exit_ is None else {"t_s": exit_[0], "tilt_deg": exit_[1]},
        "settling_time_s": settling_time(res),
        "max_margin_violation": float(np.max(res.violation)) if np.isfinite(res.violation).all() else None,
        "solver_failures": fails,
        "steps": int(res.t.size),
        "max_slack": float(res.slack.max()),
        "step_time_ms": stats_ms(res.times["total"]),
        "solve_time_ms": stats_ms(res.times["solve"]),
        "linearize_time_ms": stats_ms(res.times["linearize"]),
        "assemble_time_ms": stats_ms(res.times["assemble"]),
        "failure_causes": sorted({f for f in res.fallback if f}),
    })
    out["settings"] = {k: v for k, v in res.metadata.items() if k not in out}
    return out
