"""The sequential QP of LTVMPC(iterations=k): iterations to converge and time per step, full step against
the line search, next to the NMPC's solution.

Cases: the unicycle of ``examples/bicycle.py`` at a state where the full step cycles between the speed
bounds, and the UAM's case-1 first step (25 deg, wind 2.86 N). Prints, per case and globalisation: QPs
solved, converged, last step norm, the plan's violation of the nonlinear model, max |u - u_NMPC|, and the
step's wall time.

Run:  python examples/sqp_convergence.py
"""

from __future__ import annotations

import time

import numpy as np

import bicycle
from ltvmpc import NMPC
from ltvmpc.uam import uam_controller, uam_nmpc

TIGHT = {"tol_gap_abs": 1e-11, "tol_gap_rel": 1e-11, "tol_feas": 1e-11}


def cases():
    x_ref, u_ref = bicycle.circle(0.674, 15, 0.1)
    ltv = lambda g: bicycle.make_controller("clarabel", iterations=100, tol=1e-9, solver_options=TIGHT,
                                            globalization=g)
    nmpc = NMPC(bicycle.Unicycle(), 15, Q=[5.0, 5.0, 1.0], R=[0.5, 0.5], P=bicycle.make_controller().P, tol=1e-10)
    yield "unicycle near its corridor", ltv, nmpc, np.array([3.592, 0.8213, 1.8615]), dict(x_ref=x_ref, u_ref=u_ref)
    uam = lambda g: uam_controller(1, solver="clarabel", iterations=100, tol=1e-9, solver_options=TIGHT,
                                   globalization=g)
    yield "UAM case 1, first step", uam, uam_nmpc(1, tol=1e-10), np.array([np.deg2rad(25.0), 0.0]), \
        dict(d=np.full((7, 1), 2.86))


def main() -> None:
    print(f"{'case':<28} {'globalization':<12} {'QPs':>4} {'converged':>9} {'step':>8} {'violation':>9} "
          f"{'|u - u_NMPC|':>12} {'time':>9}")
    for name, make, nmpc, x, kw in cases():
        q = nmpc.step(x, **kw)
        for g in ("none", "line_search"):
            c = make(g)
            t0 = time.perf_counter()
            p = c.step(x, **kw)
            dt = time.perf_counter() - t0
            print(f"{name:<28} {g:<12} {p.iterations:>4} {str(p.converged):>9} {p.step_norm:>8.1e} "
                  f"{p.violation:>9.1e} {np.abs(p.u - q.u).max():>12.1e} {1e3 * dt:>7.1f} ms")


if __name__ == "__main__":
    main()
