"""``python -m solvers_bench speed``: step and solve times of every backend on the same states.

All numbers come from one run on this machine, measured side by side:

* every backend (the dense solvers also on the condensed formulation, keys ``<solver>+condensed``; osqp,
  riccati and condensed daqp also with the C-compiled per-step evaluation when a C compiler exists, keys
  ``...+jit``, and with the NumPy evaluation, keys ``...+numpy``; riccati only with a C compiler) and
  the NMPC reference (IPOPT) replay the same recorded case-2 states (N = 7) in the same order,
  *interleaved* in blocks of ``block`` (25) states (for each block every controller steps through it in
  turn, each with its own warm starts over all the states), so that slow periods of a shared machine affect
  all of them alike while each runs with its own data in cache; the first ``warmup`` steps are excluded;
* the horizon scaling replays the first ``scaling_steps`` states with N in {7, 25, 100, 400} for every
  persistent sparse backend, each with the fastest per-step evaluation (``"jit"`` when a C compiler exists,
  else the default; ``horizon_scaling_evaluation`` in the JSON), at each N all of them interleaved in blocks
  of ``min(block, scaling_steps / 4)``
  states (a larger N is not run for a backend when its previous median step, extrapolated as N^1.5, would
  exceed 50 ms: ``null`` in the JSON); ``scaling_slope`` is the least-squares slope of log(median step time) vs log(N)
  over N = 25..400 for the backend fastest at N = 400, from a second replay of that backend at those horizons
  side by side (interleaved, ``scaling_slope_replay: {N: median_us}``), so that a slow period of the machine
  falls on every horizon alike;
* the condensed formulation (states eliminated, dense QP) with daqp, quadprog and ProxQP dense at
  N in {7, 25, 100} on the same states; ``sparse_overtakes_condensed_at_N`` is the smallest N where the
  best sparse backend beats the best condensed one;
* peak RSS of a 10 s case-2 simulation at N = 400, in a child process.

JSON keys: ``backends: {name: {step_time_median_us, step_time_p99_us, solve_time_median_us, failures,
linearize_median_us, assemble_median_us}}``,
``nmpc_step_time_median_us``, ``best_backend``, ``block_starts`` (the best backend's steps that start a block of
the interleaved replay against the others, and both split into their parts, see :func:`block_starts`),
``block_gap_ms`` (how long the other controllers ran between two of the best backend's blocks: the median
over the blocks of the sum of their step times), ``block_starts_code_warmed`` (the same for
``riccati+jit`` with its code warmed by a twin's step before each block, :class:`solvers_bench.floor.CodeWarmed`:
what is left of a cold first step is reloading the controller's own data), ``working_set`` (the best
backend's native call: ``{arrays, bytes, pages}``, see :func:`working_set`; null without one),
``speed_ratio_vs_nmpc`` (NMPC median / best backend
median), ``overhead_ratio`` (best backend step median / its solve median), ``horizon_scaling: {N: median_us}``
(best backend), ``horizon_scaling_all``, ``horizon_scaling_evaluation``, ``scaling_slope``, ``condensed: {solver: {N: median_us}}``,
``condensed_best``, ``condensed_stopped: {solver: {N: reason}}`` (replays stopped at a step over
``STOP_FACTOR`` times the per-step budget), ``sparse_overtakes_condensed_at_N``, ``peak_rss_mb_N400``,
``flop_floor: {N: ...}`` (riccati's interior point at N = 7 and 100 against the machine's flop floor, see
:mod:`solvers_bench.floor`), ``jitter_floor`` (one recorded QP solved as often as the replay has steps by the
interior point alone: ``{median_us, p99_us, p99_over_median}``, the machine's own jitter), ``jitter_solo``
(``riccati+jit`` stepping through the states alone, its slow steps against its iterations, see
:func:`solvers_bench.floor.solo_jitter`), ``machine_stalls`` (how often the machine stops a running thread,
and the p99 / median a task of exactly ``jitter_solo``'s median work would show from those stalls alone, a
lower bound for any code, see :func:`solvers_bench.floor.machine_stalls`), ``paced_steps`` (the same steps at
the sample time, the thread sleeping between them as in a control loop, see
:func:`solvers_bench.floor.paced_steps`), ``paced_steps_warmed`` (the same loop calling ``ctrl.warm()``
``WARM_LEAD_S`` before each tick, :meth:`ltvmpc.LTVMPC.warm`), ``idle_steps`` (the same steps, each after the
thread spun for 0, 1, 5, 20 or 100 ms without touching the controller's memory: what other work sharing the core's caches
evicts meanwhile, see :func:`solvers_bench.floor.idle_steps`), ``cold_steps`` (the same with every
cache level evicted before every second step: cold against warm steps, split into the interior point, the rest
of the native call and Python, and ``call_floor``, the least a step driven from Python costs cold, see
:func:`solvers_bench.floor.cold_steps`),
``reference_steps`` (the same states with references that move at every step: ``{form: median_us}``, see
:func:`reference_steps`), ``warm_start``
(riccati's iterations from a cold start against warm starts on the same QPs, see
:func:`solvers_bench.floor.warm_start_study`), ``targets`` (the speed benchmark's targets: ``{key: {description, value,
target, met}}``), ``machine``, ``versions``.
"""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np

from ltvmpc import available_backends
from ltvmpc.atomic import write_text
from ltvmpc.simulation import uam_controller, uam_nmpc

from .replay import StepTooSlow, record, replay, replay_interleaved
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
#: since on a shared machine the caches are lost again within milliseconds (``idle_steps``)
WARM_LEAD_S = 3e-4
#: the replayed states of ``idle_steps`` (floor.idle_steps: about 60 steps after each idle length of
#: floor.IDLE_MS, 8 s in all)
IDLE_STATES = 300
#: the interleaved replay's ``riccati+jit`` with its code warmed before each block (``floor.CodeWarmed``): not
#: a backend, reported as ``block_starts_code_warmed``
CODE_WARMED = "riccati+jit, code warmed"


def jit_available() -> bool:
    """True when a C compiler for ``evaluation="jit"`` is on this machine (ltvmpc's own test: a ``$CC`` that
    names no program is none)."""
    from ltvmpc.native import c_compiler
    return c_compiler() is not None


def _stats(total, solve, warmup):
    t, s = 1e6 * total[warmup:], 1e6 * solve[warmup:]
    return {"step_time_median_us": float(np.median(t)), "step_time_p99_us": float(np.percentile(t, 99)),
            "solve_time_median_us": float(np.median(s))}


def working_set(ctrl) -> dict | None:
    """The footprint of ``ctrl``'s native call (:meth:`~ltvmpc.LTVMPC.working_set`): ``{arrays, bytes, pages}``
    (``pages``: the distinct 4 KiB pages the arrays span), or None for a controller without one."""
    arrays = ctrl.working_set()
    if not arrays:
        return None
    pages: set = set()
    for a in arrays:
        lo = a.ctypes.data
        pages.update(range(lo >> 12, ((lo + max(a.nbytes, 1) - 1) >> 12) + 1))
    return {"arrays": len(arrays), "bytes": int(sum(a.nbytes for a in arrays)), "pages": len(pages)}


def block_starts(total: np.ndarray, block: int, warmup: int, solve: np.ndarray | None = None,
                 assemble: np.ndarray | None = None) -> dict:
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
    out: dict = {"first_median_us": float(np.median(t[first])) if first.any() else None,
                 "others_median_us": float(np.median(t[others])),
                 "others_p99_over_median": float(np.percentile(t[others], 99) / np.median(t[others])),
                 "first_share_of_slowest": float(np.mean(slow % block == 0))}
    if solve is not None and assemble is not None and first.any():
        s, a = 1e6 * np.asarray(solve, float), 1e6 * np.asarray(assemble, float)
        for key, m in (("first_parts", first), ("others_parts", others)):
            out[key] = step_parts(t[m], s[m], a[m])
    return out


#: the forms of :func:`reference_steps`, in the order the steps take them
REFERENCE_FORMS = ("none", "x_ref held", "x_ref per stage", "x_ref and u_ref")


def block_gap_ms(timed: dict, name: str, block: int) -> float | None:
    """How long the other controllers of an interleaved replay ran between two blocks of controller ``name``:
    the median over its blocks after the first of the other controllers' step times (``timed``: as
    :func:`~ltvmpc.timing.replay_interleaved` returns them, seconds) in that block, in ms; None with one block.
    (Their steps between the two blocks are the end of the previous block's and the start of this one's: the
    same count of steps, of a similar time.)"""
    K = len(timed[name][0])
    gaps = [sum(float(np.sum(timed[n][0][s:s + block])) for n in timed if n != name) for s in range(block, K, block)]
    return 1e3 * float(np.median(gaps)) if gaps else None


def reference_steps(ctrl, states: np.ndarray, forecasts: np.ndarray, warmup: int = 5) -> dict:
    """Median step time (us) of ``ctrl`` (an :class:`~ltvmpc.LTVMPC`) stepping through ``states (n, nx)``
    with ``forecasts (n, N, nd)``, the steps taking the forms of :data:`REFERENCE_FORMS` in turn: no
    references, a state reference held over the horizon, one per stage (a ramp), and the held one with an input
    reference per stage. The references move at every step (a small sine on the first state), as a tracking
    loop's do. Returns ``{form: median_us}``, the first ``warmup`` steps left out."""
    m, N = ctrl.model, ctrl.N
    rows: dict = {f: [] for f in REFERENCE_FORMS}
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
    return {f: float(1e6 * np.median(v)) for f, v in rows.items()}


def peak_rss_mb(horizon: int = 400, solver: str = "piqp", duration: float = 10.0) -> float:
    """Peak resident memory (MB) of a fresh process running a case-2 simulation at ``horizon``."""
    code = ("import resource; from ltvmpc.simulation import run_uam, uam_controller, uam_scenario; "
            f"run_uam(uam_controller(2, solver={solver!r}, horizon={horizon}), uam_scenario(2, duration={duration})); "
            "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return int(out.stdout.strip().splitlines()[-1]) / 1024.0


def run_speed(backends=None, steps: int = 500, warmup: int = 5, scaling_steps: int = 60,
              horizons=HORIZONS, rss: bool = True, progress: bool = True, budget_us: float = 50_000.0,
              block: int = 25) -> dict:
    """Run the speed benchmark and return the JSON-ready dict (see the module docstring)."""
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
    out = {"backends": {}, "states": int(min(steps, trace.y.shape[0])), "warmup": warmup,
           "case": 2, "horizon": 7, "ts": trace.ts, "interleave_block": block}
    bar.set_postfix_str("all backends + NMPC, interleaved")
    ctrls = {name: uam_controller(2, solver=name) for name in names}
    for name in [c for c in CONDENSED if c in names]:
        ctrls[name + CONDENSED_SUFFIX] = uam_controller(2, solver=name, formulation="condensed")
    for name, form in jit:
        ctrls[key(name, form, JIT_SUFFIX)] = uam_controller(2, solver=name, formulation=form, evaluation="jit")
    for name, form in pairs:
        ctrls[key(name, form, NUMPY_SUFFIX)] = uam_controller(2, solver=name, formulation=form, evaluation="numpy")
    if ("riccati", "sparse") in jit:  # the fastest path again, its code warmed before each block (floor.CodeWarmed)
        from .floor import CodeWarmed
        ctrls[CODE_WARMED] = CodeWarmed(uam_controller(2, solver="riccati", evaluation="jit"),
                                        uam_controller(2, solver="riccati", evaluation="jit"), block)
    ctrls["nmpc"] = uam_nmpc(2)
    parts: dict = {}
    timed = replay_interleaved(ctrls, trace, steps, block=block, breakdown=parts)
    if CODE_WARMED in timed:
        t_w, s_w, _ = timed.pop(CODE_WARMED)
        out["block_starts_code_warmed"] = block_starts(t_w, block, warmup, s_w, parts[CODE_WARMED]["assemble"])
        ctrls.pop(CODE_WARMED)
    for name in [n for n in ctrls if n != "nmpc"]:
        total, solve, fails = timed[name]
        out["backends"][name] = {**_stats(total, solve, warmup), "failures": fails,
                                 "linearize_median_us": float(np.median(1e6 * parts[name]["linearize"][warmup:])),
                                 "assemble_median_us": float(np.median(1e6 * parts[name]["assemble"][warmup:]))}
    total, solve, fails = timed["nmpc"]
    out["nmpc_step_time_median_us"] = float(np.median(1e6 * total[warmup:]))
    out["nmpc_failures"] = fails
    bar.update(len(ctrls))
    ok = {n: v for n, v in out["backends"].items() if v["failures"] == 0}
    best = min(ok or out["backends"], key=lambda n: out["backends"][n]["step_time_median_us"])
    b = out["backends"][best]
    out["best_backend"] = best
    out["block_starts"] = block_starts(timed[best][0], block, warmup, timed[best][1], parts[best]["assemble"])
    out["block_gap_ms"] = block_gap_ms(timed, best, block)
    out["working_set"] = working_set(ctrls[best])
    out["speed_ratio_vs_nmpc"] = out["nmpc_step_time_median_us"] / b["step_time_median_us"]
    out["overhead_ratio"] = b["step_time_median_us"] / b["solve_time_median_us"]
    scaling = {name: {} for name in PERSISTENT if name in names}
    scaling_block = max(1, min(block, scaling_steps // 4))  # (the horizon replays' blocks of states)
    scaling_eval = "jit" if jit_available() else "auto"
    out["horizon_scaling_evaluation"] = scaling_eval
    for N in horizons:  # at each N, every backend still within budget replays the same states, interleaved
        bar.set_postfix_str(f"sparse backends N={N}")
        run = []
        for name, done in scaling.items():
            prev = [(int(k), v) for k, v in done.items()]
            predicted = None if not prev or prev[-1][1] is None else prev[-1][1] * (N / prev[-1][0]) ** 1.5
            if prev and (prev[-1][1] is None or predicted > budget_us):
                done[str(N)] = None  # predicted over the per-step budget: not run
            else:
                run.append(name)
        if run:
            timed = replay_interleaved({name: uam_controller(2, solver=name, horizon=N, evaluation=scaling_eval)
                                        for name in run}, trace,
                                       scaling_steps, block=scaling_block)
            for name in run:
                scaling[name][str(N)] = float(np.median(1e6 * timed[name][0][warmup:]))
        bar.update(len(scaling))
    complete = {n: v for n, v in scaling.items() if all(t is not None for t in v.values())}
    sparse_best = min(complete, key=lambda n: complete[n][str(horizons[-1])]) if complete else None
    out["horizon_scaling_backend"] = sparse_best
    out["horizon_scaling"] = scaling.get(sparse_best, {})
    out["horizon_scaling_all"] = scaling
    big = [N for N in horizons if N >= 25]
    if sparse_best and len(big) >= 2:
        # the slope from that backend at these horizons replaying the same states side by side (interleaved),
        # so that a slow period of the machine slows every horizon alike, not the one it falls in
        bar.set_postfix_str(f"{sparse_best} N={'/'.join(map(str, big))} interleaved")
        timed = replay_interleaved({str(N): uam_controller(2, solver=sparse_best, horizon=N, evaluation=scaling_eval)
                                    for N in big}, trace, scaling_steps, block=scaling_block)
        side = {str(N): float(np.median(1e6 * timed[str(N)][0][warmup:])) for N in big}
        out["scaling_slope_replay"] = side
        out["scaling_slope"] = float(np.polyfit(np.log(big), np.log([side[str(N)] for N in big]), 1)[0])
    # condensed (states eliminated, dense QP) with dense solvers vs the best sparse backend, same states; a
    # replay is stopped at the first step over STOP_FACTOR times the budget (e.g. ProxQP on the condensed
    # N = 100 QP runs to its iteration limit, about 15-60 s per step here)
    condensed, stopped = {}, {}
    for name in [c for c in CONDENSED if c in available_backends()]:
        condensed[name] = {}
        for N in [n for n in horizons if n <= 100]:
            bar.set_postfix_str(f"condensed {name} N={N}")
            prev = [(int(k), v) for k, v in condensed[name].items()]
            if prev and (prev[-1][1] is None or prev[-1][1] * (N / prev[-1][0]) ** 2 > budget_us):
                condensed[name][str(N)] = None  # predicted (~N^2) over the per-step budget: not run
                continue
            try:
                total, _, _ = replay(uam_controller(2, solver=name, horizon=N, formulation="condensed"), trace,
                                     scaling_steps, max_step_s=STOP_FACTOR * budget_us * 1e-6)
            except StepTooSlow as exc:
                condensed[name][str(N)] = None
                stopped.setdefault(name, {})[str(N)] = str(exc)
                continue
            condensed[name][str(N)] = float(np.median(1e6 * total[warmup:]))
    bar.close()
    out["condensed"] = condensed
    out["condensed_stopped"] = stopped
    if condensed and sparse_best:
        Ns = next(iter(condensed.values()))
        best_cond = {N: min((v[N] for v in condensed.values() if v[N] is not None), default=None) for N in Ns}
        out["condensed_best"] = best_cond
        over = [int(N) for N, t in best_cond.items() if t is None or scaling[sparse_best][N] < t]
        out["sparse_overtakes_condensed_at_N"] = min(over) if over else None
    if rss:
        out["peak_rss_mb_N400"] = peak_rss_mb(400)
    if "riccati" in names:  # the interior point against the machine's flop floor (solvers_bench.floor)
        from .floor import (cold_steps, floor_of, idle_steps, machine_stalls, paced_steps, repeat_jitter,
                            solo_jitter, warm_start_study)
        n = out["states"]
        fast = uam_controller(2, solver="riccati", evaluation="jit")  # (reset before each study below)
        out["flop_floor"] = {}
        for N, ctrl in ((7, fast), (100, uam_controller(2, solver="riccati", horizon=100, evaluation="jit"))):
            out["flop_floor"][str(N)] = floor_of(ctrl, trace.y[:scaling_steps], trace.forecasts(N)[:scaling_steps])
        # the machine's jitter on the same work: one recorded QP solved as often as the replay has steps
        fast.reset()
        out["jitter_floor"] = repeat_jitter(fast, trace.y[n // 2], trace.forecasts(7)[n // 2], n)
        fast.reset()
        out["warm_start"] = warm_start_study(fast, trace.y[:n], trace.forecasts(7)[:n])
        # the fastest path alone (no other controller between its steps): its slow steps against its iterations
        fast.reset()
        out["jitter_solo"] = solo_jitter(fast, trace.y[:n], trace.forecasts(7)[:n], warmup)
        # what the machine's own stalls alone do to a task of exactly that median's work (a lower bound)
        out["machine_stalls"] = machine_stalls(out["jitter_solo"]["median_us"])
        # the same steps at the sample time, sleeping in between as a control loop does (ts x states seconds)
        out["paced_steps"] = paced_steps(fast, trace.y[:n], trace.forecasts(7)[:n], trace.ts, warmup)
        # the same loop calling ctrl.warm() shortly before each tick
        out["paced_steps_warmed"] = paced_steps(fast, trace.y[:n], trace.forecasts(7)[:n], trace.ts, warmup,
                                                warm_lead=WARM_LEAD_S)
        # the same steps after the thread spun (touching none of the controller's memory) for 0..100 ms
        m = min(n, IDLE_STATES)
        out["idle_steps"] = idle_steps(fast, trace.y[:m], trace.forecasts(7)[:m], warmup=warmup)
        # the same steps with every cache level evicted before every second one
        out["cold_steps"] = cold_steps(fast, trace.y[:n], trace.forecasts(7)[:n], warmup)
        # the same steps with references that move at every step, in their forms in turn
        out["reference_steps"] = reference_steps(fast, trace.y[:n], trace.forecasts(7)[:n], warmup)
    out["targets"] = targets(out)
    out["machine"] = machine_info()
    out["versions"] = versions()
    return out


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
    # the same ratio with riccati+jit stepping alone: in the interleaved replay every block of states starts
    # after 20 other controllers have run (their data evicted its caches), which a control loop never sees
    ("jitter_solo_p99_over_median", "riccati+jit alone (a control loop): p99 step / median step",
     lambda r: r["jitter_solo"]["p99_over_median"], "<=", 2.0),
)


def targets(res: dict) -> dict:
    """``{key: {description, value, target, met}}`` for the speed benchmark's targets (``met`` None when the value
    was not measured in this run)."""
    out = {}
    ops = {"<=": lambda a, b: a <= b, ">=": lambda a, b: a >= b, "<": lambda a, b: a < b}
    for key, desc, get, op, bound in TARGETS:
        try:
            v = get(res)
        except KeyError:
            v = None
        v = None if v is None or not np.isfinite(v) else float(v)
        out[key] = {"description": desc, "value": v, "target": f"{op} {bound:g}",
                    "met": None if v is None else bool(ops[op](v, bound))}
    return out


def _split(s: dict, native: bool) -> str:
    """A block-start result's first and other steps split into their parts (a sentence; empty without);
    ``native``: the steps are one native call (``riccati`` with a compiled stage function)."""
    f, o = s.get("first_parts"), s.get("others_parts")
    if not f or not o:
        return ""
    parts = ("the interior point, the rest of the native call and Python" if native
             else "the solve, the assembly and the rest (linearisation and Python)")
    return (f" Split into {parts}: first steps "
            f"{f['solve_us']:.0f} / {f['assemble_us']:.0f} / {f['python_us']:.0f} us, the others "
            f"{o['solve_us']:.0f} / {o['assemble_us']:.1f} / {o['python_us']:.1f} us.")


def _paced_split(q: dict) -> str:
    """``(interior point .., rest of the native call .., Python ..), p99 .. us, max .. us`` of a
    :func:`solvers_bench.floor.paced_steps` result."""
    pp = q["parts"]
    return (f"(interior point {pp['solve_us']:.0f}, rest of the native call {pp['assemble_us']:.0f}, Python "
            f"{pp['python_us']:.0f}), p99 {q['p99_us']:.0f} us, max {q['max_us']:.0f} us")


def idle_markdown(idle: dict, gap_ms: float | None = None) -> str:
    """The page's line of :func:`solvers_bench.floor.idle_steps`' result ``idle``; ``gap_ms``: how long the
    interleaved replay's other controllers ran between two blocks (``block_gap_ms``), when known."""
    ok = [(ms, t, p) for ms, t, p in zip(idle["idle_ms"], idle["median_us"], idle["parts"]) if t is not None]
    if not ok:
        return ""
    base = ok[0][1]
    lengths = " / ".join(f"{ms:g}" for ms, _, _ in ok)
    steps = " / ".join(f"{t:.1f}" for _, t, _ in ok)
    times = " / ".join(f"{t / base:.1f}" for _, t, _ in ok)
    python = " / ".join(f"{p['python_us']:.0f}" for _, _, p in ok)
    line = (f"`riccati+jit` over the same states, each step after its thread spun for {lengths} ms (a loop "
            f"reading the clock, which touches none of the controller's memory): step median {steps} us "
            f"({times} x; Python part {python} us). On a core whose caches are the thread's own, spinning "
            f"evicts nothing and every length gives the first.")
    if ok[-1][1] > 1.2 * base:
        line += (f" Here the step grows with the idle time, to {ok[-1][1] / base:.1f} x after {ok[-1][0]:g} ms: "
                 f"other work sharing the core's caches (other processes, another virtual machine, or the host) "
                 f"evicts the controller's code and data while the thread spins.")
    else:
        line += f" Here it stays within 20 % of it: nothing evicts the controller's caches in {ok[-1][0]:g} ms."
    if gap_ms is not None:
        line += (f" The interleaved replay's first steps come after {gap_ms:.0f} ms of the other controllers' "
                 f"steps.")
    return line


def speed_markdown(res: dict) -> str:
    """The speed result as Markdown tables (what the README's *Speed* section shows)."""
    b = res["backends"]
    lines = ["| backend | step median | step p99 | solve median | linearise + assemble | failures |",
             "|---|---|---|---|---|---|"]
    for n, v in sorted(b.items(), key=lambda kv: kv[1]["step_time_median_us"]):
        la = v.get("linearize_median_us", float("nan")) + v.get("assemble_median_us", float("nan"))
        lines.append(f"| `{n}` | {v['step_time_median_us']:.0f} | {v['step_time_p99_us']:.0f} | "
                     f"{v['solve_time_median_us']:.0f} | {la:.0f} | {v['failures']} |")
    lines.append(f"| NMPC reference (IPOPT, exact Hessian, tol 1e-8) | {res['nmpc_step_time_median_us']:.0f} | | | | "
                 f"{res.get('nmpc_failures', 0)} |")
    lines += ["", f"Best backend `{res['best_backend']}`: speed ratio vs NMPC **{res['speed_ratio_vs_nmpc']:.1f}**, "
              f"overhead ratio (step / solve) {res['overhead_ratio']:.2f}.", ""]
    if res.get("block_starts") and res["block_starts"]["first_median_us"] is not None:
        s = res["block_starts"]
        text = (f"Its first step in each block of {res.get('interleave_block')} (after the other controllers): "
                f"median {s['first_median_us']:.0f} us, against {s['others_median_us']:.0f} us for the other "
                f"steps, whose p99 / median is {s['others_p99_over_median']:.2f}; first steps make "
                f"{100 * s['first_share_of_slowest']:.0f} % of the 1 % slowest steps."
                f"{_split(s, res['best_backend'] in ('riccati', 'riccati' + JIT_SUFFIX))}")
        w = res.get("block_starts_code_warmed")
        if w and w["first_median_us"] is not None:
            text += (f" With the code warmed before each block by an identical controller's step (untimed), "
                     f"`riccati+jit`'s first steps take {w['first_median_us']:.0f} us against "
                     f"{w['others_median_us']:.0f} us ({w['first_median_us'] / w['others_median_us']:.2f} x): "
                     f"the rest of a cold first step is reloading the controller's own data.{_split(w, True)}")
        ws = res.get("working_set")
        if ws:
            text += (f" Its native call reads and writes {ws['arrays']} arrays, {ws['bytes'] / 1024:.0f} KiB on "
                     f"{ws['pages']} pages of 4 KiB: what such a step reloads.")
        lines[-1:] = [text, ""]
    Ns = [str(N) for N in HORIZONS]
    lines += ["| backend | " + " | ".join(f"N = {N}" for N in Ns) + " |", "|---" * (len(Ns) + 1) + "|"]
    cell = lambda t: "-" if t is None else f"{t / 1000:.2f}"
    for n, v in res.get("horizon_scaling_all", {}).items():
        lines.append(f"| `{n}` | " + " | ".join(cell(v.get(N)) for N in Ns) + " |")
    for n, v in res.get("condensed", {}).items():
        lines.append(f"| `{n}` (condensed) | " + " | ".join(cell(v.get(N)) if N in v else "" for N in Ns) + " |")
    lines += ["", f"Sparse backends with evaluation `{res.get('horizon_scaling_evaluation', 'auto')}`. "
              f"Scaling slope (N = 25..400, `{res.get('horizon_scaling_backend')}`"
              f"{', its horizons replayed side by side' if res.get('scaling_slope_replay') else ''}): "
              f"{res.get('scaling_slope', float('nan')):.2f}; sparse overtakes condensed at N = "
              f"{res.get('sparse_overtakes_condensed_at_N')}"
              + (f"; peak RSS at N = 400: {res['peak_rss_mb_N400']:.0f} MB." if "peak_rss_mb_N400" in res else ".")]
    for n, v in res.get("condensed_stopped", {}).items():
        lines += [f"Stopped (`-` above): `{n}` (condensed) at N = {N}: {why}." for N, why in v.items()]
    if res.get("flop_floor"):
        lines += ["", "`riccati`'s interior point against the flop floor (`solvers_bench/floor.py`: the flops of one "
                      "iteration, counted from the C code's operations for the stage sizes, over one core's peak "
                      "rate; the interior point alone, timed in one ctypes call):", "",
                  "| N | stage nx, nu | rows (dense / bounds) | flops per iteration | iterations | solve (us) | "
                  "us per iteration | GFLOP/s | of peak | floor of the solve (us) |", "|---" * 10 + "|"]
        for N, f in res["flop_floor"].items():
            peak = f["peak"]
            lines.append(f"| {N} | {f['nx']}, {f['nu']} | {f['rows_dense']} / {f['rows_bound']} | "
                         f"{f['iteration_flops']} | {f['iterations_median']:.0f} | {f['solve_median_us']:.1f} | "
                         f"{f['us_per_iteration']:.2f} | {f['gflops_achieved']:.2f} | "
                         f"{100 * f.get('fraction_of_peak', float('nan')):.1f} % | {f.get('solve_floor_us', float('nan')):.2f} |")
        lines += ["", f"Peak: {peak['mhz']:.0f} MHz x {peak['flops_per_cycle']} flops per cycle ({peak['simd']}) = "
                      f"{peak['gflops']:.1f} GFLOP/s per core." if peak.get("gflops") else ""]
    if res.get("jitter_floor"):
        j = res["jitter_floor"]
        lines += ["", f"The machine's jitter on this work: one recorded QP solved {res.get('states', '')} times by "
                      f"`riccati`'s interior point alone, the same data every time: median {j['median_us']:.1f} us, "
                      f"p99 {j['p99_us']:.1f} us, p99 / median **{j['p99_over_median']:.2f}**."]
    if res.get("jitter_solo"):
        j = res["jitter_solo"]
        lines += ["", f"`riccati+jit` alone over the same states (no other controller between its steps, as in a "
                      f"control loop): step median {j['median_us']:.1f} us, p99 {j['p99_us']:.1f} us, p99 / median "
                      f"**{j['p99_over_median']:.2f}**; interior-point iterations median "
                      f"{j['iterations_median']:.0f}, p99 {j['iterations_p99']:.0f}; time per iteration p99 / "
                      f"median {j['per_iteration_p99_over_median']:.2f}. Slowest steps (step, us, iterations"
                      + (", fastest us of that step over the passes" if len(j["slowest"][0]) > 3 else "")
                      + (", preempted" if len(j["slowest"][0]) > 4 else "") + "): "
                      + ", ".join("(" + ", ".join([str(s[0]), f"{s[1]:.0f}", f"{s[2]:.0f}"] + [f"{v:.0f}" for v in s[3:]])
                                  + ")" for s in j["slowest"]) + "."]
        if j.get("preempted_steps") is not None:
            lines += ["", f"The kernel preempted the controller's thread during {j['preempted_steps']} of the pass's "
                          f"steps (involuntary context switches), {j['preempted_of_slowest']} of the "
                          f"{len(j['slowest'])} slowest; over the steps it did not preempt, p99 / median is "
                          f"**{j['p99_over_median_unpreempted']:.2f}**. {j.get('faulted_steps', 0)} steps faulted a "
                          f"page in. A slow step with neither was held up below the kernel's view (an interrupt, "
                          f"or the host of a virtual machine)."]
        q = j.get("interrupts")
        if q:
            kinds = ", ".join(f"{k}: {n}" for k, n in sorted(q["kinds_of_slowest"].items(), key=lambda kv: -kv[1]))
            lines += ["", f"One pass more with the thread held on one CPU and that CPU's interrupt counts read around "
                          f"every step: the guest kernel took an interrupt during {q['interrupted_steps']} of "
                          f"{q['steps']} steps and during {q['interrupted_of_slowest']} of the {q['slowest']} "
                          f"slowest" + (f" ({kinds})" if kinds else "") + f"; that pass's p99 / median (its steps "
                          f"start after the reads, colder than above) "
                          f"{q['p99_over_median']:.2f}, over the steps without an interrupt "
                          + (f"**{q['p99_over_median_uninterrupted']:.2f}**" if q["p99_over_median_uninterrupted"]
                             is not None else "-")
                          + ". The other slow steps were held up where the guest does not see it: the host."]
        if "own_p99_over_median" in j:
            same = "the same" if j.get("same_work") else "**not** the same"
            lines += ["", f"The same pass repeated {j['passes'] - 1} more times from a reset ({same} iterations at "
                          f"every step): p99 / median of each step's fastest time **{j['own_p99_over_median']:.2f}**, "
                          f"what the steps' own work varies by; the rest of the first pass's ratio is the machine."]
    if res.get("machine_stalls"):
        m = res["machine_stalls"]
        over = m["per_s_over_us"]
        lines += ["", f"The machine's own stalls: a thread reading the clock in a tight loop for {m['seconds']:.1f} s "
                      f"found {m['stalls_per_s']:.0f} gaps per second longer than {m['threshold_us']:g} us "
                      f"({over['20']:.0f} per second longer than 20 us, {over['100']:.0f} longer than 100 us), "
                      f"{100 * m['stalled_fraction']:.1f} % of the time. A task of exactly {m['task_us']:.1f} us of "
                      f"work, started at random times of that span, would take twice as long or more "
                      f"{100 * m['task_doubled_fraction']:.2f} % of the time and show p99 / median "
                      f"**{m['task_p99_over_median']:.2f}** from those stalls alone: a lower bound for any code "
                      f"whose steps do that much work" + (", so p99 / median <= 2 is out of reach of every "
                      f"implementation here." if m["task_doubled_fraction"] > 0.01 else ".")]
    if res.get("paced_steps"):
        q = res["paced_steps"]
        solo = res.get("jitter_solo") or {}
        times = (f", {q['median_us'] / solo['median_us']:.1f} x the median of the same steps back to back"
                 if solo.get("median_us") else "")
        lines += ["", f"`riccati+jit` over the same states at the sample time, the thread sleeping until each tick "
                      f"as a control loop's does (one step every {1e3 * q['period_s']:.1f} ms): step median "
                      f"{q['median_us']:.1f} us{times} {_paced_split(q)}, p99 / median "
                      f"**{q['p99_over_median']:.2f}**. While the thread sleeps, the caches serve other work, so "
                      f"every step reloads the controller's code and data."]
    if res.get("paced_steps_warmed"):
        w, q = res["paced_steps_warmed"], res.get("paced_steps") or {}
        against = (f", against {q['median_us']:.1f} us without ({q['median_us'] / w['median_us']:.1f} x)"
                   if q.get("median_us") else "")
        lines += ["", f"The same loop calling `ctrl.warm()` {w['warm_lead_ms']:g} ms before each tick (the call "
                      f"itself: median {w['warm_median_us']:.0f} us, off the path from the measurement to the "
                      f"input): step at the tick median {w['median_us']:.1f} us{against} {_paced_split(w)}."]
    if res.get("idle_steps"):
        lines += ["", idle_markdown(res["idle_steps"], res.get("block_gap_ms"))]
    if res.get("cold_steps"):
        c, w = res["cold_steps"]["cold"], res["cold_steps"]["warm"]
        lines += ["", f"The same steps with every cache level evicted (a 64 MB write) before every second one: "
                      f"cold steps {c['step_us']:.0f} us (interior point {c['solve_us']:.0f}, rest of the native "
                      f"call {c['assemble_us']:.0f}, Python {c['python_us']:.0f}) against warm steps "
                      f"{w['step_us']:.0f} us ({w['solve_us']:.0f}, {w['assemble_us']:.0f}, {w['python_us']:.0f})."]
        f = res["cold_steps"].get("call_floor")
        if f:
            least = f["cold_us"] + c["solve_us"] + c["assemble_us"]
            med = res["backends"][res["best_backend"]]["step_time_median_us"]
            lines += ["", f"The least a step driven from Python costs, cold: a Python function making one ctypes call "
                          f"to a C function that does nothing and returning a copy of a 2-vector takes "
                          f"{f['cold_us']:.0f} us cold ({f['warm_us']:.1f} us warm). With the native call's cold "
                          f"time, a step that starts with every cache level cold takes at least {least:.0f} us, "
                          f"{least / med:.1f} x the replay's median step ({med:.0f} us): where more than 1 % of a "
                          f"replay's steps start that cold, its p99 / median cannot be 2 or less."]
            s = res.get("block_starts") or {}
            if s.get("first_median_us") is not None:
                lines[-1] += (f" The first steps of the interleaved replay's blocks, after the other controllers, "
                              f"take {s['first_median_us']:.0f} us (median), {s['first_median_us'] / med:.1f} x.")
    if res.get("reference_steps"):
        r = res["reference_steps"]
        lines += ["", f"The same controller with references that move at every step (the forms in turn): "
                      f"{r['x_ref held']:.1f} us with a state reference held over the horizon, "
                      f"{r['x_ref per stage']:.1f} us with one per stage, {r['x_ref and u_ref']:.1f} us with an "
                      f"input reference per stage as well, against {r['none']:.1f} us without."]
    if res.get("warm_start"):
        from .floor import warm_start_markdown
        lines += ["", warm_start_markdown(res["warm_start"], f"case 2, N = 7, {res.get('states', '')} replayed states")]
    if "targets" in res:
        lines += ["", "| target | this run | bound | met |", "|---|---|---|---|"]
        for t in res["targets"].values():
            v = "-" if t["value"] is None else f"{t['value']:.3g}"
            met = "not measured" if t["met"] is None else ("yes" if t["met"] else "**no**")
            lines.append(f"| {t['description']} | {v} | {t['target']} | {met} |")
    return "\n".join(lines) + "\n"


def main(args) -> int:
    res = run_speed(backends=args.backends, steps=args.steps, rss=not args.no_rss, progress=not args.no_progress,
                    block=args.block)
    path = write_result(res, args.json)
    write_text(path.with_suffix(".md"), speed_markdown(res))
    print(f"best backend {res['best_backend']}: step median "
          f"{res['backends'][res['best_backend']]['step_time_median_us']:.0f} us, NMPC "
          f"{res['nmpc_step_time_median_us']:.0f} us, speed ratio {res['speed_ratio_vs_nmpc']:.1f}, "
          f"overhead ratio {res['overhead_ratio']:.2f}, scaling slope {res.get('scaling_slope', float('nan')):.2f}")
    for n, v in sorted(res["backends"].items(), key=lambda kv: kv[1]["step_time_median_us"]):
        print(f"  {n:<20} step {v['step_time_median_us']:8.0f} us (p99 {v['step_time_p99_us']:8.0f})  "
              f"solve {v['solve_time_median_us']:8.0f} us  failures {v['failures']}")
    print(f"  horizon scaling ({res['horizon_scaling_backend']}): " +
          ", ".join(f"N={k}: {v:.0f} us" for k, v in res["horizon_scaling"].items()))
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
