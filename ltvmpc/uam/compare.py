"""LTV-MPC against the full NMPC reference on the identical scenario (same wind, noise and mass draws).

:func:`compare` runs these things:

1. LTV-MPC closed loop, with the NMPC solved in *shadow* on every state the LTV loop visits (never applied),
   giving the open-loop error of the first input on identical states;
2. NMPC closed loop on the same scenario;
3. a timing replay: both controllers, reset, step through the LTV loop's calls side by side;
4. the metrics below, all measured in this one run.

Metrics: ``max_abs_dtheta_deg`` / ``rms_dtheta_deg`` (closed loop, ``|theta_LTV - theta_NMPC|`` over time);
``cost_ratio`` (closed-loop cost ``sum x'Qx + u'Ru`` of LTV / NMPC); ``first_input_rel_error``
(``||u_LTV - u_NMPC|| / ||u_NMPC||`` in shadow mode, ``median`` and ``max``; denominator floored at 1e-6);
``ltv_step_time_ms`` / ``nmpc_step_time_ms`` (``median``, ``p99`` of the controller step, both timed side by
side: the two controllers replay the calls of the LTV loop - same states, same forecasts - interleaved in
blocks of ``timing_block`` steps, see :mod:`ltvmpc.timing`, ``timing_repeats`` times, all step times
pooled); ``speed_ratio`` (NMPC median / LTV median); ``ltv_run_compute_s`` / ``nmpc_run_compute_s`` (sum of
those step times over one run, averaged over the repeats);
``nmpc_closed_loop_step_time_ms`` (the NMPC's own closed loop, timed alone).
"""

from __future__ import annotations

import json
from typing import Any
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from ..exceptions import ConfigurationError
from ..result import SimulationResult, json_default
from ..timing import CallRecorder, replay_interleaved
from .presets import CASE_WEIGHTS, uam_controller, uam_nmpc
from .result import UAMResult
from .scenario import run_uam, uam_scenario


def _ms(seconds: ArrayLike) -> dict:
    ms = 1e3 * np.asarray(seconds, float)
    return {"median": float(np.median(ms)), "p99": float(np.percentile(ms, 99))}


def compare(case: int = 1, solver: str = "clarabel", horizon: int = 7, ts: float = 0.02, theta0_deg: float = 25.0,
            duration: float = 10.0, seed: int = 0, wind_knowledge: str = "preview", iterations: int = 1,
            sigma: float = 1.0, beta: float | None = 1.1, polygon_facets: int = 16, progress: bool = False,
            formulation: str = "sparse", timing_block: int = 25, timing_repeats: int = 3
            ) -> tuple[dict, UAMResult, UAMResult]:
    """Run the comparison; returns ``(summary dict, ltv_result, nmpc_result)``. ``formulation`` is the
    LTV-MPC's QP formulation (``"sparse"`` or ``"condensed"``, see :class:`~ltvmpc.LTVMPC`);
    ``timing_block`` the number of consecutive steps each controller runs in turn in the timing replay, and
    ``timing_repeats`` how often that replay runs (the step times of all repeats are pooled)."""
    for value, label in ((timing_block, "timing_block"), (timing_repeats, "timing_repeats")):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ConfigurationError(f"{label} must be an integer >= 1, got {value!r}")
    scenario = uam_scenario(case=case, theta0_deg=theta0_deg, duration=duration, seed=seed,
                            wind_knowledge=wind_knowledge, ts=ts)
    common: dict[str, Any] = dict(case=case, horizon=horizon, ts=ts, sigma=sigma, beta=beta)
    ltv = uam_controller(solver=solver, iterations=iterations, polygon_facets=polygon_facets,
                         formulation=formulation, **common)
    recorder = CallRecorder(ltv)
    ltv_res = run_uam(recorder, scenario, progress=progress, shadow=uam_nmpc(**common),
                      metadata={"solver": solver, "backend": ltv.solver_name})
    nmpc_res = run_uam(uam_nmpc(**common), scenario, progress=progress, metadata={"solver": "nmpc"})
    # step times: both controllers replay the LTV loop's calls (same states, same forecasts) side by side,
    # interleaved in blocks, so that a slow period of a shared machine hits both alike; neither has the
    # other (or the shadow solve) between two of its own steps within a block
    # (repeated, the samples pooled: a slow period shorter than the whole measurement moves the medians less)
    nmpc_timer = uam_nmpc(**common)
    pooled: dict[str, list[np.ndarray]] = {"ltv": [], "nmpc": []}
    timing_failures = {"ltv": 0, "nmpc": 0}
    for _ in range(timing_repeats):
        timed = replay_interleaved({"ltv": ltv, "nmpc": nmpc_timer}, recorder.calls, block=timing_block)
        for name in pooled:
            pooled[name].append(timed[name][0])
            timing_failures[name] += timed[name][2]
    ltv_times, nmpc_times = (np.concatenate(pooled[n]) for n in ("ltv", "nmpc"))
    Q, R = CASE_WEIGHTS[case]["Q"], CASE_WEIGHTS[case]["R"]
    dth = np.rad2deg(np.abs(ltv_res.x[:, 0] - nmpc_res.x[:, 0]))
    assert ltv_res.u_shadow is not None and ltv_res.shadow_times is not None  # (run with a shadow controller)
    du = np.linalg.norm(ltv_res.u - ltv_res.u_shadow, axis=1)
    rel = du / np.maximum(np.linalg.norm(ltv_res.u_shadow, axis=1), 1e-6)
    lt, nt = _ms(ltv_times), _ms(nmpc_times)
    ls, ns = ltv_res.summary(), nmpc_res.summary()
    summary = {
        "solver": solver, "backend": ltv.solver_name, "case": case, "horizon": horizon, "ts": ts,
        "theta0_deg": theta0_deg, "duration": duration, "seed": seed, "wind_knowledge": wind_knowledge,
        "iterations": iterations, "formulation": formulation,
        "max_abs_dtheta_deg": float(dth.max()), "rms_dtheta_deg": float(np.sqrt(np.mean(dth ** 2))),
        "cost_ratio": ltv_res.cost(Q, R) / nmpc_res.cost(Q, R),
        "first_input_rel_error": {"median": float(np.median(rel)), "max": float(rel.max())},
        "ltv_step_time_ms": lt, "nmpc_step_time_ms": nt, "speed_ratio": nt["median"] / lt["median"],
        "ltv": {k: ls[k] for k in ("final_tilt_deg", "settling_time_s", "max_margin_violation", "solver_failures")},
        "nmpc": {k: ns[k] for k in ("final_tilt_deg", "settling_time_s", "max_margin_violation", "solver_failures")},
        "nmpc_shadow_step_time_ms": _ms(ltv_res.shadow_times),
        "nmpc_closed_loop_step_time_ms": _ms(nmpc_res.times["total"]),
        "ltv_run_compute_s": float(ltv_times.sum()) / timing_repeats,
        "nmpc_run_compute_s": float(nmpc_times.sum()) / timing_repeats,
        "timing_block": timing_block, "timing_repeats": timing_repeats, "timing_failures": timing_failures,
    }
    return summary, ltv_res, nmpc_res


def save_comparison(summary: dict, ltv_res: SimulationResult, nmpc_res: SimulationResult,
                    json_path: str | Path | None = None, plot_path: str | Path | None = None) -> None:
    """Write the JSON summary and the overlay PNG (LTV and NMPC trajectories on the same axes)."""
    if json_path:
        from ..atomic import write_text  # (a temporary file renamed into place: never a truncated file)
        write_text(json_path, json.dumps(summary, indent=2, default=json_default) + "\n")
    if plot_path:
        from .figures import plot_uam
        plot_uam(ltv_res, plot_path, others={"nmpc (IPOPT)": nmpc_res},
                    title=f"LTV-MPC ({summary['solver']}) vs NMPC reference - case {summary['case']}, "
                          f"max |dtheta| = {summary['max_abs_dtheta_deg']:.2e} deg, "
                          f"speed ratio {summary['speed_ratio']:.1f}")
