"""Print the README table "paper (fmincon) vs ltvmpc LTV vs ltvmpc NMPC reference" for cases 1 and 2.

    python examples/paper_table.py [--solver osqp]      # runs `ltvmpc compare` twice, about 1 minute

Every ltvmpc number comes from :func:`ltvmpc.compare.compare` on the paper's default setting (N = 7,
Ts = 0.02 s, theta0 = 25 deg, 10 s, seed 0, wind preview). The paper's numbers are quoted from its text.
"""

from __future__ import annotations

import argparse

from ltvmpc.compare import compare

PAPER = {1: "≈ 1e-5 deg, 7-8 s, feasible, 118-436 s (N = 5..8)",
         2: "≈ 0.29 deg, ≈ 8 s, feasible, 118-436 s (N = 5..8)"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--solver", default="osqp")
    a = ap.parse_args()
    print("| case | controller | final tilt (deg) | settling (s) | max margin violation | failures | "
          "compute per 10 s run (s) | step median (ms) |")
    print("|---|---|---|---|---|---|---|---|")
    for case in (1, 2):
        s, _, _ = compare(case=case, solver=a.solver)
        print(f"| {case} | paper: NMPC, MATLAB fmincon | {PAPER[case]} | | | | | 200-900 |")
        for key, label, tkey, ckey in (("ltv", f"ltvmpc LTV-MPC ({a.solver})", "ltv_step_time_ms", "ltv_run_compute_s"),
                                       ("nmpc", "ltvmpc NMPC reference (IPOPT)", "nmpc_step_time_ms", "nmpc_run_compute_s")):
            r = s[key]
            print(f"| {case} | {label} | {r['final_tilt_deg']:.4f} | {r['settling_time_s']:.2f} | "
                  f"{r['max_margin_violation']:.4f} | {r['solver_failures']} | {s[ckey]:.2f} | {s[tkey]['median']:.3f} |")
        print(f"| {case} | LTV vs NMPC | max \\|dtheta\\| {s['max_abs_dtheta_deg']:.2e} deg, cost ratio "
              f"{s['cost_ratio']:.6f}, first-input rel. error median {s['first_input_rel_error']['median']:.1e} | | | | "
              f"speed ratio {s['speed_ratio']:.1f} | |")


if __name__ == "__main__":
    main()
