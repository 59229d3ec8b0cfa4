"""A study of the host machine, not product code: how the machine a controller runs on stalls, interrupts and
evicts it.

This script is not part of ltvmpc or of the installed ``solvers_bench`` (``tools/`` is outside the packages
that ``pyproject.toml`` ships). It keeps the probes that once sat in ``solvers_bench/floor.py`` and in the speed
benchmark, for whoever wants to know what their machine does to a fast control step before budgeting a loop
on it. Its figures describe the machine, not the controller; nothing in ltvmpc reads them. Run it from a
checkout with ltvmpc installed::

    python tools/host_probe.py --json bench-out/host.json          # about a minute
    python tools/host_probe.py --only stalls --task-us 20           # the machine's stalls alone, a few seconds

What it measures, on the paper's case 2 (``riccati``, ``evaluation="jit"``, N = 7; a C compiler is needed for
everything but ``stalls``), each probe a function below:

* ``stalls`` (:func:`machine_stalls`): a thread reads the clock in a tight loop; every gap between two reads
  is time it did not run (an interrupt, another process, on a virtual machine the host). A task of fixed
  work is lengthened by every gap that begins while it runs, which gives the p99 / median that no code of that
  much work can beat on this machine, here and now. Above 1 % of such tasks doubled, no step of that work has
  p99 <= 2 x median.
* ``jitter`` (:func:`repeat_jitter`): one recorded QP solved again and again by the interior point alone; every
  difference between those solves comes from the machine.
* ``solo`` (:func:`solo_jitter`): the controller stepping alone, its slow steps against its iterations, the
  pass repeated from a reset with the same work (a step fast in another pass was slowed by the machine), the
  kernel's preemptions and page faults per step (``getrusage``), and one pass more with the thread held on
  one CPU and that CPU's interrupt counts read around every step (:func:`interrupted_pass`, Linux). A slow
  step with neither was held up below the kernel's view: an interrupt or, on a virtual machine, its host.
* ``idle`` (:func:`idle_steps`): each step after the thread spun 0 to 100 ms without touching the controller's
  memory. On a core whose caches are the thread's own every length gives the back-to-back step; whatever the
  step grows by is what other work sharing the core's caches evicted meanwhile.
* ``cold`` (:func:`cold_steps`): the steps with every cache level evicted (a 64 MB write) before every second
  one, split into the interior point, the rest of the native call and Python; and the least any step driven
  from Python costs cold (:func:`cold_call_floor`: one ctypes call to a C function that does nothing).
* ``code-warmed`` (:func:`code_warmed_replay`): the interleaved replay of ``solvers_bench speed`` with the
  fastest path run once more, its code warmed before each block by an identical controller's untimed step
  (:class:`CodeWarmed`): what is left of a cold first step is reloading the controller's own data.

The JSON holds one entry per probe; the Markdown printed at the end says in words what each found.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from solvers_bench.floor import slowest, step_parts, timed_solve

#: the probes, in the order they run (``--only`` picks some)
PROBES = ("stalls", "jitter", "solo", "idle", "cold", "code-warmed")


def repeat_jitter(ctrl: Any, x: np.ndarray, forecast: np.ndarray | None = None, repeats: int = 500) -> dict:
    """The machine's own jitter on this work: the QP of ``ctrl`` (riccati) at state ``x`` solved ``repeats``
    times by the interior point alone (gathered afresh each time, untimed), the same data every time, so that
    every difference between the solves comes from the machine (interrupts, other processes, caches, clock).
    ``{median_us, p99_us, p99_over_median}``."""
    qp = ctrl.next_qp(x, forecast)
    backend = ctrl.backend
    sm = backend.stage_map(qp)
    t = 1e6 * np.array([timed_solve(backend, sm, qp)[0] for _ in range(repeats)])
    med, p99 = float(np.median(t)), float(np.percentile(t, 99))
    return {"median_us": med, "p99_us": p99, "p99_over_median": p99 / med}


def _alternately_cold(n: int, sweep_mb: int) -> Iterator[tuple[int, bool]]:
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


def block_gap_ms(timed: dict, name: str, block: int) -> float | None:
    """How long the other controllers of an interleaved replay ran between two blocks of controller ``name``:
    the median over its blocks after the first of the other controllers' step times (``timed``: as
    :func:`~ltvmpc.timing.replay_interleaved` returns them, seconds) in that block, in ms; None with one block."""
    K = len(timed[name][0])
    gaps = [sum(float(np.sum(timed[n][0][s:s + block])) for n in timed if n != name) for s in range(block, K, block)]
    return 1e3 * float(np.median(gaps)) if gaps else None


def code_warmed_replay(trace: Any, steps: int, block: int = 25, warmup: int = 5,
                       others: tuple[str, ...] = ("osqp", "piqp", "clarabel", "daqp")) -> dict:
    """The speed benchmark's interleaved replay, small: ``riccati+jit``, the same with its code warmed before
    each block (:class:`CodeWarmed`) and the backends ``others`` step through ``trace``'s first ``steps``
    states in blocks of ``block``. Returns ``{plain, code_warmed}`` (:func:`solvers_bench.speed.block_starts`
    of each) and ``block_gap_ms`` (:func:`block_gap_ms` of the plain one)."""
    from ltvmpc.uam import uam_controller
    from solvers_bench.replay import replay_interleaved
    from solvers_bench.speed import block_starts
    jit = lambda: uam_controller(2, solver="riccati", evaluation="jit")
    ctrls: dict = {"plain": jit(), "code_warmed": CodeWarmed(jit(), jit(), block)}
    ctrls.update({n: uam_controller(2, solver=n) for n in others})
    parts: dict = {}
    timed = replay_interleaved(ctrls, trace, steps, block=block, breakdown=parts)
    out: dict[str, Any] = {k: block_starts(timed[k][0], block, warmup, timed[k][1], parts[k]["assemble"])
                           for k in ("plain", "code_warmed")}
    out["block_gap_ms"] = block_gap_ms({k: v for k, v in timed.items() if k != "code_warmed"}, "plain", block)
    return out


def run_probe(probes: tuple[str, ...] = PROBES, steps: int = 500, seconds: float = 2.0,
              task_us: float | None = None) -> dict:
    """Run ``probes`` (of :data:`PROBES`) on case 2's recorded states (``steps`` of them) and return the
    JSON-ready result, one key per probe; ``seconds``: how long ``stalls`` watches the clock; ``task_us``: its
    task's work (default: ``solo``'s median step, else 20 us)."""
    from solvers_bench.system import machine_info, versions
    out: dict = {"probes": list(probes), "machine": machine_info(), "versions": versions()}
    if any(p != "stalls" for p in probes):
        from ltvmpc.uam import uam_controller
        from solvers_bench.replay import record
        trace = record(case=2, solver="piqp")
        n = min(steps, trace.y.shape[0])
        ys, ds = trace.y[:n], trace.forecasts(7)[:n]
        fast = uam_controller(2, solver="riccati", evaluation="jit")
        if "jitter" in probes:
            out["jitter"] = repeat_jitter(fast, ys[n // 2], ds[n // 2], n)
        if "solo" in probes:
            out["solo"] = solo_jitter(fast, ys, ds)
        if "idle" in probes:
            out["idle"] = idle_steps(fast, ys[:300], ds[:300])
        if "cold" in probes:
            out["cold"] = cold_steps(fast, ys, ds)
        if "code-warmed" in probes:
            out["code_warmed"] = code_warmed_replay(trace, n)
    if "stalls" in probes:
        work = task_us if task_us is not None else out.get("solo", {}).get("median_us", 20.0)
        out["stalls"] = machine_stalls(work, seconds)
    return out


def probe_markdown(res: dict) -> str:
    """The probe result ``res`` (:func:`run_probe`) in words, one paragraph per probe that ran."""
    lines = []
    if "stalls" in res:
        m = res["stalls"]
        over = m["per_s_over_us"]
        lines.append(f"Stalls: a thread reading the clock for {m['seconds']:.1f} s found {m['stalls_per_s']:.0f} gaps "
                     f"per second longer than {m['threshold_us']:g} us ({over['20']:.0f} longer than 20 us, "
                     f"{over['100']:.0f} longer than 100 us), {100 * m['stalled_fraction']:.1f} % of the time. A task "
                     f"of exactly {m['task_us']:.1f} us would take twice as long or more "
                     f"{100 * m['task_doubled_fraction']:.2f} % of the time, p99 / median "
                     f"{m['task_p99_over_median']:.2f} from the stalls alone"
                     + (": p99 / median <= 2 is out of reach of any code here." if m["task_doubled_fraction"] > 0.01
                        else "."))
    if "jitter" in res:
        j = res["jitter"]
        lines.append(f"Jitter: one QP solved again and again by the interior point alone: median {j['median_us']:.1f} "
                     f"us, p99 {j['p99_us']:.1f} us, p99 / median {j['p99_over_median']:.2f}.")
    if "solo" in res:
        j = res["solo"]
        text = (f"Alone: step median {j['median_us']:.1f} us, p99 {j['p99_us']:.1f} us, p99 / median "
                f"{j['p99_over_median']:.2f}; the fastest time of each step over {j['passes']} passes of the same "
                f"work ({'the same' if j['same_work'] else 'NOT the same'} iterations) has p99 / median "
                f"{j['own_p99_over_median']:.2f}, what the steps' own work varies by.")
        if j["preempted_steps"] is not None:
            text += (f" Preempted steps {j['preempted_steps']} ({j['preempted_of_slowest']} of the "
                     f"{len(j['slowest'])} slowest), page faults {j['faulted_steps']}.")
        q = j.get("interrupts")
        if q:
            text += (f" With the thread on one CPU, the guest kernel took an interrupt during {q['interrupted_steps']} "
                     f"of {q['steps']} steps and {q['interrupted_of_slowest']} of the {q['slowest']} slowest.")
        lines.append(text)
    if "idle" in res:
        i = res["idle"]
        ok = [(ms, t) for ms, t in zip(i["idle_ms"], i["median_us"]) if t is not None]
        lines.append(f"Idle: after spinning {' / '.join(f'{ms:g}' for ms, _ in ok)} ms, step median "
                     f"{' / '.join(f'{t:.1f}' for _, t in ok)} us; growth with the idle time is what other work "
                     f"sharing the core's caches evicted.")
    if "cold" in res:
        c, w, f = res["cold"]["cold"], res["cold"]["warm"], res["cold"]["call_floor"]
        lines.append(f"Cold: every cache level evicted before the step: {c['step_us']:.0f} us (interior point "
                     f"{c['solve_us']:.0f}, rest of the native call {c['assemble_us']:.0f}, Python {c['python_us']:.0f}) "
                     f"against {w['step_us']:.0f} us warm; the least step driven from Python costs {f['cold_us']:.0f} us "
                     f"cold ({f['warm_us']:.1f} us warm).")
    if "code_warmed" in res:
        p, q = res["code_warmed"]["plain"], res["code_warmed"]["code_warmed"]
        lines.append(f"Code warmed: the interleaved replay's first steps of a block take {p['first_median_us']:.0f} us "
                     f"(others {p['others_median_us']:.0f} us), {q['first_median_us']:.0f} us with the code warmed "
                     f"by a twin's step: the rest is reloading the controller's own data.")
    return "\n\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    """The command line: run the probes, write the JSON, print the Markdown; 2 on a bad option."""
    p = argparse.ArgumentParser(prog="python tools/host_probe.py",
                                description="A study of the host machine (not product code): its stalls, "
                                            "interrupts and cache evictions as a fast control step sees them.")
    p.add_argument("--json", default=None, help="write the result here (default: print only)")
    p.add_argument("--only", nargs="+", choices=PROBES, default=list(PROBES), help="the probes to run")
    p.add_argument("--steps", type=int, default=500, help="recorded case-2 states per probe (>= 20)")
    p.add_argument("--seconds", type=float, default=2.0, help="how long `stalls` watches the clock (s, > 0)")
    p.add_argument("--task-us", type=float, default=None, help="the work of `stalls`' task (us, > 0; default: "
                                                                "`solo`'s median step, else 20)")
    a = p.parse_args(argv)
    if a.steps < 20 or not a.seconds > 0 or (a.task_us is not None and not a.task_us > 0):
        p.error(f"--steps must be >= 20, --seconds and --task-us > 0: got {a.steps}, {a.seconds}, {a.task_us}")
    res = run_probe(tuple(a.only), a.steps, a.seconds, a.task_us)
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(res, indent=2) + "\n")
    print(probe_markdown(res), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
