"""``python -m solvers_bench speed``: step and solve times of every backend on the same states.

All numbers come from one run on this machine, measured side by side:

* every backend (the dense solvers also on the condensed formulation, keys ``<solver>+condensed``; osqp,
  riccati and condensed daqp also with the C-compiled per-step evaluation when a C compiler exists, keys
  ``...+jit``, and with the NumPy evaluation, keys ``...+numpy``; riccati only with a C compiler) and the NMPC
  reference (IPOPT) replay the same recorded case-2 states (N = 7) in the same order, *interleaved* in blocks
  of ``block`` (25) states: for each block every controller steps through it in turn, each with its own warm
  starts over all the states, so that slow periods of a shared machine affect all of them alike; the first
  ``warmup`` steps are excluded;
* the horizon scaling replays the first ``scaling_steps`` states with N in {7, 25, 100, 400} for every
  persistent sparse backend, each with the fastest per-step evaluation, at each N all of them interleaved (a
  larger N is not run for a backend when its previous median, extrapolated as N^1.5, would exceed 50 ms);
  the scaling slope comes from a second replay of the backend fastest at N = 400 at N = 25..400 side by side;
* the condensed formulation with daqp, quadprog and ProxQP dense at N in {7, 25, 100} on the same states;
* peak RSS of a 10 s case-2 simulation at N = 400, in a child process;
* with ``riccati``: the flop floor of its interior point (:mod:`solvers_bench.floor`), the warm-start study,
  and the fastest path (``riccati+jit``) stepping alone, at the sample time with and without ``ctrl.warm()``,
  and with references that move at every step.

The result's keys, their units and meaning are the typed structure :class:`~solvers_bench.speed_types.SpeedResult`
(:mod:`solvers_bench.speed_types`). The host machine's own stalls, interrupts and cache evictions are not
measured here: ``tools/host_probe.py`` in the source tree is that study.
"""

from __future__ import annotations

import subprocess
import sys
import time
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from ltvmpc import available_backends
from ltvmpc.atomic import write_text
from ltvmpc.uam import uam_controller, uam_nmpc

from .replay import StepTooSlow, record, replay, replay_interleaved
from .speed_types import (BackendTimes, BlockStarts, ConvergedSteps, PerHorizon, ReferenceSteps, SpeedResult,
                          StageWeightSteps, Target, WorkingSet)
from .system import machine_info, versions, write_result

PERSISTENT = ("osqp", "piqp", "proxsuite", "clarabel", "riccati")
CONDENSED = ("daqp", "qpsolvers:daqp", "qpsolvers:quadprog", "qpsolvers:proxqp")
#: (backend, formulation) pairs also run with ``evaluation="jit"`` when a C compiler is available, and with
#: ``evaluation="numpy"`` (the per-step QP built by NumPy instead of the compiled function) for comparison
JIT = (("osqp", "sparse"), ("daqp", "condensed"), ("riccati", "sparse"))
JIT_SUFFIX = "+jit"
NUMPY_SUFFIX = "+numpy"
HORIZONS = (7, 25, 100, 400)
#: A condensed replay stops at the first step longer than this many times the per-step budget (``null`` in
#: the JSON's ``condensed``, the reason in ``condensed_stopped``).
STOP_FACTOR = 20
#: Key suffix of the condensed-formulation runs in ``backends`` (e.g. ``qpsolvers:daqp+condensed``).
CONDENSED_SUFFIX = "+condensed"
#: how long before each tick ``paced_steps_warmed`` calls ``ctrl.warm()`` (s): a fraction of a millisecond,
#: since on a shared machine the caches are lost again within milliseconds
WARM_LEAD_S = 3e-4


def jit_available() -> bool:
    """True when a C compiler for ``evaluation="jit"`` is on this machine (ltvmpc's own test: a ``$CC`` that
    names no program is none)."""
    from ltvmpc.native import c_compiler
    return c_compiler() is not None


def _stats(total: np.ndarray, solve: np.ndarray, warmup: int) -> dict[str, float]:
    t, s = 1e6 * total[warmup:], 1e6 * solve[warmup:]
    return {"step_time_median_us": float(np.median(t)), "step_time_p99_us": float(np.percentile(t, 99)),
            "solve_time_median_us": float(np.median(s))}


def working_set(ctrl: Any) -> WorkingSet | None:
    """The footprint of ``ctrl``'s native call (:meth:`~ltvmpc.LTVMPC.working_set`): ``{arrays, bytes, pages}``
    (``pages``: the distinct 4 KiB pages the arrays span), or None for a controller without one."""
    arrays = ctrl.working_set()
    if not arrays:
        return None
    pages: set[int] = set()
    for a in arrays:
        lo = a.ctypes.data
        pages.update(range(lo >> 12, ((lo + max(a.nbytes, 1) - 1) >> 12) + 1))
    return {"arrays": len(arrays), "bytes": int(sum(a.nbytes for a in arrays)), "pages": len(pages)}


def block_starts(total: np.ndarray, block: int, warmup: int, solve: np.ndarray | None = None,
                 assemble: np.ndarray | None = None) -> BlockStarts:
    """The interleaved replay's steps (seconds per step, ``total (K,)``) split into the first step of each
    block (it runs after every other controller has stepped through the block before) and the others:
    ``{first_median_us, others_median_us, others_p99_over_median, first_share_of_slowest}`` (the last: the
    fraction of the 1 % slowest steps that are first steps), the first ``warmup`` steps left out. With the
    steps' ``solve`` and ``assemble`` times (``(K,)`` seconds, as :attr:`~ltvmpc.Plan.times`), also
    ``first_parts`` and ``others_parts``: ``{solve_us, assemble_us, python_us}`` medians (for a native step the
    interior point, the rest of the native call, and the remainder of the step, its Python part)."""
    t = 1e6 * np.asarray(total, float)
    idx = np.arange(t.size)
    keep = idx >= warmup
    first = keep & (idx % block == 0)
    others = keep & (idx % block != 0)
    from .floor import slowest, step_parts
    slow = idx[keep][slowest(t[keep])]
    out: BlockStarts = {"first_median_us": float(np.median(t[first])) if first.any() else None,
                 "others_median_us": float(np.median(t[others])),
                 "others_p99_over_median": float(np.percentile(t[others], 99) / np.median(t[others])),
                 "first_share_of_slowest": float(np.mean(slow % block == 0))}
    if solve is not None and assemble is not None and first.any():
        s, a = 1e6 * np.asarray(solve, float), 1e6 * np.asarray(assemble, float)
        out["first_parts"] = step_parts(t[first], s[first], a[first])
        out["others_parts"] = step_parts(t[others], s[others], a[others])
    return out


#: the forms of :func:`reference_steps`, in the order the steps take them
REFERENCE_FORMS = ("none", "x_ref held", "x_ref per stage", "x_ref and u_ref")


def reference_steps(ctrl: Any, states: np.ndarray, forecasts: np.ndarray, warmup: int = 5) -> ReferenceSteps:
    """Median step time (us) of ``ctrl`` (an :class:`~ltvmpc.LTVMPC`) stepping through ``states (n, nx)``
    with ``forecasts (n, N, nd)``, the steps taking the forms of :data:`REFERENCE_FORMS` in turn: no
    references, a state reference held over the horizon, one per stage (a ramp), and the held one with an input
    reference per stage. The references move at every step (a small sine on the first state), as a tracking
    loop's do. Returns ``{form: median_us}``, the first ``warmup`` steps left out."""
    m, N = ctrl.model, ctrl.N
    rows: dict[str, list[float]] = {f: [] for f in REFERENCE_FORMS}
    ctrl.reset()
    for i in range(len(states)):
        form = REFERENCE_FORMS[i % len(REFERENCE_FORMS)]
        held = np.zeros(m.nx)
        held[0] = 0.01 * np.sin(0.1 * i)
        kw: dict = {}
        if form == "x_ref held":
            kw = {"x_ref": held}
        elif form == "x_ref per stage":
            kw = {"x_ref": np.outer(np.linspace(1.0, 0.0, N + 1), held)}
        elif form == "x_ref and u_ref":
            kw = {"x_ref": held, "u_ref": np.tile(ctrl.operating_point[1], (N, 1))}
        t0 = time.perf_counter()
        ctrl.step(states[i], forecasts[i], **kw)
        t = time.perf_counter() - t0
        if i >= warmup:
            rows[form].append(t)
    med = {f: float(1e6 * np.median(v)) for f, v in rows.items()}
    return {"none": med["none"], "x_ref held": med["x_ref held"], "x_ref per stage": med["x_ref per stage"],
            "x_ref and u_ref": med["x_ref and u_ref"]}


#: the converged controller's iterations in :func:`converged_steps` (the issue's measure: within 4x of one)
CONVERGED_ITERATIONS = 3


def _side_by_side(ctrls: dict[str, Any], trace: Any, steps: int, warmup: int,
                  block: int) -> dict[str, tuple[float, bool, int]]:
    """The controllers ``ctrls`` replaying the first ``steps`` recorded states interleaved in blocks of
    ``block``: per name ``(median step (us) after warmup, whether its steps are one native call, fallbacks)``."""
    timed = replay_interleaved(ctrls, trace, steps, block=block)
    return {name: (float(np.median(1e6 * timed[name][0][warmup:])), bool(c.native_step), int(timed[name][2]))
            for name, c in ctrls.items()}


def converged_steps(trace: Any, steps: int, warmup: int, block: int, evaluation: str) -> ConvergedSteps:
    """``riccati`` at ``iterations=CONVERGED_ITERATIONS`` (the SQP with its line search, converging the LTV
    iteration towards the NMPC's solution) and at one iteration, replaying the first ``steps`` recorded states
    interleaved in blocks of ``block``; medians over the states after ``warmup``."""
    (one, one_native, _), (conv, conv_native, fails) = _side_by_side(
        {str(it): uam_controller(2, solver="riccati", evaluation=evaluation, iterations=it)
         for it in (1, CONVERGED_ITERATIONS)}, trace, steps, warmup, block).values()
    return {"iterations": CONVERGED_ITERATIONS, "evaluation": evaluation, "one_iteration_median_us": one,
            "converged_median_us": conv, "ratio": conv / one, "one_iteration_native": one_native,
            "converged_native": conv_native, "failures": fails}


def ramped_weights(case: int = 2, horizon: int = 7) -> tuple[np.ndarray, np.ndarray]:
    """The case's weights ramped along the horizon: ``Q_k = (1/2 + k / (2 (N - 1))) Q`` (and ``R_k`` alike),
    ``(N, nx, nx)`` and ``(N, nu, nu)``; the last stage's are the case's, so the terminal LQR is unchanged."""
    from ltvmpc.uam import CASE_WEIGHTS
    w = CASE_WEIGHTS[case]
    f = 0.5 + 0.5 * np.arange(horizon) / max(horizon - 1, 1)
    return f[:, None, None] * w["Q"][None], f[:, None, None] * w["R"][None]


def stage_weight_steps(trace: Any, steps: int, warmup: int, block: int, evaluation: str) -> StageWeightSteps:
    """``riccati`` with the case-2 weights held and ramped along the horizon (:func:`ramped_weights`),
    replaying the first ``steps`` recorded states interleaved in blocks of ``block``; medians after
    ``warmup``."""
    Q, R = ramped_weights(2, 7)
    (const, const_native, _), (per, per_native, fails) = _side_by_side(
        {"constant": uam_controller(2, solver="riccati", evaluation=evaluation),
         "per-stage": uam_controller(2, solver="riccati", evaluation=evaluation, Q=Q, R=R)},
        trace, steps, warmup, block).values()
    return {"evaluation": evaluation, "constant_median_us": const, "per_stage_median_us": per,
            "ratio": per / const, "constant_native": const_native, "per_stage_native": per_native,
            "failures": fails}


def peak_rss_mb(horizon: int = 400, solver: str = "piqp", duration: float = 10.0) -> float:
    """Peak resident memory (MB) of a fresh process running a case-2 simulation at ``horizon``."""
    code = ("import resource; from ltvmpc.uam import run_uam, uam_controller, uam_scenario; "
            f"run_uam(uam_controller(2, solver={solver!r}, horizon={horizon}), uam_scenario(2, duration={duration})); "
            "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return int(out.stdout.strip().splitlines()[-1]) / 1024.0


def run_speed(backends: Sequence[str] | None = None, steps: int = 500, warmup: int = 5, scaling_steps: int = 60,
              horizons: Sequence[int] = HORIZONS, rss: bool = True, progress: bool = True,
              budget_us: float = 50_000.0, block: int = 25) -> SpeedResult:
    """Run the speed benchmark (see the module docstring) and return its result, JSON-ready: ``steps``
    recorded states replayed interleaved in blocks of ``block``, the first ``warmup`` left out; the horizon
    and condensed replays on the first ``scaling_steps`` states at ``horizons``; a replay predicted or found
    over ``budget_us`` per step is not run or stopped; ``rss``: also the N = 400 peak-memory run."""
    from tqdm import tqdm
    names = list(backends) if backends else [b for b in available_backends()
                                             if b in PERSISTENT or b == "daqp" or b.startswith("qpsolvers:")]
    if not jit_available():  # the riccati backend is C compiled on first use
        names = [b for b in names if b != "riccati"]
    trace = record(case=2, solver="piqp")
    pairs = [(b, f) for b, f in JIT if b in names]
    jit = pairs if jit_available() else []
    key = lambda b, f, suffix: b + (CONDENSED_SUFFIX if f == "condensed" else "") + suffix
    jobs = (names + [c + CONDENSED_SUFFIX for c in CONDENSED if c in names] + [key(*j, JIT_SUFFIX) for j in jit]
            + [key(*j, NUMPY_SUFFIX) for j in pairs]
            + ["nmpc"] + [f"{b}@N={N}" for b in PERSISTENT if b in names for N in horizons])
    bar = tqdm(total=len(jobs), desc="speed", unit="run", disable=not progress)
    bar.set_postfix_str("all backends + NMPC, interleaved")
    ctrls: dict[str, Any] = {name: uam_controller(2, solver=name) for name in names}
    for name in [c for c in CONDENSED if c in names]:
        ctrls[name + CONDENSED_SUFFIX] = uam_controller(2, solver=name, formulation="condensed")
    for name, form in jit:
        ctrls[key(name, form, JIT_SUFFIX)] = uam_controller(2, solver=name, formulation=form, evaluation="jit")
    for name, form in pairs:
        ctrls[key(name, form, NUMPY_SUFFIX)] = uam_controller(2, solver=name, formulation=form, evaluation="numpy")
    ctrls["nmpc"] = uam_nmpc(2)
    parts: dict[str, dict[str, np.ndarray]] = {}
    timed = replay_interleaved(ctrls, trace, steps, block=block, breakdown=parts)
    rows: dict[str, BackendTimes] = {}
    for name in [n for n in ctrls if n != "nmpc"]:
        total, solve, fails = timed[name]
        st = _stats(total, solve, warmup)
        rows[name] = {"step_time_median_us": st["step_time_median_us"], "step_time_p99_us": st["step_time_p99_us"],
                      "solve_time_median_us": st["solve_time_median_us"], "failures": int(fails),
                      "linearize_median_us": float(np.median(1e6 * parts[name]["linearize"][warmup:])),
                      "assemble_median_us": float(np.median(1e6 * parts[name]["assemble"][warmup:]))}
    nmpc_median, nmpc_fails = float(np.median(1e6 * timed["nmpc"][0][warmup:])), int(timed["nmpc"][2])
    bar.update(len(ctrls))
    ok = [n for n, v in rows.items() if v["failures"] == 0]
    best = min(ok or list(rows), key=lambda n: rows[n]["step_time_median_us"])
    b = rows[best]
    starts = block_starts(timed[best][0], block, warmup, timed[best][1], parts[best]["assemble"])
    scaling: dict[str, PerHorizon] = {name: {} for name in PERSISTENT if name in names}
    scaling_block = max(1, min(block, scaling_steps // 4))  # (the horizon replays' blocks of states)
    scaling_eval = "jit" if jit_available() else "auto"
    for N in horizons:  # at each N, every backend still within budget replays the same states, interleaved
        bar.set_postfix_str(f"sparse backends N={N}")
        run = []
        for name, done in scaling.items():
            last = list(done.items())[-1] if done else None
            if last is not None and (last[1] is None or last[1] * (N / int(last[0])) ** 1.5 > budget_us):
                done[str(N)] = None  # predicted over the per-step budget: not run
            else:
                run.append(name)
        if run:
            timed = replay_interleaved({name: uam_controller(2, solver=name, horizon=N, evaluation=scaling_eval)
                                        for name in run}, trace, scaling_steps, block=scaling_block)
            for name in run:
                scaling[name][str(N)] = float(np.median(1e6 * timed[name][0][warmup:]))
        bar.update(len(scaling))
    complete = {n: v for n, v in scaling.items() if all(t is not None for t in v.values())}
    sparse_best = min(complete, key=lambda n: complete[n][str(horizons[-1])] or 0.0) if complete else None
    res: SpeedResult = {
        "backends": rows, "states": int(min(steps, trace.y.shape[0])), "warmup": warmup, "case": 2, "horizon": 7,
        "ts": trace.ts, "interleave_block": block, "nmpc_step_time_median_us": nmpc_median,
        "nmpc_failures": nmpc_fails, "best_backend": best, "block_starts": starts, "working_set": working_set(ctrls[best]),
        "speed_ratio_vs_nmpc": nmpc_median / b["step_time_median_us"],
        "overhead_ratio": b["step_time_median_us"] / b["solve_time_median_us"],
        "horizon_scaling_evaluation": scaling_eval, "horizon_scaling_backend": sparse_best,
        "horizon_scaling": scaling[sparse_best] if sparse_best else {}, "horizon_scaling_all": scaling,
        "condensed": {}, "condensed_stopped": {}, "targets": {}, "machine": machine_info(), "versions": versions()}
    big = [N for N in horizons if N >= 25]
    if sparse_best and len(big) >= 2:
        # the slope from that backend at these horizons replaying the same states side by side (interleaved),
        # so that a slow period of the machine slows every horizon alike, not the one it falls in
        bar.set_postfix_str(f"{sparse_best} N={'/'.join(map(str, big))} interleaved")
        timed = replay_interleaved({str(N): uam_controller(2, solver=sparse_best, horizon=N, evaluation=scaling_eval)
                                    for N in big}, trace, scaling_steps, block=scaling_block)
        side = {str(N): float(np.median(1e6 * timed[str(N)][0][warmup:])) for N in big}
        res["scaling_slope_replay"] = side
        res["scaling_slope"] = float(np.polyfit(np.log(big), np.log([side[str(N)] for N in big]), 1)[0])
    # condensed (states eliminated, dense QP) with dense solvers vs the best sparse backend, same states; a
    # replay is stopped at the first step over STOP_FACTOR times the budget (e.g. ProxQP on the condensed
    # N = 100 QP runs to its iteration limit, about 15-60 s per step here)
    condensed: dict[str, PerHorizon] = {}
    stopped: dict[str, dict[str, str]] = {}
    for name in [c for c in CONDENSED if c in available_backends()]:
        row: PerHorizon = {}
        condensed[name] = row
        for N in [n for n in horizons if n <= 100]:
            bar.set_postfix_str(f"condensed {name} N={N}")
            last = list(row.items())[-1] if row else None
            if last is not None and (last[1] is None or last[1] * (N / int(last[0])) ** 2 > budget_us):
                row[str(N)] = None  # predicted (~N^2) over the per-step budget: not run
                continue
            try:
                total, _, _ = replay(uam_controller(2, solver=name, horizon=N, formulation="condensed"), trace,
                                     scaling_steps, max_step_s=STOP_FACTOR * budget_us * 1e-6)
            except StepTooSlow as exc:
                row[str(N)] = None
                stopped.setdefault(name, {})[str(N)] = str(exc)
                continue
            row[str(N)] = float(np.median(1e6 * total[warmup:]))
    bar.close()
    res["condensed"], res["condensed_stopped"] = condensed, stopped
    if condensed and sparse_best:
        Ns = next(iter(condensed.values()))
        best_cond = {N: min((t for v in condensed.values() if (t := v[N]) is not None), default=None) for N in Ns}
        res["condensed_best"] = best_cond
        over = [int(N) for N, t in best_cond.items()
                if t is None or (s := scaling[sparse_best].get(N)) is not None and s < t]
        res["sparse_overtakes_condensed_at_N"] = min(over) if over else None
    if rss:
        res["peak_rss_mb_N400"] = peak_rss_mb(400)
    if "riccati" in names:  # the fastest path: the flop floor, warm starts, and the step in a loop
        from .floor import floor_of, paced_steps, solo_steps, warm_start_study
        n = res["states"]
        fast = uam_controller(2, solver="riccati", evaluation="jit")  # (reset before each study below)
        res["flop_floor"] = {}
        for N, ctrl in ((7, fast), (100, uam_controller(2, solver="riccati", horizon=100, evaluation="jit"))):
            res["flop_floor"][str(N)] = floor_of(ctrl, trace.y[:scaling_steps], trace.forecasts(N)[:scaling_steps])
        ys, ds = trace.y[:n], trace.forecasts(7)[:n]
        fast.reset()
        res["warm_start"] = warm_start_study(fast, ys, ds)
        # alone, one step after another; at the sample time, sleeping in between as a control loop does
        # (ts x states seconds); the same loop calling ctrl.warm() shortly before each tick
        res["jitter_solo"] = solo_steps(fast, ys, ds, warmup)
        res["paced_steps"] = paced_steps(fast, ys, ds, trace.ts, warmup)
        res["paced_steps_warmed"] = paced_steps(fast, ys, ds, trace.ts, warmup, warm_lead=WARM_LEAD_S)
        # the same steps with references that move at every step, in their forms in turn
        res["reference_steps"] = reference_steps(fast, ys, ds, warmup)
        res["converged_steps"] = converged_steps(trace, scaling_steps, warmup, scaling_block, scaling_eval)
        res["stage_weight_steps"] = stage_weight_steps(trace, n, warmup, block, scaling_eval)
    res["targets"] = targets(res)
    return res


#: The speed benchmark's targets: (key, description, value from the result, comparison, bound).
TARGETS = (
    ("step_median_us", "N = 7 best step median (us)", lambda r: r["backends"][r["best_backend"]]["step_time_median_us"],
     "<=", 100.0),
    ("speed_ratio_vs_nmpc", "speed ratio vs NMPC", lambda r: r["speed_ratio_vs_nmpc"], ">=", 20.0),
    ("overhead_ratio", "overhead ratio (step / solve)", lambda r: r["overhead_ratio"], "<=", 2.0),
    ("scaling_slope", "scaling slope, N = 25..400", lambda r: r.get("scaling_slope"), "<=", 1.1),
    ("N100_step_ms", "N = 100 step (ms), horizon-scaling backend",
     lambda r: None if r.get("horizon_scaling", {}).get("100") is None else r["horizon_scaling"]["100"] / 1000.0,
     "<=", 1.5),
    ("peak_rss_mb_N400", "peak RSS, 10 s case-2 run at N = 400 (MB)", lambda r: r.get("peak_rss_mb_N400"), "<", 300.0),
    # the next goals (python -m solvers_bench peers judges the peer and LinearModel goals in its own JSON)
    ("speed_ratio_vs_nmpc_100", "speed ratio vs NMPC, next goal", lambda r: r["speed_ratio_vs_nmpc"], ">=", 100.0),
    ("N100_step_ms_0.4", "N = 100 step (ms), next goal",
     lambda r: None if r.get("horizon_scaling", {}).get("100") is None else r["horizon_scaling"]["100"] / 1000.0,
     "<=", 0.4),
    ("jitter_p99_over_median", "best backend p99 step / median step over the replay",
     lambda r: r["backends"][r["best_backend"]]["step_time_p99_us"] / r["backends"][r["best_backend"]]["step_time_median_us"],
     "<=", 2.0),
    # the converged LTV iteration (the SQP) against the real-time iteration, same states, same run
    ("converged_over_one_iteration", f"riccati iterations={CONVERGED_ITERATIONS} step / one-iteration step",
     lambda r: r["converged_steps"]["ratio"], "<=", 4.0),
    # weights that vary along the horizon cost no more than weights held over it (same states, same run)
    ("per_stage_over_constant", "riccati with per-stage weights / with constant weights, step",
     lambda r: r["stage_weight_steps"]["ratio"], "<=", 1.1),
    # the same ratio with riccati+jit stepping alone: in the interleaved replay every block of states starts
    # after 20 other controllers have run (their data evicted its caches), which a control loop never sees
    ("jitter_solo_p99_over_median", "riccati+jit alone (a control loop): p99 step / median step",
     lambda r: r["jitter_solo"]["p99_over_median"], "<=", 2.0),
)


def targets(res: Mapping[str, Any]) -> dict[str, Target]:
    """``{key: {description, value, target, met}}`` for the speed benchmark's targets judged on the result
    ``res`` (``met`` None when the value was not measured in this run)."""
    out: dict[str, Target] = {}
    ops: dict[str, Callable[[float, float], bool]] = {"<=": lambda a, b: a <= b, ">=": lambda a, b: a >= b,
                                                      "<": lambda a, b: a < b}
    for key, desc, get, op, bound in TARGETS:
        try:
            v = get(res)
        except KeyError:
            v = None
        v = None if v is None or not np.isfinite(v) else float(v)
        out[key] = {"description": desc, "value": v, "target": f"{op} {bound:g}",
                    "met": None if v is None else bool(ops[op](v, bound))}
    return out


def _parts(p: Mapping[str, float], digits: int = 0) -> str:
    """``a / b / c`` of step parts (:class:`~solvers_bench.speed_types.StepParts`), in us."""
    return " / ".join(f"{p[k]:.{digits}f}" for k in ("solve_us", "assemble_us", "python_us"))


def _loop_lines(res: Mapping[str, Any]) -> list[str]:
    """The fastest path in a loop (alone, at the sample time without and with ``ctrl.warm()``, with moving
    references): one short paragraph each, those the result holds."""
    lines = []
    solo, paced, warmed = res.get("jitter_solo"), res.get("paced_steps"), res.get("paced_steps_warmed")
    if solo:
        lines.append(f"`riccati+jit` stepping alone, one step after another: median {solo['median_us']:.1f} us, p99 "
                     f"{solo['p99_us']:.1f} us (p99 / median **{solo['p99_over_median']:.2f}**), "
                     f"{solo['iterations_median']:.0f} interior-point iterations (p99 {solo['iterations_p99']:.0f}).")
    if paced:
        text = (f"At the sample time, the thread sleeping until each tick (a control loop, one step every "
                f"{1e3 * paced['period_s']:.1f} ms): median {paced['median_us']:.1f} us (interior point / rest of "
                f"the native call / Python: {_parts(paced['parts'])} us), p99 {paced['p99_us']:.0f} us")
        if warmed:
            text += (f"; calling `ctrl.warm()` {warmed['warm_lead_ms']:g} ms before each tick: median "
                     f"{warmed['median_us']:.1f} us ({_parts(warmed['parts'])} us), p99 {warmed['p99_us']:.0f} us, "
                     f"the call itself {warmed['warm_median_us']:.0f} us before the tick")
        lines.append(text + ".")
    c = res.get("converged_steps")
    if c:
        lines.append(f"The converged iteration (`iterations={c['iterations']}`, the SQP with its line search) takes "
                     f"{c['converged_median_us']:.0f} us per step against {c['one_iteration_median_us']:.1f} us for "
                     f"one iteration on the same states (**{c['ratio']:.1f}x**; native one-call path: "
                     f"{'yes' if c['converged_native'] else 'no'} against "
                     f"{'yes' if c['one_iteration_native'] else 'no'}).")
    w = res.get("stage_weight_steps")
    if w:
        lines.append(f"Weights ramped along the horizon (`Q_k`, `R_k`) take {w['per_stage_median_us']:.1f} us per "
                     f"step against {w['constant_median_us']:.1f} us with the weights held over it "
                     f"(**{w['ratio']:.2f}x**; native one-call path: {'yes' if w['per_stage_native'] else 'no'}).")
    r = res.get("reference_steps")
    if r:
        lines.append(f"With references that move at every step: {r['x_ref held']:.1f} us with a state reference "
                     f"held over the horizon, {r['x_ref per stage']:.1f} us with one per stage, "
                     f"{r['x_ref and u_ref']:.1f} us with an input reference per stage as well, against "
                     f"{r['none']:.1f} us without.")
    return lines


def speed_markdown(res: Mapping[str, Any]) -> str:
    """The speed result ``res`` (a :class:`~solvers_bench.speed_types.SpeedResult`, or the JSON of one: keys
    it does not know are ignored) as Markdown: the backends' table, the horizon table, the flop floor, the
    fastest path in a loop, the warm starts and the targets, each table with a line or two under it."""
    b = res["backends"]
    best = res["best_backend"]
    lines = ["| backend | step median | step p99 | solve median | linearise + assemble | failures |",
             "|---|---|---|---|---|---|"]
    for n, v in sorted(b.items(), key=lambda kv: kv[1]["step_time_median_us"]):
        la = v.get("linearize_median_us", float("nan")) + v.get("assemble_median_us", float("nan"))
        lines.append(f"| `{n}` | {v['step_time_median_us']:.0f} | {v['step_time_p99_us']:.0f} | "
                     f"{v['solve_time_median_us']:.0f} | {la:.0f} | {v['failures']} |")
    lines.append(f"| NMPC reference (IPOPT, exact Hessian, tol 1e-8) | {res['nmpc_step_time_median_us']:.0f} | | | | "
                 f"{res.get('nmpc_failures', 0)} |")
    text = (f"Best backend `{best}`: speed ratio vs NMPC **{res['speed_ratio_vs_nmpc']:.1f}**, overhead ratio "
            f"(step / solve) {res['overhead_ratio']:.2f}.")
    s = res.get("block_starts") or {}
    if s.get("first_median_us") is not None:
        text += (f" Its first step in each block of {res.get('interleave_block')} states, after the other "
                 f"controllers, takes {s['first_median_us']:.0f} us against {s['others_median_us']:.0f} us for the "
                 f"others (p99 / median {s['others_p99_over_median']:.2f})")
        if s.get("first_parts") and s.get("others_parts"):
            what = ("interior point / rest of the native call / Python" if best.startswith("riccati")
                    else "solve / assembly / the rest")
            text += f" ({what}: {_parts(s['first_parts'])} against {_parts(s['others_parts'], 1)} us)"
        text += "."
    ws = res.get("working_set")
    if ws:
        text += (f" Its native call reads and writes {ws['arrays']} arrays, {ws['bytes'] / 1024:.0f} KiB on "
                 f"{ws['pages']} pages of 4 KiB.")
    lines += ["", text, ""]
    Ns = [str(N) for N in HORIZONS]
    lines += ["| backend | " + " | ".join(f"N = {N}" for N in Ns) + " |", "|---" * (len(Ns) + 1) + "|"]
    cell = lambda t: "-" if t is None else f"{t / 1000:.2f}"
    for n, v in res.get("horizon_scaling_all", {}).items():
        lines.append(f"| `{n}` | " + " | ".join(cell(v.get(N)) for N in Ns) + " |")
    for n, v in res.get("condensed", {}).items():
        lines.append(f"| `{n}` (condensed) | " + " | ".join(cell(v.get(N)) if N in v else "" for N in Ns) + " |")
    lines += ["", f"Milliseconds per step; sparse backends with evaluation "
              f"`{res.get('horizon_scaling_evaluation', 'auto')}`. Scaling slope (N = 25..400, "
              f"`{res.get('horizon_scaling_backend')}`"
              f"{', its horizons replayed side by side' if res.get('scaling_slope_replay') else ''}): "
              f"{res.get('scaling_slope', float('nan')):.2f}; sparse overtakes condensed at N = "
              f"{res.get('sparse_overtakes_condensed_at_N')}"
              + (f"; peak RSS at N = 400: {res['peak_rss_mb_N400']:.0f} MB." if "peak_rss_mb_N400" in res else ".")]
    for n, v in res.get("condensed_stopped", {}).items():
        lines += [f"Stopped (`-` above): `{n}` (condensed) at N = {N}: {why}." for N, why in v.items()]
    if res.get("flop_floor"):
        lines += ["", "| N | stage nx, nu | rows (dense / bounds) | flops per iteration | iterations | solve (us) | "
                      "us per iteration | GFLOP/s | of peak | floor of the solve (us) |", "|---" * 10 + "|"]
        for N, f in res["flop_floor"].items():
            peak = f["peak"]
            lines.append(f"| {N} | {f['nx']}, {f['nu']} | {f['rows_dense']} / {f['rows_bound']} | "
                         f"{f['iteration_flops']} | {f['iterations_median']:.0f} | {f['solve_median_us']:.1f} | "
                         f"{f['us_per_iteration']:.2f} | {f['gflops_achieved']:.2f} | "
                         f"{100 * f.get('fraction_of_peak', float('nan')):.1f} % | {f.get('solve_floor_us', float('nan')):.2f} |")
        lines += ["", "`riccati`'s interior point against the flop floor: the flops of one iteration over one core's "
                      "peak rate" + (f" ({peak['mhz']:.0f} MHz x {peak['flops_per_cycle']} flops per cycle, "
                                     f"{peak['simd']}: {peak['gflops']:.1f} GFLOP/s)" if peak.get("gflops") else "")
                  + "; the interior point alone, timed in one call."]
    for line in _loop_lines(res):
        lines += ["", line]
    if res.get("warm_start"):
        from .floor import warm_start_summary
        lines += ["", warm_start_summary(res["warm_start"], f"case 2, N = 7, {res.get('states', '')} replayed states")]
    if "targets" in res:
        lines += ["", "| target | this run | bound | met |", "|---|---|---|---|"]
        for t in res["targets"].values():
            v = "-" if t["value"] is None else f"{t['value']:.3g}"
            met = "not measured" if t["met"] is None else ("yes" if t["met"] else "**no**")
            lines.append(f"| {t['description']} | {v} | {t['target']} | {met} |")
    return "\n".join(lines) + "\n"


def main(args: Any) -> int:
    """``python -m solvers_bench speed`` with the parsed options ``args``: run, write the JSON and its
    Markdown next to it, print a summary."""
    res = run_speed(backends=args.backends, steps=args.steps, rss=not args.no_rss, progress=not args.no_progress,
                    block=args.block)
    path = write_result(dict(res), args.json)
    write_text(path.with_suffix(".md"), speed_markdown(res))
    print(f"best backend {res['best_backend']}: step median "
          f"{res['backends'][res['best_backend']]['step_time_median_us']:.0f} us, NMPC "
          f"{res['nmpc_step_time_median_us']:.0f} us, speed ratio {res['speed_ratio_vs_nmpc']:.1f}, "
          f"overhead ratio {res['overhead_ratio']:.2f}, scaling slope {res.get('scaling_slope', float('nan')):.2f}")
    for n, r in sorted(res["backends"].items(), key=lambda kv: kv[1]["step_time_median_us"]):
        print(f"  {n:<20} step {r['step_time_median_us']:8.0f} us (p99 {r['step_time_p99_us']:8.0f})  "
              f"solve {r['solve_time_median_us']:8.0f} us  failures {r['failures']}")
    print(f"  horizon scaling ({res['horizon_scaling_backend']}): " +
          ", ".join(f"N={k}: " + ("skipped" if t is None else f"{t:.0f} us") for k, t in res["horizon_scaling"].items()))
    for n, v in res["horizon_scaling_all"].items():
        print(f"    {n:<10} " + ", ".join(f"N={k}: " + ("skipped" if t is None else f"{t:.0f} us") for k, t in v.items()))
    for n, v in res.get("condensed", {}).items():
        stop = res.get("condensed_stopped", {}).get(n, {})
        print(f"    condensed {n:<20} " + ", ".join(
            f"N={k}: " + (f"stopped, {stop[k]}" if k in stop else "skipped" if t is None else f"{t:.0f} us")
            for k, t in v.items()))
    if "sparse_overtakes_condensed_at_N" in res:
        print(f"  sparse overtakes condensed at N = {res['sparse_overtakes_condensed_at_N']}")
    if "peak_rss_mb_N400" in res:
        print(f"  peak RSS, 10 s case-2 run at N = 400: {res['peak_rss_mb_N400']:.0f} MB")
    print(f"  wrote {path} and {path.with_suffix('.md')}")
    return 0
