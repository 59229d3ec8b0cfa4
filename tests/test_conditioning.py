"""Terminal weights: a singular one under a terminal ellipse is refused in the user's terms, a badly
conditioned one is warned about once, naming its condition number and the likely cause."""

import warnings

import numpy as np
import pytest

from ltvmpc import LTVMPC, ConditioningWarning, ConfigurationError, Model


class TwoModes(Model):
    """Two decoupled modes x+ = diag(a) x + b u (discrete step, known symbolically)."""

    def __init__(self, a=(1.0, 1.02), b=(1.0, 1.0)):
        self.a, self.b = np.asarray(a, float), np.asarray(b, float)
        super().__init__(nx=2, nu=1, nd=0, ts=0.1, u_lb=[-10.0], u_ub=[10.0], state_names=["p", "q"])

    def step(self, x, u, d):
        return self.a * np.asarray(x, float) + self.b * float(u[0])

    def step_symbolic(self, x, u, d, ops):
        return [self.a[0] * x[0] + self.b[0] * u[0], self.a[1] * x[1] + self.b[1] * u[0]]

    def constraints_symbolic(self, x, u, d, ops):
        return []


def test_a_singular_q_under_a_terminal_ellipse_names_q_and_the_state():
    with pytest.raises(ConfigurationError, match=r"DARE solution for your Q is singular \(Q gives no weight to p\)"):
        LTVMPC(TwoModes(a=(0.5, 1.02)), horizon=5, Q=[0.0, 1.0], beta=1.0)


def test_a_singular_p_passed_under_a_terminal_ellipse_names_the_p_passed():
    with pytest.raises(ConfigurationError, match="the P you passed has eigenvalues"):
        LTVMPC(TwoModes(), horizon=5, P=np.diag([1.0, 0.0]), beta=1.0)
    LTVMPC(TwoModes(), horizon=5, P=np.diag([1.0, 0.0]))  # without an ellipse a singular P is a valid cost


def test_a_weakly_controllable_model_warns_once_with_the_condition_number():
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        LTVMPC(TwoModes(b=(1.0, 1e-5)), horizon=5, solver="piqp")
    cond = [w for w in seen if issubclass(w.category, ConditioningWarning)]
    assert len(cond) == 1
    msg = str(cond[0].message)
    assert "condition number" in msg and "weakly controllable" in msg


def test_a_well_conditioned_problem_does_not_warn():
    with warnings.catch_warnings():
        warnings.simplefilter("error", ConditioningWarning)
        LTVMPC(TwoModes(), horizon=5, solver="piqp")


@pytest.mark.parametrize("solver", ["clarabel", "piqp"])
def test_a_large_terminal_eigenvalue_does_not_make_interior_points_call_feasible_qps_infeasible(solver):
    """cond(P) = 3.6e8 (b = 1e-4 on the unstable mode) and a state far outside the reachable ellipse: only
    the soft terminal slack (5e3 to 5e4 in sqrt(P) units) keeps the QP feasible. With that slack measured in
    sqrt(P) units, Clarabel called 50 of 50 of these QPs PrimalInfeasible and PIQP 15; in state units
    (HorizonQP.slack_scales) neither fails, and both agree with DAQP's optimum."""
    model = TwoModes(a=(0.9, 1.05), b=(1.0, 1e-4))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConditioningWarning)
        ctrl = LTVMPC(model, horizon=20, solver=solver, beta=1.0)
        ref = LTVMPC(model, horizon=20, solver="daqp", beta=1.0)
    x = np.array([0.0, 0.1])
    for _ in range(10):
        plan, expected = ctrl.step(x), ref.step(x)
        assert not plan.fallback and plan.status.startswith("optimal"), plan.fallback
        assert plan.slack_max > 1e3  # (the QPs are feasible only through the terminal slack)
        assert plan.u == pytest.approx(expected.u, abs=1e-6)
        x = model.step(x, plan.u, None)


def test_proxsuite_converges_on_a_well_conditioned_model_with_large_duals():
    """b = 1e-3 (cond(P) = 3.6e6, below the warning limit), the weak mode beyond what the inputs can hold: the
    inputs saturate and the duals are large. With only an absolute tolerance of 1e-9 ProxSuite ran out of
    iterations on 27 of 30 steps; with a relative one (1e-10) it converges to DAQP's inputs."""
    model = TwoModes(a=(0.9, 1.05), b=(1.0, 1e-3))
    ctrl = LTVMPC(model, horizon=7, solver="proxsuite")
    ref = LTVMPC(model, horizon=7, solver="daqp")
    x = np.array([1.0, 1.0])
    for _ in range(30):
        plan, expected = ctrl.step(x), ref.step(x)
        assert not plan.fallback, plan.fallback
        assert plan.u == pytest.approx(expected.u, abs=1e-6)
        x = model.step(x, plan.u, None)
