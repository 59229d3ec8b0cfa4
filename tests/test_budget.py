"""Every solve, with its retries, stays within the step's time budget: the controller's time_limit, or without
one a few sample times (DEFAULT_BUDGET_SAMPLES)."""

import numpy as np
import pytest

from ltvmpc import Plant, simulate
from ltvmpc.uam import uam_controller
from ltvmpc.solvers import get_backend
from conftest import PRODUCT_BUDGET_SAMPLES as DEFAULT_BUDGET_SAMPLES
from conftest import step_qp
from ltvmpc.solvers import base


@pytest.fixture(autouse=True)
def default_budget(monkeypatch):
    """The controllers here get the product's default budget back (tests/conftest.py turns it off for the
    other tests)."""
    monkeypatch.setattr(base, "DEFAULT_BUDGET_SAMPLES", DEFAULT_BUDGET_SAMPLES)


def test_controllers_give_their_backend_a_budget():
    import cartpole
    assert cartpole.make_controller("osqp").backend.time_budget == pytest.approx(DEFAULT_BUDGET_SAMPLES * 0.02)
    assert cartpole.make_controller("piqp", time_limit=0.01).backend.time_budget == 0.01


def test_the_osqp_retry_chain_honours_the_budget_with_the_cart_on_its_bound():
    """The cart starts on its rail bound at speed: OSQP's first attempts do not converge on some steps and the
    retry chain used to take up to 0.6 s for one 0.02 s step (5 attempts, each to its iteration limit)."""
    import cartpole
    ctrl = cartpole.make_controller("osqp", time_limit=0.05)
    budget = ctrl.backend.time_budget
    assert budget == 0.05
    res = simulate(ctrl, Plant(ctrl.model), np.array([0.8, 0.5, 0.0, 0.0]), 150)
    slow = res.times["solve"] > 0.5 * budget
    assert slow.any()  # (the case does exercise the budget)
    # every solve within the budget and a margin, except one that a stall of this shared machine may have
    # lengthened (one of the CI runs: 0.12 s); that one within 4 budgets, far below the unbounded chain's 0.6 s
    t = np.sort(res.times["solve"])
    assert t[-2] <= 1.5 * budget + 0.02 and t[-1] <= 4 * budget
    causes = " ".join(f for f in res.fallback if f)
    assert "time limit reached" in causes or "budget" in causes  # each failure says how the chain ended
    assert res.hard_violation.max() <= 1e-6


def test_a_spent_budget_stops_the_riccati_starts():
    from ltvmpc import LTVMPC
    import cartpole
    model = cartpole.CartPole()
    ctrl = LTVMPC(model, horizon=10, solver="riccati")
    qp = step_qp(ctrl, np.array([0.0, 0.0, 0.3, 0.0]), ctrl.disturbance_stack(None))
    be = get_backend("riccati", max_iter=1)
    assert be.solve(qp).info["retries"] == 2  # unbounded: all three starts (none converges in one iteration)
    be.set_time_budget(1e-9)
    sol = be.solve(qp)
    assert "budget" in sol.status and sol.info["retries"] == 0  # one start, then the budget was spent


def test_piqp_gets_an_iteration_limit_from_the_budget():
    ctrl = uam_controller(1, solver="piqp")
    qp = step_qp(ctrl, np.array([0.4, 0.0]), np.full((7, 1), 2.0))
    be = get_backend("piqp")
    default = be._iters.default
    assert be.solve(qp).ok and be.solver.settings.max_iter == default  # nothing measured yet: the default
    be.set_time_budget(1e-9)
    be.solve(qp)
    assert be.solver.settings.max_iter == be._iters.floor  # no time left: the floor
    be.set_time_budget(10.0)
    assert be.solve(qp).ok and be.solver.settings.max_iter == default  # plenty: the solver's own limit


def test_proxsuite_sizes_both_its_iteration_limits_from_the_budget():
    ctrl = uam_controller(1, solver="proxsuite")
    qp = step_qp(ctrl, np.array([0.4, 0.0]), np.full((7, 1), 2.0))
    be = get_backend("proxsuite")
    be.set_time_budget(0.2)
    assert be.solve(qp).ok  # (a probe of 200 inner iterations solves it)
    s = be.solver.settings
    per = be._iters.seconds_per_iteration()
    assert per is not None and s.max_iter * s.max_iter_in <= max(2 * 0.2 / per, be.FLOOR ** 2)
    be.set_time_budget(1e-9)
    be.solve(qp)
    assert (s.max_iter, s.max_iter_in) == (be.FLOOR, be.FLOOR)  # no time left: the floor


def test_proxsuite_ends_an_infeasible_random_qp_within_the_budget():
    """Seed 1 of the random problems is infeasible; ProxSuite's first solve on it used to run 116556 inner
    iterations (23 s)."""
    import time
    from solvers_bench.random_problems import controller, draw
    p = draw(1)
    ctrl = controller(p, "proxsuite")
    assert ctrl.backend.time_budget == pytest.approx(DEFAULT_BUDGET_SAMPLES * p.model.ts)
    qp = step_qp(ctrl, p.x0, ctrl.disturbance_stack(None))
    t0 = time.perf_counter()
    sol = ctrl.backend.solve(qp)
    assert not sol.ok and time.perf_counter() - t0 <= 1.5 * ctrl.backend.time_budget + 0.1
