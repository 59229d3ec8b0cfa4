"""The sequential QP behind LTVMPC(iterations=k): truthful counts and statuses, a convergence flag, and a
line search that converges where the full-step iteration cycles."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))

import bicycle  # noqa: E402
from ltvmpc import NMPC, get_backend  # noqa: E402
from ltvmpc.solvers import Backend, QPSolution  # noqa: E402

TIGHT = {"tol_gap_abs": 1e-11, "tol_gap_rel": 1e-11, "tol_feas": 1e-11}
#: a unicycle state 0.6 m outside the circle, heading inwards, where the full SQP step cycles between the
#: speed bounds 0 and 2 m/s (found by a seeded search of states near the corridor)
CYCLING = (np.array([3.592, 0.8213, 1.8615]), 0.674)


def test_full_step_cycles_where_the_line_search_reaches_the_nmpc_solution():
    """The line search stops where no step decreases the merit; it reports converged only with its last step
    below sqrt(tol), so that is how close to the NMPC's solution it is certain to be (on an AMD EPYC it stops
    at a step of 1.8e-6, 1.5e-6 from the NMPC's input; elsewhere rounding lets it go on further)."""
    x, t0 = CYCLING
    x_ref, u_ref = bicycle.circle(t0, 15, 0.1)
    nm = NMPC(bicycle.Unicycle(), 15, Q=[5.0, 5.0, 1.0], R=[0.5, 0.5], P=bicycle.make_controller().P, tol=1e-10)
    q = nm.step(x, x_ref=x_ref, u_ref=u_ref)
    full = bicycle.make_controller("clarabel", iterations=100, tol=1e-9, solver_options=TIGHT, globalization="none")
    p = full.step(x, x_ref=x_ref, u_ref=u_ref)
    assert p.iterations == 100 and not p.converged and p.step_norm > 1.0  # cycling: steps of 2 m/s
    assert np.abs(p.u - q.u).max() > 0.1
    tol = 1e-9
    ls = bicycle.make_controller("clarabel", iterations=100, tol=tol, solver_options=TIGHT)
    r = ls.step(x, x_ref=x_ref, u_ref=u_ref)
    assert r.converged and r.iterations < 100 and r.violation < 1e-9 and r.step_norm <= np.sqrt(tol)
    np.testing.assert_allclose(r.u, q.u, atol=np.sqrt(tol))
    np.testing.assert_allclose(r.U, q.U, atol=np.sqrt(tol))


def test_real_time_iteration_is_one_qp_and_converged_by_definition():
    ctrl = bicycle.make_controller("piqp")
    x_ref, u_ref = bicycle.circle(0.0, 15, 0.1)
    p = ctrl.step([3.2, 0.0, np.pi / 2], x_ref=x_ref, u_ref=u_ref)
    assert p.iterations == 1 and p.converged and p.iteration_status == ["optimal"]


class FailSecond(Backend):
    """Clarabel, except that the second QP of every controller step fails."""

    name = "fail-second"

    def __init__(self):
        super().__init__()
        self.inner = get_backend("clarabel")
        self.calls = 0

    def _solve(self, qp, initvals):
        self.calls += 1
        if self.calls % 3 == 2:
            return QPSolution(None, "failed (injected)", 0.0)
        return self.inner._solve(qp, initvals)


def test_a_failed_later_iteration_is_reported_not_hidden():
    """A QP that failed in iteration 2 was dropped, and the plan said iterations=1, status 'optimal'."""
    ctrl = bicycle.make_controller(FailSecond(), iterations=3)
    x_ref, u_ref = bicycle.circle(0.0, 15, 0.1)
    p = ctrl.step([3.4, -0.5, np.pi / 2], x_ref=x_ref, u_ref=u_ref)
    assert p.iterations == 2 and p.iteration_status == ["optimal", "failed (injected)"]
    assert p.ok and not p.converged  # the first QP's solution is applied; the iteration did not converge


def _merit_controllers():
    import cartpole
    from ltvmpc import LTVMPC
    from ltvmpc.uam import uam_controller
    yield "uam", uam_controller(2, solver="clarabel", iterations=2, evaluation="compiled")  # rows, ellipse
    yield "unicycle", bicycle.make_controller("clarabel", iterations=2)
    # soft state bounds, rate terms (u_prev read), terminal rows
    yield "cart-pole", LTVMPC(cartpole.CartPole(), 12, Q=[1.0, 0.1, 5.0, 0.1], R=[0.1], R_delta=[0.5],
                              iterations=2, terminal_constraints=True, evaluation="compiled")
    # per-stage weights and an output cost (weights and references are the compiled merit's parameters)
    from test_output_cost import N as N_TIP, TipCartPole, _weights
    Q, R, W = _weights()
    yield "outputs", LTVMPC(TipCartPole(), N_TIP, Q=Q, R=R, W=W, iterations=2, evaluation="compiled")


@pytest.mark.parametrize("name,ctrl", list(_merit_controllers()), ids=lambda v: v if isinstance(v, str) else "")
def test_the_compiled_merit_and_rollout_equal_the_numpy_ones(name, ctrl):
    """The sequential QP's merit and rollout, compiled once (ltvmpc.sqp_compiled), equal the NumPy merit
    (ltvmpc.sqp.numpy_merit) and the model's rollout on random trajectories that violate rows and bounds,
    with moving references and a previous input: the same lines in another summation order (1e-9)."""
    from ltvmpc.sqp import merit_of, numpy_merit, rollout_merit
    cm = ctrl.compiled_merit
    assert cm is not None
    m, N = ctrl.model, ctrl.N
    rng = np.random.default_rng(7)
    x0 = ctrl.operating_point[0]
    for _ in range(4):
        U = ctrl.operating_point[1] + rng.normal(0.0, 1.0, (N, m.nu)) * (1.0 + np.abs(ctrl.operating_point[1]))
        D = rng.normal(0.0, 0.3, (N, m.nd))
        refs = ctrl.references(x_ref=rng.normal(0.0, 0.2, (N + 1, m.nx)) + x0, u_ref=rng.normal(0.0, 0.2, m.nu),
                               u_prev=rng.normal(0.0, 0.2, m.nu))
        x = x0 + rng.normal(0.0, 0.1, m.nx)
        if ctrl.output_cost is not None:  # (run-time weights and an output reference, as step(W=, y_ref=) sets)
            ctrl.output_cost.set_step(rng.normal(0.0, 0.3, (N, m.ny)), ctrl.output_cost.W_stages * rng.uniform(0.5, 2))
            ctrl.step(x, Q=ctrl.Q_stages * rng.uniform(0.5, 2.0), R=ctrl.R_stages * rng.uniform(0.5, 2.0),
                      W=ctrl.output_cost.W_stages, y_ref=ctrl.output_cost.y_ref)
        X_ref = ctrl.rollout(x, U, D)
        X, merit = rollout_merit(ctrl, x, U, D, refs)
        np.testing.assert_allclose(X, X_ref, rtol=1e-9, atol=1e-9)
        want = numpy_merit(ctrl, X_ref, U, D, refs)
        assert merit == pytest.approx(want[0], rel=1e-9, abs=1e-9)
        Xp = X_ref + rng.normal(0.0, 0.05, X_ref.shape)  # (not dynamically feasible: the defect counts)
        got, want = merit_of(ctrl, Xp, U, D, refs), numpy_merit(ctrl, Xp, U, D, refs)
        assert got[0] == pytest.approx(want[0], rel=1e-9, abs=1e-9)
        assert got[1] == pytest.approx(want[1], rel=1e-9, abs=1e-12)
        assert want[1] > 0.0  # (violated: the comparison covers the penalty terms)


def test_the_merit_stays_in_numpy_with_the_numpy_evaluation():
    """evaluation="numpy" compiles nothing, the merit included; the iteration still runs (on numpy_merit)."""
    from ltvmpc import LTVMPC
    import cartpole
    ctrl = LTVMPC(cartpole.CartPole(), 10, Q=[1.0, 0.1, 5.0, 0.1], R=[0.1], iterations=3, evaluation="numpy")
    assert ctrl.compiled_merit is None
    p = ctrl.step([0.0, 0.0, 0.1, 0.0])
    assert np.isfinite(p.u).all() and p.iterations >= 2
