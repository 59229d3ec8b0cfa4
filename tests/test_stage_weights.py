"""Stage weights Q_k, R_k: given per stage at construction and changed at run time (step(Q=, R=)), on every
backend and fast path, with the NMPC as the reference; bad weights refused before anything changes."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))

import cartpole  # noqa: E402
from ltvmpc import LTVMPC, NMPC, ConfigurationError, LinearModel, NonFiniteError, ShapeError  # noqa: E402

N = 8
#: the backends, each with tolerances of 1e-9 (daqp is an exact active-set method, riccati's default is 1e-9)
BACKENDS = {
    "clarabel": dict(solver_options={"tol_gap_abs": 1e-10, "tol_gap_rel": 0.0, "tol_feas": 1e-10}),
    "osqp": dict(solver_options={"eps_abs": 1e-9, "eps_rel": 0.0, "max_iter": 100000}),
    "piqp": dict(solver_options={"eps_abs": 1e-9, "eps_rel": 0.0}),
    "proxsuite": dict(solver_options={"eps_abs": 1e-9, "eps_rel": 0.0}),
    "daqp": dict(formulation="condensed"),
    "riccati": dict(),
}
#: plans of QPs solved to 1e-9 agree to this (the Hessians here have condition numbers below 1e3)
PLAN_TOL = 1e-5


def _linear() -> LinearModel:
    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    B = np.array([[0.005], [0.1]])
    return LinearModel(A, B, 0.1, [-1.0], [1.0], x_lb=[-0.3, -np.inf], x_ub=[1.5, np.inf])


def _stacks(nx: int, nu: int, scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Weights that differ from stage to stage (one with an off-diagonal entry)."""
    Q = np.stack([np.diag(scale * (1.0 + 0.5 * k) * np.linspace(1.0, 2.0, nx)) for k in range(N)])
    Q[2, 0, 1] = Q[2, 1, 0] = 0.3 * Q[2, 0, 0]
    R = np.stack([np.eye(nu) * scale * (0.2 + 0.1 * k) for k in range(N)])
    return Q, R


@pytest.mark.parametrize("solver", list(BACKENDS))
def test_a_constant_stack_gives_exactly_the_numbers_of_one_matrix(solver):
    m, P = _linear(), np.diag([3.0, 2.0])
    Q, R = np.diag([1.0, 0.5]), np.array([[0.1]])
    one = LTVMPC(m, N, Q=Q, R=R, P=P, solver=solver, **BACKENDS[solver])
    stack = LTVMPC(m, N, Q=np.broadcast_to(Q, (N, 2, 2)), R=np.broadcast_to(R, (N, 1, 1)), P=P, solver=solver,
                   **BACKENDS[solver])
    assert one.native_step == stack.native_step
    x = np.array([1.0, 0.0])
    for k in range(4):
        a, b = one.step(x, x_ref=[0.2 * k, 0.0]), stack.step(x, x_ref=[0.2 * k, 0.0])
        assert a.status == b.status == "optimal"
        np.testing.assert_array_equal(a.U, b.U)
        np.testing.assert_array_equal(a.X, b.X)
        x = a.X[1]


def test_the_qp_holds_each_stages_weights():
    m = _linear()
    Q, R = _stacks(2, 1)
    ctrl = LTVMPC(m, N, Q=Q, R=R, P=np.eye(2))
    x_ref = np.linspace(0.0, 1.0, 2 * (N + 1)).reshape(N + 1, 2)
    u_ref = np.linspace(-0.5, 0.5, N)[:, None]
    qp = ctrl.next_qp(np.zeros(2), x_ref=x_ref, u_ref=u_ref)
    L = ctrl.qp
    Pd = qp.P.toarray()
    for k in range(N):
        np.testing.assert_array_equal(Pd[np.ix_(L.ix[k], L.ix[k])], 2.0 * Q[k])
        np.testing.assert_array_equal(Pd[np.ix_(L.iu[k], L.iu[k])], 2.0 * R[k])
        np.testing.assert_allclose(qp.q[L.ix[k]], -2.0 * Q[k] @ x_ref[k], rtol=1e-14)
        np.testing.assert_allclose(qp.q[L.iu[k]], -2.0 * R[k] @ u_ref[k], rtol=1e-14)
    # the terminal LQR uses the last stage's weights
    np.testing.assert_array_equal(ctrl.Q, Q[-1])
    last = LTVMPC(m, N, Q=Q[-1], R=R[-1])
    np.testing.assert_allclose(LTVMPC(m, N, Q=Q, R=R).P, last.P, rtol=1e-12)


@pytest.mark.parametrize("solver", list(BACKENDS))
def test_per_stage_weights_give_the_nmpc_plan_on_a_linear_model(solver):
    m, P = _linear(), np.diag([3.0, 2.0])
    Q, R = _stacks(2, 1)
    ref = NMPC(m, N, Q=Q, R=R, P=P, tol=1e-10)
    ctrl = LTVMPC(m, N, Q=Q, R=R, P=P, solver=solver, **BACKENDS[solver])
    x = np.array([1.2, -0.5])
    want, got = ref.step(x, x_ref=[0.1, 0.0]), ctrl.step(x, x_ref=[0.1, 0.0])
    assert got.status == "optimal"
    np.testing.assert_allclose(got.U, want.U, atol=PLAN_TOL)
    # and they matter: the held weights of stage 0 give another plan
    held = LTVMPC(m, N, Q=Q[0], R=R[0], P=P, solver=solver, **BACKENDS[solver]).step(x, x_ref=[0.1, 0.0])
    assert np.abs(held.U - got.U).max() > 100 * PLAN_TOL


@pytest.mark.parametrize("solver", list(BACKENDS))
def test_a_run_time_change_equals_a_controller_built_with_those_weights(solver):
    m, P = _linear(), np.diag([3.0, 2.0])
    Q, R = _stacks(2, 1)
    Q2, R2 = _stacks(2, 1, scale=3.0)
    built = LTVMPC(m, N, Q=Q2, R=R2, P=P, solver=solver, **BACKENDS[solver])
    changed = LTVMPC(m, N, Q=Q, R=R, P=P, solver=solver, **BACKENDS[solver])
    native = changed.native_step
    x = np.array([1.0, 0.0])
    changed.step(x)  # (with the construction's weights)
    changed.step(x, Q=Q2, R=R2)
    assert changed.native_step == native  # the fast path is kept
    np.testing.assert_array_equal(changed.Q_stages, Q2)
    for k in range(3):  # held from then on, and the linear model's QP does not depend on the history
        a, b = built.step(x, x_ref=[0.3, 0.0]), changed.step(x, x_ref=[0.3, 0.0])
        assert a.status == b.status == "optimal"
        np.testing.assert_allclose(b.U, a.U, atol=PLAN_TOL)
        x = a.X[1]
    # a (nu,)-diagonal and an (nx, nx) matrix are held over the horizon
    changed.step(x, Q=[2.0, 1.0], R=[0.4])
    np.testing.assert_array_equal(changed.Q_stages, np.broadcast_to(np.diag([2.0, 1.0]), (N, 2, 2)))


@pytest.mark.parametrize("kw", [dict(solver="riccati", evaluation="compiled"),
                                dict(solver="clarabel", formulation="condensed", evaluation="compiled"),
                                dict(solver="piqp", evaluation="numpy")])
def test_run_time_weights_on_a_nonlinear_model_along_the_same_trajectory(kw):
    """The compiled stage function (the native riccati call), the compiled condensed function (built with the
    construction's weights: routed off it after a change) and the NumPy linearisation: a change at the
    first step equals a controller built with the new weights, step after step."""
    model = cartpole.CartPole()
    Q, R = _stacks(4, 1)
    Q2, R2 = _stacks(4, 1, scale=2.0)
    P = np.eye(4)
    built = LTVMPC(model, N, Q=Q2, R=R2, P=P, **kw)
    changed = LTVMPC(model, N, Q=Q, R=R, P=P, **kw)
    x = np.array([0.0, 0.0, 0.3, 0.0])
    for k in range(4):
        a = built.step(x)
        b = changed.step(x, Q=Q2 if k == 0 else None, R=R2 if k == 0 else None)
        assert a.status == b.status == "optimal"
        np.testing.assert_allclose(b.U, a.U, atol=PLAN_TOL)
        x = model.step(x, a.u, np.zeros(0))
    assert changed.native_step == built.native_step


def test_the_nmpc_takes_run_time_weights():
    m, P = _linear(), np.diag([3.0, 2.0])
    Q, R = _stacks(2, 1)
    built, changed = NMPC(m, N, Q=Q, R=R, P=P, tol=1e-10), NMPC(m, N, P=P, tol=1e-10)
    x = np.array([1.2, -0.5])
    np.testing.assert_allclose(changed.step(x, Q=Q, R=R).U, built.step(x).U, atol=PLAN_TOL)


@pytest.mark.parametrize("make", [LTVMPC, NMPC])
def test_bad_weights_are_refused_naming_them_before_anything_changes(make):
    m, P = _linear(), np.eye(2)
    bad = [(dict(Q=np.ones((N + 1, 2, 2))), ShapeError, "Q"), (dict(R=np.ones((3,))), ShapeError, "R"),
           (dict(Q=[1.0, np.nan]), NonFiniteError, "Q"), (dict(R=np.full((N, 1, 1), np.inf)), NonFiniteError, "R"),
           (dict(Q=np.stack([np.eye(2)] * (N - 1) + [np.array([[1.0, 0.0], [0.5, 1.0]])])), ConfigurationError,
            r"Q\[7\]"),
           (dict(Q=np.stack([np.eye(2)] * (N - 1) + [-np.eye(2)])), ConfigurationError, "Q"),
           (dict(R=np.zeros((N, 1, 1))), ConfigurationError, "R")]
    for kw, err, name in bad:
        with pytest.raises(err, match=name):
            make(m, N, P=P, **kw)
    ctrl, fresh = make(m, N, P=P), make(m, N, P=P)
    x = np.array([1.0, 0.0])
    for kw, err, name in bad:
        with pytest.raises(err, match=name):
            ctrl.step(x, **kw)
    with pytest.raises(ShapeError, match="x"):  # good weights with a bad state: the weights are not taken
        ctrl.step(np.zeros(3), Q=10.0 * np.eye(2))
    np.testing.assert_array_equal(ctrl.Q_stages, fresh.Q_stages)
    np.testing.assert_allclose(ctrl.step(x).U, fresh.step(x).U, atol=PLAN_TOL)


@pytest.mark.parametrize("name", ["Q", "R"])
def test_a_weight_that_is_not_numbers_is_a_configuration_error(name):
    """Q="diag" (or a ragged list) on a plain controller is refused naming the weight, not NumPy's ValueError."""
    import cartpole
    from ltvmpc import LTVMPC, ConfigurationError
    for bad in ("diag", [[1.0, 2.0], [3.0]]):
        with pytest.raises(ConfigurationError, match=name):
            LTVMPC(cartpole.CartPole(), 10, **{name: bad})
