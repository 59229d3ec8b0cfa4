"""The cost on outputs, sum_k (y_k - y_ref_k)' W_k (y_k - y_ref_k): Model outputs (symbolic or by finite
differences), the Gauss-Newton fold into the QP (Q_k, S_k, R_k, q_k, r_k) checked against a dense reference,
and the issue's correctness test: with per-stage weights at construction, a run-time change and a nonlinear
output reference, the converged LTV iteration of clarabel, osqp, piqp and riccati equals the NMPC."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))

import cartpole  # noqa: E402
from ltvmpc import LTVMPC, NMPC, ConfigurationError, Model, ModelError, NonFiniteError, Plant, ShapeError  # noqa: E402
from ltvmpc import simulate  # noqa: E402

N = 12


class TipCartPole(cartpole.CartPole):
    """The cart-pole with outputs: the pole tip's position (nonlinear in the angle) and the motor's power
    ``F v`` (depends on the input: its Jacobian has ``Dy != 0``, so the fold has cross terms ``S_k``)."""

    def __init__(self, symbolic: bool = True):
        super().__init__()
        self.output_names = ["tip_x", "tip_z", "power"]
        self.symbolic = symbolic

    def outputs_symbolic(self, x, u, d, ops):
        if not self.symbolic:
            raise ModelError("no symbolic outputs (finite differences of outputs())")
        L = 2.0 * self.l
        return [x[0] + L * ops.sin(x[2]), L * ops.cos(x[2]), 0.1 * u[0] * x[1]]

    def outputs(self, x, u, d):
        L = 2.0 * self.l
        return np.array([x[0] + L * np.sin(x[2]), L * np.cos(x[2]), 0.1 * u[0] * x[1]])


def _weights(scale=1.0):
    Q = np.stack([np.diag([0.1, 0.01, 0.5, 0.01]) * scale * (1 + 0.2 * k) for k in range(N)])
    R = np.stack([np.eye(1) * (0.01 + 0.002 * k) * scale for k in range(N)])
    W = np.stack([np.diag([10.0, 5.0, 1.0]) * (1.0 + 0.1 * k) * scale for k in range(N)])
    W[3, 0, 2] = W[3, 2, 0] = 0.5
    return Q, R, W


def _tip_reference(t0):
    """A nonlinear output reference: the tip on an arc (its height follows from the angle)."""
    phi = 0.15 * np.sin(2.0 * (t0 + 0.02 * np.arange(N)))
    return np.column_stack([0.1 + np.sin(phi), np.cos(phi), np.zeros(N)])


P = np.diag([1.0, 0.1, 5.0, 0.1])
#: each backend's tolerances, well below the bound (its converged plans agree with IPOPT's at tol 1e-12 to
#: about 1e-9 on this problem)
TIGHT = {"clarabel": {"tol_gap_abs": 1e-11, "tol_gap_rel": 1e-11, "tol_feas": 1e-11},
         "osqp": {"eps_abs": 1e-10, "eps_rel": 0.0, "max_iter": 200000},
         "piqp": {"eps_abs": 1e-11, "eps_rel": 0.0},
         "riccati": {"tol": 1e-11, "tol_gap": 1e-11}}


@pytest.mark.parametrize("solver", list(TIGHT))
def test_converged_iteration_with_stage_and_run_time_weights_and_an_output_reference_equals_the_nmpc(solver):
    m = TipCartPole()
    Q, R, W = _weights()
    Q2, R2, W2 = _weights(2.0)
    ref = NMPC(m, N, Q=Q, R=R, P=P, W=W, tol=1e-12)
    ltv = LTVMPC(m, N, Q=Q, R=R, P=P, W=W, solver=solver, iterations=50, tol=1e-12, solver_options=TIGHT[solver])
    x = np.array([0.0, 0.0, 0.2, 0.0])
    for k in range(3):  # the construction's weights, then a change at run time (held after it)
        change = dict(Q=Q2, R=R2, W=W2) if k == 1 else {}
        want = ref.step(x, y_ref=_tip_reference(0.02 * k), **change)
        got = ltv.step(x, y_ref=_tip_reference(0.02 * k), **change)
        assert want.ok and got.status == "optimal" and got.converged
        np.testing.assert_allclose(got.U, want.U, atol=2e-6)
        np.testing.assert_allclose(got.X, want.X, atol=2e-6)
        x = m.step(x, want.u, np.zeros(0))


def test_the_fold_is_the_gauss_newton_quadratic_of_the_outputs():
    """Q_k, S_k, R_k, q_k, r_k of the QP against the cost written out densely: the QP's objective minus the
    same QP's without the output cost is (J z + e - y_ref)' W (J z + e - y_ref) at every z, up to a constant."""
    m = TipCartPole()
    Q, R, W = _weights()
    with_y = LTVMPC(m, N, Q=Q, R=R, P=P, W=W, solver="clarabel")
    without = LTVMPC(m, N, Q=Q, R=R, P=P, solver="clarabel")
    rng = np.random.default_rng(1)
    x = np.array([0.1, 0.2, 0.3, -0.1])
    y_ref = _tip_reference(0.3)
    with_y.output_cost.set_step(y_ref)
    a, b = with_y.next_qp(x), without.next_qp(x)
    # the linearisation point of the first step: x held, u = 0
    Xb, Ub = np.tile(x, (N + 1, 1)), np.zeros((N, 1))
    L = with_y.qp
    lin = [m.output_jacobians(Xb[k], Ub[k], np.zeros(0)) for k in range(N)]

    def gauss_newton(z):  # the output cost with y linearised at (Xb, Ub), written out
        r = [y0 + Cy @ (z[L.ix[k]] - Xb[k]) + Dy @ (z[L.iu[k]] - Ub[k]) - y_ref[k] for k, (y0, Cy, Dy) in enumerate(lin)]
        return sum(rk @ W[k] @ rk for k, rk in enumerate(r))

    def gap(z):  # what the output cost adds to the QP's objective
        return (0.5 * z @ (a.P @ z) + a.q @ z) - (0.5 * z @ (b.P @ z) + b.q @ z)

    z0 = L.pack(Xb, Ub)
    for _ in range(3):
        z = rng.normal(size=L.n)
        assert gap(z) - gap(z0) == pytest.approx(gauss_newton(z) - gauss_newton(z0), rel=1e-10)
    S_seen = any(np.abs(Cy.T @ W[k] @ Dy).max() > 0 for k, (_, Cy, Dy) in enumerate(lin))
    assert S_seen  # (the power output couples x and u: the cross term is exercised)


def test_finite_difference_outputs_give_the_symbolic_plans():
    x = np.array([0.0, 0.1, 0.2, 0.0])
    Q, R, W = _weights()
    plans = [LTVMPC(TipCartPole(symbolic=s), N, Q=Q, R=R, P=P, W=W, iterations=5).step(x, y_ref=_tip_reference(0.0))
             for s in (True, False)]
    np.testing.assert_allclose(plans[1].U, plans[0].U, atol=1e-5)  # (central differences: errors ~1e-8 relative)


def test_riccati_with_an_output_cost_takes_the_python_step_and_equals_clarabel():
    m = TipCartPole()
    Q, R, W = _weights()
    ric = LTVMPC(m, N, Q=Q, R=R, P=P, W=W, solver="riccati", solver_options=TIGHT["riccati"])
    cla = LTVMPC(m, N, Q=Q, R=R, P=P, W=W, solver="clarabel", solver_options=TIGHT["clarabel"])
    assert not ric.native_step
    with pytest.raises(ConfigurationError, match="output cost"):
        LTVMPC(m, N, Q=Q, R=R, P=P, W=W, solver="riccati", native_step=True)
    x = np.array([0.0, 0.0, 0.2, 0.0])
    for k in range(3):
        a, b = ric.step(x, y_ref=_tip_reference(0.02 * k)), cla.step(x, y_ref=_tip_reference(0.02 * k))
        np.testing.assert_allclose(a.U, b.U, atol=1e-6)
        x = m.step(x, a.u, np.zeros(0))


def test_bad_output_arguments_are_refused_naming_them():
    m = TipCartPole()
    Q, R, W = _weights()
    with pytest.raises(ShapeError, match="W"):
        LTVMPC(m, N, W=np.eye(2))
    with pytest.raises(ConfigurationError, match="ny"):
        LTVMPC(cartpole.CartPole(), N, W=[1.0])
    ctrl, fresh = LTVMPC(m, N, P=P, W=W), LTVMPC(m, N, P=P, W=W)
    x = np.zeros(4)
    for kw, err, name in [(dict(y_ref=np.zeros((N + 1, 3))), ShapeError, "y_ref"),
                          (dict(y_ref=[0.0, np.nan, 0.0]), NonFiniteError, "y_ref"),
                          (dict(W=-np.eye(3)), ConfigurationError, "W"),
                          (dict(W=np.eye(3), x_ref=np.zeros(5)), ShapeError, "x_ref")]:
        with pytest.raises(err, match=name):
            ctrl.step(x, **kw)
    np.testing.assert_array_equal(ctrl.output_cost.W_stages, fresh.output_cost.W_stages)
    with pytest.raises(ConfigurationError, match="output cost"):
        LTVMPC(cartpole.CartPole(), N).step(x, y_ref=[0.0])
    with pytest.raises(ConfigurationError, match="output cost"):
        NMPC(m, N).step(x, y_ref=[0.0, 0.0, 0.0])


def test_model_outputs_arguments():
    class Arm(Model):
        def __init__(self, **kw):
            super().__init__(nx=2, nu=1, nd=0, ts=0.1, u_lb=[-1.0], u_ub=[1.0], **kw)

        def f(self, x, u, d):
            return np.array([x[1], u[0]])

    assert Arm().ny == 0 and Arm().outputs(np.zeros(2), np.zeros(1), np.zeros(0)).shape == (0,)
    assert Arm(ny=2).output_names == ["y0", "y1"]
    assert Arm(output_names=["tip"]).ny == 1
    with pytest.raises(ShapeError, match="output_names"):
        Arm(ny=2, output_names=["tip"])
    with pytest.raises(ModelError, match="outputs"):
        Arm(ny=1).outputs(np.zeros(2), np.zeros(1), np.zeros(0))


def test_simulate_records_the_outputs_and_their_reference():
    m = TipCartPole()
    Q, R, W = _weights()
    ctrl = LTVMPC(m, N, Q=Q, R=R, P=P, W=W)
    res = simulate(ctrl, Plant(m), [0.0, 0.0, 0.2, 0.0], 5, y_reference=lambda t: _tip_reference(t))
    assert res.outputs.shape == (5, 3) and res.y_ref.shape == (5, 3)
    for k in range(5):
        np.testing.assert_allclose(res.outputs[k], m.outputs(res.x[k], res.u[k], np.zeros(0)), rtol=1e-12)
        np.testing.assert_allclose(res.y_ref[k], _tip_reference(res.t[k])[0])


def test_the_figures_and_the_summary_show_the_outputs_and_their_references():
    """The closed-loop figure and the tracking figure draw one panel per output (named, the reference dashed
    and labelled), between the states and the inputs; the summary gives each output's tracking RMS."""
    import matplotlib
    matplotlib.use("Agg")
    from ltvmpc.plotting import figure_result, figure_tracking
    m = TipCartPole()
    Q, R, W = _weights()
    res = simulate(LTVMPC(m, N, Q=Q, R=R, P=P, W=W), Plant(m), [0.0, 0.0, 0.2, 0.0], 6,
                   y_reference=lambda t: _tip_reference(t))
    assert res.output_names == ["tip_x", "tip_z", "power"]
    for fig, extra in ((figure_result(res), 2), (figure_tracking(res), 0)):
        axes = fig.axes
        assert len(axes) == m.nx + m.ny + m.nu + extra
        for i, name in enumerate(m.output_names):
            a = axes[m.nx + i]
            assert a.get_ylabel() == name
            labels = [ln.get_label() for ln in a.get_lines()]
            assert labels[:2] == ["output", "output reference"]
            np.testing.assert_allclose(a.get_lines()[0].get_ydata(), res.outputs[:, i])
            np.testing.assert_allclose(a.get_lines()[1].get_ydata(), res.y_ref[:, i])
        assert axes[m.nx + m.ny].get_ylabel() == m.input_names[0]
    rms = res.summary()["output_tracking_rms"]
    e = res.outputs[:, 0] - res.y_ref[:, 0]
    assert set(rms) == set(m.output_names) and rms["tip_x"] == pytest.approx(np.sqrt(np.mean(e ** 2)))
    plain = simulate(LTVMPC(cartpole.CartPole(), N), Plant(cartpole.CartPole()), [0.0, 0.0, 0.2, 0.0], 3)
    assert "output_tracking_rms" not in plain.summary() and len(figure_tracking(plain).axes) == 5


def test_a_step_without_y_ref_tracks_zero_as_x_ref_does():
    m = TipCartPole()
    Q, R, W = _weights()
    a, b = LTVMPC(m, N, Q=Q, R=R, P=P, W=W), LTVMPC(m, N, Q=Q, R=R, P=P, W=W)
    x = np.array([0.0, 0.0, 0.2, 0.0])
    a.step(x, y_ref=_tip_reference(0.0))
    b.step(x, y_ref=_tip_reference(0.0))
    np.testing.assert_array_equal(a.step(x).U, b.step(x, y_ref=np.zeros(3)).U)


@pytest.mark.parametrize("solver", ["daqp", "clarabel"])
def test_the_condensed_form_takes_the_output_cost(solver):
    """The condensed QP with the output terms (daqp takes only it) gives the sparse QP's plan and objective, and
    its converged iteration is the NMPC's."""
    m = TipCartPole()
    Q, R, W = _weights()
    opts = {} if solver == "daqp" else TIGHT[solver]
    cond = LTVMPC(m, N, Q=Q, R=R, P=P, W=W, solver=solver, formulation="condensed", solver_options=opts)
    sparse = LTVMPC(m, N, Q=Q, R=R, P=P, W=W, solver="clarabel", solver_options=TIGHT["clarabel"])
    assert not cond.native_step
    x = np.array([0.0, 0.0, 0.2, 0.0])
    a, b = cond.step(x, y_ref=_tip_reference(0.0)), sparse.step(x, y_ref=_tip_reference(0.0))
    np.testing.assert_allclose(a.U, b.U, atol=1e-6)
    assert a.objective == pytest.approx(b.objective, rel=1e-6, abs=1e-8)
    conv = LTVMPC(m, N, Q=Q, R=R, P=P, W=W, solver=solver, formulation="condensed", solver_options=opts,
                  iterations=50, tol=1e-12)
    want = NMPC(m, N, Q=Q, R=R, P=P, W=W, tol=1e-12).step(x, y_ref=_tip_reference(0.0))
    got = conv.step(x, y_ref=_tip_reference(0.0))
    assert got.converged
    np.testing.assert_allclose(got.U, want.U, atol=2e-6)


@pytest.mark.parametrize("solver", ["riccati", "osqp", "daqp"])
def test_a_linear_output_cost_is_the_state_cost_it_equals_on_a_linear_model(solver):
    """y = C x on a LinearModel: W on y with y_ref = C x_ref is Q = C' W C on x with x_ref (one QP, exactly)."""
    from ltvmpc import LinearModel

    class Positions(LinearModel):
        def outputs_symbolic(self, x, u, d, ops):
            return [x[0] + 0.5 * x[1], x[1]]

    A, B = np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.005], [0.1]])
    m = Positions(A, B, 0.1, [-1.0], [1.0], ny=2)
    C = np.array([[1.0, 0.5], [0.0, 1.0]])
    W = np.stack([np.diag([2.0 + k, 1.0]) for k in range(N)])
    kw = dict(solver=solver, P=np.eye(2), R=[0.1], **({"formulation": "condensed"} if solver == "daqp" else {}),
              **({"solver_options": {"eps_abs": 1e-9, "eps_rel": 0.0, "max_iter": 100000}} if solver == "osqp" else {}))
    with_y = LTVMPC(m, N, Q=np.zeros((2, 2)), W=W, **kw)
    with_x = LTVMPC(m, N, Q=np.einsum("ai,kab,bj->kij", C, W, C), **kw)
    x, x_ref = np.array([1.0, 0.0]), np.array([0.3, 0.0])
    a, b = with_y.step(x, y_ref=C @ x_ref, x_ref=x_ref), with_x.step(x, x_ref=x_ref)
    np.testing.assert_allclose(a.U, b.U, atol=1e-6)
