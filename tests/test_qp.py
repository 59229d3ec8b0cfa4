"""Sparse fixed-pattern QP assembly against a slow dense reference; inscribed polygon of the ellipse."""

import numpy as np
import pytest
import scipy.sparse as sp

from conftest import CASE1_Q, CASE1_R, step_qp
from ltvmpc.stages import linearize_stages
from ltvmpc import LTVMPC
from ltvmpc.uam import UAMPipeModel
from ltvmpc.qp import SecondOrderCone, inner_polytope_rows


def dense_reference(ctrl, x0, Xbar, Ubar, D):
    """Same QP built stage by stage with dense matrices and explicit loops (no shared code with HorizonQP)."""
    m, L = ctrl.model, ctrl.qp
    nx, nu, N, ng = m.nx, m.nu, ctrl.N, m.ng
    n = L.n
    ix = lambda j: [j * (nx + nu) + i for i in range(nx)]
    iu = lambda j: [j * (nx + nu) + nx + i for i in range(nu)]
    alpha = L.slack_scale
    # the terminal set in state-distance units beyond sqrt(eig_max(P)) = 100: w = L' x_N / ell, slack factor alpha ell
    root = np.sqrt(np.linalg.eigvalsh(ctrl.P).max())
    ell = root if root > 100.0 else 1.0  # (scaled only beyond sqrt(eig_max(P)) = 100)
    alpha_term = alpha * ell
    P = np.zeros((n, n))
    q = np.zeros(n)
    for j in range(N):
        P[np.ix_(ix(j), ix(j))] = 2 * ctrl.Q
        P[np.ix_(iu(j), iu(j))] = 2 * ctrl.R
    P[np.ix_(ix(N), ix(N))] = 2 * ctrl.sigma * ctrl.P
    for k in range(L.nw, n - nx):
        a = alpha_term if k == n - nx - 1 else alpha  # (the terminal slack comes last before w)
        P[k, k] = L.slack_quadratic * a ** 2
        q[k] = ctrl.slack_weight * a
    for k in range(n - nx, n):
        P[k, k] = 1e-9  # terminal auxiliary w: tiny weight, strictly convex QP
    Aeq = np.zeros(((N + 2) * nx, n))
    beq = np.zeros((N + 2) * nx)
    Aeq[:nx, ix(0)] = np.eye(nx)
    beq[:nx] = x0
    # terminal auxiliary w = L' x_N (last nx variables), with P = L L'
    w = list(range(n - nx, n))
    Aeq[(N + 1) * nx:, w] = np.eye(nx)
    Aeq[(N + 1) * nx:, ix(N)] = -np.linalg.cholesky(ctrl.P).T / ell
    G_rows, h_rows = [], []
    soft = list(np.flatnonzero(m.soft_constraints))
    # one slack per stage j, shared by the soft path rows of stage j and the state bounds of x_{j+1}
    stage_slack = {j: L.nw + j for j in range(N)}
    path_slack = {(j, rr): stage_slack[j] for j in range(N) for rr in soft}
    state_slack = {(j, i): stage_slack[j - 1] for j in range(1, N + 1) for i in range(nx)
                   if np.isfinite(m.x_lb[i]) or np.isfinite(m.x_ub[i])}
    assert L.i_sterm == n - nx - 1
    for j in range(N):
        A, B, c = m.linearize(Xbar[j], Ubar[j], D[j])
        r = slice((j + 1) * nx, (j + 2) * nx)
        Aeq[r, ix(j + 1)] = np.eye(nx)
        Aeq[r, ix(j)] = -A
        Aeq[r, iu(j)] = -B
        beq[r] = c
    for j in range(N):
        g, Gx, Gu = m.constraint_jacobians(Xbar[j], Ubar[j], D[j])
        for rr in range(ng):
            row = np.zeros(n)
            row[ix(j)] = Gx[rr]
            row[iu(j)] = Gu[rr]
            if rr in soft:
                row[path_slack[(j, rr)]] = -alpha
            G_rows.append(row)
            h_rows.append(-g[rr] + Gx[rr] @ Xbar[j] + Gu[rr] @ Ubar[j])
    for j in range(1, N + 1):
        for i in range(nx):
            for sign, bound in ((1, m.x_ub[i]), (-1, -m.x_lb[i])):
                if (j, i) in state_slack and np.isfinite(bound):
                    row = np.zeros(n)
                    row[ix(j)[i]] = sign
                    row[state_slack[(j, i)]] = -alpha
                    G_rows.append(row)
                    h_rows.append(bound)
    lb = np.full(n, -np.inf)
    ub = np.full(n, np.inf)
    for j in range(N):
        lb[iu(j)] = m.u_lb
        ub[iu(j)] = m.u_ub
    lb[L.nw:n - nx] = 0
    return P, q, Aeq, beq, np.array(G_rows), np.array(h_rows), lb, ub


def test_sparse_assembly_matches_dense_reference():
    ctrl = LTVMPC(UAMPipeModel(), 6, Q=CASE1_Q, R=CASE1_R, sigma=0.15, beta=1.1, solver="clarabel")
    rng = np.random.default_rng(0)
    x0 = np.array([0.3, -0.2])
    Xbar = np.vstack([x0, rng.uniform(-0.4, 0.4, (5, 2))])
    Ubar = rng.uniform(-0.8, 0.8, (6, 3))
    D = rng.uniform(0, 6, (6, 1))
    qp = ctrl.qp.assemble(linearize_stages(ctrl.model, x0, np.vstack([Xbar, Xbar[-1:]]), Ubar, D))
    P, q, Aeq, beq, G, h, lb, ub = dense_reference(ctrl, x0, Xbar, Ubar, D)
    for got, want in ((qp.P, P), (qp.A, Aeq), (qp.G, G)):
        np.testing.assert_allclose(got.toarray(), want, atol=1e-12)
    for got, want in ((qp.q, q), (qp.b, beq), (qp.h, h), (qp.lb, lb), (qp.ub, ub)):
        np.testing.assert_allclose(got, want, atol=1e-12)
    # the terminal cone on a point satisfying its w row: sqrt(x_N' P x_N) <= sqrt(beta) + s_term, over ell
    cone = qp.cones[0]
    z = rng.normal(size=qp.n)
    xN = z[ctrl.qp.ix[-1]]
    assert np.sqrt(np.linalg.eigvalsh(ctrl.P).max()) < 100.0  # (the UAM's terminal set stays in sqrt(P) units)
    ell = 1.0
    z[ctrl.qp.i_w] = np.linalg.cholesky(ctrl.P).T @ xN / ell
    np.testing.assert_allclose(Aeq @ z - beq, qp.A @ z - qp.b, atol=1e-12)
    assert np.isclose(np.linalg.norm(cone.F @ z + cone.f), np.sqrt(xN @ ctrl.P @ xN) / ell)
    s_term = ctrl.qp.unpack(z)[2][-1]  # (row units: sqrt(P) units)
    assert np.isclose(cone.e @ z + cone.d, (np.sqrt(ctrl.beta) + s_term) / ell)


def test_a_large_terminal_eigenvalue_scales_the_terminal_set_as_the_dense_reference_does():
    """cond(P) = 3.6e8: the terminal rows in state-distance units (coefficients of order one), the terminal
    slack's factor slack_scale sqrt(eig_max(P)) in the QP's cost and unpack."""
    from test_conditioning import TwoModes
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ctrl = LTVMPC(TwoModes(a=(0.9, 1.05), b=(1.0, 1e-4)), 5, beta=1.0, solver="clarabel")
    x0 = np.array([0.5, 0.01])
    Xbar, Ubar, D = np.tile(x0, (6, 1)), np.zeros((5, 1)), np.zeros((5, 0))
    qp = ctrl.qp.assemble(linearize_stages(ctrl.model, x0, Xbar, Ubar, D))
    P, q, Aeq, beq, *_ = dense_reference(ctrl, x0, Xbar[:5], Ubar, D)
    np.testing.assert_allclose(qp.P.toarray(), P, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(qp.q, q, rtol=1e-12)
    np.testing.assert_allclose(qp.A.toarray(), Aeq, rtol=1e-12, atol=1e-12)
    w_rows = qp.A.toarray()[-ctrl.qp.i_w.size:]  # w - L' x_N / ell = ...
    assert np.abs(w_rows).max() <= 1.0 + 1e-12  # (before: entries up to sqrt(eig_max(P)) = 3.3e4)
    factor = ctrl.qp.slack_scale * np.sqrt(np.linalg.eigvalsh(ctrl.P).max())
    assert factor > 1e3 * ctrl.qp.slack_scale  # (a large eigenvalue: the scaling matters)
    assert qp.cones[0].e[ctrl.qp.i_sterm] == pytest.approx(ctrl.qp.slack_scale)
    z = np.zeros(qp.n)
    z[ctrl.qp.i_sterm] = 2.0
    assert ctrl.qp.unpack(z)[2][-1] == pytest.approx(2.0 * factor)


def test_pattern_is_fixed_across_steps():
    ctrl = LTVMPC(UAMPipeModel(), 7, Q=CASE1_Q, R=CASE1_R, sigma=0.15, beta=1.1, solver="clarabel")
    D = np.full((7, 1), 2.0)
    q1 = step_qp(ctrl, [0.4, 0.0], D)
    q2 = step_qp(ctrl, [0.1, 0.3], D, warm_steps=2)
    for a, b in ((q1.A, q2.A), (q1.G, q2.G)):
        np.testing.assert_array_equal(a.indices, b.indices)
        np.testing.assert_array_equal(a.indptr, b.indptr)
    assert not np.allclose(q1.G.data, q2.G.data)


@pytest.mark.parametrize("facets", [3, 8, 16, 64])
def test_polygon_is_inside_the_ellipse(facets):
    """Every point satisfying the polygon rows satisfies the cone (inner approximation), and the polygon's
    vertices touch the circle, so the reported error is the true radial gap."""
    rng = np.random.default_rng(facets)
    Pm = np.array([[21.5, 3.35], [3.35, 0.80]])
    Lt = np.linalg.cholesky(Pm).T
    beta = 1.1
    # variables z = [x (2), s (1)]: || Lt x || <= sqrt(beta) + s
    cone = SecondOrderCone(F=sp.csc_matrix(np.hstack([Lt, np.zeros((2, 1))])), f=np.zeros(2),
                           e=np.array([0, 0, 1.0]), d=np.sqrt(beta))
    G, h, err = inner_polytope_rows(cone, facets)
    assert np.isclose(err, 1 - np.cos(np.pi / facets))
    Z = np.column_stack([rng.uniform(-0.5, 0.5, 20000), rng.uniform(-3, 3, 20000), rng.uniform(0, 0.5, 20000)])
    inside_poly = np.all(Z @ G.T.toarray() <= h + 1e-12, axis=1)
    assert inside_poly.sum() > 1000
    cone_res = np.array([cone.residual(z) for z in Z[inside_poly]])
    assert cone_res.max() <= 1e-12
    # points on the shrunken circle of radius (1 - err) r are all inside the polygon
    ang = np.linspace(0, 2 * np.pi, 721)
    r = (1 - err) * np.sqrt(beta) * (1 - 1e-9)
    W = np.column_stack([r * np.cos(ang), r * np.sin(ang)])
    X = np.linalg.solve(Lt, W.T).T
    Zc = np.column_stack([X, np.zeros(ang.size)])
    assert np.all(Zc @ G.T.toarray() <= h + 1e-12)


def test_hypercube_is_inside_a_higher_dimensional_cone():
    rng = np.random.default_rng(5)
    cone = SecondOrderCone(F=sp.csc_matrix(np.hstack([np.eye(4), np.zeros((4, 1))])), f=np.zeros(4),
                           e=np.array([0, 0, 0, 0, 1.0]), d=1.0)
    G, h, err = inner_polytope_rows(cone)
    Z = np.column_stack([rng.uniform(-1, 1, (5000, 4)), np.zeros(5000)])
    inside = np.all(Z @ G.T.toarray() <= h + 1e-12, axis=1)
    assert inside.any() and all(cone.residual(z) <= 1e-12 for z in Z[inside])
    assert np.isclose(err, 0.5)


@pytest.mark.parametrize("horizon", [1, 3, 7, 25])
def test_fast_condensing_matches_the_dense_elimination_reference(horizon):
    """Condensed.build (forward substitution, no sparse QP) against Condensed.condense (dense solve of the
    assembled sparse QP's equality rows): same Hessian, cost, rows, cone and expansion."""
    from ltvmpc.problem import Condensed
    ctrl = LTVMPC(UAMPipeModel(), horizon, Q=CASE1_Q, R=CASE1_R, sigma=0.15, beta=1.1, solver="clarabel")
    rng = np.random.default_rng(horizon)
    x0 = np.array([0.3, -0.2])
    Xbar = np.vstack([x0, rng.uniform(-0.4, 0.4, (horizon - 1, 2))])
    Ubar = rng.uniform(-0.8, 0.8, (horizon, 3))
    D = rng.uniform(0, 6, (horizon, 1))
    refs = ctrl.qp.references(x_ref=rng.uniform(-0.2, 0.2, (horizon + 1, 2)),
                              u_ref=rng.uniform(-0.5, 0.5, (horizon, 3)))
    data = linearize_stages(ctrl.model, x0, np.vstack([Xbar, Xbar[-1:]]), Ubar, D)
    sparse = ctrl.qp.assemble(data, refs)
    cond = Condensed(ctrl.qp)
    ref, S, s0 = cond.condense(sparse)
    fast, basis = cond.build(data, refs)
    for got, want in ((fast.P, ref.P), (fast.q, ref.q), (fast.G, ref.G), (fast.h, ref.h), (fast.lb, ref.lb),
                      (fast.ub, ref.ub), (fast.cones[0].F, ref.cones[0].F), (fast.cones[0].f, ref.cones[0].f),
                      (fast.cones[0].e, ref.cones[0].e)):
        np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-10)
    assert np.isclose(fast.cones[0].d, ref.cones[0].d)
    y = rng.normal(size=cond.ny)
    z = cond.expand(y, basis, refs)
    np.testing.assert_allclose(z, S @ y + s0, atol=1e-10)
    assert np.abs(sparse.A @ z - sparse.b).max() < 1e-9  # the expanded z satisfies the dynamics rows
    # same objective up to the constant of the eliminated states
    y2 = rng.normal(size=cond.ny)
    d_sparse = sparse.objective(cond.expand(y2, basis, refs)) - sparse.objective(z)
    assert np.isclose(fast.objective(y2) - fast.objective(y), d_sparse, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("solver", ["qpsolvers:daqp", "qpsolvers:quadprog", "qpsolvers:proxqp", "clarabel"])
def test_condensed_formulation_gives_the_sparse_plan(solver):
    from ltvmpc.uam import uam_controller
    x, D = np.array([np.deg2rad(20), -0.3]), np.full((7, 1), 2.5)
    sparse = uam_controller(1, solver="qpsolvers:piqp" if solver != "clarabel" else "clarabel")
    cond = uam_controller(1, solver=solver, formulation="condensed")
    for _ in range(3):
        a, b = sparse.step(x, D), cond.step(x, D)
        assert a.ok and b.ok, (a.status, b.status)
        np.testing.assert_allclose(b.u, a.u, atol=1e-5)
        np.testing.assert_allclose(b.X, a.X, atol=1e-6)


def test_sparse_qp_is_strictly_convex_so_quadprog_solves_it():
    from ltvmpc import get_backend
    from test_solvers import qps
    ctrl, problems = qps()
    assert np.linalg.eigvalsh(problems[0].P.toarray()).min() > 0
    for qp in problems:
        a, b = get_backend("quadprog").solve(qp), get_backend("qpsolvers:piqp").solve(qp)
        assert a.ok and b.ok
        np.testing.assert_allclose(a.z[ctrl.qp.iu[0]], b.z[ctrl.qp.iu[0]], atol=1e-5)


@pytest.mark.parametrize("facets", [3, 16])
def test_dense_linear_part_equals_the_general_polytope_rows(facets):
    from ltvmpc.problem import Condensed
    from ltvmpc.qp import ConicQP
    ctrl = LTVMPC(UAMPipeModel(), 7, Q=CASE1_Q, R=CASE1_R, sigma=0.15, beta=1.1, solver="clarabel")
    qp = Condensed(ctrl.qp).condense(step_qp(ctrl, [0.3, 0.1], np.full((7, 1), 2.0)))[0]
    G, h, err = qp.linear_part(facets)
    general = ConicQP(qp.P, qp.q, qp.A, qp.b, sp.csc_matrix(qp.G), qp.h, qp.lb, qp.ub,
                      [SecondOrderCone(F=sp.csc_matrix(c.F), f=c.f, e=c.e, d=c.d) for c in qp.cones])
    G2, h2, err2 = general.linear_part(facets)
    np.testing.assert_allclose(G, G2.toarray(), atol=1e-14)
    np.testing.assert_allclose(h, h2, atol=1e-14)
    assert err == err2
