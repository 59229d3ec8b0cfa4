"""The flop floor of the ``riccati`` interior point: how far its solves are from what the machine allows.

A lower bound on the time of one solve is its floating-point work divided by the core's peak rate. The work
of one interior-point iteration (:func:`iteration_flops`) is counted from the operations of
``ltvmpc/solvers/riccati_ipm.c`` for the stage sizes: the Riccati factorisation (per stage: the reduced
Hessian's row terms, ``F = Lp' [A B]`` and ``F' Dp F``, the LDL' factor of the input block, the gain ``K``,
the Schur complement and its LDL' factor, ``P = Lp Dp Lp'``) and two Newton directions (predictor and
corrector: a backward and a forward sweep each). A multiply-add counts as two flops. The peak
(:func:`peak_gflops`) is one core's clock times its double-precision flops per cycle with all SIMD lanes
and two FMA units busy (32 with AVX-512, 16 with AVX2 and FMA, 8 with AVX, 4 with SSE2): no code runs
faster, so ``floor = iterations x flops / peak`` is a bound no implementation can beat. Blocks of 10-20
numbers keep most SIMD lanes idle, so real kernels on these sizes reach a fraction of it (BLASFEO, HPIPM's
kernels, reach tens of percent).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np


def factorization_flops(nx: int, nu: int, dense_rows: np.ndarray, bound_rows: np.ndarray) -> int:
    """Flops of one backward Riccati factorisation over ``N + 1`` stages (``dense_rows[k]``, ``bound_rows[k]``
    rows of each kind on stage ``k``; ``nu`` the stage's inputs, slack included)."""
    nz = nx + nu
    per_stage = (nz * nx * (nx - 1)        # F = Lp1' [A B] (Lp1 unit lower triangular)
                 + 3 * nx * nz * (nz + 1) // 2  # Mw += F' Dp1 F (one triangle, a product and a multiply-add per term)
                 + nu ** 3 // 3 + nu ** 2  # LDL' of the input block
                 + nx * nu ** 2            # Y = Lu^{-1} Mux (unit forward substitution) and Ys = Y Du^{-1}
                 + nx * nu * (nu - 1)      # K = -Lu^{-T} Ys' (unit back substitution)
                 + nx * (nx + 1) * nu      # Schur complement Mxx - Y' Ys
                 + 2 * (nx ** 3 // 3))     # its LDL' factor, and P = Lp Dp Lp'
    n_stages = len(dense_rows)
    rows = int(np.sum(dense_rows)) * (nz * nz + 2 * nz) + 3 * int(np.sum(bound_rows))
    return int(n_stages * per_stage + rows)


def direction_flops(nx: int, nu: int, dense_rows: np.ndarray, bound_rows: np.ndarray) -> int:
    """Flops of one Newton direction (backward and forward sweep) over the stages."""
    nz = nx + nu
    per_stage = (2 * nx * nx + 2 * nx * nz + 2 * nu * nu + 2 * nu * nx  # backward: P1 b, [A B]' ., kf, p
                 + 2 * nu * nx + 2 * nx * nz + 2 * nx * nx)               # forward: K dx, dynamics, dpi
    rows = int(np.sum(dense_rows)) * 4 * nz + 4 * int(np.sum(bound_rows))
    return int(len(dense_rows) * per_stage + rows)


def iteration_flops(nx: int, nu: int, dense_rows: np.ndarray, bound_rows: np.ndarray) -> int:
    """One interior-point iteration: the factorisation and two directions."""
    return factorization_flops(nx, nu, dense_rows, bound_rows) + 2 * direction_flops(nx, nu, dense_rows, bound_rows)


def _cpu_flags() -> tuple[float | None, set]:
    mhz, flags = None, set()
    try:
        for line in open("/proc/cpuinfo"):
            if mhz is None and line.startswith("cpu MHz"):
                mhz = float(line.split(":", 1)[1])
            elif not flags and line.startswith("flags"):
                flags = set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return mhz, flags


def peak_gflops() -> dict:
    """One core's peak double-precision rate: ``{mhz, simd, flops_per_cycle, gflops}`` (``gflops`` None when
    the clock is not known)."""
    mhz, flags = _cpu_flags()
    if "avx512f" in flags:
        simd, per_cycle = "avx512f", 32
    elif "avx2" in flags and "fma" in flags:
        simd, per_cycle = "avx2+fma", 16
    elif "avx" in flags:
        simd, per_cycle = "avx", 8
    else:
        simd, per_cycle = "sse2", 4
    return {"mhz": mhz, "simd": simd, "flops_per_cycle": per_cycle,
            "gflops": None if mhz is None else mhz * 1e-3 * per_cycle}


def _stage_rows(sm: object) -> tuple[np.ndarray, np.ndarray]:
    """``(dense_rows, bound_rows)`` per stage of the stage problem in a :class:`~ltvmpc.solvers.riccati.StageMap`'s
    buffers (after the solver substituted the dynamics into them: a row with one nonzero is a bound, as the
    solver classifies them)."""
    m = np.asarray(sm.m)  # type: ignore[attr-defined]
    bound = (np.asarray(sm._D) != 0.0).sum(axis=1) <= 1  # type: ignore[attr-defined]
    off = np.concatenate([[0], np.cumsum(m)])
    dense = np.array([int((~bound[off[k]:off[k + 1]]).sum()) for k in range(m.size)])
    return dense, m - dense


def _timed_solve(backend: Any, sm: Any, qp: Any) -> tuple[float, int]:
    """Gather ``qp`` into the stage map's buffers and time the interior point alone (one ctypes call from the
    default start, z = 0): ``(seconds, status)``."""
    from ltvmpc.solvers.riccati import _opt_values
    if not sm._fill_c(qp):
        sm.stage_problem(qp)
    sm._opt[:] = _opt_values(backend.options, sm.M)
    sm._Z.fill(0.0)
    t0 = time.perf_counter()
    st = sm._lib(sm.N, sm.nx, sm.nu, sm.nu, *sm._ptrs)
    return time.perf_counter() - t0, int(st)


def repeat_jitter(ctrl: Any, x: np.ndarray, forecast: np.ndarray | None = None, repeats: int = 500) -> dict:
    """The machine's own jitter on this work: the QP of ``ctrl`` (riccati) at state ``x`` solved ``repeats``
    times by the interior point alone (gathered afresh each time, untimed), the same data every time, so that
    every difference between the solves comes from the machine (interrupts, other processes, caches, clock).
    ``{median_us, p99_us, p99_over_median}``."""
    qp = ctrl.next_qp(x, forecast)  # type: ignore[attr-defined]
    backend = ctrl.backend  # type: ignore[attr-defined]
    sm = backend.stage_map(qp)
    t = 1e6 * np.array([_timed_solve(backend, sm, qp)[0] for _ in range(repeats)])
    med, p99 = float(np.median(t)), float(np.percentile(t, 99))
    return {"median_us": med, "p99_us": p99, "p99_over_median": p99 / med}


def step_parts(total_us: np.ndarray, solve_us: np.ndarray, assemble_us: np.ndarray) -> dict:
    """Medians of the parts of steps whose times (us, equal shapes) are ``total_us``, and of it
    :attr:`~ltvmpc.Plan.times`' ``solve`` and ``assemble``: ``{solve_us, assemble_us, python_us}`` (for a
    native step the interior point, the rest of the native call, and the step's remainder, its Python part)."""
    t, s, a = (np.asarray(v, float) for v in (total_us, solve_us, assemble_us))
    return {"solve_us": float(np.median(s)), "assemble_us": float(np.median(a)),
            "python_us": float(np.median(t - s - a))}


def _alternately_cold(n: int, sweep_mb: int):
    """Yield ``(i, cold)`` for ``i = 0..n-1``, ``cold`` on every second ``i``, after writing a ``sweep_mb`` MB
    array (every cache level evicted) just before each cold one."""
    big = np.ones(max(1, int(sweep_mb)) * (1 << 20) // 8)
    for i in range(int(n)):
        cold = i % 2 == 1
        if cold:
            big += 1.0
        yield i, cold


def cold_steps(ctrl: Any, states: np.ndarray, forecasts: np.ndarray | None = None, warmup: int = 5,
               sweep_mb: int = 64) -> dict:
    """What a step costs with cold caches: ``ctrl`` steps through ``states (n, nx)``, and before every second
    step writes a ``sweep_mb`` MB array (every cache level evicted, as when a loop does other work between its
    steps). Returns ``{cold, warm}``, each ``{step_us, solve_us, assemble_us, python_us}`` (medians: the whole
    step, :attr:`~ltvmpc.Plan.times`' ``solve`` and ``assemble`` (for a native step: the interior point and the
    rest of the native call), and the step's remainder, its Python part), the first ``warmup`` steps left
    out; and ``call_floor``, :func:`cold_call_floor`: the least a step driven from Python costs, cold and
    warm."""
    ctrl.reset()
    rows = []
    for i, cold in _alternately_cold(len(states), sweep_mb):
        x = states[i]
        d = None if forecasts is None else forecasts[i]
        t0 = time.perf_counter()
        plan = ctrl.step(x, d)
        t = time.perf_counter() - t0
        if i >= warmup:
            rows.append((cold, t, plan.times.get("solve", 0.0), plan.times.get("assemble", 0.0)))
    a = np.array(rows, float)
    out = {}
    for key, flag in (("cold", 1.0), ("warm", 0.0)):
        s = 1e6 * a[a[:, 0] == flag][:, 1:]
        out[key] = {"step_us": float(np.median(s[:, 0])), **step_parts(s[:, 0], s[:, 1], s[:, 2])}
    out["call_floor"] = cold_call_floor(sweep_mb=sweep_mb)
    return out


def cold_call_floor(calls: int = 200, sweep_mb: int = 64) -> dict:
    """The least any controller step driven from Python costs with cold caches: a Python function that makes
    one ctypes call to a C function doing nothing (``PyGILState_Check``) and returns a copy of a 2-vector,
    timed ``calls`` times with every cache level evicted before every second call (as :func:`cold_steps`).
    Returns ``{cold_us, warm_us}`` (medians): the interpreter's own code and data, reloaded, cost ``cold_us``
    before a step does any work of its own."""
    import ctypes
    noop = ctypes.pythonapi.PyGILState_Check
    u = np.zeros(2)

    def least_step(v: np.ndarray) -> np.ndarray:
        noop()
        return v.copy()

    times: dict[bool, list[float]] = {True: [], False: []}
    for _, cold in _alternately_cold(calls, sweep_mb):
        t0 = time.perf_counter()
        least_step(u)
        times[cold].append(time.perf_counter() - t0)
    return {"cold_us": float(1e6 * np.median(times[True])), "warm_us": float(1e6 * np.median(times[False]))}


class CodeWarmed:
    """A controller (``ctrl``) for the interleaved replay whose first step in each block of ``block`` steps is
    preceded, untimed, by a step of ``twin`` (an identical controller) from the same state: the code both run
    (the interpreter's paths, the extension, the solver library, the stage function) is then warm, while
    ``ctrl``'s own data (its objects, buffers and workspace) are as cold as the other controllers left them.
    Its first steps against its other steps split a cold step into what reloading the code costs and what
    reloading its own data costs."""

    def __init__(self, ctrl: Any, twin: Any, block: int) -> None:
        self.ctrl, self.twin, self.block, self._k = ctrl, twin, int(block), 0

    @property
    def horizon(self) -> int:
        return int(self.ctrl.horizon)

    def reset(self) -> None:
        self._k = 0
        self.ctrl.reset()
        self.twin.reset()

    def step(self, x: np.ndarray, d: np.ndarray | None = None, **references: Any) -> Any:
        if self._k % self.block == 0:
            self.twin.step(x, d, **references)
        self._k += 1
        return self.ctrl.step(x, d, **references)  # (its plan's times are its own step's)


def floor_of(ctrl: object, states: np.ndarray, forecasts: np.ndarray | None = None) -> dict:
    """The flop floor of ``ctrl`` (an :class:`~ltvmpc.LTVMPC` with solver ``riccati``) on the QPs of a closed
    loop through ``states (n, nx)`` with disturbance forecasts ``forecasts (n, N, nd)``: each step's QP (:meth:`~ltvmpc.LTVMPC.next_qp`) is gathered into the
    solver's stage buffers and the interior point alone is timed (one ctypes call, default start), then the
    controller steps. Returns ``{nx, nu, N, rows_dense, rows_bound, factorization_flops, iteration_flops,
    iterations_median, solve_median_us, us_per_iteration, gflops_achieved, peak, fraction_of_peak,
    solve_floor_us}``."""
    backend = ctrl.backend  # type: ignore[attr-defined]
    times, iters = [], []
    dense = bounds = None
    for i, x in enumerate(states):
        d = None if forecasts is None else forecasts[i]
        qp = ctrl.next_qp(x, d)  # type: ignore[attr-defined]
        sm = backend.stage_map(qp)
        t, st = _timed_solve(backend, sm, qp)
        times.append(t)
        if st == 0:
            iters.append(float(sm._info[0]))
        if dense is None:
            dense, bounds = _stage_rows(sm)
        ctrl.step(x, d)  # type: ignore[attr-defined]  # (the next QP is linearised along this plan)
    nx, nu = int(sm.nx), int(sm.nu)
    f_it = iteration_flops(nx, nu, dense, bounds)
    it_med = float(np.median(iters))
    t_med = float(np.median(times))
    per_it = t_med / max(it_med, 1.0)
    peak = peak_gflops()
    achieved = f_it / per_it * 1e-9
    out = {"nx": nx, "nu": nu, "N": int(len(dense) - 1), "rows_dense": int(dense.sum()),
           "rows_bound": int(bounds.sum()), "factorization_flops": factorization_flops(nx, nu, dense, bounds),
           "iteration_flops": f_it, "iterations_median": it_med, "solve_median_us": 1e6 * t_med,
           "us_per_iteration": 1e6 * per_it, "gflops_achieved": achieved, "peak": peak}
    if peak["gflops"]:
        out["fraction_of_peak"] = achieved / peak["gflops"]
        out["solve_floor_us"] = it_med * f_it / (peak["gflops"] * 1e3)
    return out


#: the starting points the warm-start study tries from the shifted previous solution: ``(mu0, t_min)``
#: (``t = max(d - D z, t_min)``, ``lam = mu0 / t``); the cold start is riccati's default (z = 0, 100, 0.1)
WARM_STARTS = tuple((mu0, t_min) for mu0 in (10.0, 1.0, 0.1, 0.01) for t_min in (0.1, 0.01, 0.001))


def warm_start_study(ctrl: Any, states: np.ndarray, forecasts: np.ndarray | None = None,
                     starts: tuple = WARM_STARTS) -> dict:
    """Iterations of riccati's interior point from a cold start against warm starts along a closed loop of
    ``ctrl`` (riccati) through ``states (n, nx)`` (forecasts ``(n, N, nd)``): at every state the same QP is
    solved cold (``z = 0``, the default start) and from the previous cold solution shifted one stage with each
    ``(mu0, t_min)`` of ``starts``. Returns ``{label: {mean_iterations, max_iterations, failures}}`` (a failure:
    not converged from that start), label ``"cold"`` or ``"warm mu0=.. t_min=.."``."""
    from ltvmpc.solvers.riccati import _DEFAULTS
    backend = ctrl.backend
    configs = [("cold", False, _DEFAULTS["mu0"], _DEFAULTS["t_min"])]
    configs += [(f"warm mu0={m:g} t_min={t:g}", True, m, t) for m, t in starts]
    its: dict[str, list[float]] = {c[0]: [] for c in configs}
    prev = None
    for i, x in enumerate(states):
        d = None if forecasts is None else forecasts[i]
        qp = ctrl.next_qp(x, d)
        sm = backend.stage_map(qp)
        cold = None
        for label, warm, mu0, t_min in configs:
            z0 = np.vstack([prev[1:], prev[-1:]]) if warm and prev is not None else None
            Z, st, info = sm.solve(qp, {**dict(backend.options), "mu0": mu0, "t_min": t_min}, z0=z0)
            its[label].append(float(info[0]) if st == 0 else np.nan)
            if not warm:
                cold = Z.copy()
        prev = cold
        ctrl.step(x, d)
    out = {}
    for label, v in its.items():
        a = np.array(v)
        ok = a[np.isfinite(a)]
        out[label] = {"mean_iterations": float(ok.mean()) if ok.size else None,
                      "max_iterations": float(ok.max()) if ok.size else None, "failures": int((~np.isfinite(a)).sum())}
    return out


def warm_start_markdown(study: dict, what: str) -> str:
    """A warm-start study as a Markdown table."""
    lines = [f"Warm starts of `riccati`'s interior point, {what} (`solvers_bench/floor.py`, "
             "`warm_start_study`: the same QPs, cold against the shifted previous solution):", "",
             "| start | mean iterations | max iterations | not converged |", "|---|---|---|---|"]
    for label, r in study.items():
        mean = "-" if r["mean_iterations"] is None else f"{r['mean_iterations']:.2f}"
        mx = "-" if r["max_iterations"] is None else f"{r['max_iterations']:.0f}"
        lines.append(f"| {label} | {mean} | {mx} | {r['failures']} |")
    return "\n".join(lines) + "\n"


def slowest(t: np.ndarray) -> np.ndarray:
    """Indices of the 1 % largest entries of ``t`` (at least one), largest first."""
    return np.argsort(-np.asarray(t))[:max(1, len(t) // 100)]


def cpu_interrupts(text: str, cpu: int) -> dict[str, tuple[int, str]]:
    """The interrupt counts of CPU ``cpu`` (0-based) in ``text``, the contents of Linux's ``/proc/interrupts``:
    ``{source: (count, description)}``, the source the first column without its colon (``"LOC"``, ``"36"``)
    and the description what follows the counts (``"Local timer interrupts"``, a device's chip and name).
    Lines without a column for that CPU (``ERR``, ``MIS``) are left out."""
    out: dict[str, tuple[int, str]] = {}
    for line in text.splitlines()[1:]:
        f = line.split()
        if len(f) > cpu + 1 and f[0].endswith(":") and f[cpu + 1].isdigit():
            k = 1
            while k < len(f) and f[k].isdigit():
                k += 1
            out[f[0][:-1]] = (int(f[cpu + 1]), " ".join(f[k:]))
    return out


def interrupted_pass(ctrl: Any, states: np.ndarray, forecasts: np.ndarray | None = None,
                     warmup: int = 5) -> dict | None:
    """One pass of ``ctrl`` through ``states (n, nx)`` (from a reset) with the thread held on one CPU and that
    CPU's interrupt counts read before and after every step, outside the timed interval (reading
    ``/proc/interrupts`` costs more than a step): whether the guest kernel took an interrupt during each step.
    Returns ``{steps, interrupted_steps, slowest, interrupted_of_slowest, kinds_of_slowest: {description:
    steps}, p99_over_median, p99_over_median_uninterrupted}`` (the 1 % slowest steps of this pass, the first
    ``warmup`` steps left out), or None where the counts or the CPU affinity are not available (not Linux).
    A slow step without an interrupt was held up where the guest does not see it: on a virtual machine, the
    host. (The reads between the steps leave each step's caches colder than in :func:`solo_jitter`'s passes:
    this pass's ratios are its own, not theirs.)"""
    import os
    try:
        fd = os.open("/proc/interrupts", os.O_RDONLY)
    except OSError:
        return None
    if not hasattr(os, "sched_setaffinity"):
        os.close(fd)
        return None

    def read() -> str:
        os.lseek(fd, 0, os.SEEK_SET)
        chunks = []
        while chunk := os.read(fd, 1 << 16):
            chunks.append(chunk)
        return b"".join(chunks).decode(errors="replace")

    allowed = os.sched_getaffinity(0)
    cpu = min(allowed)
    t, kinds = [], []
    try:
        os.sched_setaffinity(0, {cpu})
        ctrl.reset()
        for i, x in enumerate(states):
            d = None if forecasts is None else forecasts[i]
            c0 = cpu_interrupts(read(), cpu)
            t0 = time.perf_counter()
            ctrl.step(x, d)
            t.append(time.perf_counter() - t0)
            c1 = cpu_interrupts(read(), cpu)
            kinds.append([c1[k][1] or k for k in c1 if k in c0 and c1[k][0] != c0[k][0]])
    finally:
        os.sched_setaffinity(0, allowed)
        os.close(fd)
    ts, kinds = 1e6 * np.array(t[warmup:]), kinds[warmup:]
    hit = np.array([bool(k) for k in kinds], bool)
    slow = slowest(ts)
    of_slowest: dict[str, int] = {}
    for i in slow:
        for k in kinds[i]:
            of_slowest[k] = of_slowest.get(k, 0) + 1
    calm = ts[~hit]
    return {"steps": int(ts.size), "interrupted_steps": int(hit.sum()), "slowest": int(slow.size),
            "interrupted_of_slowest": int(hit[slow].sum()), "kinds_of_slowest": of_slowest,
            "p99_over_median": float(np.percentile(ts, 99) / np.median(ts)),
            "p99_over_median_uninterrupted": float(np.percentile(calm, 99) / np.median(calm)) if calm.size else None}


def solo_jitter(ctrl: Any, states: np.ndarray, forecasts: np.ndarray | None = None, warmup: int = 5,
                repeats: int = 3) -> dict:
    """Where the slow steps come from: ``ctrl`` steps through ``states (n, nx)`` alone (no other controller
    between its steps, as in a control loop), and each step's time is set against its solver iterations
    (:attr:`~ltvmpc.Plan.solver_iterations`).

    The first pass is the measurement. It is then repeated ``repeats - 1`` times from a reset, with the same
    work at every step (the same states, warm starts and iterations): a step that is slow in every pass is slow
    by its own work, one that is fast in another pass was slowed by the machine (an interrupt, another
    process). Each step of the first pass also records whether the kernel preempted the thread during it (its
    involuntary context switches) and whether it faulted a page in (``getrusage(RUSAGE_THREAD)``, read outside
    the timed interval; Linux). A slow step with neither was held up below the kernel's view: an interrupt, or
    on a virtual machine the host.
    Returns ``{median_us, p99_us, p99_over_median, iterations_median, iterations_p99,
    per_iteration_p99_over_median, slowest, own_p99_over_median, passes, same_work, preempted_steps,
    preempted_of_slowest, faulted_steps, p99_over_median_unpreempted}`` of the first pass (``slowest``: its
    1 % slowest steps as ``[step, us, iterations, fastest us of that step over the passes, preempted (0/1)]``;
    ``own_p99_over_median``: p99 / median of each step's fastest time over the passes; ``same_work``: every pass
    took the same iterations at every step; ``preempted_steps``: steps during which another thread ran on the
    core; ``faulted_steps``: steps with a page fault (the thread's minor faults);
    ``p99_over_median_unpreempted``: the ratio over the steps not preempted; the last four None where the
    kernel does not count per thread), the first ``warmup`` steps left out, and ``interrupts``: one pass more,
    the interrupts the guest kernel took during each step (:func:`interrupted_pass`; None where it cannot
    tell)."""
    try:
        import resource
        who = getattr(resource, "RUSAGE_THREAD", None)
    except ImportError:  # (not on Windows)
        who = None

    def usage() -> tuple[int, int]:  # (involuntary context switches, minor page faults) of this thread
        if who is None:
            return 0, 0
        r = resource.getrusage(who)
        return r.ru_nivcsw, r.ru_minflt

    passes: list[np.ndarray] = []
    its: list = []
    pre: list = []
    flt: list = []
    same = True  # every pass took the same iterations at every step (the premise of the comparison)
    for rep in range(max(1, int(repeats))):
        ctrl.reset()
        t, it_ = [], []
        for i, x in enumerate(states):
            d = None if forecasts is None else forecasts[i]
            c0 = usage()
            t0 = time.perf_counter()
            plan = ctrl.step(x, d)
            t.append(time.perf_counter() - t0)
            if rep == 0:
                c1 = usage()
                pre.append(c1[0] > c0[0])
                flt.append(c1[1] > c0[1])
            it_.append(plan.solver_iterations if plan.solver_iterations is not None else np.nan)
        passes.append(1e6 * np.array(t[warmup:]))
        if rep == 0:
            its = it_
        same = same and np.array_equal(np.array(it_, float), np.array(its, float), equal_nan=True)
    ts, it = passes[0], np.array(its[warmup:], float)
    own = np.min(passes, axis=0)
    med, p99 = float(np.median(ts)), float(np.percentile(ts, 99))
    per_it = ts / it
    slow = slowest(ts)
    pre_ = np.array(pre[warmup:], bool)
    calm = ts[~pre_]
    return {"median_us": med, "p99_us": p99, "p99_over_median": p99 / med,
            "iterations_median": float(np.nanmedian(it)), "iterations_p99": float(np.nanpercentile(it, 99)),
            "per_iteration_p99_over_median": float(np.nanpercentile(per_it, 99) / np.nanmedian(per_it)),
            "slowest": [[int(i + warmup), float(ts[i]), float(it[i]), float(own[i]), int(pre_[i])] for i in slow],
            "own_p99_over_median": float(np.percentile(own, 99) / np.median(own)), "passes": len(passes),
            "same_work": bool(same),
            "preempted_steps": int(pre_.sum()) if who is not None else None,
            "preempted_of_slowest": int(pre_[slow].sum()) if who is not None else None,
            "faulted_steps": int(np.sum(flt[warmup:])) if who is not None else None,
            "p99_over_median_unpreempted": (float(np.percentile(calm, 99) / np.median(calm))
                                            if who is not None and calm.size else None),
            "interrupts": interrupted_pass(ctrl, states, forecasts, warmup)}


def clock_gaps(seconds: float = 2.0, threshold_us: float = 3.0) -> tuple[np.ndarray, np.ndarray, int, int]:
    """The machine's stalls as one thread sees them: the thread reads the clock (``time.perf_counter_ns``) in a
    tight loop for ``seconds``, and every gap between two consecutive reads longer than ``threshold_us`` is
    time it did not run (an interrupt, another process, or on a virtual machine the host; a loop iteration
    takes well under a microsecond). Returns ``(starts (n,), lengths (n,), t0, t1)``: the gaps' start times
    and lengths and the span of the loop, all in nanoseconds of that clock."""
    pc = time.perf_counter_ns
    limit = int(threshold_us * 1e3)
    starts: list[int] = []
    lengths: list[int] = []
    t0 = prev = pc()
    end = t0 + int(seconds * 1e9)
    while prev < end:
        now = pc()
        if now - prev > limit:
            starts.append(prev)
            lengths.append(now - prev)
        prev = now
    return np.array(starts, np.int64), np.array(lengths, np.int64), t0, prev


def task_floor(starts: np.ndarray, lengths: np.ndarray, t0: int, t1: int, task_us: float,
               samples: int = 100_000, seed: int = 0, begin: np.ndarray | None = None) -> np.ndarray:
    """Wall-clock lengths (us) of a task of exactly ``task_us`` of work started at ``samples`` uniformly drawn
    times of the span ``[t0, t1)`` of :func:`clock_gaps` (``starts``, ``lengths``: its gaps, ns; or started at
    the times ``begin`` (ns) when given): the task takes ``task_us`` plus every gap that begins while it runs,
    the gaps lengthening the time it runs. A gap under way when the task starts is not counted, so these
    lengths are a lower bound: no computation of that much work, whatever its code, could have run faster on
    the machine in that span. ``(samples,)`` or the shape of ``begin``."""
    s_ns = np.asarray(starts, np.int64)
    g_ns = np.asarray(lengths, np.int64)
    w = float(task_us) * 1e3
    if begin is None:
        rng = np.random.default_rng(seed)
        begin = rng.uniform(t0, max(t0 + 1.0, t1 - w), int(samples))  # (tasks that end within the span)
    begin = np.asarray(begin, float)
    extra = np.zeros(begin.size)
    nxt = np.searchsorted(s_ns, begin)  # the first gap that begins after the task does
    live = nxt < s_ns.size
    while live.any():
        k = nxt[live]
        hit = s_ns[k] < begin[live] + w + extra[live]
        idx = np.flatnonzero(live)[hit]
        extra[idx] += g_ns[nxt[idx]]
        nxt[idx] += 1
        live[:] = False
        live[idx] = nxt[idx] < s_ns.size
    return (w + extra) / 1e3


def machine_stalls(task_us: float, seconds: float = 2.0, threshold_us: float = 3.0) -> dict:
    """How often the machine stops a running thread, and what that alone does to a task of ``task_us``:
    :func:`clock_gaps` for ``seconds``, then :func:`task_floor`. Returns ``{seconds, threshold_us,
    stalls_per_s, stalled_fraction, per_s_over_us: {us: gaps per second longer than that}, task_us,
    task_p99_over_median, task_doubled_fraction}``: the p99 / median of the task's wall-clock lengths (a
    lower bound on the p99 / median step time of any code whose every step does ``task_us`` of work, here and
    now) and the fraction of its runs that took at least twice ``task_us``. Above 1 %, no such computation
    can have p99 / median <= 2."""
    starts, lengths, t0, t1 = clock_gaps(seconds, threshold_us)
    span = max(t1 - t0, 1) / 1e9
    g_us = lengths / 1e3
    t = task_floor(starts, lengths, t0, t1, task_us)
    return {"seconds": span, "threshold_us": float(threshold_us), "stalls_per_s": float(g_us.size / span),
            "stalled_fraction": float(g_us.sum() * 1e-6 / span),
            "per_s_over_us": {str(u): float(np.sum(g_us > u) / span) for u in (10, 20, 50, 100, 1000)},
            "task_us": float(task_us), "task_p99_over_median": float(np.percentile(t, 99) / np.median(t)),
            "task_doubled_fraction": float(np.mean(t >= 2.0 * task_us))}


def _sleep_until(when: float) -> None:
    """Sleep until ``time.perf_counter()`` reaches ``when`` (s), however often the sleep wakes early."""
    while (left := when - time.perf_counter()) > 0:
        time.sleep(left)


def paced_steps(ctrl: Any, states: np.ndarray, forecasts: np.ndarray | None = None, ts: float = 0.02,
                warmup: int = 5, warm_lead: float | None = None) -> dict:
    """``ctrl`` stepping through ``states (n, nx)`` (from a reset) as a control loop with sample time ``ts``
    (seconds) does: each step starts at the next tick of a ``ts`` clock, the thread sleeping in between. On a
    shared or virtual machine the caches are not the controller's while it sleeps, so every step starts cold,
    and its time here is what the loop's budget has to cover. Returns ``{median_us, p99_us, max_us,
    p99_over_median, parts: {solve_us, assemble_us, python_us}, period_s}`` (``parts``: medians of the
    interior point, the rest of the native call and the remainder of the step as in :func:`cold_steps`;
    ``period_s``: the mean time between the starts of consecutive steps), the first ``warmup`` steps left
    out. With ``warm_lead`` (seconds), the loop wakes that long before each tick, calls ``ctrl.warm()``
    (:meth:`ltvmpc.LTVMPC.warm`) and sleeps again until the tick; the result then also holds ``warm_lead_ms``
    and ``warm_median_us``, the median time of those calls."""
    if warm_lead is not None and not 0.0 <= warm_lead < ts:
        from ltvmpc.exceptions import ConfigurationError
        raise ConfigurationError(f"paced_steps: warm_lead must be at least 0 and below the sample time {ts:g} s, "
                                 f"got {warm_lead!r}")
    ctrl.reset()
    t, s, a, starts, warms = [], [], [], [], []
    tick = time.perf_counter()
    for i, x in enumerate(states):
        tick += ts
        if warm_lead is not None:
            _sleep_until(tick - warm_lead)
            w0 = time.perf_counter()
            ctrl.warm()
            warms.append(time.perf_counter() - w0)
        _sleep_until(tick)
        starts.append(time.perf_counter())
        plan = ctrl.step(x, None if forecasts is None else forecasts[i])
        t.append(plan.times["total"])
        s.append(plan.times.get("solve", 0.0))
        a.append(plan.times.get("assemble", 0.0))
    tt, ss, aa = (1e6 * np.array(v[warmup:]) for v in (t, s, a))
    med, p99 = float(np.median(tt)), float(np.percentile(tt, 99))
    out = {"median_us": med, "p99_us": p99, "max_us": float(tt.max()), "p99_over_median": p99 / med,
           "parts": step_parts(tt, ss, aa), "period_s": float(np.mean(np.diff(starts))) if len(starts) > 1 else ts}
    if warm_lead is not None:
        out["warm_lead_ms"] = 1e3 * float(warm_lead)
        out["warm_median_us"] = float(np.median(1e6 * np.array(warms[warmup:])))
    return out


#: the lengths (ms) the thread spins for before a step in :func:`idle_steps`, 0 being back to back
IDLE_MS = (0.0, 1.0, 5.0, 20.0, 100.0)


def _spin(seconds: float) -> float:
    """Read the clock in a tight loop for ``seconds``; return the time it took (s). The loop touches a few
    cache lines of its own and none of a controller's, so on a core that nothing else uses it evicts
    nothing a step needs."""
    t0 = time.perf_counter()
    end = t0 + seconds
    while time.perf_counter() < end:
        pass
    return time.perf_counter() - t0


def idle_steps(ctrl: Any, states: np.ndarray, forecasts: np.ndarray | None = None,
               idle_ms: tuple[float, ...] = IDLE_MS, warmup: int = 5) -> dict:
    """``ctrl`` stepping through ``states (n, nx)`` (from a reset), each step after its thread spun for the
    next of ``idle_ms`` (milliseconds, in turn; 0: straight after the previous step) without touching the
    controller's memory (:func:`_spin`). Where the caches are the thread's own, every length gives the
    back-to-back step. Where another virtual machine or the host shares the core's caches, their work evicts
    the controller's code and data while the thread spins, and the step grows with the idle time whatever
    the controller. Returns ``{idle_ms: [...], steps: [...], spun_ms: [...], median_us: [...], parts: [...]}``,
    one entry per length: the steps timed after it, the median time actually spun (ms), the median step (us)
    and its parts (:func:`step_parts`; None where no step was timed), the first ``warmup`` steps left out."""
    lengths = [float(v) for v in idle_ms]
    if not lengths or any(not np.isfinite(v) or v < 0.0 for v in lengths):
        from ltvmpc.exceptions import ConfigurationError
        raise ConfigurationError(f"idle_steps: idle_ms must be non-negative finite lengths (ms), got {idle_ms!r}")
    ctrl.reset()
    rows: list[list[tuple[float, float, float, float]]] = [[] for _ in lengths]
    for i, x in enumerate(states):
        j = i % len(lengths)
        spun = _spin(1e-3 * lengths[j]) if lengths[j] > 0.0 else 0.0
        plan = ctrl.step(x, None if forecasts is None else forecasts[i])
        if i >= warmup:
            rows[j].append((1e3 * spun, 1e6 * plan.times["total"], 1e6 * plan.times.get("solve", 0.0),
                            1e6 * plan.times.get("assemble", 0.0)))
    out: dict = {"idle_ms": lengths, "steps": [], "spun_ms": [], "median_us": [], "parts": []}
    for r in rows:
        a = np.array(r, float).reshape(-1, 4)
        out["steps"].append(len(a))
        out["spun_ms"].append(float(np.median(a[:, 0])) if len(a) else None)
        out["median_us"].append(float(np.median(a[:, 1])) if len(a) else None)
        out["parts"].append(step_parts(a[:, 1], a[:, 2], a[:, 3]) if len(a) else None)
    return out
