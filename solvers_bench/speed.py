"""``python -m solvers_bench speed``: step and solve times of every backend on the same states.

All numbers come from one run on this machine, measured side by side:

* each backend replays the same recorded case-2 states (N = 7) in the same order; the first
  ``warmup`` steps are excluded (solver set-up);
* the NMPC reference (IPOPT) replays the same states;
* the horizon scaling replays the first ``scaling_steps`` states with N in {7, 25, 100, 400} for every
  persistent sparse backend (a larger N is not run when the previous median step, extrapolated as N^1.5,
  would exceed 50 ms: ``null`` in the JSON); ``scaling_slope`` is the least-squares slope of log(median step time) vs log(N)
  over N = 25..400 for the backend fastest at N = 400;
* peak RSS of a 10 s case-2 simulation at N = 400, in a child process.

JSON keys: ``backends: {name: {step_time_median_us, step_time_p99_us, solve_time_median_us, failures}}``,
``nmpc_step_time_median_us``, ``best_backend``, ``speed_ratio_vs_nmpc`` (NMPC median / best backend
median), ``overhead_ratio`` (best backend step median / its solve median), ``horizon_scaling: {N: median_us}``
(best backend), ``horizon_scaling_all``, ``scaling_slope``, ``peak_rss_mb_N400``, ``machine``, ``versions``.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from ltvmpc import available_backends
from ltvmpc.simulation import uam_controller, uam_nmpc

from .replay import record, replay
from .system import machine_info, versions

PERSISTENT = ("osqp", "piqp", "proxsuite", "clarabel")
HORIZONS = (7, 25, 100, 400)


def _stats(total, solve, warmup):
    t, s = 1e6 * total[warmup:], 1e6 * solve[warmup:]
    return {"step_time_median_us": float(np.median(t)), "step_time_p99_us": float(np.percentile(t, 99)),
            "solve_time_median_us": float(np.median(s))}


def peak_rss_mb(horizon: int = 400, solver: str = "piqp", duration: float = 10.0) -> float:
    """Peak resident memory (MB) of a fresh process running a case-2 simulation at ``horizon``."""
    code = ("import resource; from ltvmpc.simulation import run_uam, uam_controller, uam_scenario; "
            f"run_uam(uam_controller(2, solver={solver!r}, horizon={horizon}), uam_scenario(2, duration={duration})); "
            "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return int(out.stdout.strip().splitlines()[-1]) / 1024.0


def run_speed(backends=None, steps: int = 500, warmup: int = 5, scaling_steps: int = 60,
              horizons=HORIZONS, rss: bool = True, progress: bool = True, budget_us: float = 50_000.0) -> dict:
    """Run the speed benchmark and return the JSON-ready dict (see the module docstring)."""
    from tqdm import tqdm
    names = list(backends) if backends else [b for b in available_backends()
                                             if b in PERSISTENT or b.startswith("qpsolvers:")]
    trace = record(case=2, solver="piqp")
    jobs = names + ["nmpc"] + [f"{b}@N={N}" for b in PERSISTENT if b in names for N in horizons]
    bar = tqdm(total=len(jobs), desc="speed", unit="run", disable=not progress)
    out = {"backends": {}, "states": int(min(steps, trace.y.shape[0])), "warmup": warmup,
           "case": 2, "horizon": 7, "ts": trace.ts}
    for name in names:
        bar.set_postfix_str(name)
        total, solve, fails = replay(uam_controller(2, solver=name), trace, steps)
        out["backends"][name] = {**_stats(total, solve, warmup), "failures": fails}
        bar.update()
    bar.set_postfix_str("nmpc")
    total, solve, fails = replay(uam_nmpc(2), trace, steps)
    out["nmpc_step_time_median_us"] = float(np.median(1e6 * total[warmup:]))
    out["nmpc_failures"] = fails
    bar.update()
    ok = {n: v for n, v in out["backends"].items() if v["failures"] == 0}
    best = min(ok or out["backends"], key=lambda n: out["backends"][n]["step_time_median_us"])
    b = out["backends"][best]
    out["best_backend"] = best
    out["speed_ratio_vs_nmpc"] = out["nmpc_step_time_median_us"] / b["step_time_median_us"]
    out["overhead_ratio"] = b["step_time_median_us"] / b["solve_time_median_us"]
    scaling = {}
    for name in [p for p in PERSISTENT if p in names]:
        scaling[name] = {}
        for N in horizons:
            bar.set_postfix_str(f"{name} N={N}")
            prev = [(int(k), v) for k, v in scaling[name].items()]
            predicted = None if not prev or prev[-1][1] is None else prev[-1][1] * (N / prev[-1][0]) ** 1.5
            if prev and (prev[-1][1] is None or predicted > budget_us):
                scaling[name][str(N)] = None  # predicted over the per-step budget: not run
            else:
                total, _, fails = replay(uam_controller(2, solver=name, horizon=N), trace, scaling_steps)
                scaling[name][str(N)] = float(np.median(1e6 * total[warmup:]))
            bar.update()
    bar.close()
    complete = {n: v for n, v in scaling.items() if all(t is not None for t in v.values())}
    sparse_best = min(complete, key=lambda n: complete[n][str(horizons[-1])]) if complete else None
    out["horizon_scaling_backend"] = sparse_best
    out["horizon_scaling"] = scaling.get(sparse_best, {})
    out["horizon_scaling_all"] = scaling
    big = [N for N in horizons if N >= 25]
    if sparse_best and len(big) >= 2:
        x = np.log(big)
        y = np.log([scaling[sparse_best][str(N)] for N in big])
        out["scaling_slope"] = float(np.polyfit(x, y, 1)[0])
    if rss:
        out["peak_rss_mb_N400"] = peak_rss_mb(400)
    out["machine"] = machine_info()
    out["versions"] = versions()
    return out


def main(args) -> int:
    res = run_speed(backends=args.backends, steps=args.steps, rss=not args.no_rss, progress=not args.no_progress)
    path = Path(args.json)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(res, indent=2) + "\n")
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
    if "peak_rss_mb_N400" in res:
        print(f"  peak RSS, 10 s case-2 run at N = 400: {res['peak_rss_mb_N400']:.0f} MB")
    print(f"  wrote {path}")
    return 0
