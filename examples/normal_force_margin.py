"""The paper's normal force against the physical one: which no-slip margin keeps the physical plant's wheels
within their friction bound when the controller uses the paper's model (README, "Model notes").

Runs the paper's case (10 s, clarabel) on a plant with ``UAMParams(normal_force="physical")`` and prints,
per controller model and ``no_slip_margin``, the worst ``|tau| - b`` (N m) on the plant (<= 0: no slip).

Run:  python examples/normal_force_margin.py [--case 1] [--duration 10]
"""

from __future__ import annotations

import argparse

import numpy as np

from ltvmpc.uam import run_uam, uam_controller, uam_scenario, UAMParams

MARGINS = {"paper": (0.01, 0.03, 0.035, 0.04), "physical": (0.01,)}


def worst_slip(case: int, controller_model: str, margin: float, duration: float) -> float:
    """Worst no-slip margin ``max(|tau_2| - b, |tau_3| - b)`` (N m) of one run on the physical plant."""
    ctrl = uam_controller(case, solver="clarabel", params=UAMParams(normal_force=controller_model),
                          no_slip_margin=margin)
    res = run_uam(ctrl, uam_scenario(case, duration=duration, params=UAMParams(normal_force="physical")))
    return float(np.max(res.margins[:, 2:4]))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", type=int, default=1, choices=(1, 2))
    ap.add_argument("--duration", type=float, default=10.0, help="simulated time (s)")
    a = ap.parse_args(argv)
    print(f"case {a.case}, physical plant: controller model, no_slip_margin, worst |tau| - b (N m)")
    for model, margins in MARGINS.items():
        for margin in margins:
            print(f"  {model:<9} {margin:<6g} {worst_slip(a.case, model, margin, a.duration):+.4f}")


if __name__ == "__main__":
    main()
