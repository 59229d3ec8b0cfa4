"""Variable scaling (``LTVMPC(..., x_scale=, u_scale=)``, ltvmpc/scaling.py, ltvmpc/scaled_controller.py):
the reactor of examples/reactor_scaling.py (variables spanning 1e-1..1e4) runs without fallbacks on osqp,
piqp, clarabel and riccati when scaled; scaling is invisible on well-scaled models (the plans equal the
unscaled ones within the solvers' tolerances); everything the user sees is physical; bad scales raise."""

from __future__ import annotations

import copy
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "examples"))

from cartpole import CartPole  # noqa: E402
import reactor_scaling as rx  # noqa: E402

from ltvmpc import LTVMPC, LinearModel  # noqa: E402
from ltvmpc.exceptions import ConfigurationError, NonFiniteError, ShapeError  # noqa: E402
from ltvmpc.scaled_controller import ScaledLTVMPC  # noqa: E402
from ltvmpc.scaling import ScaledModel, scale_weight, scaled_model, scaling_of, unscale_weight  # noqa: E402

#: clarabel's and riccati's stopping tolerances as ltvmpc sets them (duality gap, absolute and relative, and
#: residuals: 1e-9). A point whose gap is eps lies within sqrt(2 eps / mu) of the optimum of a QP with Hessian
#: curvature mu; with the cart-pole's cost (|objective| ~ 30, mu = 2 R = 0.2) that is ~5e-4, so two
#: eps-optimal plans of the same QP (scaled and unscaled) are compared to SQRT_TOL_BOUND, never tighter
SOLVER_TOL = 1e-9
SQRT_TOL_BOUND = 1e-3  # (sqrt(2 * 31 * SOLVER_TOL / 0.2) = 5.6e-4, rounded up)

CART_SCALES = dict(x_scale=[0.5, 2.0, 0.3, 3.0], u_scale=[10.0])
CART = dict(horizon=15, Q=[10.0, 1.0, 10.0, 1.0], R=[0.1])


@pytest.mark.parametrize("solver", ["osqp", "piqp", "clarabel", "riccati"])
def test_reactor_scaled_has_no_fallbacks(solver):
    """The issue's done-when: the reactor, scaled, 0 fallbacks on each of the four solvers over 60 steps; the
    applied inputs meet the physical bounds and C_b approaches its reference. (Unscaled, OSQP fell back on
    most steps on the machines we measured; that is reported in docs/scaling.md, not asserted here.)"""
    r = rx.run(solver, scaled=True, steps=60)
    res = r["result"]
    assert r["fallbacks"] == 0, sorted(set(res.fallback))
    m = rx.Reactor()
    assert np.all(res.u >= m.u_lb) and np.all(res.u <= m.u_ub)
    assert r["hard_violation"] == 0.0
    assert abs(r["C_b"] - rx.CB_REF) < 0.01  # (from 0.5 mol/l: within 1e-2 after 60 steps = 0.3 h)


def test_reactor_plans_are_physical():
    """Plans, the applied input and the stored weights are in physical units: ``X[0]`` is the measured state
    (temperatures of ~130 degC, not ~1.3), ``U`` and ``u`` lie in the physical input box, ``Q``, ``R`` and
    ``model`` are the user's; the inner controller's model has the scaled bounds."""
    ctrl = rx.controller("clarabel", scaled=True)
    assert isinstance(ctrl, ScaledLTVMPC) and isinstance(ctrl, LTVMPC)
    m = ctrl.model
    assert isinstance(m, rx.Reactor)
    np.testing.assert_array_equal(ctrl.Q, np.diag([0.0, 10.0, 0.0, 0.0]))
    np.testing.assert_array_equal(ctrl.R, np.diag([1e-4, 1e-9]))
    inner = ctrl.inner.model
    np.testing.assert_allclose(inner.u_lb, np.array(m.u_lb) / rx.U_SCALE)
    np.testing.assert_allclose(inner.x_ub, np.array(m.x_ub) / rx.X_SCALE)
    x = np.array(rx.X0)
    plan = ctrl.step(x, x_ref=rx.X_SS, u_ref=rx.U_NOMINAL)
    assert plan.ok
    np.testing.assert_allclose(plan.X[0], x, rtol=1e-14)
    assert np.all(plan.u >= m.u_lb) and np.all(plan.u <= m.u_ub)
    assert np.all(plan.U >= m.u_lb - 1e-6 * np.abs(m.u_lb)) and np.all(plan.U <= m.u_ub + 1e-9)
    assert not plan.u.flags.writeable and not plan.X.flags.writeable
    # the first prediction is the physical model linearised where the first step linearises (x, u_ref),
    # applied to the physical input (to the QP's equality tolerance)
    ur, d0 = np.array(rx.U_NOMINAL), np.zeros(0)
    A, B, c = m.linearize(x, ur, d0)
    np.testing.assert_allclose(plan.X[1], A @ x + B @ plan.U[0] + c, rtol=1e-6)
    assert plan.context is ctrl.plan_context and plan.context.model is m  # (reports read physical bounds)
    np.testing.assert_array_equal(plan.context.u_lb, m.u_lb)


def _pair(model, solver, **kw):
    return LTVMPC(model, solver=solver, **kw), LTVMPC(model, solver=solver, **kw, **CART_SCALES)


def _close(a, b, what):
    err = np.max(np.abs(np.asarray(a) - np.asarray(b)) / (1.0 + np.abs(np.asarray(a))))
    assert err <= SQRT_TOL_BOUND, f"{what}: scaled and unscaled differ by {err:.3g} (> {SQRT_TOL_BOUND:g})"


@pytest.mark.parametrize("solver", ["clarabel", "riccati"])
@pytest.mark.parametrize("iterations", [1, 8])
def test_scaling_is_invisible_on_the_cartpole(solver, iterations):
    """Cart-pole (well scaled already), with and without scales: every plan of a 20-step loop (the
    unscaled one's states), the applied inputs and the terminal weight agree within the solvers'
    tolerances (real-time iteration and the converged SQP)."""
    m = CartPole()
    a, b = _pair(m, solver, iterations=iterations, **CART)
    _close(a.P, b.P, "P (physical, from the scaled DARE)")
    _close(a.K, b.K, "K")
    x = np.array([0.1, 0.0, 0.3, 0.0])
    for _ in range(20):
        pa, pb = a.step(x, x_ref=[0.4, 0, 0, 0]), b.step(x, x_ref=[0.4, 0, 0, 0])
        assert pa.ok and pb.ok
        _close(pa.u, pb.u, "u")
        _close(pa.U, pb.U, "U")
        _close(pa.X, pb.X, "X")
        assert np.all(np.abs(pb.u) <= m.force_max)
        x = m.step(x, pa.u, np.zeros(0))


def test_reset_guess_and_copies_are_physical():
    """``reset(X=, U=)`` takes a physical guess (the first plan equals the unscaled controller's from the same
    guess), and a shallow copy (what ``to_iosystem`` forks) keeps its own inner plan."""
    m = CartPole()
    a, b = _pair(m, "clarabel", **CART)
    N = CART["horizon"]
    X = np.tile([0.0, 0.0, 0.2, 0.0], (N + 1, 1))
    U = np.full((N, 1), 1.5)
    a.reset(X=X, U=U)
    b.reset(X=X, U=U)
    x = np.array([0.05, 0.0, 0.25, 0.0])
    _close(a.step(x).U, b.step(x).U, "U after reset(X, U)")
    twin = copy.copy(b)
    before = b.inner._plan
    twin.step(x)
    assert b.inner._plan is before and twin.inner._plan is not before


def _linear_model() -> LinearModel:
    ts = 0.1
    return LinearModel(A=[[1.0, ts], [0.0, 1.0]], B=[[0.5 * ts ** 2], [ts]], ts=ts, u_lb=[-2.0], u_ub=[2.0],
                       E=[[0.0], [ts]], C=[[0.0, 1.0]], D=[[0.2]], h=[1.0], x_lb=[-5.0, -3.0], x_ub=[5.0, 3.0],
                       state_names=["p", "v"], input_names=["a"], constraint_names=["speed"])


@pytest.mark.parametrize("solver", ["clarabel", "riccati"])
def test_scaling_is_invisible_on_a_linear_model(solver):
    """A LinearModel with a disturbance and a hard row: the scaled model is again a LinearModel (constant
    stage data, the native riccati call), and its plans equal the unscaled ones within tolerance."""
    m = _linear_model()
    a = LTVMPC(m, horizon=10, Q=[1.0, 0.1], R=[0.01], solver=solver)
    b = LTVMPC(m, horizon=10, Q=[1.0, 0.1], R=[0.01], solver=solver, x_scale=[5.0, 0.5], u_scale=[2.0])
    assert isinstance(b.inner.model, LinearModel) and b.evaluation == a.evaluation == "constant"
    assert b.native_step == a.native_step
    x = np.array([3.0, -1.0])
    for k in range(15):
        d = [0.3 * np.sin(k)]
        pa, pb = a.step(x, d, x_ref=[0.0, 0.0]), b.step(x, d, x_ref=[0.0, 0.0])
        assert pa.ok and pb.ok
        _close(pa.U, pb.U, "U")
        _close(pa.X, pb.X, "X")
        assert np.all(np.abs(pb.u) <= 2.0)
        x = m.step(x, pa.u, np.array(d))


def test_scaled_model_matches_the_change_of_variables():
    """The wrapper's numeric, batch and symbolic methods are the user model's composed with the scaling."""
    import casadi as ca
    m = CartPole()
    s = scaling_of(m, *CART_SCALES.values())
    sm = scaled_model(m, s)
    assert isinstance(sm, ScaledModel)
    rng = np.random.default_rng(0)
    x, u, d = rng.standard_normal(4) * 0.2, rng.standard_normal(1), np.zeros(0)
    xs, us = x / s.x, u / s.u
    np.testing.assert_allclose(sm.step(xs, us, d), m.step(x, u, d) / s.x, rtol=1e-14)
    A, B, c = m.linearize(x, u, d)
    As, Bs, cs = sm.linearize(xs, us, d)
    np.testing.assert_allclose(As, np.diag(1 / s.x) @ A @ np.diag(s.x), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(Bs, np.diag(1 / s.x) @ B @ np.diag(s.u), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(cs, c / s.x, rtol=1e-12, atol=1e-12)
    g, Gx, Gu = sm.constraint_jacobians(xs, us, d)
    g0, Gx0, Gu0 = m.constraint_jacobians(x, u, d)
    np.testing.assert_allclose(Gx, Gx0 * s.x, atol=1e-9)
    np.testing.assert_allclose(Gu, Gu0 * s.u, atol=1e-9)
    X, Y = ca.SX.sym("x", 4), ca.SX.sym("u", 1)
    F = ca.Function("F", [X, Y], [ca.vertcat(*sm.step_symbolic(X, Y, ca.SX.sym("d", 1), ca))])
    np.testing.assert_allclose(np.asarray(F(xs, us)).ravel(), sm.step(xs, us, d), rtol=1e-12)
    Q = np.array([[2.0, 0.5], [0.5, 1.0]])
    sq = np.array([3.0, 0.1])
    np.testing.assert_allclose(scale_weight(Q, sq), np.diag(sq) @ Q @ np.diag(sq))
    np.testing.assert_allclose(scale_weight(np.stack([Q, 2 * Q]), sq)[1], 2 * np.diag(sq) @ Q @ np.diag(sq))
    np.testing.assert_allclose(unscale_weight(scale_weight(Q, sq), sq), Q)


def test_auto_scale_reads_the_bounds():
    """``"auto"``: the larger finite bound magnitude per variable, 1 where there is none."""
    ctrl = LTVMPC(CartPole(), x_scale="auto", u_scale="auto", **CART)
    np.testing.assert_array_equal(ctrl.scaling.x, [0.8, 1.0, 0.6, 1.0])
    np.testing.assert_array_equal(ctrl.scaling.u, [10.0])


@pytest.mark.parametrize("kwargs, error, word", [
    (dict(x_scale=[1.0, 1.0, 1.0]), ShapeError, "x_scale"),
    (dict(u_scale=[1.0, 2.0]), ShapeError, "u_scale"),
    (dict(x_scale=[1.0, 0.0, 1.0, 1.0]), ConfigurationError, "x_scale"),
    (dict(u_scale=[-1.0]), ConfigurationError, "u_scale"),
    (dict(x_scale=[1.0, np.nan, 1.0, 1.0]), NonFiniteError, "x_scale"),
    (dict(u_scale=[np.inf]), NonFiniteError, "u_scale"),
    (dict(x_scale="typical"), ConfigurationError, "x_scale"),
    (dict(x_scale=[[1.0, 1.0], [1.0, 1.0]]), ShapeError, "x_scale"),
])
def test_bad_scales_raise(kwargs, error, word):
    with pytest.raises(error, match=word):
        LTVMPC(CartPole(), **CART, **kwargs)


def test_bad_physical_arguments_are_named_in_physical_units():
    """A bad weight or state is reported as the user passed it (not scaled)."""
    with pytest.raises(ShapeError, match="Q"):
        LTVMPC(CartPole(), horizon=5, Q=[1.0, 2.0], **CART_SCALES)
    ctrl = LTVMPC(CartPole(), **CART, **CART_SCALES)
    with pytest.raises(ShapeError, match="state x"):
        ctrl.step([0.0, 0.0])
    with pytest.raises(NonFiniteError, match="x_ref"):
        ctrl.step(np.zeros(4), x_ref=[np.nan, 0, 0, 0])


def test_subclass_cannot_take_scales():
    class Mine(LTVMPC):
        pass
    with pytest.raises(ConfigurationError, match="x_scale"):
        Mine(CartPole(), **CART, x_scale=[1.0, 1.0, 1.0, 1.0])


def test_export_of_a_scaled_controller_is_refused(tmp_path):
    m = _linear_model()
    ctrl = LTVMPC(m, horizon=5, solver="riccati", x_scale=[5.0, 0.5], u_scale=[2.0])
    folder = tmp_path / "out"
    with pytest.raises(ConfigurationError, match="x_scale/u_scale"):
        ctrl.export_c(folder)
    from ltvmpc.export import export_c
    with pytest.raises(ConfigurationError, match="x_scale/u_scale"):
        export_c(ctrl, folder)
    assert not folder.exists()


@pytest.mark.parametrize("solver", ["clarabel", "riccati"])
def test_scaling_is_invisible_with_stage_weights_run_time_weights_and_an_output_cost(solver):
    """Per-stage Q, R at construction, a run-time change of Q, R and W, and a cost on the pole tip (outputs
    keep their units): the scaled controller's plans equal the unscaled one's within tolerance, and its Q, R
    stay physical (the last stage's)."""
    from test_output_cost import N as NT, TipCartPole, _tip_reference, _weights
    Q, R, W = _weights()
    m = TipCartPole()
    kw = dict(horizon=NT, Q=Q, R=R, W=W, solver=solver)
    a, b = LTVMPC(m, **kw), LTVMPC(m, **kw, **CART_SCALES)
    assert b.inner.model.ny == m.ny and b.inner.model.output_names == m.output_names
    np.testing.assert_allclose(b.Q, Q[-1], rtol=1e-12)
    x = np.array([0.05, 0.0, 0.2, 0.0])
    for k in range(8):
        new = {} if k != 3 else dict(Q=Q[::-1] * 2.0, R=R * 0.5, W=W[::-1])
        pa = a.step(x, y_ref=_tip_reference(0.02 * k), **new)
        pb = b.step(x, y_ref=_tip_reference(0.02 * k), **new)
        assert pa.ok and pb.ok
        _close(pa.u, pb.u, "u")
        _close(pa.X, pb.X, "X")
        x = m.step(x, pa.u, np.zeros(0))
    # (Q, R: the construction's last stage, as the unscaled controller's, which the terminal LQR was built on)
    np.testing.assert_allclose(b.Q, a.Q, rtol=1e-12)
    np.testing.assert_allclose(b.R, a.R, rtol=1e-12)
    with pytest.raises(ShapeError, match="Q"):
        b.step(x, Q=np.eye(3))  # (named in physical units, before anything changes)


@pytest.mark.parametrize("solver", ["clarabel", "riccati", "osqp"])
def test_scaling_is_invisible_where_a_soft_state_bound_binds(solver):
    """A soft bound that the loop violates: its slack and penalty are in the state's physical units on the
    scaled controller too (the QP's state-bound rows are multiplied back by x_scale), so the plans equal the
    unscaled ones; before, the penalty acted on x / x_scale and the scaled controller pushed the other way."""
    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    B = np.array([[0.005], [0.1]])
    m = LinearModel(A, B, 0.1, [-1.0], [1.0], x_lb=[-np.inf, -np.inf], x_ub=[0.5, np.inf])
    kw = dict(horizon=20, Q=[1.0, 0.1], R=[0.1], slack_weight=5.0, solver=solver)
    a, b = LTVMPC(m, **kw), LTVMPC(m, **kw, x_scale=[100.0, 1.0], u_scale=[1.0])
    tol = 1e-3 if solver != "osqp" else 2e-2  # (osqp: its 1e-5-ish default residual tolerance, ADMM)
    x = np.array([0.45, 1.0])
    worst = 0.0
    for _ in range(12):
        pa, pb = a.step(x), b.step(x)
        assert pa.ok and pb.ok
        err = float(np.max(np.abs(pa.U - pb.U)))
        assert err <= tol, f"scaled and unscaled inputs differ by {err:.3g}"
        assert abs(pa.slack_max - pb.slack_max) <= tol  # (the slack in physical units on both)
        worst = max(worst, pa.slack_max)
        x = m.step(x, pa.u, np.zeros(0))
    assert worst > 0.05  # (the soft bound binds: the comparison covers the slack)
