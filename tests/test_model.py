"""UAM model: analytic Jacobians against central finite differences, physics values, parameter checks."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ltvmpc import ConfigurationError, Model
from ltvmpc.uam import UAMParams, UAMPipeModel
from ltvmpc.models.base import _central_jacobian

angles = st.floats(-0.6, 0.6)
rates = st.floats(-3.0, 3.0)
thrust = st.floats(-10, 10)
torque = st.floats(-1.0, 1.0)
force = st.floats(0.0, 8.0)


normal = st.sampled_from(["paper", "physical"])


@settings(max_examples=60, deadline=None)
@given(angles, rates, thrust, torque, torque, force, normal)
def test_dynamics_jacobian_matches_finite_differences(th, w, F, t2, t3, fd, nf):
    m = UAMPipeModel(UAMParams(normal_force=nf))
    x, u, d = np.array([th, w]), np.array([F, t2, t3]), np.array([fd])
    A, B, c = m.linearize(x, u, d)
    J = _central_jacobian(lambda z: m.step(z[:2], z[2:], d), np.r_[x, u], 2)
    np.testing.assert_allclose(A, J[:, :2], rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(B, J[:, 2:], rtol=1e-6, atol=1e-7)
    # affine term: the linear model is exact at the linearisation point
    np.testing.assert_allclose(A @ x + B @ u + c, m.step(x, u, d), atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(angles, rates, thrust, torque, torque, force, normal)
def test_constraint_jacobian_matches_finite_differences(th, w, F, t2, t3, fd, nf):
    m = UAMPipeModel(UAMParams(normal_force=nf))
    x, u, d = np.array([th, w]), np.array([F, t2, t3]), np.array([fd])
    g, Gx, Gu = m.constraint_jacobians(x, u, d)
    fd_g, fd_Gx, fd_Gu = Model.constraint_jacobians(m, x, u, d)  # base-class finite differences
    np.testing.assert_allclose(g, fd_g, atol=1e-12)
    np.testing.assert_allclose(Gx, fd_Gx, rtol=1e-6, atol=1e-5)
    np.testing.assert_allclose(Gu, fd_Gu, rtol=1e-6, atol=1e-5)


def test_batch_equals_single_point(uam):
    rng = np.random.default_rng(1)
    X = rng.uniform(-0.5, 0.5, (5, 2))
    U = rng.uniform(-1, 1, (5, 3))
    D = rng.uniform(0, 6, (5, 1))
    A, B, c = uam.linearize_batch(X, U, D)
    g, Gx, Gu = uam.constraint_jacobians_batch(X, U, D)
    for j in range(5):
        a, b, cc = Model.linearize(uam, X[j], U[j], D[j])
        np.testing.assert_allclose(A[j], a, atol=1e-6)
        np.testing.assert_allclose(B[j], b, atol=1e-6)
        np.testing.assert_allclose(c[j], cc, atol=1e-6)
        np.testing.assert_allclose(g[j], uam.constraints(X[j], U[j], D[j]))


def test_continuous_linearisation_is_spec_values(uam):
    A, B, _ = uam.linearize(np.zeros(2), np.zeros(3), np.zeros(1))
    Ac, Bc = (A - np.eye(2)) / uam.ts, B / uam.ts
    np.testing.assert_allclose(Ac, [[0, 1], [19.62, 0]], atol=1e-12)  # +g/L: inverted pendulum
    np.testing.assert_allclose(Bc, [[0, 0, 0], [0.2, 8.660254, 8.660254]], atol=1e-6)  # Table 1, mL = 5


def test_margins_match_the_papers_formulas(uam):
    p = uam.params
    x, u, d = np.array([0.2, 0.0]), np.array([1.0, 0.3, -0.2]), np.array([3.0])
    g1, g2, g3, g4 = uam.margins(x, u, d)
    fn0 = p.m * p.g * np.cos(0.2) + 3.0 * np.sin(p.theta_1 + 0.2)
    fn = fn0 + 0.5 * np.sin(p.theta_s) / p.R_w
    ft = p.m * p.g * np.sin(0.2) + 1.0 + 0.1 * np.cos(p.theta_s) / p.R_w + 3.0 * np.cos(p.theta_1 + 0.2)
    b = p.mu * p.R_w * fn0 / (2 * np.cos(p.theta_s))
    np.testing.assert_allclose([g1, g2, g3, g4], [fn, abs(ft) - np.tan(p.gamma_s) * fn, 0.3 - b, 0.2 - b])
    assert 0.84 < b < 0.87  # the spec's "about 0.85 N m"


def test_no_slip_margin_tightens_hard_rows_only():
    tight, loose = UAMPipeModel(no_slip_margin=0.1), UAMPipeModel(no_slip_margin=0.0)
    x, u, d = np.array([0.1, 0.0]), np.zeros(3), np.array([2.0])
    gt, gl = tight.constraints(x, u, d), loose.constraints(x, u, d)
    np.testing.assert_allclose(gt[:3], gl[:3])
    np.testing.assert_allclose(gt[3:], 0.9 * gl[3:])
    np.testing.assert_allclose(tight.margins(x, u, d), loose.margins(x, u, d))


@pytest.mark.parametrize("field,value", [("m", -1.0), ("m", np.nan), ("mu", -0.1), ("L", 0.0),
                                         ("theta_s", 2.0), ("F_min", 20.0)])
def test_bad_parameters_raise(field, value):
    with pytest.raises(ConfigurationError, match=field):
        UAMParams(**{field: value})


def test_finite_difference_fallback_for_user_model():
    class Pendulum(Model):
        def __init__(self):
            super().__init__(nx=2, nu=1, nd=0, ts=0.01, u_lb=[-1], u_ub=[1])

        def f(self, x, u, d):
            return np.array([x[1], 9.81 * np.sin(x[0]) + u[0]])

    m = Pendulum()
    A, B, c = m.linearize(np.array([0.3, 0.1]), np.array([0.2]), np.zeros(0))
    np.testing.assert_allclose(A, [[1, 0.01], [0.01 * 9.81 * np.cos(0.3), 1]], atol=1e-8)
    np.testing.assert_allclose(B, [[0], [0.01]], atol=1e-8)


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 9), st.integers(0, 2 ** 31 - 1), normal)
def test_fused_linearisation_equals_the_separate_calls(n, seed, nf):
    m = UAMPipeModel(UAMParams(normal_force=nf), no_slip_margin=0.02)
    rng = np.random.default_rng(seed)
    X = rng.uniform(-0.6, 0.6, (n, 2))
    U = rng.uniform(-1, 1, (n, 3))
    D = rng.uniform(0, 8, (n, 1))
    fused = m.linearize_all(X, U, D)
    separate = Model.linearize_all(m, X, U, D)
    for a, b in zip(fused, separate):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)


def test_physical_normal_force_has_the_wind_sign_and_the_centripetal_term():
    """With the corrected gravity sign the wind at theta_1 lifts the tilted vehicle (-F_D sin(theta_1 +
    theta)), and the circular motion round the pipe takes m L theta_dot^2 from the normal force."""
    p = UAMParams(normal_force="physical")
    x, d = np.array([0.3, 0.8]), np.array([5.0])
    want = p.m * p.g * np.cos(0.3) - 5.0 * np.sin(p.theta_1 + 0.3) - p.m * p.L * 0.8 ** 2
    assert np.isclose(UAMPipeModel(p).normal_force0(x, d), want)
    paper = UAMParams()
    assert np.isclose(UAMPipeModel(paper).normal_force0(x, d),
                      paper.m * paper.g * np.cos(0.3) + 5.0 * np.sin(paper.theta_1 + 0.3))
    with pytest.raises(ConfigurationError, match="normal_force"):
        UAMParams(normal_force="exact")


def test_paper_model_controller_on_the_physical_plant_and_the_margin_that_covers_it():
    """Case 1 (10 s, clarabel): a controller with the paper's normal force keeps the physical plant within
    its no-slip bound only from no_slip_margin = 0.04 (0.01 leaves 0.020 N m, 0.03 leaves 0.007 N m); a
    controller with the physical model needs no more than the default 0.01. (README, "Model notes".)"""
    from normal_force_margin import worst_slip  # examples/normal_force_margin.py (the README's table)
    assert worst_slip(1, "paper", 0.01, 10.0) > 0.015
    assert worst_slip(1, "paper", 0.04, 10.0) < 0.0
    assert worst_slip(1, "physical", 0.01, 10.0) < 0.0
