"""Reference tracking on users' own models: the examples through the public API, the converged LTV iteration
against the NMPC on the same references, references/rates/bounds/terminal rows/operating point."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))

import bicycle  # noqa: E402
import cartpole  # noqa: E402
import quadrotor  # noqa: E402
from ltvmpc import LTVMPC, NMPC, ConfigurationError, NonFiniteError, Plant, ShapeError, simulate  # noqa: E402

SOLVERS = ("osqp", "clarabel", "piqp", "proxsuite", "riccati")
TIGHT = {"tol_gap_abs": 1e-11, "tol_gap_rel": 1e-11, "tol_feas": 1e-11}  # Clarabel, for the NMPC comparison


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("example,duration", [(quadrotor, 2.0), (bicycle, 3.0), (cartpole, 5.0)])
def test_example_tracks_its_reference_with_every_solver(example, duration, solver):
    res = example.run(solver=solver, duration=duration)
    s = res.tracking_summary()
    assert s["max_hard_violation"] <= 1e-6  # a fallback step is safe too
    # ProxSuite reports one feasible cart-pole QP (pole at 0.4 rad, terminal slack 15.7) as primal infeasible;
    # the shifted previous plan is applied there (counted, not hidden: the docs' solver page says so). OSQP's
    # retry chain needs more than the default budget (10 sample times) on one cart-pole step (before the budget
    # it took 0.4-0.6 s there and then converged): that step falls back, and its cause says so
    expected = {("proxsuite", cartpole): 1, ("osqp", cartpole): 1}.get((solver, example), 0)
    assert s["solver_failures"] <= expected
    if solver == "osqp" and s["solver_failures"]:
        assert all("budget" in f or "time limit" in f for f in res.fallback if f)
    err = np.linalg.norm(res.x[:-1] - res.x_ref, axis=1)
    assert err[-1] < 0.25 * err.max()  # converging onto the reference (the cart-pole's steps at t = 2 s)
    assert np.isfinite(res.x_ref).all()  # the reference is recorded next to the states


@pytest.mark.parametrize("example", [quadrotor, bicycle, cartpole])
def test_example_command_line_writes_its_summary_and_plot(example, tmp_path, capsys):
    from _cli import main
    out_json, out_png = tmp_path / "s.json", tmp_path / "p.png"
    summary = main(example.__doc__, example.run, 1.0, ["--solver", "piqp", "--duration", "0.6", "--json",
                                                       str(out_json), "--plot", str(out_png)])
    data = json.loads(out_json.read_text())
    for key in ("tracking_rms", "final_error", "max_hard_violation", "solver_failures", "step_time_ms"):
        assert data[key] == summary[key]
    assert data["steps"] == int(round(0.6 / example.make_controller().model.ts))
    import matplotlib.image
    assert matplotlib.image.imread(out_png).shape[2] in (3, 4)


def _nmpc_like(ltv, **kw):
    return NMPC(ltv.model, ltv.horizon, Q=ltv.Q, R=ltv.R, sigma=ltv.sigma, beta=ltv.beta, P=ltv.P, tol=1e-10, **kw)


CASES = {
    "quadrotor": (quadrotor, {}, [np.zeros(6), [0.5, 1.0, 0.2, 0.3, -0.2, 0.1]],
                  lambda c, t: quadrotor.references(c)),
    "bicycle": (bicycle, {}, [[3.4, -0.5, np.pi / 2], [2.5, 0.5, np.pi / 2 + 0.3]],
                lambda c, t: bicycle.circle(t, c.horizon, c.model.ts)),
    # at phi = 0.4 rad the terminal ellipse is out of reach: its slack (7.2) is active in both controllers
    "cartpole": (cartpole, {}, [[0.0, 0.0, 0.4, 0.0], [0.1, 0.2, -0.1, 0.3]],
                 lambda c, t: (cartpole.position_reference(t + 2.0), None)),
    "cartpole-rate": (cartpole, {"R_delta": [0.5], "du_max": 2.0}, [[0.1, 0.2, -0.1, 0.3]],
                      lambda c, t: (cartpole.position_reference(t + 2.0), None)),
}


@pytest.mark.parametrize("name", list(CASES))
def test_converged_ltv_iteration_gives_the_nmpc_first_input(name):
    """LTVMPC(iterations=k) iterated to convergence solves the NMPC's problem: the same first input within
    1e-6 on the same references (also where soft rows are active)."""
    example, kw, states, refs = CASES[name]
    ltv = example.make_controller("clarabel", iterations=60, tol=1e-11, solver_options=TIGHT, **kw)
    nm = _nmpc_like(ltv, **kw)
    for k, x in enumerate(states):
        x_ref, u_ref = refs(ltv, 0.5 * k)
        ltv.reset()
        nm.reset()
        p = ltv.step(x, x_ref=x_ref, u_ref=u_ref, u_prev=[0.5] * ltv.model.nu)
        q = nm.step(x, x_ref=x_ref, u_ref=u_ref, u_prev=[0.5] * ltv.model.nu)
        assert q.ok and p.ok
        np.testing.assert_allclose(p.u, q.u, atol=1e-6)
        assert abs(p.slack_max - q.slack_max) <= 1e-5 * max(1.0, q.slack_max)


def test_nmpc_reads_a_disturbance_forecast_stage_by_stage():
    """With nd = 2 and a forecast that differs per stage the NMPC's first input equals the converged LTV
    iteration's (the forecast was once passed component-major)."""
    from ltvmpc import Model

    class Pushed(Model):
        def __init__(self):
            super().__init__(nx=1, nu=1, nd=2, ts=0.1, u_lb=[-5.0], u_ub=[5.0])

        def f(self, x, u, d):
            return np.array(self.f_symbolic(x, u, d, np), dtype=float)

        def f_symbolic(self, x, u, d, ops):
            return [u[0] + d[0] - 2.0 * d[1]]

    D = np.array([[0.0, 1.0], [2.0, 0.0], [0.5, 0.5], [1.0, -1.0], [0.0, 0.3]])
    ltv = LTVMPC(Pushed(), 5, Q=[1.0], R=[0.1], solver="clarabel", iterations=5, solver_options=TIGHT)
    nm = NMPC(Pushed(), 5, Q=[1.0], R=[0.1], tol=1e-10)
    np.testing.assert_allclose(ltv.step([0.3], D).u, nm.step([0.3], D).u, atol=1e-7)


def test_references_change_only_vectors_of_the_qp():
    ctrl = bicycle.make_controller("piqp")
    x = np.array([3.2, -0.2, np.pi / 2])
    q0 = ctrl.qp.assemble(ctrl.stage_data(x, np.tile(x, (16, 1)), np.zeros((15, 2)), np.zeros((15, 0))))
    x_ref, u_ref = bicycle.circle(1.0, 15, 0.1)
    refs = ctrl.references(x_ref=x_ref, u_ref=u_ref)
    q1 = ctrl.qp.assemble(ctrl.stage_data(x, np.tile(x, (16, 1)), np.zeros((15, 2)), np.zeros((15, 0))), refs)
    for a, b in ((q0.P, q1.P), (q0.A, q1.A), (q0.G, q1.G)):
        assert (a != b).nnz == 0 and np.array_equal(a.indices, b.indices)
    assert not np.allclose(q0.q, q1.q)
    # the cost vector is the expansion of the tracking cost: x'Px/2 + q'x = sum (x - r)'Q(x - r) + const
    z = np.random.default_rng(0).normal(size=q1.n)
    X, U, _ = ctrl.qp.unpack(z)
    Q, R, P = ctrl.Q, ctrl.R, ctrl.P
    cost = sum((X[k] - x_ref[k]) @ Q @ (X[k] - x_ref[k]) + (U[k] - u_ref[k]) @ R @ (U[k] - u_ref[k])
               for k in range(15)) + (X[15] - x_ref[15]) @ P @ (X[15] - x_ref[15])
    const = sum(x_ref[k] @ Q @ x_ref[k] + u_ref[k] @ R @ u_ref[k] for k in range(15)) + x_ref[15] @ P @ x_ref[15]
    slack_part = q1.q[ctrl.qp.slacks] @ z[ctrl.qp.slacks] + 0.5 * z[ctrl.qp.slacks] @ (q1.P @ z)[ctrl.qp.slacks]
    assert np.isclose(q1.objective(z) - slack_part, cost - const, rtol=1e-10)


@pytest.mark.parametrize("kw,error,name", [
    (dict(x_ref=np.zeros(4)), ShapeError, "x_ref"),
    (dict(x_ref=np.zeros((15, 3))), ShapeError, "x_ref"),
    (dict(u_ref=np.zeros((16, 2))), ShapeError, "u_ref"),
    (dict(u_ref=[np.nan, 0.0]), NonFiniteError, "u_ref"),
    (dict(x_ref=[0.0, np.inf, 0.0]), NonFiniteError, "x_ref"),
    (dict(u_prev=[0.0]), ShapeError, "u_prev"),
])
def test_bad_references_name_the_argument(kw, error, name):
    ctrl = bicycle.make_controller("piqp")
    with pytest.raises(error, match=name):
        ctrl.step([3.0, 0.0, 1.5], **kw)
    nm = _nmpc_like(ctrl)
    with pytest.raises(error, match=name):
        nm.step([3.0, 0.0, 1.5], **kw)


def test_generic_defaults_are_shared_and_the_uam_preset_keeps_the_papers():
    from ltvmpc.uam import uam_controller, uam_nmpc
    m = bicycle.Unicycle()
    point = ([3.0, 0.0, np.pi / 2], [1.0, 1.0 / 3.0])
    for c in (LTVMPC(m, operating_point=point), NMPC(m, operating_point=point)):
        assert c.sigma == 1.0 and c.beta is None and c.R_delta is None and c.du_max is None
    assert LTVMPC(m, operating_point=point).qp.cones == []
    assert uam_controller(1).beta == 1.1 and uam_nmpc(1).beta == 1.1


def test_terminal_weight_at_the_operating_point_and_given_p_skips_the_dare(monkeypatch):
    import ltvmpc.controller_base as ctl
    with pytest.raises(ConfigurationError, match=r"operating point x=\[0.0, 0.0, 0.0\].*P="):
        LTVMPC(bicycle.Unicycle(), Q=[5.0, 5.0, 1.0], R=[0.5, 0.5])  # at rest: not stabilisable
    quad = quadrotor.PlanarQuadrotor()
    c = LTVMPC(quad)  # the model's own operating point: the hover thrust
    np.testing.assert_allclose(c.operating_point[1], [4.905, 4.905])
    P = c.P
    monkeypatch.setattr(ctl, "lqr_terminal", lambda *a, **k: pytest.fail("the DARE was solved"))
    given = LTVMPC(quad, P=2.0 * P)
    np.testing.assert_allclose(given.P, 2.0 * P)
    assert given.step(np.zeros(6), x_ref=quad.operating_point[0], u_ref=quad.hover).ok


def test_rate_bound_holds_on_every_applied_input_and_rate_weight_smooths():
    base = cartpole.run("piqp", duration=2.0)
    ctrl = cartpole.make_controller("piqp", du_max=1.5, R_delta=[0.05])
    res = simulate(ctrl, Plant(cartpole.CartPole()), [0.0, 0.0, 0.4, 0.0], 100,
                   reference=cartpole.position_reference)
    steps = np.abs(np.diff(np.vstack([np.clip([0.0], -10, 10), res.u]), axis=0))  # first step from u_ref[0] = 0
    assert steps.max() <= 1.5 + 1e-7 < np.abs(np.diff(base.u, axis=0)).max()
    assert res.tracking_summary()["solver_failures"] == 0
    with pytest.raises(ConfigurationError, match="R_delta"):
        cartpole.make_controller("riccati", du_max=1.5)


def test_hard_state_bound_is_never_relaxed_and_soft_one_is_an_exact_penalty():
    """The quadrotor's tilt bound |phi| <= 0.6: soft and hard give the same plan where it is inactive; where
    the soft plan violates a tight bound, the hard plan keeps it."""
    quad = quadrotor.PlanarQuadrotor()
    xr, ur = quad.operating_point[0], quad.hover
    soft, hard = (LTVMPC(quad, 20, Q=[10, 10, 1, 1, 1, 0.1], R=[0.1, 0.1], solver="piqp", soft_state_bounds=s)
                  for s in (True, False))
    x = np.array([0.2, 1.3, 0.05, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(soft.step(x, x_ref=xr, u_ref=ur).X, hard.step(x, x_ref=xr, u_ref=ur).X, atol=1e-7)
    tight = quadrotor.PlanarQuadrotor()
    tight.x_lb[2], tight.x_ub[2] = -0.05, 0.05
    runs = {}
    for s in (True, False):
        c = LTVMPC(tight, 20, Q=[10, 10, 1, 1, 1, 0.1], R=[0.1, 0.1], solver="piqp", soft_state_bounds=s,
                   slack_weight=1.0)
        runs[s] = c.step(np.zeros(6), x_ref=xr, u_ref=ur)
    assert np.abs(runs[True].X[:, 2]).max() > 0.05 + 1e-3 and runs[True].slack_max > 1e-3
    assert runs[False].ok and np.abs(runs[False].X[:, 2]).max() <= 0.05 + 1e-7


def test_terminal_rows_act_on_the_last_predicted_state():
    ctrl = bicycle.make_controller("piqp", terminal_constraints=True)
    assert ctrl.qp.n_blocks == ctrl.horizon + 1
    x_ref, u_ref = bicycle.circle(0.0, 15, 0.1)
    x_ref = x_ref + [0.0, 0.0, 0.0]
    # push the terminal reference outside the corridor: the terminal rows hold x_N near the corridor
    x_ref[-1, :2] *= 1.5
    with_rows = ctrl.step([3.0, 0.0, np.pi / 2], x_ref=x_ref, u_ref=u_ref)
    free = bicycle.make_controller("piqp").step([3.0, 0.0, np.pi / 2], x_ref=x_ref, u_ref=u_ref)
    g = lambda p: bicycle.Unicycle().constraints(p.X[-1], p.U[-1], np.zeros(0)).max()
    assert g(free) > g(with_rows)
    # sparse and condensed agree with terminal rows
    cond = bicycle.make_controller("clarabel", terminal_constraints=True, formulation="condensed")
    spar = bicycle.make_controller("clarabel", terminal_constraints=True)
    np.testing.assert_allclose(cond.step([3.0, 0.0, np.pi / 2], x_ref=x_ref, u_ref=u_ref).u,
                               spar.step([3.0, 0.0, np.pi / 2], x_ref=x_ref, u_ref=u_ref).u, atol=1e-6)


@pytest.mark.parametrize("evaluation", ["numpy", "compiled"])
def test_condensed_and_sparse_give_the_same_plan_with_references_and_rates(evaluation):
    kw = dict(R_delta=[0.3], du_max=3.0, evaluation=evaluation)
    a = cartpole.make_controller("clarabel", formulation="condensed", **kw)
    b = cartpole.make_controller("clarabel", **kw)
    x = np.array([0.05, 0.1, 0.2, 0.0])
    for k in range(3):
        pa = a.step(x, x_ref=[0.3, 0, 0, 0], u_prev=[1.0] if k == 0 else None)
        pb = b.step(x, x_ref=[0.3, 0, 0, 0], u_prev=[1.0] if k == 0 else None)
        np.testing.assert_allclose(pa.u, pb.u, atol=1e-6)
        x = a.model.step(x, pa.u, np.zeros(0))


def test_simulate_takes_array_references_and_rejects_bad_ones():
    ctrl = quadrotor.make_controller("piqp")
    xr = ctrl.operating_point[0]
    traj = np.tile(xr, (10, 1))
    res = simulate(ctrl, Plant(quadrotor.PlanarQuadrotor()), np.zeros(6), 5, reference=traj)
    np.testing.assert_allclose(res.x_ref, np.tile(xr, (5, 1)))
    assert np.isnan(res.u_ref).all()
    with pytest.raises(ShapeError, match="reference"):
        simulate(ctrl, Plant(quadrotor.PlanarQuadrotor()), np.zeros(6), 5, reference=np.zeros((3, 2)))
