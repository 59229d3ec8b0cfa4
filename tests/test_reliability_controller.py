"""The controller's own reliability: one thread at a time, read-only plans, the model's own faults, no
copies or pickles of a controller, and the documented first previous input."""

from __future__ import annotations

import copy
import pickle
import threading
import warnings

import numpy as np
import pytest

from ltvmpc import LTVMPC, NMPC, ConfigurationError, Model, ShapeError
from ltvmpc.exceptions import ModelFaultWarning
from ltvmpc.solvers import get_backend
from ltvmpc.solvers.faults import FaultInjectingBackend


class Pendulum(Model):
    """x = [phi, omega], u = [tau]; ``hook(x)`` runs inside every numeric evaluation of f (a test's probe)."""

    def __init__(self, hook=None):
        super().__init__(nx=2, nu=1, nd=0, ts=0.05, u_lb=[-4.0], u_ub=[4.0], x_lb=[-np.inf, -3.0],
                         x_ub=[np.inf, 3.0], state_names=["phi", "omega"], input_names=["tau"])
        self.hook = hook

    def f(self, x, u, d):
        if self.hook is not None:
            self.hook(np.asarray(x, float))
        return np.array([x[1], (-9.81 * 0.5 * np.sin(x[0]) - 0.1 * x[1] + u[0]) / 0.5])

    def f_symbolic(self, x, u, d, ops):
        return [x[1], (-9.81 * 0.5 * ops.sin(x[0]) - 0.1 * x[1] + u[0]) / 0.5]


REF = dict(x_ref=[0.8, 0.0], u_ref=[9.81 * 0.5 * np.sin(0.8)])


def test_a_second_thread_inside_a_step_is_refused_and_the_first_step_completes():
    """Two threads stepping one controller crashed the process (osqp: double free) or returned plans for a
    state nobody passed (riccati). Now the second gets a ConfigurationError at once."""
    armed, entered, release = threading.Event(), threading.Event(), threading.Event()

    def hold(x):
        if armed.is_set() and not entered.is_set():  # (the first evaluation of the held step only)
            entered.set()
            assert release.wait(30)

    ctrl = LTVMPC(Pendulum(hold), horizon=10, Q=[20.0, 0.5], R=[0.05], solver="osqp", evaluation="numpy")
    armed.set()
    out = {}
    t = threading.Thread(target=lambda: out.setdefault("plan", ctrl.step([0.3, 0.0], **REF)))
    t.start()
    assert entered.wait(30)
    with pytest.raises(ConfigurationError, match="another call of this controller is running"):
        ctrl.step([0.0, 0.0], **REF)
    with pytest.raises(ConfigurationError, match=r"reset\(\)"):
        ctrl.reset()
    release.set()
    t.join(30)
    assert out["plan"].ok and np.isfinite(out["plan"].u).all()
    assert ctrl.step([0.3, 0.0], **REF).ok  # the controller is free again


@pytest.mark.parametrize("solver", ["osqp", "riccati"])
def test_two_controllers_in_two_threads_give_the_sequential_plans(solver):
    states = [np.array([0.1 * k, 0.0]) for k in range(8)]

    def run(ctrl):
        return [ctrl.step(x, **REF).u.copy() for x in states]

    make = lambda: LTVMPC(Pendulum(), horizon=10, Q=[20.0, 0.5], R=[0.05], solver=solver)
    expected = run(make())
    got = {}
    threads = [threading.Thread(target=lambda i=i: got.setdefault(i, run(make()))) for i in range(2)]
    for th in threads:
        th.start()
    for th in threads:
        th.join(120)
    for i in range(2):
        np.testing.assert_array_equal(np.array(got[i]), np.array(expected))


@pytest.mark.parametrize("solver,evaluation", [("osqp", "numpy"), ("clarabel", "compiled"), ("riccati", "auto")])
def test_plans_are_read_only_so_editing_one_changes_no_later_input(solver, evaluation):
    """On the Python path the returned Plan shared its arrays with the controller: plan.u *= 10 changed the
    next input, and editing plan.X the next linearisation."""
    a = LTVMPC(Pendulum(), horizon=10, Q=[20.0, 0.5], R=[0.05], solver=solver, evaluation=evaluation)
    b = LTVMPC(Pendulum(), horizon=10, Q=[20.0, 0.5], R=[0.05], solver=solver, evaluation=evaluation)
    pa, pb = a.step([0.2, 0.0], **REF), b.step([0.2, 0.0], **REF)
    for name in ("u", "X", "U"):
        arr = getattr(pa, name)
        assert not arr.flags.writeable, name
        with pytest.raises(ValueError):
            arr *= 10.0
    qa, qb = a.step([0.25, 0.1], **REF), b.step([0.25, 0.1], **REF)
    np.testing.assert_array_equal(qa.u, qb.u)
    assert not np.shares_memory(pa.X, qa.X) and not np.shares_memory(pa.u, qa.u)
    np.testing.assert_array_equal(pa.u, pb.u)  # the first plan is untouched by the second step


def test_nmpc_plans_are_read_only_too():
    plan = NMPC(Pendulum(), 10, Q=[20.0, 0.5], R=[0.05]).step([0.2, 0.0], **REF)
    assert not plan.u.flags.writeable and not plan.U.flags.writeable


def _raises_beyond(limit):
    def hook(x):
        if x[0] > limit:
            raise RuntimeError(f"model bug at phi = {x[0]:.3f}")
    return hook


def test_an_exception_in_the_users_model_gives_the_safe_input_and_one_warning():
    """An exception raised by the user's model inside step (a bug that shows only in some region) escaped
    step() with no safe input."""
    ctrl = LTVMPC(Pendulum(), horizon=10, Q=[20.0, 0.5], R=[0.05], solver="osqp", evaluation="numpy")
    ctrl.model.hook = _raises_beyond(0.5)  # (after the construction's self-check, which samples wider states)
    assert ctrl.step([0.1, 0.0], **REF).ok
    with pytest.warns(ModelFaultWarning, match="RuntimeError: model bug") as seen:
        plans = [ctrl.step([0.6 + 0.01 * k, 0.0], **REF) for k in range(5)]
    assert len([w for w in seen if issubclass(w.category, ModelFaultWarning)]) == 1
    for p in plans:
        assert p.fallback and "RuntimeError: model bug" in p.status and "RuntimeError" in p.fallback
        assert np.isfinite(p.u).all() and -4.0 <= p.u[0] <= 4.0
    ctrl.reset()  # (the last plan, x held at 0.64, is in the bug's region: the next step would linearise there)
    assert ctrl.step([0.1, 0.0], **REF).ok  # back in the region where the model works


def test_with_compiled_evaluation_a_failed_solve_and_a_numeric_model_bug_still_give_a_safe_input():
    """With compiled evaluation the numeric f runs only in the fallback (its rollout), so a failed solve
    combined with a bug in f crashed the loop."""
    backend = FaultInjectingBackend(get_backend("clarabel"), mode="fail", rate=1.0)
    ctrl = LTVMPC(Pendulum(), horizon=10, Q=[20.0, 0.5], R=[0.05], solver=backend, evaluation="compiled")
    ctrl.model.hook = _raises_beyond(-10.0)  # the numeric f always raises now; the compiled QP never calls it
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ModelFaultWarning)
        p = ctrl.step([0.2, 0.0], **REF)
    assert p.fallback and np.isfinite(p.u).all() and -4.0 <= p.u[0] <= 4.0
    assert np.isfinite(p.X).all()


class WrongShape(Pendulum):
    def linearize(self, x, u, d):
        A, B, c = super().linearize(x, u, d)
        return (A, B[:, :0], c) if x[0] > 0.15 else (A, B, c)  # a user's Jacobian of the wrong shape, there


def test_a_wrong_shape_from_the_model_is_a_fallback_naming_it_and_raise_mode_raises():
    ctrl = LTVMPC(WrongShape(), horizon=5, solver="clarabel", evaluation="numpy")
    with pytest.warns(ModelFaultWarning):
        p = ctrl.step([0.2, 0.0])
    assert p.fallback and "shape" in p.status and np.isfinite(p.u).all()
    strict = LTVMPC(WrongShape(), horizon=5, solver="clarabel", evaluation="numpy", on_model_error="raise")
    with pytest.raises(Exception, match="shape"):
        strict.step([0.2, 0.0])
    with pytest.raises(ConfigurationError, match="on_model_error"):
        LTVMPC(Pendulum(), horizon=5, on_model_error="ignore")


def test_bad_arguments_still_raise_when_model_faults_are_caught():
    ctrl = LTVMPC(Pendulum(), horizon=5)
    with pytest.raises(ShapeError, match="state x"):
        ctrl.step([0.2, 0.0, 1.0])


def test_a_controller_refuses_to_be_copied_or_pickled_with_an_ltvmpc_error():
    ctrl = LTVMPC(Pendulum(), horizon=5, solver="riccati")
    with pytest.raises(ConfigurationError, match="build another"):
        copy.deepcopy(ctrl)
    with pytest.raises(ConfigurationError, match="cannot be pickled"):
        pickle.dumps(ctrl)


def test_the_first_previous_input_is_the_reference_clipped_to_the_box_as_documented():
    """The docs said u_ref[0]; the controller clips it onto the input box (a rate bound from outside the box
    could leave no feasible input). The docstring now says so; the behaviour is pinned here."""
    ctrl = LTVMPC(Pendulum(), horizon=5, du_max=0.5, solver="clarabel")
    refs = ctrl.references(u_ref=[9.0])
    assert refs.u_prev.tolist() == [4.0]
    assert "clipped to the input box" in LTVMPC.step.__doc__


class Feed(Model):
    """x+ = x + ts (u^2 - x): the input acts through u^2, so linearised at u = 0 it has no effect (a reactor
    without feed)."""

    def __init__(self):
        super().__init__(nx=1, nu=1, nd=0, ts=0.1, u_lb=[0.0], u_ub=[2.0], state_names=["c"], input_names=["q"])

    def f(self, x, u, d):
        return np.array([u[0] ** 2 - x[0]])

    def f_symbolic(self, x, u, d, ops):
        return [u[0] ** 2 - x[0]]


@pytest.mark.parametrize("solver", ["clarabel", "riccati"])
def test_reset_with_a_guess_linearises_the_first_step_along_it(solver):
    """The first step linearised at u = 0 (zero feed) cannot see the input at all; reset(U=...) gives it a
    place to linearise where the input acts. Later steps shift their own plans as before."""
    make = lambda: LTVMPC(Feed(), horizon=10, Q=[10.0], R=[0.01], solver=solver, operating_point=([1.0], [1.0]))
    plain, guessed = make(), make()
    guessed.reset(U=[1.0])
    p0, g0 = plain.step([0.2], x_ref=[1.0]), guessed.step([0.2], x_ref=[1.0])
    assert p0.ok and g0.ok
    assert p0.u[0] < 0.01 and g0.u[0] > 0.5  # blind at zero feed (the input bound 0); feeding along the guess
    # the guess served one step: from the same plan both controllers step alike
    twin = make()
    twin.reset(U=[1.0])
    twin.step([0.2], x_ref=[1.0])
    np.testing.assert_array_equal(twin.step([0.3], x_ref=[1.0]).u, guessed.step([0.3], x_ref=[1.0]).u)
    with pytest.raises(ShapeError, match="reset X"):
        guessed.reset(X=np.zeros((3, 3)))
    assert guessed.step([0.3], x_ref=[1.0]).ok  # the bad guess changed nothing
