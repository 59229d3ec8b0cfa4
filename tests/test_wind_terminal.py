"""Wind model (paper eqs. 1-6) and the DARE terminal weight."""

import numpy as np

from ltvmpc.uam import UAMPipeModel, Wind, WindParams
from ltvmpc.terminal import lqr_terminal


def test_wind_components_follow_the_formulas():
    w = Wind(seed=3)
    t = np.array([-0.5, 0.5, 1.0, 2.5, 4.0, 4.5, 6.0])
    V = w.components(t)
    np.testing.assert_allclose(V[:, 0], [0, 10, 10, 10, 10, 10, 10])
    np.testing.assert_allclose(V[:, 1], [0, 0, 0, 4.0, 0, 0, 0], atol=1e-12)  # peak V_pmax at t1 + Tp/2
    np.testing.assert_allclose(V[:, 2], [0, 0, 0, 2.25, 3, 3, 3])
    assert V[0, 3] == V[1, 3] == V[-1, 3] == 0.0  # random only inside (2, 5) s
    assert abs(V[3, 3]) <= 2.0


def test_drag_force_steady_and_peak():
    w = Wind(seed=0)
    t = np.arange(0, 10, 0.001)
    F = w.force(t)
    np.testing.assert_allclose(F[-1], 0.5 * 0.33982 * 1.1053 * 3.9 ** 2)  # 0.3*10 + 0.3*3 = 3.9 m/s
    assert 5.0 <= F.max() <= 5.8 and 2.0 <= t[F.argmax()] <= 3.2


def test_same_seed_same_wind_in_any_order():
    t = np.arange(0, 8, 0.013)
    a = Wind(seed=7).force(t)
    w = Wind(seed=7)
    b = np.concatenate([w.force(t[300:]), w.force(t[:300])])
    np.testing.assert_array_equal(a, np.concatenate([b[-300:], b[:-300]]))
    assert not np.array_equal(a, Wind(seed=8).force(t))


def test_calm_wind_is_zero():
    assert np.all(Wind(WindParams.calm()).force(np.linspace(0, 10, 50)) == 0)


def test_dare_terminal_weight_solves_riccati():
    m = UAMPipeModel()
    Q, R = np.diag([0.5, 0.04]), np.diag([0.1, 0.2, 0.2])
    P, K = lqr_terminal(m, Q, R)
    np.testing.assert_allclose(P, [[21.5, 3.35], [3.35, 0.80]], rtol=0.01)
    A, B, _ = m.linearize(np.zeros(2), np.zeros(3), np.zeros(1))
    res = A.T @ P @ A - P - A.T @ P @ B @ np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A) + Q
    assert np.abs(res).max() < 1e-9
    assert np.all(np.abs(np.linalg.eigvals(A - B @ K)) < 1)
