"""Print the README's closed-loop table: every required solver on the paper's cases 1 and 2.

Run:  python examples/solver_table.py            (about 30 s; timings depend on the machine)
"""

from __future__ import annotations

import platform

from ltvmpc.uam import run_uam, uam_controller, uam_scenario

SOLVERS = ("clarabel", "osqp", "piqp", "proxsuite")


def main() -> None:
    print("| case | solver | final tilt (deg) | settling (s) | max margin violation | failures | "
          "step median / p99 (ms) |")
    print("|---|---|---|---|---|---|---|")
    for case in (1, 2):
        for s in SOLVERS:
            r = run_uam(uam_controller(case, solver=s), uam_scenario(case)).summary()
            print(f"| {case} | {s} | {r['final_tilt_deg']:.4f} | {r['settling_time_s']:.2f} | "
                  f"{r['max_margin_violation']:.4f} | {r['solver_failures']} | "
                  f"{r['step_time_ms']['median']:.2f} / {r['step_time_ms']['p99']:.2f} |")
    print(f"\n(N = 7, Ts = 0.02 s, theta0 = 25 deg, 10 s, seed 0, wind preview; {platform.processor() or platform.machine()})")


if __name__ == "__main__":
    main()
