"""Models other than the UAM: the model checks at construction, the model's own discrete step in the NMPC,
and the one softening of both controllers with soft rows active."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))

import bicycle  # noqa: E402
from ltvmpc import LTVMPC, NMPC, Model, ModelError, ShapeError  # noqa: E402

TIGHT = {"tol_gap_abs": 1e-11, "tol_gap_rel": 1e-11, "tol_feas": 1e-11}


class Scalar(Model):
    """x+ = x + ts (u0 + u1); one path row chosen by ``row`` (hard unless ``soft``)."""

    def __init__(self, row="linear", soft=False, names=("row",)):
        self.row = row
        super().__init__(nx=1, nu=2, nd=0, ts=0.1, u_lb=[-1.0, -1.0], u_ub=[1.0, 1.0],
                         constraint_names=list(names), soft_constraints=[soft] * len(names))

    def f(self, x, u, d):
        return np.array([u[0] + u[1]])

    def constraints(self, x, u, d):
        if self.row == "square":
            return np.array([u[0] ** 2 - 0.25])
        if self.row == "two":
            return np.array([u[0] - 0.5, u[1] - 0.5])
        return np.array([u[0] + 0.5 * u[1] + x[0] ** 2 - 1.0])  # linear in u, nonlinear in x: fine


def test_hard_row_nonlinear_in_u_is_refused_with_its_name():
    """A hard row u^2 - 0.25 <= 0 was accepted, and the first step applied u = -1 (row value +0.75)."""
    with pytest.raises(ModelError, match=r"hard path row 0 \('row'\) is not linear in u.*soft"):
        LTVMPC(Scalar("square"), 5, solver="piqp")
    LTVMPC(Scalar("square", soft=True), 5, solver="piqp")  # soft: allowed (an exact penalty)
    LTVMPC(Scalar("linear"), 5, solver="piqp")  # nonlinear in x only: allowed


def test_forgotten_constraint_names_say_what_to_pass():
    with pytest.raises(ModelError, match=r"returned 2 rows, but the model declares ng = 1.*constraint_names"):
        LTVMPC(Scalar("two", names=("only one",)), 5, solver="piqp")


def test_wrong_length_bounds_and_dynamics_are_named():
    class Bad(Model):
        def __init__(self, **kw):
            args = dict(nx=2, nu=1, nd=0, ts=0.1, u_lb=[-1.0], u_ub=[1.0])
            args.update(kw)
            super().__init__(**args)

        def f(self, x, u, d):
            return np.array([x[1], u[0], 0.0])  # one value too many

    with pytest.raises(ShapeError, match=r"x_lb must have nx = 2 entries"):
        Bad(x_lb=[0.0, 1.0, 2.0])
    with pytest.raises(ShapeError, match=r"u_ub must have nu = 1 entries"):
        Bad(u_ub=[1.0, 2.0])
    with pytest.raises(ModelError, match=r"Bad.f\(x, u, d\) returned shape \(3,\), expected \(2,\)"):
        LTVMPC(Bad(), 5, solver="piqp", P=np.eye(2))


class RK4Pendulum(Model):
    """Damped pendulum predicted with one RK4 step per sample (its own step, numeric and symbolic)."""

    def __init__(self, symbolic=True):
        self.symbolic = symbolic
        super().__init__(nx=2, nu=1, nd=0, ts=0.1, u_lb=[-2.0], u_ub=[2.0])

    def f_symbolic(self, x, u, d, ops):
        return [x[1], -9.81 * ops.sin(x[0]) - 0.5 * x[1] + u[0]]

    def f(self, x, u, d):
        return np.array(self.f_symbolic(x, u, d, np), dtype=float)

    def _rk4(self, x, u, d, f, cat):
        h = self.ts
        k1 = cat(f(x, u, d))
        k2 = cat(f(x + 0.5 * h * k1, u, d))
        k3 = cat(f(x + 0.5 * h * k2, u, d))
        k4 = cat(f(x + h * k3, u, d))
        return x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)

    def step(self, x, u, d):
        return self._rk4(np.asarray(x, float), u, d, self.f, np.asarray)

    def step_symbolic(self, x, u, d, ops):
        if not self.symbolic:
            return Model.step_symbolic(self, x, u, d, ops)
        cat = (lambda v: ops.vertcat(*v)) if hasattr(ops, "vertcat") else (lambda v: np.asarray(v, float))
        out = self._rk4(x, u, d, lambda a, b, c: self.f_symbolic(a, b, c, ops), cat)
        return [out[i] for i in range(self.nx)]


def test_nmpc_predicts_with_the_models_own_discrete_step():
    """With an RK4 step the NMPC planned 0.034 rad away from LTVMPC on the same model (it used Euler)."""
    m = RK4Pendulum()
    ltv = LTVMPC(m, 10, Q=[10.0, 1.0], R=[0.1], solver="clarabel", iterations=40, tol=1e-11, solver_options=TIGHT)
    assert ltv.evaluation == "compiled"  # the compiled step uses step_symbolic too (checked at construction)
    nm = NMPC(m, 10, Q=[10.0, 1.0], R=[0.1], tol=1e-10)
    for x in ([0.6, 0.0], [-0.3, 1.0]):
        ltv.reset()
        nm.reset()
        p, q = ltv.step(x), nm.step(x)
        np.testing.assert_allclose(p.u, q.u, atol=1e-6)
        np.testing.assert_allclose(p.X, q.X, atol=1e-6)


def test_a_numeric_step_without_its_symbolic_form_is_refused_by_the_nmpc():
    m = RK4Pendulum(symbolic=False)
    with pytest.raises(ModelError, match="own step.*step_symbolic"):
        NMPC(m, 5)
    assert LTVMPC(m, 5, solver="piqp").evaluation == "numpy"  # the LTV path linearises the numeric step


def test_one_softening_where_a_soft_path_row_and_the_terminal_ellipse_are_active():
    """The unicycle outside its (soft) corridor with a small terminal ellipse: both slacks active, and the
    converged LTV iteration equals the NMPC (inputs and slacks)."""
    x_ref, u_ref = bicycle.circle(0.0, 15, 0.1)
    ltv = bicycle.make_controller("clarabel", beta=0.05, iterations=60, tol=1e-11, solver_options=TIGHT)
    nm = NMPC(ltv.model, 15, Q=ltv.Q, R=ltv.R, P=ltv.P, beta=0.05, tol=1e-10)
    x = [4.2, -0.3, np.pi / 2]  # 1.2 m out: the corridor's soft outer row is violated at the first stages
    p = ltv.step(x, x_ref=x_ref, u_ref=u_ref)
    q = nm.step(x, x_ref=x_ref, u_ref=u_ref)
    corridor = bicycle.Unicycle().constraints(np.asarray(x), p.U[0], np.zeros(0))
    e = p.X[-1] - x_ref[-1]
    assert corridor.max() > 0.5 and e @ ltv.P @ e >= 0.05 - 1e-6  # corridor violated, ellipse binding
    assert p.slack_max > 0.1 and q.slack_max > 0.1
    np.testing.assert_allclose(p.u, q.u, atol=1e-6)
    assert abs(p.slack_max - q.slack_max) <= 1e-6 * max(1.0, q.slack_max)
