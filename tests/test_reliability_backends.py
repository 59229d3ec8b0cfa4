"""Backends that recover and refuse bad settings (issue 33, items 2, 5, 9 and 12b).

* A misspelt or ill-typed solver setting is a ConfigurationError at construction, with a did-you-mean
  suggestion, for every native backend (not a fallback at every step).
* DAQP (the backend and the condensed step of a LinearModel): a failed setup (a hard row no input can meet at
  the measured state; a forecast of 1e32) or solve never leaves the workspace unusable: the next feasible step
  is solved, with the plan of a fresh controller.
* ProxSuite: a persistent solver whose carried state makes it fail a QP (driven there through its real API)
  solves it afresh once; its first solve on a structure is bounded by the budget as well.
"""

import warnings

import numpy as np
import pytest

from conftest import step_qp
from ltvmpc import LTVMPC, ConfigurationError, LinearModel
from ltvmpc.solvers import get_backend
from test_native_step import linear

NATIVE = ("clarabel", "osqp", "piqp", "proxsuite", "daqp")
#: a misspelt setting per backend, and the name it was meant to be
TYPOS = {"clarabel": ("tol_fes", "tol_feas"), "osqp": ("eps_abz", "eps_abs"), "piqp": ("eps_abz", "eps_abs"),
         "proxsuite": ("eps_abz", "eps_abs"), "daqp": ("iter_limt", "iter_limit")}
#: a value of the wrong type per backend (each solver's own setter refuses it)
BAD_TYPES = {"clarabel": ("tol_feas", "tight"), "osqp": ("eps_abs", "tight"), "piqp": ("eps_abs", "tight"),
             "proxsuite": ("eps_abs", "tight"), "daqp": ("iter_limit", "many")}
#: a value of the right type that the solver's own setup refuses (Clarabel: an unknown method name; OSQP:
#: rho must be positive; PIQP: tolerances must be positive)
BAD_VALUES = {"clarabel": ("direct_solve_method", "no-such-method"), "osqp": ("rho", -1.0),
              "piqp": ("eps_abs", -1.0), "proxsuite": ("max_iter", 0)}
#: settings the solver takes (the construction must still accept them)
GOOD = {"clarabel": {"tol_feas": 1e-10, "max_iter": 80}, "osqp": {"eps_abs": 1e-7, "polishing": False},
        "piqp": {"eps_abs": 1e-9, "max_iter": 100}, "proxsuite": {"eps_abs": 1e-8, "max_iter": 500},
        "daqp": {"iter_limit": 500, "primal_tol": 1e-7}}


def small(solver, **kw):
    """A controller of the small linear model (three states, two inputs, one path row) with ``solver``."""
    extra = {"formulation": "condensed"} if solver == "daqp" else {}
    return LTVMPC(linear(), horizon=8, Q=[5.0, 1.0, 1.0], R=[0.1, 0.1], solver=solver, **extra, **kw)


# ---------------------------------------------------------------------------------------------- item 5
@pytest.mark.parametrize("solver", NATIVE)
def test_a_misspelt_setting_is_refused_at_construction_with_a_suggestion(solver):
    typo, meant = TYPOS[solver]
    with pytest.raises(ConfigurationError, match=rf"unknown setting\(s\) \['{typo}'\] for solver '{solver}'.*"
                                                 rf"did you mean '{meant}'.*valid: \["):
        small(solver, solver_options={typo: 1e-9})
    with pytest.raises(ConfigurationError, match=f"did you mean '{meant}'"):
        get_backend(solver, **{typo: 1e-9})


@pytest.mark.parametrize("solver", NATIVE)
def test_a_value_the_solver_rejects_is_refused_at_construction(solver):
    key, value = BAD_TYPES[solver]
    with pytest.raises(ConfigurationError, match=f"solver '{solver}'.*{key}"):
        small(solver, solver_options={key: value})
    if solver in BAD_VALUES:
        key, value = BAD_VALUES[solver]
        with pytest.raises(ConfigurationError, match=f"solver '{solver}'.*{key}"):
            small(solver, solver_options={key: value})


@pytest.mark.parametrize("solver", NATIVE)
def test_valid_settings_are_still_taken_and_used(solver):
    ctrl = small(solver, solver_options=GOOD[solver])
    for k, v in GOOD[solver].items():
        assert ctrl.backend.options[k] == v
    plan = ctrl.step(np.array([0.3, 0.0, -0.2]), np.zeros((8, 1)))
    assert not plan.fallback, plan.fallback


# ---------------------------------------------------------------------------------------------- item 2
def state_row_model():
    """x+ = x + u, |u| <= 1, with the hard path row x <= 1 (no input in it): at a measured x > 1 no input meets
    stage 0's row, and DAQP's setup on the condensed QP (a zero row with a negative right-hand side) fails."""
    return LinearModel([[1.0]], [[1.0]], 0.1, [-1.0], [1.0], C=[[1.0]], D=[[0.0]], h=[1.0])


def daqp_controller(model, native_step, **kw):
    return LTVMPC(model, horizon=5, Q=[1.0], R=[0.1], solver="daqp", formulation="condensed",
                  native_step=native_step, **kw)


@pytest.mark.parametrize("native_step", [None, False], ids=["condensed step", "python step"])
def test_daqp_recovers_from_an_infeasible_hard_row_at_the_measured_state(native_step):
    model = state_row_model()
    ctrl = daqp_controller(model, native_step)
    assert ctrl.native_step == (native_step is None)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for x in ([5.0], [0.5], [-0.3], [5.0], [0.5], [0.2]):
            plan = ctrl.step(np.array(x))  # never raises
            assert np.all(np.isfinite(plan.u)) and abs(plan.u[0]) <= 1.0
            if x[0] > 1.0:
                assert "no input meets the hard rows" in plan.fallback
                continue
            # a feasible state after the infeasible one: solved, with a fresh controller's input
            assert not plan.fallback, plan.fallback
            fresh = daqp_controller(model, native_step).step(np.array(x))
            np.testing.assert_allclose(plan.u, fresh.u, rtol=0, atol=1e-9)


@pytest.mark.parametrize("native_step", [None, False], ids=["condensed step", "python step"])
def test_daqp_recovers_from_a_step_with_a_huge_finite_forecast(native_step):
    """One forecast of 1e32 (finite, so the step takes it) puts DAQP's bounds beyond its infinity: that step
    falls back, and the next ones are a fresh controller's."""
    model = linear()
    kw = dict(horizon=12, Q=[5.0, 1.0, 1.0], R=[0.1, 0.1], solver="daqp", formulation="condensed",
              P=np.eye(3) * 10.0, native_step=native_step)
    ctrl, x, d0 = LTVMPC(model, **kw), np.array([0.3, 0.0, -0.2]), np.zeros((12, 1))
    want = LTVMPC(model, **kw).step(x, d0)
    assert not want.fallback
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ctrl.step(x, d0)
        glitch = ctrl.step(x, np.full((12, 1), 1e32))
        assert glitch.fallback and np.all(np.isfinite(glitch.u))
        for _ in range(3):
            plan = ctrl.step(x, d0)
            assert not plan.fallback, plan.fallback
            np.testing.assert_allclose(plan.u, want.u, rtol=0, atol=1e-9)


# ---------------------------------------------------------------------------------------------- item 9
def test_proxsuite_solves_afresh_when_its_carried_state_makes_it_fail():
    """The persistent ProxQP solver is driven into a failed state through its own API (its tolerance set to -1:
    no iterate can meet it, so it always ends at its iteration limit, on any CPU): the backend then
    initialises a fresh solver from its own settings and solves the same QP within the (ample) budget."""
    ctrl = small("proxsuite")
    x, D = np.array([0.3, 0.0, -0.2]), np.zeros((8, 1))
    qp = step_qp(ctrl, x, D)
    be = get_backend("proxsuite", max_iter=200, max_iter_in=60)
    # ample (a day): the budget-sized limits are the solver's own (200 outer, 60 inner) at any speed; nothing is timed
    be.set_time_budget(1e5)
    first = be.solve(qp)
    assert first.ok and "retried_afresh" not in first.info
    be.solver.settings.eps_abs = -1.0  # the carried state: this solver can no longer converge
    second = be.solve(qp)
    assert second.ok, second.status
    assert "MAX_ITER" in second.info["retried_afresh"]
    np.testing.assert_allclose(second.z, first.z, rtol=0, atol=1e-6)
    assert be.solver.settings.eps_abs > 0  # the fresh solver has the backend's settings
    assert be.solve(qp).ok  # and keeps solving


def test_proxsuite_with_a_spent_budget_stops_at_the_floor():
    """A budget spent before the solve still runs at most FLOOR**2 inner iterations (the documented overrun),
    not the 400 of the old floor."""
    ctrl = small("proxsuite")
    qp = step_qp(ctrl, np.array([0.3, 0.0, -0.2]), np.zeros((8, 1)))
    be = get_backend("proxsuite")
    assert be.solve(qp).ok  # (measured once)
    be.set_time_budget(1e-9)
    sol = be.solve(qp)
    s = be.solver.settings
    assert (s.max_iter, s.max_iter_in) == (be.FLOOR, be.FLOOR) and be.FLOOR ** 2 <= 25
    assert sol.iterations is not None and sol.iterations <= be.FLOOR * (be.FLOOR + 1)


@pytest.mark.parametrize("seed", [86, 92, 115, 126, 169, 184, 189, 271])
def test_proxsuite_solves_the_feasible_well_conditioned_random_first_steps_it_ran_out_of_iterations_on(seed):
    """``solvers_bench random``'s first-step QPs of seeds 86, 92, 115, 126, 169, 184, 189 and 271 (feasible,
    terminal weight condition number below 1e8, a soft terminal ellipse with an exact-penalty weight of
    4e5-2e6): ProxQP ran out of iterations on them (86, 126, 169 and 271 at its own limit of 10000 outer
    iterations, 92, 115 and 189 at the first-solve probe) or reported them primal infeasible (184); on 169 and
    271 the rescaled retry, too, ran out within the probe's limits (its solve needs 240-900 inner iterations in
    11-12 outer ones: the inner-heavy split). The backend must solve each to its tolerance (an accepted
    answer: status optimal, or optimal_inaccurate for a "closest primal feasible" one as on 184 here, and the
    rows within the feasibility tolerance) and agree with tight Clarabel on the same polygon QP: the first input within 1e-4
    and the objective within 1e-6, or 1e-4 for a rescaled answer (all relative; far below the 2e-2 to 2e-1 of a
    stalled solve). The budget is ample (a day), so the result depends on no machine's speed."""
    from solvers_bench import random_problems as rp
    p = rp.draw(seed)
    ctrl = rp.controller(p, "proxsuite")
    qp = ctrl.next_qp(p.x0)
    assert np.linalg.cond(ctrl.P) < rp.COND_LIMIT  # (well conditioned, as the benchmark counts it)
    ref = rp.reference(rp.polygon_qp(qp, ctrl.backend.polygon_facets))
    assert ref.ok and ref.z is not None  # (feasible)
    be = ctrl.backend
    be.set_time_budget(1e5)
    sol = be.solve(qp)
    assert sol.ok and sol.status in ("optimal", "optimal_inaccurate"), sol.status
    assert sol.info["violation"] <= be.feasibility_tol
    u, u_ref = ctrl.qp.unpack(sol.z)[1][0], ctrl.qp.unpack(ref.z)[1][0]
    assert np.abs(u - u_ref).max() <= 1e-4 * (1.0 + np.abs(u_ref).max())

    def objective(z):
        return 0.5 * z @ (qp.P @ z) + qp.q @ z
    # (a rescaled answer's dual tolerance is eps_abs in the scaled units, s = max|q| ~ 1e6 times looser in the
    # original ones: on 189 the rescaled solve, with or without iteration limits, ends 2.4e-5 to 2.8e-5 from the
    # reference's objective; 1e-4 is still 200 times below a stalled solve's 2e-2)
    rel = 1e-4 if "rescaled" in sol.info else 1e-6
    assert abs(objective(sol.z) - objective(ref.z)) <= rel * (1.0 + abs(objective(ref.z)))


# ------------------------------------------------------------------------------- item 5, qpsolvers:<name>
#: a misspelt setting per qpsolvers solver, the name it was meant to be, and a valid setting
QPSOLVERS_TYPOS = {"osqp": ("eps_abz", "eps_abs", {"eps_abs": 1e-7}),
                   "clarabel": ("tol_fes", "tol_feas", {"tol_feas": 1e-9}),
                   "piqp": ("eps_abz", "eps_abs", {"eps_abs": 1e-9}),
                   "proxqp": ("eps_abz", "eps_abs", {"eps_abs": 1e-9}),
                   "daqp": ("iter_limt", "iter_limit", {"iter_limit": 2000}),
                   "quadprog": ("factorised", "factorized", {"factorized": False})}


def _installed_qpsolvers():
    import qpsolvers
    names = [s for s in QPSOLVERS_TYPOS if s in qpsolvers.available_solvers]
    assert len(names) >= 2, f"at least two of {sorted(QPSOLVERS_TYPOS)} must be installed (found {names})"
    return names


@pytest.mark.parametrize("solver", _installed_qpsolvers())
def test_qpsolvers_backend_refuses_a_misspelt_setting_at_construction_with_a_suggestion(solver):
    """``qpsolvers:<name>`` checks its settings' names against the installed solver's own (qpsolvers would pass
    a misspelt one on, and the solver raise or, for PIQP, ignore it, at every step); a valid setting is still
    taken and the controller solves with it."""
    typo, meant, good = QPSOLVERS_TYPOS[solver]
    with pytest.raises(ConfigurationError, match=rf"unknown setting\(s\) \['{typo}'\] for solver 'qpsolvers:{solver}'"
                                                 rf".*did you mean '{meant}'"):
        small(f"qpsolvers:{solver}", solver_options={typo: 1e-9})
    with pytest.raises(ConfigurationError, match=f"'{typo}': did you mean '{meant}'"):
        get_backend(f"qpsolvers:{solver}", **{typo: 1e-9})
    ctrl = small(f"qpsolvers:{solver}", solver_options=good)
    plan = ctrl.step(np.array([0.3, 0.0, -0.2]), np.zeros((8, 1)))
    assert not plan.fallback, plan.fallback
