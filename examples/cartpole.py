"""Bring your own model: LTV-MPC swinging a cart-pole's pole back upright.

The model gives only its continuous dynamics ``f`` and its path constraints ``g``; ltvmpc derives the
Euler step and falls back to finite-difference Jacobians for both. The cart's rail (|p| <= 0.8 m) and the
pole angle are soft state bounds; the motor's torque-speed line ``|F + k v| <= F_max`` is a hard path
constraint (linear in u, affine in the state). The terminal ellipse is 4-D: Clarabel takes it as a cone,
QP-only solvers get the inscribed hypercube.

Run:  python examples/cartpole.py [--solver piqp] [--plot cartpole.png]
"""

from __future__ import annotations

import argparse

import numpy as np

from ltvmpc import LTVMPC, Model
from ltvmpc.plant import Plant
from ltvmpc.simulation import simulate


class CartPole(Model):
    """Cart-pole with the pole upright at phi = 0.

    State ``[p, p_dot, phi, phi_dot]`` (m, m/s, rad, rad/s); input ``[F]`` (N) on the cart, |F| <= 10 N;
    no disturbance (nd = 0). Parameters: cart mass ``M`` (kg), pole mass ``m`` (kg), pole half-length
    ``l`` (m), gravity ``g`` (m/s^2), motor back-EMF slope ``k`` (N s/m). Soft state bounds |p| <= 0.8 m,
    |phi| <= 0.6 rad; hard motor rows ``+-(F + k v) <= F_max``.
    """

    def __init__(self, ts: float = 0.02, M: float = 1.0, m: float = 0.1, l: float = 0.5, g: float = 9.81,
                 force_max: float = 10.0, k: float = 2.0):
        self.M, self.m, self.l, self.g, self.k, self.force_max = M, m, l, g, k, force_max
        super().__init__(nx=4, nu=1, nd=0, ts=ts, u_lb=[-force_max], u_ub=[force_max],
                         x_lb=[-0.8, -np.inf, -0.6, -np.inf], x_ub=[0.8, np.inf, 0.6, np.inf],
                         state_names=["p", "p_dot", "phi", "phi_dot"], input_names=["F"],
                         constraint_names=["motor+", "motor-"], soft_constraints=[False, False])

    def f(self, x, u, d):
        p, v, phi, w = x
        F = u[0]
        M, m, l, g = self.M, self.m, self.l, self.g
        s, c = np.sin(phi), np.cos(phi)
        tmp = (F + m * l * w * w * s) / (M + m)
        phi_dd = (g * s - c * tmp) / (l * (4.0 / 3.0 - m * c * c / (M + m)))
        p_dd = tmp - m * l * phi_dd * c / (M + m)
        return np.array([v, p_dd, w, phi_dd])

    def constraints(self, x, u, d):
        """Motor torque-speed limit ``|F + k v| <= F_max`` (hard, N)."""
        e = u[0] + self.k * x[1]
        return np.array([e - self.force_max, -e - self.force_max])


def make_controller(solver="clarabel", horizon: int = 20) -> LTVMPC:
    """LTV-MPC for :class:`CartPole` (weights on cart position and pole angle); ``solver`` a backend name or
    instance."""
    model = CartPole()
    return LTVMPC(model, horizon=horizon, Q=np.diag([1.0, 0.1, 10.0, 0.1]), R=np.diag([0.01]),
                  sigma=1.0, beta=5.0, solver=solver)


def run(solver: str = "clarabel", phi0: float = 0.4, duration: float = 5.0):
    """Closed loop from pole angle ``phi0`` (rad) on an RK4 plant; returns the SimulationResult."""
    ctrl = make_controller(solver)
    plant = Plant(CartPole(), substeps=10)
    return simulate(ctrl, plant, [0.0, 0.0, phi0, 0.0], int(round(duration / ctrl.model.ts)), metadata={"solver": solver})


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--solver", default="clarabel")
    ap.add_argument("--phi0", type=float, default=0.4, help="initial pole angle (rad)")
    ap.add_argument("--plot", default=None, help="optional PNG of p and phi")
    a = ap.parse_args()
    res = run(a.solver, a.phi0)
    print(f"final |phi| = {abs(res.x[-1, 2]):.2e} rad, final |p| = {abs(res.x[-1, 0]):.2e} m, "
          f"fallbacks = {sum(bool(f) for f in res.fallback)}, max |p| = {np.abs(res.x[:, 0]).max():.3f} m")
    if a.plot:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        fig, ax = plt.subplots(3, 1, sharex=True, figsize=(7, 7))
        ax[0].plot(res.t_states, res.x[:, 0]); ax[0].set_ylabel("p (m)")
        ax[1].plot(res.t_states, np.rad2deg(res.x[:, 2])); ax[1].set_ylabel("phi (deg)")
        ax[2].plot(res.t, res.u[:, 0]); ax[2].set_ylabel("F (N)"); ax[2].set_xlabel("t (s)")
        fig.tight_layout(); fig.savefig(a.plot)
        print(f"wrote {a.plot}")
