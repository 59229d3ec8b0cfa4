"""Seeded random MPC problems (solvers_bench.random_problems): no exception escapes, no input leaves the box,
no hard row is broken where a feasible input exists, the strict backends never fall back on a feasible,
well-conditioned QP, and every backend's first input matches the exact reference on the same QP."""

import pytest

from solvers_bench.random_problems import STRICT, run


def _check(res):
    assert res["feasible_problems"] > 0.8 * res["problems"]  # (the draw is mostly feasible: the claims bite)
    # the draw covers feasible problems on both sides of the conditioning limit, and terminal ellipses
    assert res["feasible_ill_conditioned"] > 0 and res["weak_unstable"] > 0 and res["with_terminal_ellipse"] > 0
    for name, c in res["backends"].items():
        assert c["escaped"] == 0, name
        assert c["outside_box"] == 0, name
        assert c["max_hard_violation_feasible"] <= 1e-6, name
        assert c["max_du"] <= 1e-5, (name, c["max_du"])
        if name in STRICT:
            assert c["first_step_failures_feasible_well_conditioned"] == 0, (name, c["causes"])
            assert c["loop_fallbacks_feasible_well_conditioned"] == 0, (name, c["causes"])


def test_random_problems_fast_subset():
    _check(run(n_problems=40, n_loops=10, steps=30, fast=True))


@pytest.mark.slow
def test_random_problems_documented_set():
    """The set the docs report (python -m solvers_bench random): 300 problems, 30 closed loops of 50 steps."""
    _check(run(n_problems=300, n_loops=30, steps=50))
