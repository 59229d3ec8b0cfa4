"""Every required solver against the others on the same QP; registry behaviour."""

import numpy as np
import pytest

from conftest import CASE1_Q, CASE1_R, REQUIRED_SOLVERS, step_qp
from ltvmpc.qp import ConicQP
from ltvmpc import LTVMPC, SolverNotFoundError, available_backends, get_backend
from ltvmpc.uam import UAMPipeModel
from ltvmpc.solvers import backend_infos

QP_ONLY = ("qpsolvers:osqp", "qpsolvers:clarabel", "qpsolvers:piqp", "qpsolvers:proxqp")


def qps():
    """QPs of the paper's scenario: first step (terminal ellipse unreachable, slack active), a step in the
    transient, and one near the equilibrium."""
    ctrl = LTVMPC(UAMPipeModel(), 7, Q=CASE1_Q, R=CASE1_R, sigma=0.15, beta=1.1, solver="clarabel")
    D = np.full((7, 1), 2.86)
    out = [step_qp(ctrl, [np.deg2rad(25), 0.0], D)]
    ctrl.reset()
    out.append(step_qp(ctrl, [np.deg2rad(12), -0.5], D, warm_steps=3))
    ctrl.reset()
    out.append(step_qp(ctrl, [np.deg2rad(0.5), 0.01], D, warm_steps=3))
    return ctrl, out


@pytest.mark.parametrize("which", [0, 1, 2])
def test_required_solvers_agree_on_the_same_qp(which):
    ctrl, problems = qps()
    qp = problems[which]
    first = {}
    for name in QP_ONLY:
        sol = get_backend(name).solve(qp)
        assert sol.ok, (name, sol.status)
        first[name] = sol.z[ctrl.qp.iu[0]]
    ref = first["qpsolvers:piqp"]
    for name, u in first.items():
        np.testing.assert_allclose(u, ref, atol=1e-5, rtol=0, err_msg=name)


def test_native_conic_clarabel_matches_polygon_within_approximation():
    ctrl, problems = qps()
    for qp in problems:
        exact = get_backend("clarabel").solve(qp)
        poly = get_backend("qpsolvers:clarabel", polygon_facets=256).solve(qp)
        assert exact.ok and poly.ok
        assert qp.violation(exact.z) < 1e-6
        # a 256-gon is within 8e-5 of the ellipse: the first inputs are close, not identical
        np.testing.assert_allclose(exact.z[ctrl.qp.iu[0]], poly.z[ctrl.qp.iu[0]], atol=2e-2)


def test_polygon_solution_is_feasible_for_the_true_ellipse():
    ctrl, problems = qps()
    for qp in problems:
        sol = get_backend("qpsolvers:piqp", polygon_facets=8).solve(qp)
        assert sol.ok and qp.cones[0].residual(sol.z) <= 1e-7  # inner approximation: never overstated


def test_required_solvers_are_installed_and_plain_names_resolve():
    names = available_backends()
    for s in REQUIRED_SOLVERS:
        assert s in names
    assert get_backend("clarabel").native_cones
    for native in ("osqp", "piqp", "proxsuite", "clarabel"):
        b = get_backend(native)
        assert b.name == native and b.path == "native" and b.persistent
    assert get_backend("quadprog").name == "qpsolvers:quadprog"  # no native backend: the qpsolvers path
    assert get_backend("daqp").path == "native"
    infos = {i.name: i for i in backend_infos()}
    assert infos["clarabel"].path == "native" and infos["qpsolvers:osqp"].path == "qpsolvers"


def test_unknown_solver_lists_installed_ones():
    with pytest.raises(SolverNotFoundError) as exc:
        get_backend("gurobi-but-misspelled")
    msg = str(exc.value)
    assert "gurobi-but-misspelled" in msg and "osqp" in msg and "piqp" in msg
    with pytest.raises(SolverNotFoundError):
        LTVMPC(UAMPipeModel(), sigma=0.15, beta=1.1, solver="nope")


NATIVE_VS_GENERIC = [("osqp", "qpsolvers:osqp"), ("piqp", "qpsolvers:piqp"), ("proxsuite", "qpsolvers:proxqp")]


@pytest.mark.parametrize("native,generic", NATIVE_VS_GENERIC)
def test_persistent_backend_gives_the_generic_plan_on_the_same_qps(native, generic):
    """One persistent instance solves the QPs in turn (set up once, then updated in place)."""
    ctrl, problems = qps()
    nb = get_backend(native)
    for qp in problems + problems[::-1]:
        a, b = nb.solve(qp), get_backend(generic).solve(qp)
        assert a.ok and b.ok
        np.testing.assert_allclose(a.z[ctrl.qp.iu[0]], b.z[ctrl.qp.iu[0]], atol=1e-6, rtol=0)
    assert nb.setups == 1


def test_native_daqp_matches_the_generic_path_on_sparse_and_condensed_qps():
    """Native DAQP (workspace kept, warm active set) against qpsolvers on the same QPs, in both formulations;
    one workspace serves the sequence."""
    from ltvmpc.problem import Condensed
    ctrl, problems = qps()
    nb = get_backend("daqp")
    cond = Condensed(ctrl.qp)
    for qp in problems + problems[::-1]:
        a, b = nb.solve(qp), get_backend("qpsolvers:piqp").solve(qp)
        assert a.ok and b.ok
        np.testing.assert_allclose(a.z[ctrl.qp.iu[0]], b.z[ctrl.qp.iu[0]], atol=1e-6, rtol=0)
    dense = get_backend("daqp")
    for qp in problems + problems[::-1]:
        qc, S, s0 = cond.condense(qp)
        a, b = dense.solve(qc), get_backend("qpsolvers:quadprog").solve(qc)
        assert a.ok and b.ok
        np.testing.assert_allclose(a.z[:3], b.z[:3], atol=1e-6, rtol=0)
    assert dense._model is not None


def test_daqp_failure_resets_its_workspace():
    from ltvmpc.solvers.daqp_backend import DAQPBackend
    ctrl, problems = qps()
    from ltvmpc.problem import Condensed
    qc = Condensed(ctrl.qp).condense(problems[0])[0]
    b = DAQPBackend()
    assert b.solve(qc).ok and b._model is not None
    b._model.settings = {**b._model.settings, "iter_limit": 0}
    sol = b.solve(Condensed(ctrl.qp).condense(problems[1])[0])
    assert not sol.ok and b._model is None  # a fresh workspace next time
    assert b.solve(qc).ok


def test_persistent_clarabel_matches_a_fresh_solver():
    from ltvmpc.solvers.clarabel_backend import ClarabelConicBackend
    ctrl, problems = qps()
    persistent = ClarabelConicBackend()
    for qp in problems:
        fresh = ClarabelConicBackend().solve(qp)
        kept = persistent.solve(qp)
        assert fresh.ok and kept.ok
        np.testing.assert_allclose(kept.z, fresh.z, atol=1e-7)
    assert persistent.setups == 1


def test_persistent_backend_sets_up_again_for_a_new_structure():
    ctrl, problems = qps()
    other = LTVMPC(UAMPipeModel(), 9, Q=CASE1_Q, R=CASE1_R, sigma=0.15, beta=1.1, solver="clarabel")
    qp9 = step_qp(other, [0.2, 0.0], np.full((9, 1), 2.0))
    b = get_backend("piqp")
    assert b.solve(problems[0]).ok and b.solve(qp9).ok and b.solve(problems[1]).ok
    assert b.setups == 3
    np.testing.assert_allclose(b.solve(qp9).z, get_backend("qpsolvers:piqp").solve(qp9).z, atol=1e-6)


def test_daqp_reports_the_same_violation_as_the_generic_check():
    from ltvmpc.problem import Condensed
    from ltvmpc.solvers.base import Backend
    ctrl, problems = qps()
    b = get_backend("daqp")
    for qp in problems + [Condensed(ctrl.qp).condense(q)[0] for q in problems]:
        sol = b.solve(qp)
        assert sol.ok
        assert abs(sol.info["violation"] - Backend.violation(b, qp, sol.z)) <= 1e-12


def test_generic_violation_check_equals_the_stacked_rows_check():
    """Backend.violation takes the QP's rows and the polygon rows apart; the value is that of the stacked
    rows of linear_part, at solutions and at random points."""
    ctrl, problems = qps()
    rng = np.random.default_rng(5)
    b = get_backend("piqp")
    for qp in problems:
        G, h, _ = qp.linear_part(b.polygon_facets)
        for z in [b.solve(qp).z] + [rng.normal(size=qp.n) for _ in range(3)]:
            fresh = ConicQP(qp.P, qp.q, (qp.A_data, *qp._A_parts[1:]) if qp._A_parts else qp.A, qp.b,
                            (qp.G_data, *qp._G_parts[1:]) if qp._G_parts else qp.G, qp.h, qp.lb, qp.ub, qp.cones,
                            structure=qp.structure)  # nothing cached yet
            assert b.violation(fresh, z) == qp.linear_violation(z, G, h)


@pytest.mark.parametrize("warm", [True, False])
def test_custom_backend_gets_the_shifted_plan_only_when_it_declares_a_warm_start(warm):
    """README (a solver of your own): a Backend subclass is handed the shifted previous plan as initvals
    when its warm_start is True, None otherwise; its answers are applied like any backend's."""
    from ltvmpc import LTVMPC, get_backend
    from ltvmpc.uam import UAMPipeModel
    from ltvmpc.solvers import Backend

    class Mine(Backend):
        name = "mine"
        warm_start = warm

        def __init__(self):
            super().__init__()
            self.inner, self.seen = get_backend("piqp"), []

        def _solve(self, qp, initvals):
            self.seen.append(None if initvals is None else initvals.copy())
            return self.inner._solve(qp, None)

    be = Mine()
    ctrl = LTVMPC(UAMPipeModel(), 7, sigma=0.15, beta=1.1, solver=be)
    D = np.full((7, 1), 2.0)
    plans = [ctrl.step([0.2, 0.0], D), ctrl.step([0.19, -0.1], D)]
    assert all(p.ok for p in plans) and be.seen[0] is None
    if warm:
        X, U, _ = ctrl.qp.unpack(be.seen[1])
        np.testing.assert_allclose(U[:-1], plans[0].U[1:])
    else:
        assert be.seen[1] is None
