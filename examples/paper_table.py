"""Print the README table "paper (fmincon) vs ltvmpc LTV vs ltvmpc NMPC reference" for cases 1 and 2.

    python examples/paper_table.py [--solvers clarabel osqp qpsolvers:daqp+condensed daqp+condensed riccati]   # ~2-3 min

``<solver>+condensed`` runs that solver on the condensed formulation. Solvers that are not installed are
skipped with a note.

Every ltvmpc number comes from :func:`ltvmpc.uam.compare.compare` on the paper's default setting (N = 7,
Ts = 0.02 s, theta0 = 25 deg, 10 s, seed 0, wind preview). The paper's numbers are quoted from its text
(section 4; compute time 118-436 s per 10 s run over N = 5..8 with MATLAB fmincon).
"""

from __future__ import annotations

import argparse

from ltvmpc.cli import HelpFormatter
from ltvmpc import ConfigurationError, available_backends, get_backend
from ltvmpc.uam.compare import compare

PAPER = {1: ("≈ 1e-5", "7-8", "feasible", "-", "118-436", "200-900"),
         2: ("≈ 0.29", "≈ 8", "feasible", "-", "118-436", "200-900")}


def _settle(loop: dict) -> str:
    """Settling time (s) of a loop summary, ``never`` if it did not settle."""
    return "never" if loop["settling_time_s"] is None else f"{loop['settling_time_s']:.2f}"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=HelpFormatter)
    ap.add_argument("--solvers", nargs="+", default=["clarabel", "osqp", "qpsolvers:daqp+condensed", "daqp+condensed",
                                                     "riccati"],
                    help="LTV solvers, each optionally +condensed")
    ap.add_argument("--duration", type=float, default=10.0, help="simulated time per run (s)")
    a = ap.parse_args(argv)
    installed = set(available_backends())
    runs = []
    for name in a.solvers:
        solver, _, form = name.partition("+")
        if solver not in installed:
            print(f"(skipped {solver}: not installed)")
            continue
        try:  # e.g. riccati without a C compiler
            get_backend(solver)
        except ConfigurationError as exc:
            print(f"(skipped {solver}: {exc})")
            continue
        runs.append((solver, form or "sparse"))
    print("| case | controller | final tilt (deg) | settling (s) | max margin violation | failures | "
          "compute per 10 s run (s) | step median (ms) | vs NMPC: max \\|dtheta\\| (deg), cost ratio, speed ratio |")
    print("|---|---|---|---|---|---|---|---|---|")
    for case in (1, 2):
        print(f"| {case} | paper: NMPC, MATLAB fmincon | " + " | ".join(PAPER[case]) + " | |")
        nmpc_row = None
        for solver, form in runs:
            s, _, _ = compare(case=case, solver=solver, formulation=form, duration=a.duration)
            r = s["ltv"]
            label = f"`{solver}`" + (", condensed" if form == "condensed" else "")
            print(f"| {case} | ltvmpc LTV-MPC ({label}) | {r['final_tilt_deg']:.4f} | {_settle(r)} | "
                  f"{r['max_margin_violation']:.4f} | {r['solver_failures']} | {s['ltv_run_compute_s']:.2f} | "
                  f"{s['ltv_step_time_ms']['median']:.3f} | {s['max_abs_dtheta_deg']:.1e}, {s['cost_ratio']:.5f}, "
                  f"{s['speed_ratio']:.1f} |")
            n = s["nmpc"]
            nmpc_row = (f"| {case} | ltvmpc NMPC reference (IPOPT) | {n['final_tilt_deg']:.4f} | {_settle(n)} | "
                        f"{n['max_margin_violation']:.4f} | {n['solver_failures']} | {s['nmpc_run_compute_s']:.2f} | "
                        f"{s['nmpc_step_time_ms']['median']:.3f} | |")
        print(nmpc_row)


if __name__ == "__main__":
    main()
