"""Seeded random MPC problems (solvers_bench.random_problems): no exception escapes, no input leaves the box,
no hard row is broken where a feasible input exists, the strict backends never fall back on a feasible,
well-conditioned QP, and every backend's first input matches the exact reference on the same QP."""

import pytest

from solvers_bench.random_problems import KNOWN_FAILURES, STRICT, run


def _check(res, known=()):
    assert res["feasible_problems"] > 0.8 * res["problems"]  # (the draw is mostly feasible: the claims bite)
    # the draw covers feasible problems on both sides of the conditioning limit, and terminal ellipses
    assert res["feasible_ill_conditioned"] > 0 and res["weak_unstable"] > 0 and res["with_terminal_ellipse"] > 0
    for name, c in res["backends"].items():
        assert c["escaped"] == 0, name
        assert c["outside_box"] == 0, name
        assert c["max_hard_violation_feasible"] <= 1e-6, name
        assert c["max_du"] <= 1e-5, (name, c["max_du"])
        if name in STRICT:
            failed = {(name, s) for s in c["first_step_failed_seeds_well_conditioned"]}
            assert failed == {k for k in known if k[0] == name}, (name, failed)
            assert c["loop_fallbacks_feasible_well_conditioned"] == 0, (name, c["causes"])


def test_random_problems_fast_subset():
    _check(run(n_problems=40, n_loops=10, steps=30, fast=True))


@pytest.mark.slow
def test_random_problems_documented_set():
    """The set the docs report (python -m solvers_bench random): 300 problems, 30 closed loops of 50 steps."""
    _check(run(n_problems=300, n_loops=30, steps=50), known=KNOWN_FAILURES)


@pytest.mark.parametrize("seed", [115, 145, 153, 169, 184, 271])
def test_interior_points_solve_weak_unstable_problems_with_a_terminal_ellipse(seed):
    """Feasible, well-conditioned (cond(P) 1.8e5 to 3.2e7) problems of the weak-unstable family with a soft
    terminal ellipse: riccati reported "reduced Hessian not positive definite" on 145 and 153 (its
    cost-to-go lost definiteness to rounding; now computed in square-root form) and on 115 (the terminal
    slack's gradient is 1.2e6, and the factorisation breaks down at a total gap above an absolute 1e-6; that
    point is now judged by a gap relative to the objective, and returned as optimal_inaccurate)
    and PIQP "primal infeasible" on 169, 184 and 271 (the terminal rows had coefficients of sqrt(eig_max(P));
    now scaled to state units). Both now give the reference's first input."""
    from solvers_bench.random_problems import COND_LIMIT, draw, first_step
    p = draw(seed)
    assert p.family == "weak-unstable" and p.beta is not None
    res = first_step(p, ("riccati", "piqp"))
    assert res["feasible"] and res["cond_P"] < COND_LIMIT
    for name in ("riccati", "piqp"):
        assert res[name]["ok"], (name, res[name])
        assert res[name]["du"] <= 1e-6, (name, res[name]["du"])
