"""Cart-pole: LTV-MPC swinging the pole back upright, then moving the cart to a new position.
==========================================================================================

The model gives its continuous dynamics ``f`` and its path constraints ``g`` (written once, for NumPy and
CasADi alike, so the compiled step and the NMPC reference can use them); ltvmpc derives the Euler step and
its Jacobians. The cart's rail (``|p| <= 0.8`` m) and the pole angle are soft state bounds; the motor's
torque-speed line ``|F + k v| <= F_max`` is a hard path constraint (linear in u, affine in the state). The
cart-position reference steps from 0 to 0.4 m at t = 2 s; the terminal ellipse is 4-D (Clarabel takes it
as a cone, QP-only solvers get the inscribed hypercube).

Run:  python examples/cartpole.py [--solver piqp] [--json cartpole.json] [--plot cartpole.png]
"""

from __future__ import annotations

import sys

import numpy as np

from ltvmpc import LTVMPC, Model, Plant, simulate


class CartPole(Model):
    """Cart-pole with the pole upright at phi = 0.

    State ``[p, p_dot, phi, phi_dot]`` (m, m/s, rad, rad/s); input ``[F]`` (N) on the cart, ``|F| <= 10 N``;
    no disturbance (nd = 0). Parameters: cart mass ``M`` (kg), pole mass ``m`` (kg), pole half-length
    ``l`` (m), gravity ``g`` (m/s^2), motor back-EMF slope ``k`` (N s/m). Soft state bounds ``|p| <= 0.8`` m,
    ``|phi| <= 0.6 rad``; hard motor rows ``+-(F + k v) <= F_max``.
    """

    def __init__(self, ts: float = 0.02, M: float = 1.0, m: float = 0.1, l: float = 0.5, g: float = 9.81,
                 force_max: float = 10.0, k: float = 2.0):
        self.M, self.m, self.l, self.g, self.k, self.force_max = M, m, l, g, k, force_max
        super().__init__(nx=4, nu=1, nd=0, ts=ts, u_lb=[-force_max], u_ub=[force_max],
                         x_lb=[-0.8, -np.inf, -0.6, -np.inf], x_ub=[0.8, np.inf, 0.6, np.inf],
                         state_names=["p", "p_dot", "phi", "phi_dot"], input_names=["F"],
                         constraint_names=["motor+", "motor-"], soft_constraints=[False, False])

    def f(self, x, u, d):
        return np.array(self.f_symbolic(x, u, d, np), dtype=float)

    def f_symbolic(self, x, u, d, ops):
        """The dynamics in a namespace ``ops`` (``numpy`` or ``casadi``)."""
        v, phi, w = x[1], x[2], x[3]
        M, m, l, g = self.M, self.m, self.l, self.g
        s, c = ops.sin(phi), ops.cos(phi)
        tmp = (u[0] + m * l * w * w * s) / (M + m)
        phi_dd = (g * s - c * tmp) / (l * (4.0 / 3.0 - m * c * c / (M + m)))
        p_dd = tmp - m * l * phi_dd * c / (M + m)
        return [v, p_dd, w, phi_dd]

    def constraints(self, x, u, d):
        return np.array(self.constraints_symbolic(x, u, d, np), dtype=float)

    def constraints_symbolic(self, x, u, d, ops):
        """Motor torque-speed limit ``|F + k v| <= F_max`` (hard, N)."""
        e = u[0] + self.k * x[1]
        return [e - self.force_max, -e - self.force_max]


def make_controller(solver="clarabel", horizon: int = 20, **kw) -> LTVMPC:
    """LTV-MPC for :class:`CartPole` (weights on cart position and pole angle); ``solver`` a backend name or
    instance."""
    model = CartPole()
    return LTVMPC(model, horizon=horizon, Q=np.diag([1.0, 0.1, 10.0, 0.1]), R=np.diag([0.01]),
                  sigma=1.0, beta=5.0, solver=solver, **kw)


def position_reference(t: float) -> np.ndarray:
    """Cart at 0 m until t = 2 s, then at 0.4 m; pole upright."""
    return np.array([0.4 if t >= 2.0 else 0.0, 0.0, 0.0, 0.0])


def run(solver: str = "clarabel", phi0: float = 0.4, duration: float = 5.0):
    """Closed loop from pole angle ``phi0`` (rad) on an RK4 plant; returns the SimulationResult."""
    ctrl = make_controller(solver)
    plant = Plant(CartPole(), substeps=10)
    return simulate(ctrl, plant, [0.0, 0.0, phi0, 0.0], int(round(duration / ctrl.model.ts)),
                    reference=position_reference, metadata={"solver": solver, "model": "cart-pole"})


if __name__ == "__main__":
    from _cli import main
    main(__doc__, run, 5.0, sys.argv[1:], units={"p": "m", "p_dot": "m/s", "phi": "rad", "phi_dot": "rad/s",
                                               "F": "N"})
