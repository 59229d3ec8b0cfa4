"""python-control and CasADi models in, a controller out as a python-control system (issue 35), the observer's
defaults sized by the model, simulate(u_prev=) and the warning of evaluation='auto' falling back to finite
differences."""

import warnings

import casadi as ca
import control
import numpy as np
import pytest
import scipy.linalg

from ltvmpc import LTVMPC, NMPC, ConfigurationError, LinearModel, Model, Plant, ShapeError, simulate, to_iosystem
from ltvmpc.compiled import FiniteDifferenceWarning, finite_difference_fallback, warn_auto_evaluation
from ltvmpc.models import CasadiModel, StateSpaceModel

# ------------------------------------------------------------------------------------------ a cart-pole
M_CART, M_POLE, L_POLE, G = 1.0, 0.1, 0.5, 9.81
TS = 0.05
Q_CP, R_CP = [1.0, 0.1, 10.0, 0.1], [0.1]


def cartpole(x, u, ops):
    """Cart position, velocity, pole angle (0 upright), angular rate; force on the cart."""
    v, th, om, F = x[1], x[2], x[3], u[0]
    s, c = ops.sin(th), ops.cos(th)
    den = M_CART + M_POLE * s * s
    return [v, (F + M_POLE * L_POLE * om * om * s - M_POLE * G * s * c) / den, om,
            (-F * c - M_POLE * L_POLE * om * om * s * c + (M_CART + M_POLE) * G * s) / (L_POLE * den)]


class HandCartPole(Model):
    """The cart-pole written by hand as a Model subclass, the reference for the CasADi one."""

    def __init__(self):
        super().__init__(4, 1, 0, TS, [-10.0], [10.0], constraint_names=["p_hi", "p_lo"], soft_constraints=[True, True])

    def f(self, x, u, d):
        return np.array(cartpole(x, u, np))

    def f_symbolic(self, x, u, d, ops):
        return cartpole(x, u, ops)

    def constraints(self, x, u, d):
        return np.array([x[0] - 0.3, -x[0] - 0.3])

    def constraints_symbolic(self, x, u, d, ops):
        return [x[0] - 0.3, -x[0] - 0.3]


def casadi_cartpole(**kw):
    x, u = ca.SX.sym("x", 4), ca.SX.sym("u", 1)
    f = ca.Function("f", [x, u], [ca.vertcat(*cartpole(x, u, ca))])
    g = ca.Function("g", [x, u], [ca.vertcat(x[0] - 0.3, -x[0] - 0.3)])
    h = ca.Function("h", [x, u], [x[0] + L_POLE * ca.sin(x[2])])
    return Model.from_casadi(f, nx=4, nu=1, ts=TS, u_lb=[-10.0], u_ub=[10.0], g=g, h=h,
                             constraint_names=["p_hi", "p_lo"], soft_constraints=[True, True],
                             output_names=["tip"], **kw)


X0_CP = np.array([0.0, 0.0, 0.25, 0.0])


@pytest.mark.parametrize("evaluation", ["compiled", "jit", "numpy"])
def test_casadi_cartpole_gives_the_hand_written_models_plans(evaluation):
    cm, hm = casadi_cartpole(), HandCartPole()
    assert isinstance(cm, CasadiModel) and cm.ng == 2 and cm.output_names == ["tip"]
    a = LTVMPC(cm, horizon=20, Q=Q_CP, R=R_CP, evaluation=evaluation)
    b = LTVMPC(hm, horizon=20, Q=Q_CP, R=R_CP, evaluation="compiled")
    assert a.evaluation == evaluation
    ra, rb = simulate(a, Plant(cm), X0_CP, 40), simulate(b, Plant(hm), X0_CP, 40)
    assert not any(ra.fallback) and not any(rb.fallback)
    assert np.abs(ra.x[:, 0]).max() > 0.25  # the cart-position rows are active (soft, with slack)
    # the same QPs up to rounding (numpy: the exact Jacobians against the compiled ones)
    np.testing.assert_allclose(ra.u, rb.u, atol=1e-7)
    np.testing.assert_allclose(ra.x, rb.x, atol=1e-8)
    assert np.abs(ra.x[-1, 2:]).max() < 0.05  # pole upright and still


def test_casadi_cartpole_in_the_nmpc():
    cm, hm = casadi_cartpole(), HandCartPole()
    a, b = NMPC(cm, horizon=15, Q=Q_CP, R=R_CP), NMPC(hm, horizon=15, Q=Q_CP, R=R_CP)
    x = X0_CP.copy()
    for _ in range(3):
        pa, pb = a.step(x), b.step(x)
        assert pa.ok and pb.ok
        np.testing.assert_allclose(pa.U, pb.U, atol=1e-5)  # (IPOPT tol 1e-8 on the same NLP)
        np.testing.assert_allclose(pa.X, pb.X, atol=1e-6)
        x = cm.step(x, pa.u, np.zeros(0))


def test_casadi_model_numeric_parts_are_exact_and_checked():
    cm = casadi_cartpole()
    rng = np.random.default_rng(1)
    x, u, d = rng.normal(size=4) * 0.3, rng.normal(size=1), np.zeros(0)
    np.testing.assert_allclose(cm.f(x, u, d), cartpole(x, u, np), rtol=1e-14)
    np.testing.assert_allclose(cm.step(x, u, d), x + TS * np.array(cartpole(x, u, np)), rtol=1e-14)
    A, B, c = cm.linearize(x, u, d)
    Afd, Bfd, _ = Model.linearize(cm, x, u, d)  # the base class's finite differences of the same step
    np.testing.assert_allclose(A, Afd, atol=1e-7)
    np.testing.assert_allclose(B, Bfd, atol=1e-7)
    np.testing.assert_allclose(A @ x + B @ u + c, cm.step(x, u, d), atol=1e-14)
    X, U = rng.normal(size=(5, 4)) * 0.3, rng.normal(size=(5, 1))
    Ab, Bb, cb = cm.linearize_batch(X, U, np.zeros((5, 0)))
    gb, Gxb, Gub = cm.constraint_jacobians_batch(X, U, np.zeros((5, 0)))
    for j in range(5):
        Aj, Bj, cj = cm.linearize(X[j], U[j], d)
        gj, Gxj, Guj = cm.constraint_jacobians(X[j], U[j], d)
        np.testing.assert_allclose(Ab[j], Aj, atol=1e-14)
        np.testing.assert_allclose(Bb[j], Bj, atol=1e-14)
        np.testing.assert_allclose(cb[j], cj, atol=1e-14)
        np.testing.assert_allclose(gb[j], gj, atol=1e-14)
        np.testing.assert_allclose(Gxb[j], Gxj, atol=1e-14)
        np.testing.assert_allclose(Gub[j], Guj, atol=1e-14)
    np.testing.assert_allclose(cm.outputs(x, u, d), [x[0] + L_POLE * np.sin(x[2])], rtol=1e-14)
    sym = cm.outputs_symbolic(ca.SX.sym("x", 4), ca.SX.sym("u", 1), ca.SX.sym("d", 1), ca)
    assert len(sym) == 1


def test_casadi_discrete_step_with_disturbance():
    """A discrete CasADi step (RK4 of a damped pendulum) with a disturbance torque: the step is f itself."""
    x, u, d = ca.SX.sym("x", 2), ca.SX.sym("u", 1), ca.SX.sym("d", 1)
    rhs = ca.Function("rhs", [x, u, d], [ca.vertcat(x[1], -9.81 * ca.sin(x[0]) - 0.1 * x[1] + u[0] + d[0])])
    k1 = rhs(x, u, d)
    k2 = rhs(x + TS / 2 * k1, u, d)
    k3 = rhs(x + TS / 2 * k2, u, d)
    k4 = rhs(x + TS * k3, u, d)
    F = ca.Function("F", [x, u, d], [x + TS / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
    m = Model.from_casadi(F, nx=2, nu=1, nd=1, ts=TS, u_lb=[-5.0], u_ub=[5.0], discrete=True,
                          state_names=["theta", "omega"])
    xv, uv, dv = np.array([0.3, -0.2]), np.array([0.5]), np.array([0.2])
    np.testing.assert_allclose(m.step(xv, uv, dv), np.asarray(F(xv, uv, dv)).ravel(), rtol=1e-15)
    ctrl = LTVMPC(m, horizon=15, Q=[10.0, 1.0], R=[0.1], evaluation="compiled")
    res = simulate(ctrl, Plant(m), [0.5, 0.0], 60, disturbance=lambda t: np.full((15, 1), 0.2))
    assert ctrl.evaluation == "compiled" and not any(res.fallback)
    assert abs(res.x[-1, 0]) < 0.05  # held near upright... near 0 against the known disturbance


def test_from_casadi_refuses_mismatched_functions():
    x, u = ca.SX.sym("x", 3), ca.SX.sym("u", 1)
    f = ca.Function("f", [x, u], [ca.vertcat(x[1], x[2], u)])
    with pytest.raises(ConfigurationError, match="input 0 .x. must be a column of 4"):
        Model.from_casadi(f, nx=4, nu=1, ts=0.1, u_lb=[-1], u_ub=[1])
    with pytest.raises(ConfigurationError, match=r"\(x, u, d\)"):
        Model.from_casadi(f, nx=3, nu=1, nd=1, ts=0.1, u_lb=[-1], u_ub=[1])
    with pytest.raises(ConfigurationError, match="casadi.Function"):
        Model.from_casadi(lambda x, u: x, nx=3, nu=1, ts=0.1, u_lb=[-1], u_ub=[1])
    g = ca.Function("g", [x, u], [ca.vertcat(x[0] - 1, u - 1)])
    with pytest.raises(ConfigurationError, match="constraint_names must have 2"):
        Model.from_casadi(f, nx=3, nu=1, ts=0.1, u_lb=[-1], u_ub=[1], g=g, constraint_names=["a"])


# ------------------------------------------------------------------------------------------ StateSpace
def double_integrator(**kw):
    return control.ss([[0.0, 1.0], [0.0, 0.0]], [[0.0, 0.0], [1.0, 0.5]], [[1.0, 0.0]], [[0.0, 0.0]],
                      states=["pos", "vel"], inputs=["force", "wind"], outputs=["y"], **kw)


def test_continuous_statespace_is_zero_order_hold_discretised_and_drives_a_controller():
    sysc = double_integrator()
    m = LinearModel.from_statespace(sysc, 0.1, u_lb=[-1.0], u_ub=[1.0], disturbances=["wind"])
    assert isinstance(m, StateSpaceModel) and (m.nx, m.nu, m.nd) == (2, 1, 1)
    assert m.state_names == ["pos", "vel"] and m.input_names == ["force"] and m.output_names == ["y"]
    # zero-order hold: [[A, B], [0, 0]] exponentiated over ts (independent of control.sample_system)
    Mexp = scipy.linalg.expm(np.block([[np.asarray(sysc.A), np.asarray(sysc.B)], [np.zeros((2, 4))]]) * 0.1)
    np.testing.assert_allclose(m.A, Mexp[:2, :2], atol=1e-14)
    np.testing.assert_allclose(m.B, Mexp[:2, 2:3], atol=1e-14)
    np.testing.assert_allclose(m.E, Mexp[:2, 3:4], atol=1e-14)
    np.testing.assert_allclose(m.outputs([2.0, 3.0], [0.0], [0.0]), [2.0])
    ctrl = LTVMPC(m, horizon=20, Q=[10.0, 1.0], R=[0.1])
    res = simulate(ctrl, Plant(m), [1.0, 0.0], 80)
    assert not any(res.fallback) and np.abs(res.u).max() <= 1.0 + 1e-9
    assert np.abs(res.u).max() > 0.99  # the input bound is active at the start
    assert np.abs(res.x[-1]).max() < 1e-2


def test_discrete_statespace_is_taken_at_its_dt():
    sysd = control.sample_system(double_integrator(), 0.2, method="zoh")
    m = LinearModel.from_statespace(sysd, u_lb=[-1.0, -1.0], u_ub=[1.0, 1.0])
    assert m.ts == 0.2 and (m.nu, m.nd) == (2, 0) and m.input_names == ["force", "wind"]
    np.testing.assert_allclose(m.A, sysd.A)
    np.testing.assert_allclose(m.B, sysd.B)
    assert LinearModel.from_statespace(sysd, 0.2, u_lb=[-1, -1], u_ub=[1, 1]).ts == 0.2
    ctrl = LTVMPC(m, horizon=10, Q=[10.0, 1.0], R=[0.1, 0.1])
    res = simulate(ctrl, Plant(m), [1.0, 0.0], 40)
    assert not any(res.fallback) and np.abs(res.x[-1]).max() < 1e-2
    with pytest.raises(ConfigurationError, match="dt = 0.2, but ts = 0.1"):
        LinearModel.from_statespace(sysd, 0.1, u_lb=[-1, -1], u_ub=[1, 1])
    with pytest.raises(ConfigurationError, match="continuous.*pass ts"):
        LinearModel.from_statespace(double_integrator(), u_lb=[-1], u_ub=[1], disturbances=[1])
    with pytest.raises(ConfigurationError, match="'gust' is not an input"):
        LinearModel.from_statespace(double_integrator(), 0.1, u_lb=[-1], u_ub=[1], disturbances=["gust"])
    with pytest.raises(ConfigurationError, match="needs a control.StateSpace"):
        LinearModel.from_statespace(control.tf([1], [1, 1]), 0.1, u_lb=[-1], u_ub=[1])


# ------------------------------------------------------------------------------------------ NonlinearIOSystem
def pendulum_update(t, x, u, params):
    """Discrete pendulum step (explicit Euler at params['ts']) with gravity params['g'] and damping."""
    h, g = params["ts"], params["g"]
    return np.array([x[0] + h * x[1], x[1] + h * (-g * np.sin(x[0]) - 0.2 * x[1] + u[0])])


def test_discrete_nonlinear_iosystem_drives_a_controller():
    sys = control.nlsys(pendulum_update, None, inputs=["tau"], states=["theta", "omega"], outputs=["theta", "omega"],
                        dt=TS, params={"ts": TS, "g": 9.81})
    m = Model.from_iosys(sys, u_lb=[-3.0], u_ub=[3.0], params={"g": 3.0})
    assert m.ts == TS and m.state_names == ["theta", "omega"] and m.input_names == ["tau"]
    x, u = np.array([0.4, -0.3]), np.array([0.7])
    np.testing.assert_array_equal(m.step(x, u, np.zeros(0)), pendulum_update(0, x, u, {"ts": TS, "g": 3.0}))
    np.testing.assert_array_equal(m.outputs(x, u, np.zeros(0)), x)
    ctrl = LTVMPC(m, horizon=15, Q=[10.0, 1.0], R=[0.1], evaluation="numpy")
    res = simulate(ctrl, Plant(m), [2.5, 0.0], 100)  # from 143 deg, against the input bound
    assert not any(res.fallback) and np.abs(res.u).max() > 2.99
    assert np.abs(res.x[-1]).max() < 1e-2
    with pytest.raises(ConfigurationError, match="dt = 0.05, but ts = 0.1"):
        Model.from_iosys(sys, 0.1, u_lb=[-3.0], u_ub=[3.0])
    with pytest.raises(ConfigurationError, match="needs a control.NonlinearIOSystem"):
        Model.from_iosys(object(), 0.1, u_lb=[-3.0], u_ub=[3.0])


def test_continuous_nonlinear_iosystem_is_f_with_its_params():
    def rhs(t, x, u, params):
        return np.array([x[1], -params["g"] * np.sin(x[0]) + u[0] + u[1]])

    sys = control.nlsys(rhs, None, inputs=["tau", "gust"], states=2, outputs=2, params={"g": 9.81})
    m = Model.from_iosys(sys, TS, u_lb=[-5.0], u_ub=[5.0], disturbances=["gust"],
                         constraints=lambda x, u, d: np.array([x[1] - 2.0]), constraint_names=["rate"],
                         soft_constraints=[True])
    assert (m.nx, m.nu, m.nd, m.ng) == (2, 1, 1, 1)
    x, u, d = np.array([0.4, -0.3]), np.array([0.7]), np.array([0.1])
    np.testing.assert_array_equal(m.f(x, u, d), rhs(0, x, np.array([0.7, 0.1]), {"g": 9.81}))
    np.testing.assert_allclose(m.step(x, u, d), x + TS * m.f(x, u, d))
    assert Plant(m).integrator == "rk4"
    ctrl = LTVMPC(m, horizon=15, Q=[10.0, 1.0], R=[0.1], evaluation="numpy")
    res = simulate(ctrl, Plant(m), [0.5, 0.0], 60)
    assert not any(res.fallback) and np.abs(res.x[-1]).max() < 1e-2


# ------------------------------------------------------------------------------------------ controller out
def plant_system(plant, model, name="plant", disturbance=None):
    """The plant as a discrete python-control system: state = plant state, output = that state."""
    ts = model.ts
    if disturbance is None:
        upd = lambda t, x, u, p: plant.advance(x, u, t, ts)
        inputs = list(model.input_names)
    else:
        upd = lambda t, x, u, p: plant.advance(x, u[:model.nu], t, ts)
        inputs = list(model.input_names) + [disturbance]
    return control.nlsys(upd, lambda t, x, u, p: x, inputs=inputs, outputs=list(model.state_names),
                         states=model.nx, dt=ts, name=name)


def test_to_iosystem_closes_a_loop_that_equals_simulate():
    cm = casadi_cartpole()
    ctrl = LTVMPC(cm, horizon=20, Q=Q_CP, R=R_CP, evaluation="compiled")
    plant = Plant(cm)
    csys = to_iosystem(ctrl)
    N = ctrl.horizon
    assert csys.dt == TS and csys.ninputs == 4 and csys.noutputs == 1
    assert csys.nstates == 1 + (N + 1) * 4 + N
    loop = control.interconnect([plant_system(plant, cm), csys], inputs=[], outputs=cm.state_names + cm.input_names)
    K = 40
    resp = control.input_output_response(loop, TS * np.arange(K), 0, np.concatenate([X0_CP, np.zeros(csys.nstates)]))
    ref = simulate(ctrl, plant, X0_CP, K)
    y = np.asarray(resp.outputs)
    np.testing.assert_allclose(y[:4].T, ref.x[:K], atol=1e-9, rtol=0)
    np.testing.assert_allclose(y[4:].T, ref.u, atol=1e-9, rtol=0)
    # the controller's state at sample k is the plan [u, X, U] of the step at k - 1 (zeros at k = 0: none)
    Z = np.asarray(resp.states)[4:]
    assert not Z[:, 0].any()
    np.testing.assert_allclose(Z[0, 1:], ref.u[:-1, 0], atol=1e-9, rtol=0)
    np.testing.assert_allclose(Z[1:5, 1:].T, ref.x[:K - 1], atol=1e-9, rtol=0)  # X[0]: the state it started from
    assert np.abs(ref.x[:, 0]).max() > 0.25 and np.abs(ref.x[-1, 2:]).max() < 0.05
    from ltvmpc.observer import OffsetFreeController
    with pytest.raises(ConfigurationError, match="LTVMPC or NMPC, got OffsetFreeController"):
        to_iosystem(OffsetFreeController(ctrl))


def test_to_iosystem_of_the_nmpc_equals_simulate():
    cm = casadi_cartpole()
    ctrl = NMPC(cm, horizon=10, Q=Q_CP, R=R_CP)
    plant = Plant(cm)
    csys = to_iosystem(ctrl)
    loop = control.interconnect([plant_system(plant, cm), csys], inputs=[], outputs=cm.state_names + cm.input_names)
    K = 15
    resp = control.input_output_response(loop, TS * np.arange(K), 0, np.concatenate([X0_CP, np.zeros(csys.nstates)]))
    ref = simulate(ctrl, plant, X0_CP, K)
    np.testing.assert_allclose(np.asarray(resp.outputs)[4:].T, ref.u, atol=1e-9, rtol=0)


def test_to_iosystem_with_a_disturbance_input_and_rate_terms():
    """A StateSpace model with a wind input: the controller system takes it as an input (held over the
    horizon, as simulate's disturbance='hold'), and the rate weight reads the previous input."""
    m = LinearModel.from_statespace(double_integrator(), 0.1, u_lb=[-1.0], u_ub=[1.0], disturbances=["wind"])
    ctrl = LTVMPC(m, horizon=15, Q=[10.0, 1.0], R=[0.1], R_delta=[1.0], solver="piqp")
    wind = 0.3
    plant = Plant(m, disturbance=lambda t: np.full((np.size(t), 1), wind))
    csys = to_iosystem(ctrl)
    assert csys.input_labels == ["pos", "vel", "wind"]
    loop = control.interconnect([plant_system(plant, m, disturbance="wind"), csys], inputs=["wind"],
                                outputs=m.state_names + m.input_names)
    K = 50
    resp = control.input_output_response(loop, 0.1 * np.arange(K), wind, np.concatenate([[1.0, 0.0],
                                                                                          np.zeros(csys.nstates)]))
    ref = simulate(ctrl, plant, [1.0, 0.0], K, disturbance="hold")
    y = np.asarray(resp.outputs)
    np.testing.assert_allclose(y[:2].T, ref.x[:K], atol=1e-9, rtol=0)
    np.testing.assert_allclose(y[2:].T, ref.u, atol=1e-9, rtol=0)
    assert abs(ref.u[-1, 0] + 0.5 * wind) < 1e-2  # holding against the wind


# ------------------------------------------------------------------------------------------ observer defaults
def three_state_model():
    A = [[1.0, 0.1, 0.0], [0.0, 1.0, 0.1], [0.0, 0.0, 0.9]]
    return LinearModel(A, [[0.0], [0.0], [0.1]], 0.1, [-2.0], [2.0], E=[[0.0], [0.0], [0.1]])


def test_disturbance_ekf_defaults_are_sized_by_the_model():
    """Regression: the defaults were the UAM's two states, process_std=(1e-6, 1e-4): a broadcast error on
    any model with nx != 2."""
    from ltvmpc.observer import DisturbanceEKF, OffsetFreeController
    m = three_state_model()
    ekf = DisturbanceEKF(m)
    np.testing.assert_allclose(np.sqrt(np.diag(ekf.Qw)), [1e-6, 1e-6, 1e-4, 0.05])  # driven: the third state
    ctrl = OffsetFreeController(LTVMPC(m, horizon=10, Q=[1.0, 1.0, 1.0], R=[0.1]))
    plant = Plant(m, disturbance=lambda t: np.full((np.size(t), 1), 0.5))
    res = simulate(ctrl, plant, [0.5, 0.0, 0.0], 150, noise_std=1e-4)
    assert not any(res.fallback)
    assert abs(ctrl.d_hat[0] - 0.5) < 0.02 and np.abs(res.x[-1]).max() < 1e-2  # offset-free
    with pytest.raises(ShapeError, match="process_std must be one number or nx = 3"):
        DisturbanceEKF(m, process_std=(1e-6, 1e-4))


def test_disturbance_ekf_default_for_the_uam_is_unchanged():
    from ltvmpc.uam import UAMPipeModel
    from ltvmpc.observer import DisturbanceEKF
    np.testing.assert_array_equal(np.sqrt(np.diag(DisturbanceEKF(UAMPipeModel()).Qw))[:2], [1e-6, 1e-4])


# ------------------------------------------------------------------------------------------ simulate(u_prev=)
def test_simulate_takes_the_first_previous_input():
    m = three_state_model()
    ctrl = LTVMPC(m, horizon=10, Q=[1.0, 1.0, 1.0], R=[0.1], du_max=0.1, solver="piqp")
    a = simulate(ctrl, Plant(m), [0.5, 0.0, 0.0], 3, u_prev=[1.5])
    assert abs(a.u[0, 0] - 1.5) <= 0.1 + 1e-9  # within du_max of the given previous input
    b = simulate(ctrl, Plant(m), [0.5, 0.0, 0.0], 3)
    assert abs(b.u[0, 0]) <= 0.1 + 1e-9  # default: the operating point's input, 0
    ctrl.reset()
    np.testing.assert_allclose(a.u[0], ctrl.step([0.5, 0.0, 0.0], u_prev=[1.5]).u, atol=1e-12)
    with pytest.raises(ShapeError, match="u_prev"):
        simulate(ctrl, Plant(m), [0.5, 0.0, 0.0], 3, u_prev=[1.0, 2.0])


# ------------------------------------------------------------------------------------------ auto's fallback
def test_auto_evaluation_warns_once_when_it_falls_back_to_finite_differences():
    class OwnStep(Model):
        def __init__(self):
            super().__init__(1, 1, 0, 0.1, [-1.0], [1.0])

        def step(self, x, u, d):
            return 0.9 * np.asarray(x) + 0.1 * np.asarray(u)

    m = OwnStep()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ctrl = LTVMPC(m, horizon=5)  # the constructor says it, at the user's line
        LTVMPC(OwnStep(), horizon=5)  # once per model class
        LTVMPC(m, horizon=5, evaluation="numpy")  # asked for: no warning
        assert not warn_auto_evaluation(m, "auto", ctrl.evaluation)
    assert ctrl.evaluation == "numpy"
    fd = [w for w in caught if issubclass(w.category, FiniteDifferenceWarning)]
    assert len(fd) == 1 and fd[0].filename == __file__
    assert "step_symbolic" in str(fd[0].message) and "OwnStep" in str(fd[0].message)

    class OnlyF(Model):
        def __init__(self):
            super().__init__(1, 1, 0, 0.1, [-1.0], [1.0], constraint_names=["r"])

        def f(self, x, u, d):
            return -np.asarray(x) + np.asarray(u)

        def constraints(self, x, u, d):
            return np.array([x[0] - 1.0])

    msg = finite_difference_fallback(OnlyF())
    assert msg is not None and "f_symbolic" in msg and "constraints_symbolic" in msg
    assert not warn_auto_evaluation(OnlyF(), "numpy", "numpy")  # asked for: no warning
    assert finite_difference_fallback(HandCartPole()) is None  # compiles
    assert finite_difference_fallback(casadi_cartpole()) is None
    assert finite_difference_fallback(three_state_model()) is None  # constant stage data


def test_the_interop_page_runs_as_written():
    import sys
    from pathlib import Path
    docs = Path(__file__).resolve().parents[1] / "docs"
    sys.path.insert(0, str(docs))
    from _tutorial import run_page
    with warnings.catch_warnings():
        warnings.simplefilter("error", FiniteDifferenceWarning)  # the page asks for numpy where it means it
        ns = run_page(docs / "interop.md")
    assert np.abs(ns["res"].x[-1, 2:]).max() < 0.05 and ns["ctrl"].evaluation == "compiled"
    assert np.abs(ns["resp"].outputs[4] - ns["ref"].u[:, 0]).max() < 1e-9
    assert ns["model"].nd == 1 and ns["pend"].input_names == ["torque"]
    index = (docs / "index.md").read_text()
    assert "\ninterop\n" in index  # in the user guide's toctree
