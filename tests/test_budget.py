"""Every solve, with its retries, stays within the step's time budget: the controller's time_limit, or without
one a few sample times (DEFAULT_BUDGET_SAMPLES)."""

import numpy as np
import pytest

from conftest import step_qp
from ltvmpc import Plant, simulate
from ltvmpc.simulation import uam_controller
from ltvmpc.solvers import get_backend
from ltvmpc.solvers.base import DEFAULT_BUDGET_SAMPLES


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
    assert res.times["solve"].max() <= 1.5 * budget + 0.02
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


@pytest.mark.parametrize("solver", ["proxsuite", "piqp"])
def test_solvers_without_a_time_limit_get_an_iteration_limit_from_the_budget(solver):
    ctrl = uam_controller(1, solver=solver)
    qp = step_qp(ctrl, np.array([0.4, 0.0]), np.full((7, 1), 2.0))
    be = get_backend(solver)
    default = be._iters.default
    assert be.solve(qp).ok and be.solver.settings.max_iter == default  # nothing measured yet: the default
    be.set_time_budget(1e-9)
    be.solve(qp)
    assert be.solver.settings.max_iter == be._iters.floor  # no time left: the floor
    be.set_time_budget(10.0)
    assert be.solve(qp).ok and be.solver.settings.max_iter == default  # plenty: the solver's own limit
