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

The module also holds the speed benchmark's measurements of the controller in a loop: a step's parts
(:func:`step_parts`), the fastest path stepping alone (:func:`solo_steps`) and at the sample time with and
without ``ctrl.warm()`` (:func:`paced_steps`), and the warm-start study (:func:`warm_start_study`). Probes of
the host machine itself (its stalls, interrupts and cache evictions) are not here: they are a study of the
machine, in ``tools/host_probe.py`` of the source tree.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from .speed_types import FlopFloor, PacedSteps, Peak, SoloSteps, StepParts, WarmStartRow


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


def _cpu_flags() -> tuple[float | None, set[str]]:
    mhz: float | None = None
    flags: set[str] = set()
    try:
        for line in open("/proc/cpuinfo"):
            if mhz is None and line.startswith("cpu MHz"):
                mhz = float(line.split(":", 1)[1])
            elif not flags and line.startswith("flags"):
                flags = set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return mhz, flags


def peak_gflops() -> Peak:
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
    m = np.asarray(getattr(sm, "m"))
    bound = (np.asarray(getattr(sm, "_D")) != 0.0).sum(axis=1) <= 1
    off = np.concatenate([[0], np.cumsum(m)])
    dense = np.array([int((~bound[off[k]:off[k + 1]]).sum()) for k in range(m.size)])
    return dense, m - dense


def timed_solve(backend: Any, sm: Any, qp: Any) -> tuple[float, int]:
    """Gather ``qp`` into the buffers of ``sm`` (the ``riccati`` backend's
    :class:`~ltvmpc.solvers.riccati.StageMap` for it) and time the interior point alone (one ctypes call from
    the default start, z = 0): ``(seconds, status)``, status 0 when it converged."""
    from ltvmpc.solvers.riccati_lib import opt_values as _opt_values
    if not sm._fill_c(qp):
        sm.stage_problem(qp)
    sm._opt[:] = _opt_values(backend.options, sm.M)
    sm._Z.fill(0.0)
    t0 = time.perf_counter()
    st = sm.lib(sm.N, sm.nx, sm.nu, sm.nu, *sm._ptrs)
    return time.perf_counter() - t0, int(st)


def step_parts(total_us: np.ndarray, solve_us: np.ndarray, assemble_us: np.ndarray) -> StepParts:
    """Medians of the parts of steps whose times (us, equal shapes) are ``total_us``, and of it
    :attr:`~ltvmpc.Plan.times`' ``solve`` and ``assemble``: ``{solve_us, assemble_us, python_us}`` (for a
    native step the interior point, the rest of the native call, and the step's remainder, its Python part)."""
    t, s, a = (np.asarray(v, float) for v in (total_us, solve_us, assemble_us))
    return {"solve_us": float(np.median(s)), "assemble_us": float(np.median(a)),
            "python_us": float(np.median(t - s - a))}


def floor_of(ctrl: Any, states: np.ndarray, forecasts: np.ndarray | None = None) -> FlopFloor:
    """The flop floor of ``ctrl`` (an :class:`~ltvmpc.LTVMPC` with solver ``riccati``) on the QPs of a closed
    loop through ``states (n, nx)`` with disturbance forecasts ``forecasts (n, N, nd)``: each step's QP (:meth:`~ltvmpc.LTVMPC.next_qp`) is gathered into the
    solver's stage buffers and the interior point alone is timed (one ctypes call, default start), then the
    controller steps. Returns ``{nx, nu, N, rows_dense, rows_bound, factorization_flops, iteration_flops,
    iterations_median, solve_median_us, us_per_iteration, gflops_achieved, peak, fraction_of_peak,
    solve_floor_us}`` (:class:`~solvers_bench.speed_types.FlopFloor`)."""
    backend = ctrl.backend
    times: list[float] = []
    iters: list[float] = []
    rows: tuple[np.ndarray, np.ndarray] | None = None
    sm: Any = None
    for i, x in enumerate(states):
        d = None if forecasts is None else forecasts[i]
        qp = ctrl.next_qp(x, d)
        sm = backend.stage_map(qp)
        t, st = timed_solve(backend, sm, qp)
        times.append(t)
        if st == 0:
            iters.append(float(sm.info[0]))
        if rows is None:
            rows = _stage_rows(sm)
        ctrl.step(x, d)  # (the next QP is linearised along this plan)
    if rows is None:
        from ltvmpc.exceptions import ConfigurationError
        raise ConfigurationError("floor_of: no states given (states has 0 rows)")
    dense, bounds = rows
    nx, nu = int(sm.nx), int(sm.nu)
    f_it = iteration_flops(nx, nu, dense, bounds)
    it_med = float(np.median(iters))
    t_med = float(np.median(times))
    per_it = t_med / max(it_med, 1.0)
    peak = peak_gflops()
    achieved = f_it / per_it * 1e-9
    out: FlopFloor = {"nx": nx, "nu": nu, "N": int(len(dense) - 1), "rows_dense": int(dense.sum()),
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
                     starts: tuple[tuple[float, float], ...] = WARM_STARTS) -> dict[str, WarmStartRow]:
    """Iterations of riccati's interior point from a cold start against warm starts along a closed loop of
    ``ctrl`` (riccati) through ``states (n, nx)`` (forecasts ``(n, N, nd)``): at every state the same QP is
    solved cold (``z = 0``, the default start) and from the previous cold solution shifted one stage with each
    ``(mu0, t_min)`` of ``starts``. Returns ``{label: {mean_iterations, max_iterations, failures}}`` (a failure:
    not converged from that start), label ``"cold"`` or ``"warm mu0=.. t_min=.."``."""
    from ltvmpc.solvers.riccati_lib import DEFAULTS as _DEFAULTS
    backend = ctrl.backend
    configs = [("cold", False, _DEFAULTS["mu0"], _DEFAULTS["t_min"])]
    configs += [(f"warm mu0={m:g} t_min={t:g}", True, m, t) for m, t in starts]
    its: dict[str, list[float]] = {c[0]: [] for c in configs}
    prev: np.ndarray | None = None
    for i, x in enumerate(states):
        d = None if forecasts is None else forecasts[i]
        qp = ctrl.next_qp(x, d)
        sm = backend.stage_map(qp)
        cold: np.ndarray | None = None
        for label, warm, mu0, t_min in configs:
            z0 = np.vstack([prev[1:], prev[-1:]]) if warm and prev is not None else None
            Z, st, info = sm.solve(qp, {**dict(backend.options), "mu0": mu0, "t_min": t_min}, z0=z0)
            its[label].append(float(info[0]) if st == 0 else np.nan)
            if not warm:
                cold = Z.copy()
        prev = cold
        ctrl.step(x, d)
    out: dict[str, WarmStartRow] = {}
    for label, v in its.items():
        a = np.array(v)
        ok = a[np.isfinite(a)]
        out[label] = {"mean_iterations": float(ok.mean()) if ok.size else None,
                      "max_iterations": float(ok.max()) if ok.size else None, "failures": int((~np.isfinite(a)).sum())}
    return out


def warm_start_markdown(study: dict[str, WarmStartRow], what: str) -> str:
    """A warm-start study as a Markdown table."""
    lines = [f"Warm starts of `riccati`'s interior point, {what} (`solvers_bench/floor.py`, "
             "`warm_start_study`: the same QPs, cold against the shifted previous solution):", "",
             "| start | mean iterations | max iterations | not converged |", "|---|---|---|---|"]
    for label, r in study.items():
        mean = "-" if r["mean_iterations"] is None else f"{r['mean_iterations']:.2f}"
        mx = "-" if r["max_iterations"] is None else f"{r['max_iterations']:.0f}"
        lines.append(f"| {label} | {mean} | {mx} | {r['failures']} |")
    return "\n".join(lines) + "\n"


def warm_start_summary(study: dict[str, WarmStartRow], what: str) -> str:
    """A warm-start study (:func:`warm_start_study`) in one paragraph: the cold start's mean and largest
    iterations, the warm start with the fewest mean iterations among those that solved every QP, and how many
    starts failed on some QP; ``what``: the QPs (words)."""
    cold = study.get("cold")
    warm = {k: r for k, r in study.items() if k != "cold"}
    fmt = lambda r: (f"{r['mean_iterations']:.2f} mean iterations (max {r['max_iterations']:.0f})"
                     if r["mean_iterations"] is not None and r["max_iterations"] is not None else "no QP solved")
    text = f"Warm starts of `riccati`'s interior point, {what}, the same QPs from each start:"
    if cold:
        text += f" cold {fmt(cold)}" + (f", {cold['failures']} not converged" if cold["failures"] else "")
    clean = {k: r for k, r in warm.items() if r["failures"] == 0 and r["mean_iterations"] is not None}
    if clean:
        k = min(clean, key=lambda k: clean[k]["mean_iterations"] or 0.0)
        text += f"; the best of the {len(warm)} warm starts, `{k.removeprefix('warm ')}`, {fmt(clean[k])}"
    failed = sum(1 for r in warm.values() if r["failures"])
    return text + (f"; {failed} of them did not converge on some QPs." if failed else ".")


def slowest(t: np.ndarray) -> np.ndarray:
    """Indices of the 1 % largest entries of ``t`` (at least one), largest first."""
    return np.argsort(-np.asarray(t))[:max(1, len(t) // 100)]


def solo_steps(ctrl: Any, states: np.ndarray, forecasts: np.ndarray | None = None, warmup: int = 5) -> SoloSteps:
    """``ctrl`` stepping through ``states (n, nx)`` (from a reset) alone, one step straight after another, as
    a loop with nothing else to do runs it: the whole step's median, p99 and p99 / median (us,
    :attr:`~ltvmpc.Plan.times` ``total``), and the solver's iterations (:attr:`~ltvmpc.Plan.solver_iterations`:
    median, p99, and the p99 / median of the time per iteration), the first ``warmup`` steps left out."""
    ctrl.reset()
    t: list[float] = []
    its: list[float] = []
    for i, x in enumerate(states):
        plan = ctrl.step(x, None if forecasts is None else forecasts[i])
        t.append(plan.times["total"])
        its.append(np.nan if plan.solver_iterations is None else float(plan.solver_iterations))
    ts, it = 1e6 * np.array(t[warmup:]), np.array(its[warmup:], float)
    med, p99 = float(np.median(ts)), float(np.percentile(ts, 99))
    per_it = ts / it
    return {"median_us": med, "p99_us": p99, "p99_over_median": p99 / med,
            "iterations_median": float(np.nanmedian(it)), "iterations_p99": float(np.nanpercentile(it, 99)),
            "per_iteration_p99_over_median": float(np.nanpercentile(per_it, 99) / np.nanmedian(per_it))}


def _sleep_until(when: float) -> None:
    """Sleep until ``time.perf_counter()`` reaches ``when`` (s), however often the sleep wakes early."""
    while (left := when - time.perf_counter()) > 0:
        time.sleep(left)


def paced_steps(ctrl: Any, states: np.ndarray, forecasts: np.ndarray | None = None, ts: float = 0.02,
                warmup: int = 5, warm_lead: float | None = None) -> PacedSteps:
    """``ctrl`` stepping through ``states (n, nx)`` (from a reset) as a control loop with sample time ``ts``
    (seconds) does: each step starts at the next tick of a ``ts`` clock, the thread sleeping in between. On a
    shared or virtual machine the caches are not the controller's while it sleeps, so every step starts cold,
    and its time here is what the loop's budget has to cover. Returns ``{median_us, p99_us, max_us,
    p99_over_median, parts: {solve_us, assemble_us, python_us}, period_s}`` (``parts``: medians of the
    interior point, the rest of the native call and the remainder of the step, :func:`step_parts`;
    ``period_s``: the mean time between the starts of consecutive steps), the first ``warmup`` steps left
    out. With ``warm_lead`` (seconds), the loop wakes that long before each tick, calls ``ctrl.warm()``
    (:meth:`ltvmpc.LTVMPC.warm`) and sleeps again until the tick; the result then also holds ``warm_lead_ms``
    and ``warm_median_us``, the median time of those calls."""
    if warm_lead is not None and not 0.0 <= warm_lead < ts:
        from ltvmpc.exceptions import ConfigurationError
        raise ConfigurationError(f"paced_steps: warm_lead must be at least 0 and below the sample time {ts:g} s, "
                                 f"got {warm_lead!r}")
    ctrl.reset()
    t: list[float] = []
    s: list[float] = []
    a: list[float] = []
    starts: list[float] = []
    warms: list[float] = []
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
    out: PacedSteps = {"median_us": med, "p99_us": p99, "max_us": float(tt.max()), "p99_over_median": p99 / med,
           "parts": step_parts(tt, ss, aa), "period_s": float(np.mean(np.diff(starts))) if len(starts) > 1 else ts}
    if warm_lead is not None:
        out["warm_lead_ms"] = 1e3 * float(warm_lead)
        out["warm_median_us"] = float(np.median(1e6 * np.array(warms[warmup:])))
    return out
