"""Diagnostics by name (issue 35): ``plan.report()`` names the active and violated constraints of a plan by
name and stage, and a fallback's reason in words; ``ctrl.check()`` flags an unstabilisable operating point,
a badly scaled model, an ill-conditioned terminal weight and hard rows no input can meet, and nothing on a
well-posed example."""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from ltvmpc import LTVMPC, ConfigurationError, LinearModel, Model, ShapeError
from ltvmpc.diagnostics import CheckReport, PlanContext, PlanReport
from ltvmpc.plan import Plan

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "examples"))

from cartpole import make_controller  # noqa: E402  (the example's model and weights)

PHI_MAX = 0.6  # the cart-pole's soft pole-angle bound (rad)


def test_the_report_names_the_violated_soft_state_bound_and_its_stage():
    """From a pole angle beyond its soft bound the plan keeps the angle above it for the first stages: the
    report names the state (phi), the side (upper) and the stages, with the slack each takes; its largest
    slack is the plan's slack_max (the QP's own slacks, solved to Clarabel's tolerance)."""
    ctrl = make_controller()
    plan = ctrl.step([0.0, 0.0, 0.7, 0.0])
    assert plan.ok
    report = plan.report()
    assert isinstance(report, PlanReport) and report.ok and report.reason == ""
    phi = [r for r in report.violated if r.name == "phi"]
    assert phi and phi[0].stage == 1  # x_1 cannot be brought back within one step
    first = phi[0]
    assert first.kind == "state bound" and first.side == "upper" and first.soft and first.bound == PHI_MAX
    assert first.value == pytest.approx(plan.X[1, 2], abs=1e-12)
    assert first.slack == pytest.approx(plan.X[1, 2] - PHI_MAX, abs=1e-12) and first.slack > 0.05
    for r in phi:  # every stage it names is one whose predicted angle is beyond the bound
        assert plan.X[r.stage, 2] > PHI_MAX
    assert {r.stage for r in phi} == {k for k in range(1, ctrl.N + 1) if plan.X[k, 2] > PHI_MAX + 1e-5 * 1.6}
    # the QP's largest slack (stage slacks and the terminal one) is the largest the report gives
    assert max(r.slack for r in report.rows if r.soft) == pytest.approx(plan.slack_max, rel=1e-5, abs=1e-6)
    assert not [r for r in report.violated if not r.soft]  # an accepted plan meets its hard rows
    text = str(report)
    assert "phi" in text and "upper" in text and "violated" in text and "state bound" in text
    assert report.find("phi") == tuple(r for r in report.rows if r.name == "phi")


def test_the_report_names_active_input_bounds_and_hard_path_rows():
    """Swinging the pole back from 0.7 rad the controller pushes with the full force at stage 0: the input
    bound F (upper) is active there, and so is the hard motor row motor+ (F + k v <= F_max, v = 0)."""
    ctrl = make_controller()
    plan = ctrl.step([0.0, 0.0, 0.7, 0.0])
    assert plan.U[0, 0] == pytest.approx(10.0, abs=1e-6)  # (the scenario: full force first)
    report = plan.report()
    active = {(r.kind, r.name, r.side, r.stage): r for r in report.active}
    assert ("input bound", "F", "upper", 0) in active and ("input bound", "F", "lower", 0) not in active
    row = active[("path row", "motor+", "", 0)]
    assert row.value == pytest.approx(plan.U[0, 0] + 2.0 * plan.X[0, 1] - 10.0, abs=1e-12) and not row.soft
    assert row.bound == 0.0 and row.slack == 0.0
    assert not report.find("motor-")  # (-F - k v <= F_max is 20 N inside)


def test_a_fallback_plans_report_gives_the_reason_and_the_hard_bound_it_cannot_meet():
    """With the pole-angle bound hard, 0.7 rad leaves the QP infeasible: the plan is the fallback, and its
    report says so in words (the QP infeasible, the LQR law applied on this first step) and shows the hard
    bound phi (upper) violated at stage 1 by the fallback's prediction."""
    ctrl = make_controller(soft_state_bounds=False)
    plan = ctrl.step([0.0, 0.0, 0.7, 0.0])
    assert not plan.ok
    report = plan.report()
    assert not report.ok and report.fallback == plan.fallback
    assert "infeasible" in report.reason and "LQR law" in report.reason
    assert "FALLBACK" in str(report) and report.reason in str(report)
    hard_phi = [r for r in report.violated if r.name == "phi" and not r.soft]
    assert hard_phi and hard_phi[0].stage == 1 and hard_phi[0].side == "upper"
    # the next step (still infeasible) falls back on the shifted previous plan, and says so
    again = ctrl.step([0.0, 0.0, 0.7, 0.0]).report()
    assert "previous plan, shifted" in again.reason


class RowsRaise(Model):
    """A double integrator whose path row raises once ``armed``: the step falls back on the model's fault."""

    def __init__(self):
        super().__init__(nx=2, nu=1, nd=0, ts=0.1, u_lb=[-1.0], u_ub=[1.0], constraint_names=["speed"],
                         state_names=["p", "v"], input_names=["a"])
        self.armed = False

    def step(self, x, u, d):
        return np.array([x[0] + 0.1 * x[1], x[1] + 0.1 * u[0]])

    def constraints(self, x, u, d):
        if self.armed:
            raise RuntimeError("sensor table missing")
        return np.array([x[1] - 2.0])


def test_a_model_fault_fallbacks_report_gives_the_exception_and_still_lists_the_bounds():
    model = RowsRaise()
    ctrl = LTVMPC(model, horizon=5, solver="clarabel", evaluation="numpy")
    model.armed = True
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # (the one ModelFaultWarning)
        plan = ctrl.step([0.0, 0.0])
    report = plan.report()
    assert not report.ok and "raised an exception" in report.reason and "sensor table missing" in report.reason
    assert any("path rows not evaluated" in n for n in report.notes)


def test_the_terminal_set_is_reported_in_the_qps_form_with_the_reference():
    """The terminal ellipse's row is ||x_N - x_ref_N||_P against sqrt(beta), its slack the QP's; with the
    step's reference passed it is measured from that reference."""
    ctrl = make_controller()
    x_ref = np.array([0.4, 0.0, 0.0, 0.0])
    plan = ctrl.step([0.0, 0.0, 0.7, 0.0], x_ref=x_ref)
    for ref in (x_ref, np.zeros(4)):
        e = plan.X[-1] - ref
        level = float(np.sqrt(e @ ctrl.P @ e))
        rows = plan.report(x_ref=ref if ref.any() else None).find("ellipse")
        assert len(rows) == 1 and rows[0].kind == "terminal set" and rows[0].stage == ctrl.N and rows[0].soft
        assert rows[0].value == pytest.approx(level) and rows[0].bound == pytest.approx(np.sqrt(ctrl.beta))
        assert rows[0].status == "violated" and rows[0].slack == pytest.approx(level - np.sqrt(ctrl.beta))
    with pytest.raises(ShapeError, match="x_ref"):
        plan.report(x_ref=[0.0, 0.0])


def test_every_plan_refers_to_its_controllers_one_context_and_a_hand_made_plan_has_none():
    ctrl = make_controller()
    plan = ctrl.step([0.0, 0.0, 0.1, 0.0])
    assert plan.context is ctrl.plan_context and isinstance(plan.context, PlanContext)
    assert ctrl.step([0.0, 0.0, 0.1, 0.0]).context is plan.context  # (one object, built at construction)
    assert plan.context.state_names == ("p", "p_dot", "phi", "phi_dot")
    assert not plan.context.x_ub.flags.writeable
    bare = Plan(u=np.zeros(1), X=np.zeros((2, 4)), U=np.zeros((1, 1)), status="optimal")
    with pytest.raises(ConfigurationError, match="no controller context"):
        bare.report()


def test_the_native_one_call_plans_carry_the_context_and_report_like_the_python_steps():
    """The one native call builds its Plans from a template of attributes: the context is in it, so its
    plans report the same rows as the Python step's plans of the same controller set-up."""
    from test_native_step import linear, pair
    native, python = pair(linear(soft=True), beta=0.5)
    x = np.array([1.2, 1.4, -0.2])
    for _ in range(3):
        a, b = native.step(x), python.step(x)
        assert type(a) is Plan and a.context is native.plan_context and b.context is python.plan_context
        ra, rb = a.report(), b.report()
        assert [(r.kind, r.name, r.stage, r.side, r.status) for r in ra.rows] == \
            [(r.kind, r.name, r.stage, r.side, r.status) for r in rb.rows]
        for r, s in zip(ra.rows, rb.rows):
            assert r.value == pytest.approx(s.value, abs=1e-8) and r.slack == pytest.approx(s.slack, abs=1e-8)
        x = native.model.step(x, a.u, np.zeros(native.model.nd))
    assert native.plan_context == python.plan_context  # (equal by value: same model, same set-up)


# ----------------------------------------------------------------------------------------------- check()


def test_a_well_posed_example_gives_no_warnings():
    ctrl = make_controller()
    report = ctrl.check([0.0, 0.0, 0.4, 0.0])
    assert isinstance(report, CheckReport) and report.ok, str(report)
    assert {f.topic for f in report.findings} == {"stabilisability", "DARE conditioning", "Hessian conditioning",
                                                  "scaling", "hard rows at x"}
    assert all(f.severity == "info" for f in report.findings)


def test_an_unstabilisable_operating_point_is_flagged_with_the_mode_and_what_to_change():
    """x0 grows by 1.1 per step and no input reaches it (the DARE has no stabilising solution, so P is
    given); the same model with the input acting on x0 too is stabilisable."""
    A = np.array([[1.1, 0.0], [0.0, 0.5]])
    bad = LinearModel(A, [[0.0], [1.0]], 0.1, [-1.0], [1.0], state_names=["drift", "speed"])
    report = LTVMPC(bad, horizon=5, P=np.eye(2)).check()
    found = report.topic("stabilisability")
    assert len(found) == 1 and found[0].severity == "error" and found[0] in report.errors
    assert "1.1" in found[0].message and "drift" in found[0].message and "speed" not in found[0].message
    assert "input" in found[0].advice and not report.ok
    good = LinearModel(A, [[1.0], [1.0]], 0.1, [-1.0], [1.0])
    assert all(f.severity == "info" for f in LTVMPC(good, horizon=5).check().topic("stabilisability"))


class Reactor(Model):
    """do-mpc's CSTR in physical units: concentrations c_A, c_B (mol/l, 0.1..2), temperatures T_R, T_K
    (deg C, 50..140), feed F (1/h, 5..100) and cooling Q_dot (kW, -8500..0); its variables span 1e-1..1e4.
    ``S``, ``T`` divide states and inputs (the same reactor in variables of order one)."""

    def __init__(self, S=(1.0, 1.0, 1.0, 1.0), T=(1.0, 1.0)):
        self.S, self.T = np.asarray(S, float), np.asarray(T, float)
        x_op, u_op = np.array([0.8, 0.5, 134.14, 130.0]), np.array([18.83, -4495.7])
        super().__init__(nx=4, nu=2, nd=0, ts=0.005, u_lb=np.array([5.0, -8500.0]) / self.T,
                         u_ub=np.array([100.0, 0.0]) / self.T, x_lb=np.array([0.1, 0.1, 50.0, 50.0]) / self.S,
                         x_ub=np.array([2.0, 2.0, 140.0, 140.0]) / self.S,
                         state_names=["c_A", "c_B", "T_R", "T_K"], input_names=["F", "Q_dot"],
                         operating_point=(x_op / self.S, u_op / self.T))

    def f(self, x, u, d):
        (cA, cB, TR, TK), (F, Qd) = np.asarray(x) * self.S, np.asarray(u) * self.T
        K1 = 1.287e12 * np.exp(-9758.3 / (TR + 273.15))
        K3 = 9.043e9 * np.exp(-8560.0 / (TR + 273.15))
        dcA = F * (5.1 - cA) - K1 * cA - K3 * cA ** 2
        dcB = -F * cB + K1 * cA - K1 * cB
        heat = (K1 * cA * 4.2 - K1 * cB * 11.0 - K3 * cA ** 2 * 41.85) / (-0.9342 * 3.01)
        dTR = heat + F * (130.0 - TR) + 4032.0 * 0.215 * (TK - TR) / (0.9342 * 3.01 * 10.01)
        dTK = (Qd + 4032.0 * 0.215 * (TR - TK)) / (5.0 * 2.0)
        return np.array([dcA, dcB, dTR, dTK]) / self.S


def test_a_badly_scaled_model_is_flagged_with_a_hint_to_rescale_and_the_rescaled_one_is_not():
    raw = LTVMPC(Reactor(), horizon=10, Q=[1.0, 1.0, 0.0, 0.0], R=[0.1, 1e-3], evaluation="numpy")
    found = raw.check().topic("scaling")
    assert len(found) == 1 and found[0].severity == "warning"
    assert "Q_dot" in found[0].message and "rescale" in found[0].advice and "Q_dot ~ 8.5e+03" in found[0].advice
    S, T = (2.0, 2.0, 140.0, 140.0), (100.0, 8500.0)
    scaled = LTVMPC(Reactor(S, T), horizon=10, Q=[1.0, 1.0, 0.0, 0.0], R=[0.1, 1e-3], evaluation="numpy")
    assert scaled.check().topic("scaling")[0].severity == "info"


def test_an_ill_conditioned_terminal_weight_is_flagged():
    model = LinearModel(np.eye(2) * 0.9, np.eye(2), 0.1, [-1.0, -1.0], [1.0, 1.0])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # (the controller's own ConditioningWarning at construction)
        ctrl = LTVMPC(model, horizon=5, P=np.diag([1e5, 1e-5]))
    report = ctrl.check()
    assert report.topic("DARE conditioning")[0].severity == "warning"
    assert report.topic("Hessian conditioning")[0].severity == "warning"
    assert LTVMPC(model, horizon=5).check().ok


def test_hard_rows_no_input_can_meet_at_x_are_flagged():
    """At a cart speed of 12 m/s the motor row F + 2 v <= 10 asks for F <= -14 N, beyond the input bound
    -10 N: no input meets it there, and every step from there falls back."""
    ctrl = make_controller()
    report = ctrl.check([0.0, 12.0, 0.0, 0.0])
    found = report.topic("hard rows at x")
    assert len(found) == 1 and found[0].severity == "error" and "motor+" in found[0].message
    assert "motor-" not in found[0].message and "soft" in found[0].advice
    assert ctrl.check([0.0, 3.0, 0.0, 0.0]).topic("hard rows at x")[0].severity == "info"
    assert ctrl.check().topic("hard rows at x") == ()  # (no state given: not checked)
    with pytest.raises(ShapeError, match="state x"):
        ctrl.check([0.0, 1.0])


def test_the_diagnostics_page_runs_as_written_and_is_linked():
    sys.path.insert(0, str(ROOT / "docs"))
    from _tutorial import run_page
    ns = run_page(ROOT / "docs" / "diagnostics.md")
    assert "phi" in str(ns["report"]) and ns["review"].ok
    assert "\ndiagnostics\n" in (ROOT / "docs" / "index.md").read_text()
