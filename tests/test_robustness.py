"""Soft constraints are exact; solver faults never reach the plant."""

import numpy as np
import pytest

from conftest import CASE1_Q, CASE1_R, step_qp
from ltvmpc import LTVMPC, get_backend
from ltvmpc.uam import UAMPipeModel
from ltvmpc.solvers.faults import FaultInjectingBackend
from ltvmpc.uam import run_uam, uam_controller, uam_scenario


def hard_version(qp, ctrl):
    """Same QP with every slack forced to zero (the hard problem)."""
    hard = qp.copy()
    hard.ub = qp.ub.copy()
    hard.ub[ctrl.qp.slacks] = 0.0
    return hard


def test_slacks_are_zero_and_solution_unchanged_when_hard_problem_is_feasible():
    ctrl = LTVMPC(UAMPipeModel(), 7, Q=CASE1_Q, R=CASE1_R, sigma=0.15, beta=1.1, solver="clarabel")
    qp = step_qp(ctrl, [np.deg2rad(5), 0.0], np.full((7, 1), 2.86))
    soft = get_backend("clarabel").solve(qp)
    hard = get_backend("clarabel").solve(hard_version(qp, ctrl))
    assert soft.ok and hard.ok
    _, _, S = ctrl.qp.unpack(soft.z)
    assert S.max() < 1e-7
    np.testing.assert_allclose(soft.z[:ctrl.qp.nw], hard.z[:ctrl.qp.nw], atol=1e-6)


def test_soft_problem_solves_where_hard_terminal_set_is_unreachable():
    """theta0 = 25 deg: the ellipse cannot be reached in 7 steps (spec); the hard QP is infeasible."""
    ctrl = LTVMPC(UAMPipeModel(), 7, Q=CASE1_Q, R=CASE1_R, sigma=0.15, beta=1.1, solver="clarabel")
    qp = step_qp(ctrl, [np.deg2rad(25), 0.0], np.zeros((7, 1)))
    hard = get_backend("clarabel").solve(hard_version(qp, ctrl))
    soft = get_backend("clarabel").solve(qp)
    assert not hard.ok
    assert soft.ok
    _, U, S = ctrl.qp.unpack(soft.z)
    assert S[-1] > 1e-3  # terminal slack in use
    xN = soft.z[ctrl.qp.ix[-1]]
    assert xN @ ctrl.P @ xN > ctrl.beta


@pytest.mark.parametrize("mode", ["fail", "nan", "raise", "corrupt"])
def test_injected_faults_never_apply_unsafe_inputs(mode):
    ctrl = uam_controller(2, solver="piqp")
    ctrl.backend = FaultInjectingBackend(get_backend("piqp"), mode=mode, rate=0.2, seed=1)
    res = run_uam(ctrl, uam_scenario(2))
    model = UAMPipeModel(no_slip_margin=0.0)
    assert np.isfinite(res.u).all()
    assert np.all(res.u >= model.u_lb - 1e-12) and np.all(res.u <= model.u_ub + 1e-12)
    # wheel torques within the no-slip bound at the state the controller measured
    b = model.no_slip_bound(res.y, res.d)
    assert np.all(np.abs(res.u[:, 1:]) <= b[:, None] + 1e-9)
    n_fb = sum(bool(f) for f in res.fallback)
    assert n_fb == ctrl.backend.injected > 50
    assert res.summary()["solver_failures"] == n_fb
    assert res.final_tilt_deg() < 0.3


def test_corrupt_solution_with_lying_status_is_clipped_by_the_controller():
    """The backend's own feasibility check is bypassed: the controller's hard-row check must still keep
    every applied input inside the input box and the no-slip cone at the measured state."""
    ctrl = uam_controller(2, solver="piqp")
    ctrl.backend = FaultInjectingBackend(get_backend("piqp"), mode="corrupt", rate=0.2, seed=2,
                                         bypass_checks=True)
    res = run_uam(ctrl, uam_scenario(2))
    model = UAMPipeModel(no_slip_margin=0.0)
    b = model.no_slip_bound(res.y, res.d)
    assert np.isfinite(res.u).all()
    assert np.all(np.abs(res.u[:, 0]) <= 10.0)
    assert np.all(np.abs(res.u[:, 1:]) <= b[:, None] + 1e-9)
    n_fb = sum(bool(f) for f in res.fallback)
    assert 0 < n_fb <= ctrl.backend.injected  # caught where the scaled input broke a hard row


def test_fallback_before_any_plan_uses_clipped_lqr():
    ctrl = uam_controller(1, solver="piqp")
    ctrl.backend = FaultInjectingBackend(get_backend("piqp"), mode="fail", rate=1.0)
    plan = ctrl.step([np.deg2rad(25), 0.0], np.full(1, 2.0))
    assert plan.fallback.startswith("LQR law")
    assert np.all(np.abs(plan.u[1:]) <= UAMPipeModel().no_slip_bound(np.array([np.deg2rad(25), 0]), np.array([2.0])))
    assert -10 <= plan.u[0] <= 10


def test_safe_input_meets_the_hard_rows_where_a_feasible_input_exists():
    """The smallest case of the random-problem search: box [-1, 1]^2 and the hard row u0 + 0.5 u1 <= 0. The
    alternating projection stopped once the row held and then clipped to the box, returning (0.6, -1.0) (row
    value +0.1) although u = 0 is feasible. The projection QP returns the true nearest feasible input."""
    from ltvmpc.safety import safe_input
    Gu, h, lb, ub = np.array([[1.0, 0.5]]), np.array([0.0]), -np.ones(2), np.ones(2)
    c = np.array([1.0956935, -1.84170629])
    u, feasible = safe_input(c, lb, ub, Gu, h)
    assert feasible and (Gu @ u - h).max() <= 1e-9 and np.all((u >= lb) & (u <= ub))
    # optimal: the nearest point of the feasible polygon (KKT: on the row's edge, u1 at its bound)
    np.testing.assert_allclose(u, [0.5, -1.0], atol=1e-9)
    rng = np.random.default_rng(0)
    for _ in range(200):  # every candidate: feasible output, no farther than any feasible sample point
        c = rng.uniform(-4, 4, 2)
        u, ok = safe_input(c, lb, ub, Gu, h)
        assert ok and float((Gu @ u - h)[0]) <= 1e-9
        pts = rng.uniform(-1, 1, (50, 2))
        pts = pts[(pts @ Gu[0]) <= 0]
        assert np.linalg.norm(u - c) <= np.linalg.norm(pts - c, axis=1).min() + 1e-9


def test_safe_input_without_a_feasible_input_is_least_violating_and_says_so():
    from ltvmpc.safety import safe_input
    Gu, h = np.array([[1.0, 0.0], [-1.0, 0.0]]), np.array([-0.5, -0.5])  # u0 <= -0.5 and u0 >= 0.5: empty
    u, feasible = safe_input(np.array([0.3, 2.0]), -np.ones(2), np.ones(2), Gu, h)
    assert not feasible and np.all(np.abs(u) <= 1.0)
    assert (Gu @ u - h).max() <= 1.0 + 1e-9  # the least total violation (1.0) of the two rows


def test_an_answer_the_backend_accepts_is_not_thrown_away_by_the_controller():
    """A backend's answer is accepted with row violations up to its feasibility tolerance (1e-5), but the
    controller rejected an input that broke a hard row by more than 1e-6: a solution 5e-6 from the optimum
    was replaced by the LQR law, 0.7 away, with the plan still 'optimal'. One tolerance now: the input is
    accepted and projected exactly onto the hard rows."""
    from ltvmpc.solvers import Backend, get_backend
    from ltvmpc.solvers.base import ACCEPT_TOL

    class Nudged(Backend):
        """Clarabel's solution with the first input pushed 5e-6 past its most active hard no-slip row (a
        step of 5e-6 along that row's normal: the dynamics rows move by less than 1e-6)."""
        name = "nudged"
        native_cones = True  # (Clarabel takes the terminal ellipse as a cone)

        def __init__(self):
            super().__init__()
            self.inner = get_backend("clarabel")

        def _solve(self, qp, initvals):
            sol = self.inner._solve(qp, initvals)
            L = qp.structure
            z = sol.z.copy()
            G = qp.G.toarray()
            g = G @ z - qp.h
            r = 3 + int(np.argmax(g[3:7]))  # stage 0's hard rows are G rows 3..6
            a = G[r, L.iu[0]]
            z[L.iu[0]] += (5e-6 - g[r]) * a / (a @ a)
            sol.z = z
            return sol

    x, D = np.array([np.deg2rad(25.0), 0.0]), np.full((7, 1), 2.86)
    ctrl = LTVMPC(UAMPipeModel(), 7, Q=CASE1_Q, R=CASE1_R, sigma=1.0, beta=1.1, solver=Nudged())
    plan = ctrl.step(x, D)
    assert plan.ok and 5e-6 <= ACCEPT_TOL
    ref = LTVMPC(UAMPipeModel(), 7, Q=CASE1_Q, R=CASE1_R, sigma=1.0, beta=1.1, solver="clarabel").step(x, D)
    g = ctrl.model.constraints(x, plan.u, D[0])
    assert g[3:].max() <= 1e-12  # projected: the hard rows hold exactly
    assert np.abs(plan.u - ref.u).max() <= 1e-4
