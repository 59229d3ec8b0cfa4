"""The peer benchmark expresses each problem in every tool that can: on states where the bounds are inactive
(and, for the exact solvers, on every state) each peer's first input equals the reference's. Skipped where a
peer is not installed (``pip install "ltvmpc[peers]"``, ``pip install --no-deps tinympc``)."""

import numpy as np
import pytest

pytest.importorskip("tinympc")  # (the cart-pole's shared terminal weight comes from TinyMPC's cache computation)
from solvers_bench import peers as pz  # noqa: E402


@pytest.fixture(scope="module")
def problems():
    out = {}
    for name, build in pz.PROBLEMS.items():
        prob = build()
        out[name] = (prob, pz.replay_states(prob, 40))
    return out


def _inputs(step, X):
    with pz.quiet_stdout():
        return np.array([step(x) for x in X])


def test_the_shared_terminal_weight_is_tinympcs_rho_shifted_riccati_solution(problems):
    prob, _ = problems["cart-pole"]
    A, B = prob.A, prob.B
    Q1, R1 = np.diag(prob.Q) + pz.RHO * np.eye(4), np.diag(prob.R) + pz.RHO * np.eye(1)
    Pinf = Q1  # the infinite-horizon Riccati solution of the augmented weights, independently
    for _ in range(5000):
        K = np.linalg.solve(R1 + B.T @ Pinf @ B, B.T @ Pinf @ A)
        Pinf = Q1 + A.T @ Pinf @ (A - B @ K)
    np.testing.assert_allclose(prob.P, Pinf - pz.RHO * np.eye(4), rtol=1e-7)


@pytest.mark.parametrize("name", ["cart-pole", "uam"])
@pytest.mark.parametrize("peer", ["qpmpc", "do-mpc"])
def test_exact_peers_give_the_reference_input_on_every_state(problems, name, peer):
    pytest.importorskip(pz.PEER_PACKAGES[peer])
    prob, X = problems[name]
    N = 7
    ref = pz.reference_input(prob, N)
    U = np.array([ref(x) for x in X])
    if name == "cart-pole":
        assert np.abs(U).max() >= 10.0 - 1e-9  # (some states have an active input bound)
    else:  # (some states have an active hard row)
        assert np.max(prob.C @ X.T + prob.D @ U.T - prob.h[:, None]) >= -1e-6
    got = _inputs(pz.PEER_BUILDERS[peer](prob, N), X)
    assert np.abs(got - U).max() <= 2e-6


def test_tinympc_gives_the_reference_input_where_no_bound_is_active(problems):
    prob, X = problems["cart-pole"]
    N = 7
    ref = pz.reference_input(prob, N)
    free = [x for x in X[:15] if np.abs(ref(x)).max() < 9.0][:5]
    assert free
    got = _inputs(pz.tinympc_step(prob, N), np.array(free))
    np.testing.assert_allclose(got, np.array([ref(x) for x in free]), atol=1e-4)


def test_tinympc_is_not_run_where_it_cannot_express_the_rows(problems):
    prob, _ = problems["uam"]
    with pytest.raises(ValueError, match="mix the state and the inputs"):
        pz.tinympc_step(prob, 7)


def test_a_small_run_reports_every_tool_and_judges_the_targets():
    pytest.importorskip("qpmpc")
    res = pz.run(horizons=(7,), states=8, backends=("riccati",), peers=("qpmpc", "tinympc"), warmup=1)
    cp, uam = res["problems"]["cart-pole"], res["problems"]["uam"]
    assert set(cp["horizons"]["7"]) == {"ltvmpc riccati", "qpmpc", "tinympc"}
    assert set(uam["horizons"]["7"]) == {"ltvmpc riccati", "qpmpc"} and "tinympc" in uam["not_expressible"]
    for pr in (cp, uam):
        assert pr["horizons"]["7"]["ltvmpc riccati"]["max_error"] <= 1e-6
        assert all(r["setup_s"] > 0.0 for r in pr["horizons"]["7"].values())  # (each tool's construction time)
    tools = cp["horizons"]["7"]
    t = res["targets"]["peers cart-pole N=7"]
    assert t["value"] == pytest.approx(tools["ltvmpc riccati"]["median_ms"]
                                       / min(tools["qpmpc"]["median_ms"], tools["tinympc"]["median_ms"]))
    t = res["targets"]["peers uam N=7"]
    assert t["value"] == pytest.approx(uam["horizons"]["7"]["ltvmpc riccati"]["median_ms"]
                                       / uam["horizons"]["7"]["qpmpc"]["median_ms"])
    md = pz.peers_markdown(res)
    assert "| 7 | ltvmpc riccati |" in md and "Not run on this problem: tinympc" in md
