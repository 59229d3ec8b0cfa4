"""The ``riccati`` backend (ltvmpc's Riccati-structured interior point, C): its stage-wise rewriting of the
horizon QP checked row by row against the QP, its solutions against ProxQP, Clarabel and PIQP on the same QPs, and
its behaviour on bad input and failed solves."""

import numpy as np
import pytest

from conftest import CASE1_Q, CASE1_R, step_qp
from ltvmpc import LTVMPC, get_backend
from ltvmpc.uam import UAMPipeModel
from ltvmpc.exceptions import ConfigurationError
from ltvmpc.solvers.riccati import RiccatiBackend, StageMap, riccati_solve

pytestmark = pytest.mark.skipif(__import__("ltvmpc.compiled", fromlist=["c_compiler"]).c_compiler() is None,
                                reason="the riccati backend needs a C compiler")


def qps(horizon=7):
    """First step (ellipse unreachable, slacks active), a transient step, and one near the equilibrium."""
    ctrl = LTVMPC(UAMPipeModel(), horizon, Q=CASE1_Q, R=CASE1_R, sigma=0.15, beta=1.1, solver="piqp")
    D = np.full((horizon, 1), 2.86)
    out = []
    for x, warm in (([np.deg2rad(25), 0.0], 0), ([np.deg2rad(12), -0.5], 3), ([np.deg2rad(0.5), 0.01], 3)):
        ctrl.reset()
        out.append(step_qp(ctrl, x, D, warm_steps=warm))
    return ctrl, out


def dynamics_consistent_point(ctrl, qp, rng):
    """A random ``z`` that satisfies the QP's equality rows (x_0, dynamics, w) but not its inequalities."""
    L = ctrl.qp
    z = rng.normal(size=qp.n) * 2.0
    A = qp.A.toarray()
    dep = np.concatenate([L.ix.ravel(), L.i_w])
    ind = np.setdiff1d(np.arange(qp.n), dep)
    z[dep] = np.linalg.solve(A[:, dep], qp.b - A[:, ind] @ z[ind])
    return z


@pytest.mark.parametrize("horizon", [7, 25])
def test_stage_rows_are_the_qp_rows(horizon):
    """At points on the dynamics, the stage-wise rows take exactly the values of the QP's rows (inequality
    rows with the 16-gon, finite bounds except on the fixed x_0): the rewriting loses and adds nothing."""
    ctrl, problems = qps(horizon)
    rng = np.random.default_rng(3)
    for qp in problems:
        sm = StageMap(qp, 16)
        x0, A, B, c, H, g, D, d, m = sm.substituted(qp)
        G, h, _ = qp.linear_part(16)
        for _ in range(3):
            z = dynamics_consistent_point(ctrl, qp, rng)
            Z = sm.stages(z)
            stage_vals = np.sort(np.einsum("ri,ri->r", D, np.repeat(Z, m, axis=0)) - d)
            fixed = ctrl.qp.ix[0]
            free = np.setdiff1d(np.arange(qp.n), fixed)
            ub, lb = qp.ub[free], qp.lb[free]
            qp_vals = np.concatenate([G @ z - h, (z[free] - ub)[np.isfinite(ub)], (lb - z[free])[np.isfinite(lb)]])
            np.testing.assert_allclose(stage_vals, np.sort(qp_vals), atol=1e-9, rtol=1e-12)
            np.testing.assert_array_equal(sm.full(Z, qp)[ctrl.qp.ix[1:]], z[ctrl.qp.ix[1:]])


def test_stage_cost_matches_the_qp_objective_up_to_a_constant():
    """The stage-wise cost differs from the QP's objective by a constant on the dynamics (x_0 and w fixed)."""
    ctrl, problems = qps()
    rng = np.random.default_rng(4)
    for qp in problems:
        sm = StageMap(qp, 16)
        _, _, _, _, H, g, _, _, _ = sm.substituted(qp)
        diffs = []
        for _ in range(4):
            z = dynamics_consistent_point(ctrl, qp, rng)
            Z = sm.stages(z)
            stage = sum(0.5 * Z[k] @ H[k] @ Z[k] + g[k] @ Z[k] for k in range(Z.shape[0]))
            diffs.append(qp.objective(z) - stage)
        # x_0 terms and constants only: the same difference at every point
        assert np.ptp(diffs) <= 1e-8 * max(1.0, np.abs(diffs).max())


@pytest.mark.parametrize("horizon", [7, 25, 100])
def test_riccati_matches_proxqp_clarabel_and_piqp_on_the_same_qps(horizon):
    """Riccati, ProxQP, Clarabel and PIQP on the same QPs. (PIQP agrees on the first-step QP only since its
    duality-gap tolerance is tightened to 1e-10 with the others: with its default, 1e-8, its inputs there
    were 1e-5 off the others, which agree to 1e-7.)"""
    ctrl, problems = qps(horizon)
    rb = get_backend("riccati")
    for qp in problems + problems[::-1]:  # one backend instance across the sequence
        a = rb.solve(qp)
        b = get_backend("qpsolvers:proxqp").solve(qp)
        c = get_backend("qpsolvers:clarabel").solve(qp)
        d = get_backend("piqp").solve(qp)
        assert a.ok and b.ok and c.ok and d.ok, (a.status, b.status, c.status, d.status)
        np.testing.assert_allclose(a.z, b.z, atol=1e-6, rtol=0)
        np.testing.assert_allclose(a.z[ctrl.qp.iu[0]], c.z[ctrl.qp.iu[0]], atol=1e-6, rtol=0)
        np.testing.assert_allclose(d.z, b.z, atol=1e-6, rtol=0)
        assert abs(qp.objective(a.z) - qp.objective(b.z)) <= 1e-7 * max(1.0, abs(qp.objective(b.z)))


def test_reported_violation_is_the_generic_check():
    from ltvmpc.solvers.base import Backend
    ctrl, problems = qps()
    rb = get_backend("riccati")
    for qp in problems:
        sol = rb.solve(qp)
        assert sol.ok
        assert abs(sol.info["violation"] - Backend.violation(rb, qp, sol.z)) <= 1e-9


def test_c_solver_takes_the_numpy_substituted_problem():
    """The buffers with the substitution left to C, and the NumPy-substituted problem, give one answer."""
    ctrl, problems = qps(25)
    rb = get_backend("riccati")
    for qp in problems:
        sol = rb.solve(qp)
        Z, st, info = riccati_solve(*rb._map.substituted(qp))
        assert st == 0
        np.testing.assert_allclose(rb._map.full(Z, qp), sol.z, atol=1e-12, rtol=0)


def test_closed_loop_matches_piqp():
    from ltvmpc.uam import run_uam, uam_controller, uam_scenario
    sc = uam_scenario(2, duration=1.0)
    a = run_uam(uam_controller(2, solver="riccati"), sc)
    b = run_uam(uam_controller(2, solver="piqp"), sc)
    assert a.summary()["solver_failures"] == 0
    np.testing.assert_allclose(a.u, b.u, atol=1e-5)
    np.testing.assert_allclose(a.x, b.x, atol=1e-7)


def test_failed_solve_is_reported_not_raised_and_retried():
    ctrl, problems = qps()
    sol = RiccatiBackend(max_iter=2).solve(problems[0])
    assert not sol.ok and "iteration limit" in sol.status
    assert sol.info["retries"] == 2  # both retry starts were tried


def test_solve_stopped_short_is_returned_as_inaccurate_when_close():
    """With a primal tolerance below rounding the solver cannot stop converged; its point, within the reduced
    tolerances, comes back as optimal_inaccurate (still checked against the rows) and matches ProxQP."""
    ctrl, problems = qps()
    for qp in problems:
        sol = RiccatiBackend(tol=1e-16, max_iter=30).solve(qp)
        assert sol.status == "optimal_inaccurate" and sol.ok
        assert sol.info["retries"] == 0  # close enough: no other start tried
        np.testing.assert_allclose(sol.z, get_backend("qpsolvers:proxqp").solve(qp).z, atol=1e-6, rtol=0)


def test_bad_settings_and_formulation_are_configuration_errors(monkeypatch):
    with pytest.raises(ConfigurationError, match="unknown setting.*valid"):
        RiccatiBackend(tolerance=1e-3)
    with pytest.raises(ConfigurationError, match="riccati.*'sparse'.*condensed"):
        LTVMPC(UAMPipeModel(), 7, Q=CASE1_Q, R=CASE1_R, sigma=0.15, beta=1.1, solver="riccati", formulation="condensed")
    with pytest.raises(ConfigurationError, match="specialize must be None, True, False or 'native'"):
        RiccatiBackend(specialize="yes")
    import ltvmpc.native
    import ltvmpc.solvers.riccati as riccati
    monkeypatch.setattr(ltvmpc.native, "c_compiler", lambda: None)
    with pytest.raises(ConfigurationError, match="specialize=True needs a C compiler"):
        RiccatiBackend(specialize=True)
    assert RiccatiBackend().library == "installed"  # no compiler: the library built at install
    monkeypatch.setattr(riccati, "installed_library_path", lambda: None)
    with pytest.raises(ConfigurationError, match="no compiled solver and no C compiler"):
        RiccatiBackend()
    from ltvmpc.solvers import backend_infos
    info = {b.name: b for b in backend_infos()}["riccati"]
    assert "unavailable here" in info.description  # still listed by `ltvmpc solvers`, with the reason


@pytest.mark.parametrize("solver", ["riccati", "piqp"])
def test_plan_objective_is_the_qp_objective(solver):
    """The plan's objective (computed with the horizon QP's own dense P) equals the solved QP's objective."""
    ctrl = LTVMPC(UAMPipeModel(), 7, Q=CASE1_Q, R=CASE1_R, sigma=0.15, beta=1.1, solver=solver)
    D = np.full((7, 1), 2.86)
    x = np.array([np.deg2rad(12), -0.5])
    u_ref = np.tile([0.5, 0.0, 0.0], (7, 1))
    qp = step_qp(ctrl, x, D)  # the QP of the first step from x (nothing solved yet)
    qp.q = ctrl.qp.cost_vector(ctrl.qp.references(u_ref=u_ref))
    plan = ctrl.step(x, D, u_ref=u_ref)
    sol = get_backend(solver).solve(qp)
    assert np.isclose(plan.objective, qp.objective(sol.z), rtol=1e-8, atol=1e-10)
    assert np.isclose(ctrl.qp.objective(sol.z, q=qp.q), qp.objective(sol.z), rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("horizon", [7, 25])
def test_c_gather_equals_the_numpy_stage_problem(horizon):
    """ltvmpc_stage_fill (C, used every step) writes exactly what StageMap.stage_problem (NumPy) writes."""
    ctrl, problems = qps(horizon)
    for qp in problems:
        sm = StageMap(qp, 16)
        ref = [np.array(a, copy=True) for a in sm.stage_problem(qp)] + [sm._C.copy()]
        for buf in (sm._A, sm._B[:, :, :sm._nu0], sm._c, sm._g, sm._D, sm._d, sm._x0):
            buf[...] = np.nan  # anything the C gather leaves unwritten shows up
        sm._C.reshape(-1)[sm._Gs_dst] = np.nan  # (its other entries are structural zeros, never written)
        assert sm._fill_c(qp)
        got = [sm._x0, sm._A, sm._B, sm._c, sm.H, sm._g, sm._D, sm._d, sm.m, sm._C]
        for name, a, b in zip(("x0", "A", "B", "c", "H", "g", "D", "d", "m", "C"), got, ref):
            np.testing.assert_array_equal(a, b, err_msg=name)


def test_refinement_setting_is_passed_to_the_solver():
    """refine=0 turns the refinement off (the cart-pole steps it cures then fail; README), refine=3 is the
    default; both give the same answer on a well-conditioned QP."""
    ctrl, problems = qps()
    qp = problems[1]
    a, b = RiccatiBackend(refine=0).solve(qp), RiccatiBackend().solve(qp)
    assert a.ok and b.ok and RiccatiBackend().options["refine"] == 3
    with pytest.raises(TypeError):  # read-only: the opts arrays are built from them once per structure
        RiccatiBackend().options["refine"] = 0
    np.testing.assert_allclose(a.z, b.z, atol=1e-8, rtol=0)


def test_one_call_path_equals_numpy_gather_and_takes_any_input_layout():
    """ltvmpc_riccati_qp (gather, solve, scatter and objective in one C call) gives what the NumPy gather, the
    solver alone and StageMap.full give; read-only or strided inputs are copied, a wrong size is refused."""
    ctrl, problems = qps(25)
    rb = get_backend("riccati")
    for qp in problems:
        sol = rb.solve(qp)
        sm = rb._map
        Z, st, info = riccati_solve(*sm.substituted(qp))
        assert st == 0 and sol.status == "optimal"
        np.testing.assert_allclose(sol.z, sm.full(Z, qp), rtol=0, atol=1e-15)  # (w summed in another order)
        assert np.isclose(sol.info["objective"], qp.objective(sol.z), rtol=1e-12, atol=1e-12)
        # the same QP with its arrays read-only and strided: copied before the call, the same answer
        ro = step_qp(ctrl, [0.0, 0.0], np.zeros((25, 1)))
        ro.q = np.repeat(qp.q, 2)[::2]
        ro.b = qp.b.copy()
        ro.b.flags.writeable = False
        ro._A_parts = (qp.A_data, *ro._A_parts[1:])
        ro._G_parts = (qp.G_data, *ro._G_parts[1:])
        ro.h = qp.h
        ro.stage_values = None  # the CSC path (the stage-value path is checked below)
        np.testing.assert_array_equal(rb.solve(ro).z, sol.z)
        ro.stage_values = qp.stage_values.copy()
        ro.stage_values.flags.writeable = False
        np.testing.assert_array_equal(rb.solve(ro).z, sol.z)
    bad = step_qp(ctrl, [0.0, 0.0], np.zeros((25, 1)))
    bad.h = bad.h[:-1]
    out = rb.solve(bad)
    assert not out.ok and "ConfigurationError" in out.status and f"{bad.h.size} values" in out.status


@pytest.mark.parametrize("horizon", [7, 25])
def test_stage_value_path_equals_the_csc_path_and_builds_no_csc_data(horizon):
    """riccati reads a horizon QP's stage values (ConicQP.stage_values) through the composed maps: the same
    solution, bit for bit, as from the QP's CSC data, and the CSC data are never computed."""
    ctrl, problems = qps(horizon)
    for qp in problems:
        via_csc = step_qp(ctrl, [0.0, 0.0], np.zeros((horizon, 1)))  # another QP of the same structure
        via_csc.q, via_csc.b, via_csc.h = qp.q, qp.b, qp.h
        via_csc._A_parts, via_csc._G_parts = (qp.A_data, *qp._A_parts[1:]), (qp.G_data, *qp._G_parts[1:])
        via_csc.stage_values = None
        rb = get_backend("riccati")
        a, b = rb.solve(qp), rb.solve(via_csc)
        assert a.ok and b.ok
        np.testing.assert_array_equal(a.z, b.z)
    x = np.array([0.2, 0.1])
    refs = ctrl.references()
    Xb, Ub, _ = ctrl.trajectory(x, refs)
    lazy = ctrl.qp.assemble(ctrl.stage_data(x, Xb, Ub, np.full((horizon, 1), 1.0)), refs)
    rb = get_backend("riccati")
    assert rb.solve(problems[0]).ok  # the first QP of a structure sets the stage map up (from its CSC pattern)
    assert rb.solve(lazy).ok and callable(lazy._A_parts[0]) and callable(lazy._G_parts[0])


def test_riccati_solves_problems_without_inequality_rows():
    """No path rows, no finite state or input bounds: every step used to fail in ctypes ('Buffer size too
    small (0 instead of at least 8 bytes)') and silently applied the LQR law."""
    from ltvmpc import Model

    class Free(Model):
        def __init__(self):
            super().__init__(nx=2, nu=1, nd=0, ts=0.1, u_lb=[-np.inf], u_ub=[np.inf])

        def f(self, x, u, d):
            return np.array(self.f_symbolic(x, u, d, np), dtype=float)

        def f_symbolic(self, x, u, d, ops):
            return [x[1], u[0] - 0.1 * x[1]]

    for evaluation in ("compiled", "numpy"):
        r = LTVMPC(Free(), 10, solver="riccati", evaluation=evaluation)
        c = LTVMPC(Free(), 10, solver="clarabel")
        x = np.array([1.0, 0.0])
        for _ in range(5):
            p, q = r.step(x), c.step(x)
            assert p.ok and p.status == "optimal" and r.backend._map.M == 0
            np.testing.assert_allclose(p.u, q.u, atol=1e-7)
            x = r.model.step(x, p.u, np.zeros(0))


def test_no_step_builds_the_stage_map(monkeypatch):
    """The stage map of the QP structure (about 4.4 ms for the paper's case) is built with the controller, not
    in the first step, and a reset keeps it: before, the first step after construction and after every reset
    took that time on top of the solve."""
    ctrl = LTVMPC(UAMPipeModel(), 7, Q=CASE1_Q, R=CASE1_R, sigma=0.15, beta=1.1, solver="riccati")
    built = []
    original = StageMap.__init__
    monkeypatch.setattr(StageMap, "__init__", lambda self, *a, **k: (built.append(1), original(self, *a, **k))[1])
    D = np.full((7, 1), 2.86)
    for k in range(6):
        if k == 3:
            ctrl.reset()
        plan = ctrl.step([np.deg2rad(10.0 - k), 0.0], D)
        assert plan.ok
    assert built == []


def test_interior_point_iterations_on_a_closed_loop():
    """Case 2 at N = 7 (2 s) from the default start: 3.6 factorisations per step on average, 3 on most steps,
    with the active-set polish; the interior point alone (polish=0) takes 5.1 (4 on most steps; with the
    fraction to the boundary max(0.995, 1 - mu) it took 5.8, with a fixed 0.995 7.1). The worst step, the third
    of the transient from 25 deg, takes 13 with the polish against 14 without it (two polishes fail there before
    the third holds; without the refinement of the polished point's stationarity rows it took 16).
    Iteration counts do not depend on the machine's speed."""
    from ltvmpc.uam import run_uam, uam_controller, uam_scenario
    ctrl = uam_controller(2, solver="riccati")
    its = []
    step = ctrl.step

    def counted(*args, **kw):
        plan = step(*args, **kw)
        its.append(plan.solver_iterations)
        return plan

    ctrl.step = counted
    res = run_uam(ctrl, uam_scenario(2, duration=2.0))
    assert res.summary()["solver_failures"] == 0
    assert len(its) == 100 and np.mean(its) <= 3.8 and np.median(its) <= 3 and max(its) <= 13


@pytest.mark.parametrize("horizon", [7, 25])
def test_polish_gives_the_interior_points_solution_in_fewer_iterations(horizon):
    """The active-set polish (default) against the interior point alone (polish=0) and a tight solve on the
    same QPs: the same solution, within the tolerances, in fewer factorisations in total."""
    ctrl, problems = qps(horizon)
    its, its0 = 0, 0
    for qp in problems:
        a, b = RiccatiBackend().solve(qp), RiccatiBackend(polish=0).solve(qp)
        tight = RiccatiBackend(polish=0, tol=1e-12, tol_gap=1e-15).solve(qp)
        assert a.ok and b.ok and tight.ok
        np.testing.assert_allclose(a.z, tight.z, atol=1e-6, rtol=0)
        np.testing.assert_allclose(ctrl.qp.unpack(a.z)[1][0], ctrl.qp.unpack(tight.z)[1][0], atol=1e-7, rtol=0)
        assert abs(qp.objective(a.z) - qp.objective(tight.z)) <= 1e-8 * (1.0 + abs(qp.objective(tight.z)))
        its, its0 = its + a.iterations, its0 + b.iterations
    assert its < its0


def test_polish_setting_is_checked_and_passed_to_the_solver():
    with pytest.raises(ConfigurationError, match=r"polish must be an integer in \[0, 1\], got 2"):
        RiccatiBackend(polish=2)
    assert RiccatiBackend().options["polish"] == 1 and RiccatiBackend(polish=0).options["polish"] == 0


def test_the_native_step_accepts_every_polished_transient_step():
    """Case 2 from 25 deg with the whole step in C: every step's first input is accepted by the C call (return
    code 0), none needs the Python step. The polish ends each active row strictly inside (by a slack whose
    complementarity is half the tolerance), as an interior point does, so that the check of stage 0's hard
    rows (at most 0) holds; polished onto the rows themselves, steps 3-5 of this run went back to Python for
    the projection onto the hard rows."""
    from ltvmpc.uam import run_uam, uam_controller, uam_scenario
    from test_native_step import CountingCall
    ctrl = uam_controller(2, solver="riccati", evaluation="jit")
    assert ctrl.native_step
    ns, codes = ctrl._native, []
    run = ns.run

    def counted():  # (a step given arguments of another form: the same native call)
        codes.append(run())
        return codes[-1]
    ns.run = counted
    counting = ctrl._step_call = CountingCall(ctrl._step_call)  # (the step without references as one call)
    res = run_uam(ctrl, uam_scenario(2, duration=0.6))
    assert res.summary()["solver_failures"] == 0
    codes += [0 if out == "plan" else out for out in counting.returned if out is not None]
    assert len(codes) == 30 and codes == [0] * 30
