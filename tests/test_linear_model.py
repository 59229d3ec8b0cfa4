"""LinearModel: the same plans as the same dynamics written as a general Model, stage data built once,
per-stage (time-varying) matrices, disturbances and rows, clear errors, and the NMPC reference."""

import numpy as np
import pytest

from ltvmpc import LTVMPC, NMPC, ConfigurationError, LinearModel, Model, ShapeError

TS = 0.05
A = np.array([[1.0, TS, 0.0], [0.0, 1.0, TS], [0.2, 0.0, 0.98]])  # one unstable mode
B = np.array([[0.0, 0.0], [TS, 0.0], [0.0, TS]])
E = np.array([[0.0], [TS], [0.0]])
C = np.array([[1.0, 0.5, 0.0]])
D = np.array([[0.2, -0.1]])
F = np.array([[0.3]])
H = np.array([0.8])


def linear(**kw):
    return LinearModel(A, B, TS, [-2.0, -2.0], [2.0, 2.0], c=[0.0, 0.01, 0.0], E=E, C=C, D=D, F=F, h=H,
                       x_ub=[np.inf, 1.5, np.inf], x_lb=[-np.inf, -1.5, -np.inf], **kw)


class SameAsModel(Model):
    """The dynamics and rows of linear() written as a general Model (relinearised every step)."""

    def __init__(self, soft_constraints=None):
        super().__init__(nx=3, nu=2, nd=1, ts=TS, u_lb=[-2.0, -2.0], u_ub=[2.0, 2.0], x_ub=[np.inf, 1.5, np.inf],
                         x_lb=[-np.inf, -1.5, -np.inf], constraint_names=["row0"], soft_constraints=soft_constraints)

    def step(self, x, u, d):
        return A @ x + B @ u + E @ d + np.array([0.0, 0.01, 0.0])

    def constraints(self, x, u, d):
        return C @ x + D @ u + F @ d - H


@pytest.mark.parametrize("soft", [False, True])
@pytest.mark.parametrize("solver", ["clarabel", "riccati"])
def test_a_linear_model_gives_the_plans_of_the_same_dynamics_as_a_general_model(solver, soft):
    kw = dict(horizon=12, Q=[5.0, 1.0, 1.0], R=[0.1, 0.1], beta=2.0, solver=solver)
    fast = LTVMPC(linear(soft_constraints=[soft]), **kw)
    slow = LTVMPC(SameAsModel(soft_constraints=[soft]), evaluation="numpy", **kw)
    assert fast.evaluation == "constant" and slow.evaluation == "numpy"
    x = np.array([0.3, 0.0, -0.2])
    rng = np.random.default_rng(0)
    for k in range(25):
        x_ref = np.array([0.5 * np.sin(0.2 * k), 0.0, 0.0])  # a reference that moves every step
        d = rng.uniform(-1.0, 1.0, (12, 1))  # a forecast that changes every step
        a, b = fast.step(x, d, x_ref=x_ref), slow.step(x, d, x_ref=x_ref)
        assert a.status == b.status and not a.fallback
        # (the general model's Jacobians are central differences: agreement to 1e-6, not to rounding)
        np.testing.assert_allclose(a.U, b.U, atol=1e-6)
        np.testing.assert_allclose(a.X, b.X, atol=1e-6)
        x = SameAsModel().step(x, a.u, d[0])


class Counting(LinearModel):
    calls = 0

    def linearize_batch(self, X, U, D):
        Counting.calls += 1
        return super().linearize_batch(X, U, D)


def test_a_linear_model_is_linearised_once_at_construction_not_per_step():
    model = Counting(A, B, TS, [-2.0, -2.0], [2.0, 2.0])
    ctrl = LTVMPC(model, horizon=10, solver="clarabel")
    built = Counting.calls
    x = np.array([0.2, 0.0, 0.1])
    for _ in range(5):
        x = model.step(x, ctrl.step(x).u, np.zeros(0))
    assert Counting.calls == built <= 1


def test_per_stage_matrices_are_used_stage_by_stage():
    N = 6
    steps = np.linspace(0.02, 0.2, N)  # a non-uniform time grid along the horizon
    As = np.array([[[1.0, h], [0.0, 1.0]] for h in steps])
    Bs = np.array([[[0.5 * h * h], [h]] for h in steps])
    model = LinearModel(As, Bs, 0.02, [-1.0], [1.0])
    ctrl = LTVMPC(model, horizon=N, solver="clarabel")
    qp = ctrl.next_qp([1.0, 0.0])
    # the dynamics rows x_{k+1} - A_k x_k - B_k u_k = c_k, read back from the QP
    Aeq = qp.A.toarray()
    for k in range(N):
        rows = slice((k + 1) * 2, (k + 2) * 2)
        np.testing.assert_allclose(-Aeq[rows][:, ctrl.qp.ix[k]], As[k])
        np.testing.assert_allclose(-Aeq[rows][:, ctrl.qp.iu[k]], Bs[k])
    plan = ctrl.step([1.0, 0.0])
    for k in range(N):  # the predicted trajectory follows each stage's own matrices
        np.testing.assert_allclose(plan.X[k + 1], As[k] @ plan.X[k] + Bs[k] @ plan.U[k], atol=1e-8)
    with pytest.raises(ConfigurationError, match="per-stage matrices for 6 stages; the horizon must be 6, got 8"):
        LTVMPC(model, horizon=8)


@pytest.mark.parametrize("kwargs, match", [
    (dict(A=np.eye(3)[:2], B=np.zeros((3, 1))), r"A must have shape \(nx, nx\) or \(N, nx, nx\), got \(2, 3\)"),
    (dict(A=np.eye(3), B=np.zeros((2, 1))), r"B must have shape \(3, nu\)"),
    (dict(A=np.eye(2), B=np.zeros((2, 1)), C=np.ones((1, 2))), "path rows C x \\+ D u <= h need h"),
    (dict(A=np.eye(2), B=np.zeros((2, 1)), C=np.ones((1, 3)), h=[1.0]), r"C must have shape \(1, 2\), got \(1, 3\)"),
    (dict(A=np.eye(2), B=np.zeros((2, 1)), c=[0.0, np.nan]), "c must be finite"),
    (dict(A=np.zeros((3, 2, 2)), B=np.zeros((4, 2, 1))), "same number of stages, got \\[3, 4\\]"),
])
def test_bad_matrices_name_the_matrix_and_the_expected_shape(kwargs, match):
    kwargs = dict(kwargs)
    nu = np.asarray(kwargs["B"]).shape[-1]
    with pytest.raises((ShapeError, ConfigurationError), match=match):
        LinearModel(kwargs.pop("A"), kwargs.pop("B"), 0.1, [-1.0] * nu, [1.0] * nu, **kwargs)


def test_the_nmpc_reference_agrees_with_the_ltv_controller_on_a_linear_model():
    """On a linear model one QP is exact, so LTV-MPC and the NMPC (IPOPT) must give the same input."""
    model = LinearModel(A, B, TS, [-2.0, -2.0], [2.0, 2.0], C=C, D=D, h=H)
    kw = dict(horizon=10, Q=[5.0, 1.0, 1.0], R=[0.1, 0.1])
    ltv, nmpc = LTVMPC(model, solver="clarabel", **kw), NMPC(model, **kw)
    x = np.array([0.6, 0.2, -0.3])
    for _ in range(3):
        a, b = ltv.step(x), nmpc.step(x)
        np.testing.assert_allclose(a.u, b.u, atol=1e-5)
        x = model.step(x, a.u, np.zeros(0))
