"""The condensed step (LinearModel, formulation="condensed", solver="daqp"): the same plans as the Python
step with moving references, forecasts, path rows, a terminal ellipse, per-stage matrices and rate limits;
steps it does not accept go through the Python step; a reset forgets DAQP's working set; clear errors."""

import numpy as np
import pytest

from ltvmpc import LTVMPC, ConfigurationError, LinearModel
from ltvmpc.condensed_step import CondensedStep
from test_linear_model import TS, A, B, C, D, E, F, H  # (the same linear model: one unstable mode, one row)
from test_native_step import linear

N = 12


def assert_same(a, b):
    """The same plan up to rounding (1e-9). The iteration counts may differ: the QP's vectors come from the
    maps in another summation order (1e-16 apart), and on a tie of that size an active-set solver can take
    another path to the same solution."""
    assert a.status == b.status and a.fallback == b.fallback
    assert a.solver_iterations is not None and b.solver_iterations is not None
    for name in ("u", "U", "X"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=0, atol=1e-9, err_msg=name)
    assert abs(a.objective - b.objective) <= 1e-9 * (1.0 + abs(b.objective))
    assert abs(a.slack_max - b.slack_max) <= 1e-9


def pair(model, **kw):
    kw = dict(horizon=N, Q=[5.0, 1.0, 1.0], R=[0.1, 0.1], solver="daqp", formulation="condensed",
              P=np.eye(3) * 10.0, **kw)
    fast, python = LTVMPC(model, native_step=True, **kw), LTVMPC(model, native_step=False, **kw)
    assert fast.native_step and isinstance(fast._native, CondensedStep) and not python.native_step
    return fast, python


def closed_loop(fast, python, model, steps=30, seed=1, moving_refs=True):
    """Both controllers along the fast one's closed loop (moving per-stage references and a changing
    forecast); their plans compared at every step."""
    rng = np.random.default_rng(seed)
    x = np.array([0.3, 0.0, -0.2])
    plans = []
    for k in range(steps):
        kw = {}
        if moving_refs:
            x_ref = np.outer(np.ones(N + 1), [0.5 * np.sin(0.2 * k), 0.0, 0.0])
            x_ref[:, 1] = np.linspace(0.0, 0.1 * np.cos(0.3 * k), N + 1)
            kw = {"x_ref": x_ref, "u_ref": np.full(2, 0.05 * k % 0.3)}
        d = rng.uniform(-1.0, 1.0, (N, 1))
        a, b = fast.step(x, d, **kw), python.step(x, d, **kw)
        assert_same(a, b)
        plans.append(a)
        x = model.step(x, a.u, d[0]) + rng.normal(0.0, 0.01, 3)
    return plans


@pytest.mark.parametrize("case", ["hard rows", "soft rows", "terminal ellipse", "per-stage matrices",
                                  "terminal rows", "rate limits"])
def test_the_condensed_step_gives_the_python_steps_plans(case):
    model = linear(soft=case == "soft rows", per_stage=case == "per-stage matrices")
    kw: dict = {"beta": 0.5 if case == "terminal ellipse" else None, "terminal_constraints": case == "terminal rows"}
    if case == "rate limits":
        kw.update(du_max=0.3, R_delta=[0.5, 0.5])
    fast, python = pair(model, **kw)
    plans = closed_loop(fast, python, model)
    assert not any(p.fallback for p in plans)
    if case == "rate limits":  # (the rate limit is active at some steps, so the moving box is exercised)
        du = np.abs(np.diff([p.u for p in plans], axis=0))
        assert du.max() == pytest.approx(0.3, abs=1e-9)


def test_rate_terms_without_references_read_the_applied_input():
    """With R_delta and du_max and no references, u_prev (the input applied at the previous step) is the only
    reference data of the step: the maps must carry it."""
    model = linear()
    fast, python = pair(model, du_max=0.3, R_delta=[0.5, 0.5])
    plans = closed_loop(fast, python, model, moving_refs=False)
    assert np.abs(np.diff([p.u for p in plans], axis=0)).max() == pytest.approx(0.3, abs=1e-9)


def test_zero_references_after_moving_ones_are_zero_again():
    fast, python = pair(linear())
    x = np.array([0.3, 0.0, -0.2])
    for kw in ({"x_ref": [0.4, 0.0, 0.0]}, {}, {"u_ref": [0.1, -0.1]}, {}):
        assert_same(fast.step(x, **kw), python.step(x, **kw))


def test_an_active_hard_row_at_stage_0_holds_on_the_condensed_step():
    fast, python = pair(linear())
    x = np.array([1.2, 0.2, 0.0])  # C x = 1.3 > h: the row needs the inputs
    a, b = fast.step(x), python.step(x)
    assert_same(a, b)
    assert (C @ x + D @ a.u + F @ np.zeros(1) - H).max() <= 1e-12  # (active: zero up to this sum's rounding)


def test_an_input_outside_the_box_it_is_checked_against_is_left_to_the_controller():
    """The step accepts u_0 only within the box of this step: against a box narrower than the QP's input
    bounds the same solve returns 1 (the controller's check then projects or rejects it)."""
    fast, _ = pair(linear())
    ns = fast._native
    x = np.array([1.2, 0.2, 0.0])
    ns.load(x, np.zeros((N, 1)), fast.qp.zero_references, (np.full(2, -2.0), np.full(2, 2.0)))
    assert ns.run() == 0
    ns._set_box((ns.u + 1e-3, np.full(2, 2.0)))  # (load sets the box only for rate limits, where it moves)
    assert ns.run() == 1


def test_a_step_the_condensed_path_does_not_solve_goes_through_the_python_step():
    """An infeasible QP (the hard row cannot hold at this state): DAQP fails, the step is the Python step's,
    which falls back exactly as without the condensed path; the next step rebuilds DAQP's workspace."""
    model = LinearModel(A, B, TS, [-0.1, -0.1], [0.1, 0.1], E=E, C=C, D=D, F=F, h=H, soft_constraints=[False])
    fast, python = pair(model)
    x = np.array([1.9, 0.0, 0.0])  # C x = 1.9 > h + max |D u|
    a, b = fast.step(x), python.step(x)
    assert a.fallback and a.fallback == b.fallback and a.status == b.status
    np.testing.assert_array_equal(a.u, b.u)
    assert fast._native._model is None
    x = np.array([0.1, 0.0, 0.0])
    assert_same(fast.step(x), python.step(x))


def test_a_model_without_rows_or_state_bounds_steps_on_both_paths():
    """The condensed QP has no rows, only the inputs' bounds: DAQP's workspace is updated without a
    constraint matrix on the condensed step and in the backend (whose update with a 0-row matrix raised
    IndexError inside daqp at the second step)."""
    model = LinearModel(A, B, TS, [-2.0, -2.0], [2.0, 2.0])
    fast, python = pair(model)
    assert fast._native.m == 0
    x = np.array([0.3, 0.0, -0.2])
    for _ in range(5):
        a, b = fast.step(x), python.step(x)
        assert a.status == b.status == "optimal"
        assert_same(a, b)
        x = model.step(x, a.u, np.zeros(0))


def test_a_reset_forgets_the_working_set():
    """DAQP starts each solve from the previous step's working set; after a reset the same steps give the
    same plans and iteration counts as from construction."""
    model = linear()
    fast, python = pair(model)
    first = closed_loop(fast, python, model, steps=10)
    fast.reset()
    python.reset()
    again = closed_loop(fast, python, model, steps=10)
    for a, b in zip(first, again):
        assert a.solver_iterations == b.solver_iterations
        np.testing.assert_array_equal(a.u, b.u)


def test_daqp_runs_with_the_backends_settings_and_time_budget():
    fast, python = pair(linear(), time_limit=0.004, solver_options={"iter_limit": 500})
    x = np.array([0.3, 0.0, -0.2])
    fast.step(x)
    python.step(x)
    got, want = fast._native._model.settings, python.backend._model.settings
    assert got["time_limit"] == want["time_limit"] == pytest.approx(0.004)
    assert got["iter_limit"] == want["iter_limit"] == 500


def test_a_solve_over_the_time_limit_falls_back():
    fast, python = pair(linear(), time_limit=1e-12)
    x = np.array([0.3, 0.0, -0.2])
    a, b = fast.step(x), python.step(x)
    assert a.status.startswith("time_limit (") and b.status.startswith("time_limit (")
    assert a.fallback.split(" (")[0] == b.fallback.split(" (")[0] == "LQR law"
    np.testing.assert_array_equal(a.u, b.u)


def test_without_a_native_library_the_python_step_takes_every_step(monkeypatch):
    """Neither the installed library nor a compiler: the default controller steps in Python (same plans),
    and native_step=True names why it cannot."""
    import ltvmpc.native
    import ltvmpc.solvers.riccati
    monkeypatch.setattr(ltvmpc.solvers.riccati, "installed_library_path", lambda: None)
    monkeypatch.setattr(ltvmpc.native, "c_compiler", lambda: None)
    kw = dict(horizon=N, Q=[5.0, 1.0, 1.0], R=[0.1, 0.1], solver="daqp", formulation="condensed")
    ctrl = LTVMPC(linear(), **kw)
    assert not ctrl.native_step
    assert ctrl.step(np.array([0.3, 0.0, -0.2])).status == "optimal"
    with pytest.raises(ConfigurationError, match="no native library"):
        LTVMPC(linear(), native_step=True, **kw)


def test_the_fast_path_is_the_default_where_it_applies_and_errors_name_why_not():
    kw = dict(horizon=N, Q=[5.0, 1.0, 1.0], R=[0.1, 0.1])
    assert LTVMPC(linear(), solver="daqp", formulation="condensed", **kw).native_step
    assert not LTVMPC(linear(), solver="daqp", **kw).native_step  # (sparse: neither fast path)
    with pytest.raises(ConfigurationError, match="formulation='sparse' .* for the condensed step"):
        LTVMPC(linear(), solver="daqp", native_step=True, **kw)
    with pytest.raises(ConfigurationError, match="iterations=2"):
        LTVMPC(linear(), solver="daqp", formulation="condensed", iterations=2, native_step=True, **kw)
