"""The paper's experiments (Figs. 5-10) with ltvmpc: sweeps of N, Ts and theta0 for case 1 and case 2.

Each sweep writes ``<out>/case<C>_<sweep>.png`` (theta, theta_dot, the four margins and the inputs of every
run overlaid, like the paper's figures) and ``<out>/case<C>_<sweep>.csv`` (one summary row per run).

    python examples/paper_experiments.py --case 1 --out paper-out     # about 15 s per case
    python examples/paper_experiments.py --case 2 --solver osqp
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np

from ltvmpc.cli import HelpFormatter
from ltvmpc.uam import run_uam, uam_controller, uam_scenario

SWEEPS = {
    1: {"N": [5, 6, 7, 8], "ts": [0.01, 0.02, 0.03, 0.04], "theta0": [25.0, 15.0, -15.0, -25.0]},
    2: {"N": [5, 6, 7, 8], "ts": [0.02, 0.03, 0.04, 0.05], "theta0": [25.0, 15.0, -15.0, -25.0]},
}


def run_sweep(case: int, sweep: str, solver: str = "clarabel", seed: int = 0, duration: float = 10.0,
              bar=None):
    """Runs of one sweep (each ``duration`` s): list of ``(label, SimulationResult)``; ``bar`` (tqdm) is
    advanced once per run."""
    out = []
    for v in SWEEPS[case][sweep]:
        N = v if sweep == "N" else 7
        ts = v if sweep == "ts" else 0.02
        th = v if sweep == "theta0" else 25.0
        res = run_uam(uam_controller(case, solver=solver, horizon=N, ts=ts),
                      uam_scenario(case, theta0_deg=th, ts=ts, seed=seed, duration=duration))
        out.append((f"{sweep} = {v:g}", res))
        if bar is not None:
            bar.update(1)
    return out


def plot_sweep(runs, path: Path, title: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axs = plt.subplots(3, 3, figsize=(14, 10), sharex=True)
    ax = axs.ravel()
    for label, r in runs:
        ax[0].plot(r.t_states, np.rad2deg(r.x[:, 0]), label=label)
        ax[1].plot(r.t_states, np.rad2deg(r.x[:, 1]), label=label)
        for i in range(4):
            ax[2 + i].plot(r.t, r.margins[:, i], label=label)
        for i in range(3):
            ax[6 + i].plot(r.t, r.u[:, i], label=label)
    names = ["(a) θ (deg)", "(b) θ̇ (deg/s)", "(c1) g1 = F_n (N, > 0)", "(c2) g2 = |F_t| - tan γs F_n (N, ≤ 0)",
             "(c3) g3, wheel 2 (N m, ≤ 0)", "(c4) g4, wheel 3 (N m, ≤ 0)", "(d) F_T (N)", "(e) τ2 (N m)", "(f) τ3 (N m)"]
    for a, n in zip(ax, names):
        a.set_title(n, fontsize=10, loc="left")
        a.grid(True, alpha=0.3)
    ax[0].legend(fontsize=8)
    for a in axs[-1]:
        a.set_xlabel("t (s)")
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=HelpFormatter)
    ap.add_argument("--case", type=int, choices=(1, 2), default=1)
    ap.add_argument("--solver", default="clarabel")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("paper-out"), help="output directory")
    ap.add_argument("--duration", type=float, default=10.0, help="simulated time per run (s)")
    ap.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    a = ap.parse_args(argv)
    from tqdm import tqdm
    bar = tqdm(total=sum(len(v) for v in SWEEPS[a.case].values()), desc=f"case {a.case} sweeps", unit="run",
               disable=a.no_progress, leave=False)
    for sweep in ("N", "ts", "theta0"):
        runs = run_sweep(a.case, sweep, a.solver, a.seed, a.duration, bar)
        stem = a.out / f"case{a.case}_{sweep}"
        plot_sweep(runs, stem.with_suffix(".png"), f"Case {a.case}, {sweep} sweep, LTV-MPC ({a.solver})")
        with stem.with_suffix(".csv").open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["run", "final_tilt_deg", "settling_time_s", "max_margin_violation", "solver_failures",
                        "step_time_median_ms", "compute_s_per_run"])
            for label, r in runs:
                s = r.summary()
                w.writerow([label, f"{s['final_tilt_deg']:.6g}", s["settling_time_s"], f"{s['max_margin_violation']:.6g}",
                            s["solver_failures"], f"{s['step_time_ms']['median']:.4f}", f"{r.times['total'].sum():.3f}"])
        print(f"wrote {stem}.png and {stem}.csv:")
        for label, r in runs:
            s = r.summary()
            settle = "never" if s["settling_time_s"] is None else f"{s['settling_time_s']:.2f} s"
            print(f"  {label:<14} final tilt {s['final_tilt_deg']:.4f} deg, settling {settle}, "
                  f"margins {s['max_margin_violation']:.4f}, failures {s['solver_failures']}, "
                  f"compute {r.times['total'].sum():.2f} s / run")
    bar.close()


if __name__ == "__main__":
    main()
