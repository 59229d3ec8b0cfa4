"""Unicycle following a circle: a time-varying state and input reference, a corridor, hard turn-rate bounds.
=========================================================================================================

Three states ``[p_x, p_y, psi]`` (m, m, rad), two inputs ``[v, omega]`` (m/s, rad/s) with hard bounds
``0 <= v <= 2`` and ``|omega| <= 1.2``. The reference runs round a circle of radius 3 m at 1 m/s
(``x_ref`` and ``u_ref`` change every step, one value per horizon stage); the vehicle starts off the circle.
A corridor of +-0.6 m around the circle is a soft path row ``| ||p|| - 3 | <= 0.6``.

Run:  python examples/bicycle.py [--solver piqp] [--json bike.json] [--plot bike.png]
"""

from __future__ import annotations

import sys

import numpy as np

from ltvmpc import LTVMPC, Model, Plant, simulate

RADIUS, SPEED, HALF_WIDTH = 3.0, 1.0, 0.6


class Unicycle(Model):
    """Kinematic unicycle with a soft annular corridor around the circle of radius ``RADIUS``."""

    def __init__(self, ts: float = 0.1):
        super().__init__(nx=3, nu=2, nd=0, ts=ts, u_lb=[0.0, -1.2], u_ub=[2.0, 1.2],
                         state_names=["p_x", "p_y", "psi"], input_names=["v", "omega"],
                         constraint_names=["corridor outer", "corridor inner"], soft_constraints=[True, True])

    def f(self, x, u, d):
        return np.array(self.f_symbolic(x, u, d, np), dtype=float)

    def f_symbolic(self, x, u, d, ops):
        return [u[0] * ops.cos(x[2]), u[0] * ops.sin(x[2]), u[1]]

    def constraints(self, x, u, d):
        return np.array(self.constraints_symbolic(x, u, d, np), dtype=float)

    def constraints_symbolic(self, x, u, d, ops):
        r = ops.sqrt(x[0] ** 2 + x[1] ** 2)
        return [r - (RADIUS + HALF_WIDTH), (RADIUS - HALF_WIDTH) - r]


def circle(t, horizon: int, ts: float):
    """``(x_ref (N+1, 3), u_ref (N, 2))`` of the circle from time ``t`` (s) over the horizon."""
    w = SPEED / RADIUS
    tt = t + ts * np.arange(horizon + 1)
    x_ref = np.stack([RADIUS * np.cos(w * tt), RADIUS * np.sin(w * tt), w * tt + np.pi / 2], axis=1)
    return x_ref, np.tile([SPEED, w], (horizon, 1))


def make_controller(solver="clarabel", horizon: int = 15, **kw) -> LTVMPC:
    """Tracking controller. At rest (v = 0) the unicycle's linearisation is not controllable, so the
    terminal weight's DARE is solved at a point of the circle moving at the reference speed."""
    point = ([RADIUS, 0.0, np.pi / 2], [SPEED, SPEED / RADIUS])
    return LTVMPC(Unicycle(), horizon, Q=[5.0, 5.0, 1.0], R=[0.5, 0.5], solver=solver, operating_point=point, **kw)


def run(solver="clarabel", duration: float = 10.0):
    ctrl = make_controller(solver)
    ts = ctrl.model.ts
    return simulate(ctrl, Plant(Unicycle()), [RADIUS + 0.4, -0.5, np.pi / 2], int(round(duration / ts)),
                    reference=lambda t: circle(t, ctrl.horizon, ts),
                    metadata={"solver": solver, "model": "unicycle on a circle"})


if __name__ == "__main__":
    from _cli import main
    main(__doc__, run, 10.0, sys.argv[1:], units={"p_x": "m", "p_y": "m", "psi": "rad", "v": "m/s",
                                                "omega": "rad/s"})
