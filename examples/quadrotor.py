"""Planar quadrotor: from an offset to hover at a nonzero position, with raw rotor thrusts in [0, T_max].
======================================================================================================

Six states ``[p_x, p_z, phi, v_x, v_z, omega]`` (m, m, rad, m/s, m/s, rad/s), two inputs ``[T_1, T_2]`` (N),
each in ``[0, T_max]``. Hovering needs ``T_1 = T_2 = m g / 2``: a nonzero equilibrium input, so the model
declares its ``operating_point`` (where the terminal weight's DARE is solved) and the controller tracks
``u_ref`` = the hover thrust next to ``x_ref`` = the hover position. The tilt is a soft state bound.

Run:  python examples/quadrotor.py [--solver piqp] [--json quad.json] [--plot quad.png]
"""

from __future__ import annotations

import sys

import numpy as np

from ltvmpc import LTVMPC, Model, Plant, simulate


class PlanarQuadrotor(Model):
    """Planar quadrotor: mass ``m`` (kg), inertia ``J`` (kg m^2), arm ``l`` (m), thrust bound ``t_max`` (N)."""

    def __init__(self, ts: float = 0.05, m: float = 1.0, J: float = 0.01, l: float = 0.2, g: float = 9.81,
                 t_max: float = 8.0, target=(1.0, 1.5)):
        self.m, self.J, self.l, self.g = m, J, l, g
        self.hover = np.full(2, m * g / 2.0)
        x_hover = np.array([target[0], target[1], 0.0, 0.0, 0.0, 0.0])
        super().__init__(nx=6, nu=2, nd=0, ts=ts, u_lb=[0.0, 0.0], u_ub=[t_max, t_max],
                         x_lb=[-np.inf, -np.inf, -0.6, -np.inf, -np.inf, -np.inf],
                         x_ub=[np.inf, np.inf, 0.6, np.inf, np.inf, np.inf],
                         state_names=["p_x", "p_z", "phi", "v_x", "v_z", "omega"], input_names=["T_1", "T_2"],
                         operating_point=(x_hover, self.hover))

    def f(self, x, u, d):
        return np.array(self.f_symbolic(x, u, d, np), dtype=float)

    def f_symbolic(self, x, u, d, ops):
        """The same dynamics in a symbolic namespace (CasADi), for the compiled step and the NMPC."""
        thrust = u[0] + u[1]
        return [x[3], x[4], x[5], -thrust * ops.sin(x[2]) / self.m,
                thrust * ops.cos(x[2]) / self.m - self.g, (u[1] - u[0]) * self.l / self.J]


def make_controller(solver="clarabel", horizon: int = 20, **kw) -> LTVMPC:
    """Hover controller: position and tilt weighted, thrusts penalised around the hover thrust."""
    return LTVMPC(PlanarQuadrotor(), horizon, Q=[10.0, 10.0, 1.0, 1.0, 1.0, 0.1], R=[0.1, 0.1], solver=solver, **kw)


def references(ctrl):
    """``(x_ref, u_ref)``: the model's hover state and hover thrust."""
    x_hover, u_hover, _ = ctrl.operating_point
    return x_hover, u_hover


def run(solver="clarabel", duration: float = 4.0):
    ctrl = make_controller(solver)
    steps = int(round(duration / ctrl.model.ts))
    return simulate(ctrl, Plant(PlanarQuadrotor()), np.zeros(6), steps, reference=lambda t: references(ctrl),
                    metadata={"solver": solver, "model": "planar quadrotor"})


if __name__ == "__main__":
    from _cli import main
    main(__doc__, run, 4.0, sys.argv[1:], units={"p_x": "m", "p_z": "m", "phi": "rad", "v_x": "m/s", "v_z": "m/s",
                                               "omega": "rad/s", "T_1": "N", "T_2": "N"})
