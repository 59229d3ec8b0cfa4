"""The paper's system: the UAM balancing on a pipe under wind, mass error and sensor noise
==========================================================================================

The flagship case through the Python API instead of ``ltvmpc simulate``: the UAM preset
(:func:`ltvmpc.uam.uam_controller`, with the paper's weights, ``sigma = 1`` and the terminal ellipse
``beta = 1.1``), the paper's scenario (:func:`ltvmpc.uam.uam_scenario`: wind, in case 2 a plant 10 %
heavier than the model and measurement noise), and the closed loop on the RK4-integrated plant
(:func:`ltvmpc.uam.run_uam`). The figure has the paper's panels: tilt with its settling band, the four
contact margins, the inputs with their bounds, the wind, the step time against Ts, and the slack of the soft
constraints.

Run:  python examples/uam_case.py [--case 2] [--solver clarabel] [--duration 10] [--plot uam.png]
"""

from __future__ import annotations

import argparse
import json

from ltvmpc.uam import run_uam, uam_controller, uam_scenario


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=(__doc__ or "").strip().split("\n")[0] or None)
    ap.add_argument("--case", type=int, choices=(1, 2), default=2, help="1: wind; 2: wind + mass error + noise")
    ap.add_argument("--solver", default="clarabel", help="backend name (ltvmpc solvers lists them)")
    ap.add_argument("--duration", type=float, default=10.0, help="simulated time (s)")
    ap.add_argument("--json", default=None, help="write the run's summary as JSON to this path")
    ap.add_argument("--plot", default=None, help="write the paper-style figure as PNG to this path")
    a = ap.parse_args(argv)
    res = run_uam(uam_controller(a.case, solver=a.solver), uam_scenario(a.case, duration=a.duration),
                  metadata={"solver": a.solver})
    s = res.summary()
    settle = "never" if s["settling_time_s"] is None else f"{s['settling_time_s']:.2f} s"
    print(f"case {a.case}, {a.solver}: final tilt {s['final_tilt_deg']:.4g} deg, settling {settle}, "
          f"stabilised {s['stabilised']}, max margin violation "
          f"{s['max_margin_violation']:.3g}, {s['solver_failures']} fallback steps")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(s, fh, indent=2)
    if a.plot:
        res.plot(a.plot)
        print(f"wrote {a.plot}")
    return s


if __name__ == "__main__":
    main()
