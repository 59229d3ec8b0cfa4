"""The sequential QP behind LTVMPC(iterations=k): truthful counts and statuses, a convergence flag, and a
line search that converges where the full-step iteration cycles."""

import sys
from pathlib import Path

import numpy as np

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
