"""Two carts and a spring: a LinearModel tracking a square wave it sees coming, on the condensed DAQP step.
========================================================================================================

Two 1 kg carts joined by a spring (2 N/m, light damping). The force ``F`` on the first cart is the input
(``|F| <= 1.5`` N, hard); the second cart's speed is limited to ``|v2| <= 0.6`` m/s (hard) and the spring's
stretch to ``|p2 - p1| <= 0.4`` m (two soft rows). The second cart tracks a square wave of +-0.5 m with an
8 s period, and every step sees the next ``N`` samples of it (a per-stage reference, so the controller
starts moving before the wave switches). The matrices are the exact zero-order-hold discretisation; the
plant is the same linear system.

A :class:`~ltvmpc.LinearModel`'s stage data are built once. With ``--solver daqp`` (the default here) the
controller uses the condensed formulation, where a step is a few matrix-vector products around one DAQP
solve from the previous working set (:mod:`ltvmpc.condensed_step`); with ``--solver riccati`` a step is one
native call (:mod:`ltvmpc.native_step`); any other backend takes the general Python step. All give the
same plans.

Run:  python examples/linear_model.py [--solver riccati] [--json two_carts.json] [--plot two_carts.png]
"""

from __future__ import annotations

import sys

import numpy as np
from scipy.linalg import expm

from ltvmpc import LTVMPC, LinearModel, Plant, simulate

TS = 0.1  # s
N = 20  # steps: a 2 s preview of the reference


def two_carts(ts: float = TS, mass: float = 1.0, k: float = 2.0, c: float = 0.05) -> LinearModel:
    """State ``[p1, v1, p2, v2]`` (m, m/s), input ``[F]`` (N) on the first cart; the spring ``k`` (N/m) and
    damper ``c`` (N s/m) between the carts; zero-order hold over ``ts`` (s)."""
    Ac = np.array([[0.0, 1.0, 0.0, 0.0],
                   [-k / mass, -c / mass, k / mass, c / mass],
                   [0.0, 0.0, 0.0, 1.0],
                   [k / mass, c / mass, -k / mass, -c / mass]])
    Bc = np.array([[0.0], [1.0 / mass], [0.0], [0.0]])
    M = expm(np.block([[Ac, Bc], [np.zeros((1, 5))]]) * ts)  # [[A, B], [0, 1]]
    inf = np.inf
    return LinearModel(M[:4, :4], M[:4, 4:], ts, u_lb=[-1.5], u_ub=[1.5],
                       x_lb=[-inf, -inf, -inf, -0.6], x_ub=[inf, inf, inf, 0.6], soft_state_bounds=False,
                       C=[[-1.0, 0.0, 1.0, 0.0], [1.0, 0.0, -1.0, 0.0]], h=[0.4, 0.4], soft_constraints=[True, True],
                       state_names=["p1", "v1", "p2", "v2"], input_names=["F"],
                       constraint_names=["stretch+", "stretch-"])


def square_wave(t: float) -> float:
    """The second cart's position reference (m): +0.5 for the first half of each 8 s period, then -0.5."""
    return 0.5 if (t % 8.0) < 4.0 else -0.5


def preview(t: float) -> np.ndarray:
    """The state reference over the horizon, ``(N+1, 4)``: both carts at the wave's value at ``t + k ts``."""
    r = np.array([square_wave(t + k * TS) for k in range(N + 1)])
    return np.column_stack([r, np.zeros(N + 1), r, np.zeros(N + 1)])


def make_controller(solver: str = "daqp", **kw) -> LTVMPC:
    """LTV-MPC for :func:`two_carts`; ``daqp`` on the condensed formulation (the fast path for a
    LinearModel at short horizons), any other backend on the sparse one."""
    formulation = "condensed" if solver == "daqp" else "sparse"
    return LTVMPC(two_carts(), horizon=N, Q=np.diag([1.0, 0.1, 10.0, 0.1]), R=np.diag([0.1]), solver=solver,
                  formulation=formulation, **kw)


def run(solver: str = "daqp", duration: float = 14.0):
    """Closed loop from rest at the origin; returns the SimulationResult."""
    ctrl = make_controller(solver)
    res = simulate(ctrl, Plant(two_carts()), np.zeros(4), int(round(duration / TS)), reference=preview,
                   metadata={"solver": solver, "model": "two carts", "fast_path": ctrl.native_step})
    return res


if __name__ == "__main__":
    from _cli import main
    main(__doc__, run, 14.0, sys.argv[1:], units={"p1": "m", "v1": "m/s", "p2": "m", "v2": "m/s", "F": "N"},
         default_solver="daqp")
