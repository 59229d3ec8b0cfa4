"""The peer benchmark expresses one problem in every tool: on states where the bounds are inactive (and, for
the exact solvers, on every state) each peer's first input equals the reference's. Skipped where a peer
is not installed (``pip install "ltvmpc[peers]"``, ``pip install --no-deps tinympc``)."""

import numpy as np
import pytest

pytest.importorskip("tinympc")  # (the shared terminal weight comes from TinyMPC's cache computation)
from solvers_bench import peers as pz  # noqa: E402


@pytest.fixture(scope="module")
def problem():
    A, B = pz.cartpole_lti()
    P = pz.terminal_weight(A, B)
    X = pz.replay_states(A, B, P, 40)
    return A, B, P, X


def _inputs(step, X):
    with pz.quiet_stdout():
        return np.array([step(x) for x in X])


def test_the_shared_terminal_weight_is_tinympcs_rho_shifted_riccati_solution(problem):
    A, B, P, _ = problem
    Q1, R1 = pz.Q + pz.RHO * np.eye(4), pz.R + pz.RHO * np.eye(1)
    Pinf = Q1  # the infinite-horizon Riccati solution of the augmented weights, independently
    for _ in range(5000):
        K = np.linalg.solve(R1 + B.T @ Pinf @ B, B.T @ Pinf @ A)
        Pinf = Q1 + A.T @ Pinf @ (A - B @ K)
    np.testing.assert_allclose(P, Pinf - pz.RHO * np.eye(4), rtol=1e-7)


@pytest.mark.parametrize("peer", ["qpmpc", "do-mpc"])
def test_exact_peers_give_the_reference_input_on_every_state(problem, peer):
    pytest.importorskip(pz.PEER_PACKAGES[peer])
    A, B, P, X = problem
    N = 7
    ref = pz.reference_input(A, B, P, N)
    U = np.array([ref(x) for x in X])
    assert np.abs(U).max() >= 10.0 - 1e-9  # (some states have an active input bound)
    got = _inputs(pz.PEER_BUILDERS[peer](A, B, P, N), X)
    assert np.abs(got - U).max() <= 2e-6


def test_tinympc_gives_the_reference_input_where_no_bound_is_active(problem):
    A, B, P, X = problem
    N = 7
    ref = pz.reference_input(A, B, P, N)
    free = [x for x in X[:15] if np.abs(ref(x)).max() < 9.0][:5]
    assert free
    got = _inputs(pz.tinympc_step(A, B, P, N), np.array(free))
    np.testing.assert_allclose(got, np.array([ref(x) for x in free]), atol=1e-4)


def test_a_small_run_reports_every_tool_and_judges_the_targets():
    pytest.importorskip("qpmpc")
    res = pz.run(horizons=(7,), states=8, backends=("riccati",), peers=("qpmpc", "tinympc"), warmup=1)
    tools = res["horizons"]["7"]
    assert set(tools) == {"ltvmpc riccati", "qpmpc", "tinympc"}
    assert tools["ltvmpc riccati"]["max_error"] <= 1e-6
    t = res["targets"]["peers N=7"]
    assert t["value"] == pytest.approx(tools["ltvmpc riccati"]["median_ms"]
                                       / min(tools["qpmpc"]["median_ms"], tools["tinympc"]["median_ms"]))
    assert "| 7 | ltvmpc riccati |" in pz.peers_markdown(res)
