"""The optimal control problem's cost and slack rule (ltvmpc.ocp), stated once: the same function gives the
NMPC's CasADi expression and the merit function's number, and both equal the cost written out by hand."""

from types import SimpleNamespace

import casadi as ca
import numpy as np
import pytest

from ltvmpc.ocp import NUMPY, objective, path_row_slack, state_bound_slack


def _weights(rng, N, nx, nu, rate):
    def spd(n):
        a = rng.normal(size=(n, n))
        return a @ a.T + n * np.eye(n)
    # a different weight per stage: the cost must read stage k's
    return SimpleNamespace(Q_stages=np.stack([spd(nx) for _ in range(N)]), R_stages=np.stack([spd(nu) for _ in range(N)]),
                           R_delta=spd(nu) if rate else None, sigma=2.5, P=spd(nx),
                           slack_weight=1e3, slack_quadratic=0.7)


@pytest.mark.parametrize("rate", [False, True])
def test_the_objective_is_the_cost_written_out_and_the_same_in_numpy_and_casadi(rate):
    rng = np.random.default_rng(3)
    N, nx, nu = 5, 3, 2
    w = _weights(rng, N, nx, nu, rate)
    X, U = rng.normal(size=(N + 1, nx)), rng.normal(size=(N, nu))
    Xr, Ur, up = rng.normal(size=(N + 1, nx)), rng.normal(size=(N, nu)), rng.normal(size=nu)
    s = np.abs(rng.normal(size=N + 1))
    by_hand = sum((X[k] - Xr[k]) @ w.Q_stages[k] @ (X[k] - Xr[k]) + (U[k] - Ur[k]) @ w.R_stages[k] @ (U[k] - Ur[k])
                  for k in range(N))
    if rate:
        dU = np.diff(np.vstack([up, U]), axis=0)
        by_hand += sum(d @ w.R_delta @ d for d in dU)
    by_hand += w.sigma * (X[N] - Xr[N]) @ w.P @ (X[N] - Xr[N]) + w.slack_weight * s.sum() + 0.35 * s @ s
    got = objective(w, NUMPY, X, U, Xr, Ur, up, s)
    assert got == pytest.approx(by_hand, rel=1e-13)
    # the same lines over CasADi symbols: the NMPC's objective
    Xs, Us = ca.SX.sym("X", nx, N + 1), ca.SX.sym("U", nu, N)
    Xrs, Urs, ups, ss = ca.SX.sym("Xr", nx, N + 1), ca.SX.sym("Ur", nu, N), ca.SX.sym("up", nu), ca.SX.sym("s", N + 1)
    expr = objective(w, ca, [Xs[:, k] for k in range(N + 1)], [Us[:, k] for k in range(N)],
                     [Xrs[:, k] for k in range(N + 1)], [Urs[:, k] for k in range(N)], ups, ss)
    f = ca.Function("f", [Xs, Us, Xrs, Urs, ups, ss], [expr])
    assert float(f(X.T, U.T, Xr.T, Ur.T, up, s)) == pytest.approx(by_hand, rel=1e-13)


def test_the_slack_rule_one_slack_per_stage():
    N = 4
    assert [path_row_slack(k, N) for k in range(N + 1)] == [0, 1, 2, 3, 3]  # the terminal rows: the last stage's
    assert [state_bound_slack(k) for k in range(1, N + 1)] == [0, 1, 2, 3]  # x_k: the stage leading to it
