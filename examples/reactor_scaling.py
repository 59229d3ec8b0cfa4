"""Reactor: variable scaling for a model whose variables span 1e-1..1e4 in physical units.
=======================================================================================

do-mpc's CSTR (a continuous stirred-tank reactor, A -> B -> C and 2 A -> D), written as an ltvmpc model in
its physical units: concentrations ``C_a``, ``C_b`` (mol/l, about 0.1-2), temperatures ``T_R``, ``T_K``
(degC, about 100-140), feed ``F`` (1/h, 5-100) and cooling power ``Q_dot`` (kW, -8500-0). The controller
tracks ``C_b = 0.6 mol/l`` at ``ts = 0.005 h`` (one RK4 step), first unscaled, then with
``x_scale = [1, 1, 100, 100]`` and ``u_scale = [100, 2000]`` (do-mpc's scaling of this model). The weights,
bounds, references and plans are the same physical numbers in both runs; only the QP the solver sees is
scaled. The script prints, per solver, the fallback steps of a closed loop of ``--steps`` steps and the
final ``C_b``.

Run:  python examples/reactor_scaling.py [--steps 100] [--solvers osqp,piqp,clarabel,riccati]
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np

from ltvmpc import LTVMPC, Model, Plant, simulate

#: do-mpc's CSTR parameters (its examples/CSTR/template_model.py; alpha = beta = 1)
K0_AB, K0_BC, K0_AD = 1.287e12, 1.287e12, 9.043e9
E_AB, E_BC, E_AD = 9758.3, 9758.3, 8560.0
H_AB, H_BC, H_AD = 4.2, -11.0, -41.85
RHO, CP, CP_K, A_R, V_R, M_K, T_IN, K_W, C_A0 = 0.9342, 3.01, 2.0, 0.215, 10.01, 5.0, 130.0, 4032.0, 5.1

#: typical magnitudes: do-mpc's own scaling of this model (T_R, T_K by 100, F by 100, Q_dot by 2000)
X_SCALE = [1.0, 1.0, 100.0, 100.0]
U_SCALE = [100.0, 2000.0]
#: the closed loop's start (do-mpc's) and C_b reference
X0 = [0.8, 0.5, 134.14, 130.0]
CB_REF = 0.6
#: the steady state at C_b = 0.6 mol/l with Q_dot = -2000 kW (solved offline to 1e-10): the operating point
#: of the terminal weight, and its input the input reference (F in 1/h, Q_dot in kW)
X_SS = [0.70523311, 0.6, 135.58617652, 133.27905212]
U_NOMINAL = [9.6625649, -2000.0]
#: per-step solver time limit (s, wall time; the sample time is 18 s): a solve that stalls counts as failed
#: after it rather than after the default budget of 10 sample times, read as seconds (0.05 "s" for ts in h)
TIME_LIMIT = 1.0


class Reactor(Model):
    """do-mpc's CSTR in physical units, one RK4 step per sample (``step`` and ``step_symbolic``).

    State ``[C_a, C_b, T_R, T_K]`` (mol/l, mol/l, degC, degC) with soft bounds ``C_a, C_b in [0.1, 2]``,
    ``T_R, T_K in [50, 140]``; input ``[F, Q_dot]`` (1/h, kW) in ``[5, 100] x [-8500, 0]``; no disturbance.
    Sample time ``ts`` in hours (default 0.005 h = 18 s).
    """

    def __init__(self, ts: float = 0.005):
        super().__init__(nx=4, nu=2, nd=0, ts=ts, u_lb=[5.0, -8500.0], u_ub=[100.0, 0.0],
                         x_lb=[0.1, 0.1, 50.0, 50.0], x_ub=[2.0, 2.0, 140.0, 140.0],
                         state_names=["C_a", "C_b", "T_R", "T_K"], input_names=["F", "Q_dot"])

    def f(self, x, u, d):
        return np.array(self.f_symbolic(x, u, d, np), dtype=float)

    def f_symbolic(self, x, u, d, ops):
        """``dx/dt`` (per hour) in a namespace ``ops`` (``numpy`` or ``casadi``)."""
        C_a, C_b, T_R, T_K = x[0], x[1], x[2], x[3]
        F, Q_dot = u[0], u[1]
        K_1 = K0_AB * ops.exp(-E_AB / (T_R + 273.15))
        K_2 = K0_BC * ops.exp(-E_BC / (T_R + 273.15))
        K_3 = K0_AD * ops.exp(-E_AD / (T_R + 273.15))
        T_dif = T_R - T_K
        return [F * (C_A0 - C_a) - K_1 * C_a - K_3 * C_a ** 2,
                -F * C_b + K_1 * C_a - K_2 * C_b,
                (K_1 * C_a * H_AB + K_2 * C_b * H_BC + K_3 * C_a ** 2 * H_AD) / (-RHO * CP)
                + F * (T_IN - T_R) + K_W * A_R * (-T_dif) / (RHO * CP * V_R),
                (Q_dot + K_W * A_R * T_dif) / (M_K * CP_K)]

    def _rk4(self, x, u, d, f, lin):
        h = self.ts
        k1 = f(x, u, d)
        k2 = f(lin(x, k1, h / 2), u, d)
        k3 = f(lin(x, k2, h / 2), u, d)
        k4 = f(lin(x, k3, h), u, d)
        return [x[i] + h / 6 * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]) for i in range(self.nx)]

    def step(self, x, u, d):
        x = np.asarray(x, float)
        return np.array(self._rk4(x, u, d, self.f, lambda a, k, h: a + h * np.asarray(k, float)), dtype=float)

    def step_symbolic(self, x, u, d, ops):
        lin = lambda a, k, h: ops.vertcat(*[a[i] + h * k[i] for i in range(self.nx)])
        return self._rk4(x, u, d, lambda a, b, c: self.f_symbolic(a, b, c, ops), lin)


def controller(solver: str, scaled: bool, **kwargs) -> LTVMPC:
    """The reactor's controller (horizon 20; weights in physical units: ``C_b`` error in mol/l, inputs about
    :data:`U_NOMINAL`), with or without :data:`X_SCALE` / :data:`U_SCALE`."""
    scales = dict(x_scale=X_SCALE, u_scale=U_SCALE) if scaled else {}
    return LTVMPC(Reactor(), horizon=20, Q=[0.0, 10.0, 0.0, 0.0], R=[1e-4, 1e-9], solver=solver,
                  operating_point=(X_SS, U_NOMINAL), time_limit=TIME_LIMIT, **scales, **kwargs)


def run(solver: str, scaled: bool, steps: int = 100) -> dict:
    """A closed loop of ``steps`` steps from :data:`X0` tracking ``C_b =`` :data:`CB_REF` (plant: the model):
    ``{"fallbacks", "not_optimal" (steps whose solver status was not "optimal", e.g. Clarabel's
    "optimal_inaccurate"), "C_b" (final, mol/l), "hard_violation" (largest), "result"}``."""
    ctrl = controller(solver, scaled)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # (a badly scaled problem's conditioning warnings: counted below)
        res = simulate(ctrl, Plant(Reactor()), X0, steps, reference=lambda t: (np.array(X_SS), np.array(U_NOMINAL)))
    return {"fallbacks": sum(1 for f in res.fallback if f), "not_optimal": sum(1 for s in res.status if s != "optimal"),
            "C_b": float(res.x[-1, 1]), "hard_violation": float(np.max(res.hard_violation)), "result": res}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--solvers", default="osqp,piqp,clarabel,riccati")
    args = ap.parse_args(argv)
    print(f"reactor, {args.steps} closed-loop steps, C_b -> {CB_REF} mol/l")
    print("| solver | scaling | fallback steps | steps not 'optimal' | final C_b (mol/l) |")
    print("|---|---|---|---|---|")
    for solver in args.solvers.split(","):
        for scaled in (False, True):
            r = run(solver, scaled, args.steps)
            print(f"| {solver} | {'x_scale, u_scale' if scaled else 'none'} | {r['fallbacks']} | {r['not_optimal']} | "
                  f"{r['C_b']:.4f} |", flush=True)


if __name__ == "__main__":
    main()
