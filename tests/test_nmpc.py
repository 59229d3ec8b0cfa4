"""NMPC reference (IPOPT), the iterated LTV option converging to it, and the LTV-vs-NMPC comparison."""

import json

import numpy as np
import pytest

from ltvmpc.cli import main
from ltvmpc.uam.compare import compare
from ltvmpc.uam import run_uam, uam_controller, uam_nmpc, uam_scenario

STATE = np.array([np.deg2rad(18.0), -0.6])
WIND = np.linspace(2.0, 3.5, 7).reshape(7, 1)


def rel_err(a, b):
    return np.linalg.norm(a - b) / np.linalg.norm(b)


def test_iterated_ltv_converges_to_the_nmpc_solution():
    u_nmpc = uam_nmpc(1).step(STATE, WIND).u
    rti = uam_controller(1, solver="clarabel", iterations=1).step(STATE, WIND)
    sqp = uam_controller(1, solver="clarabel", iterations=30, tol=1e-11).step(STATE, WIND)
    assert sqp.ok and sqp.iterations > 1
    assert rel_err(sqp.u, u_nmpc) <= 1e-5
    # the cold real-time iteration (linearised at x held, u = 0) is measurably further away
    assert rel_err(rti.u, u_nmpc) > 10 * rel_err(sqp.u, u_nmpc)


def test_nmpc_closed_loop_case1():
    s = run_uam(uam_nmpc(1), uam_scenario(1)).summary()
    assert s["final_tilt_deg"] < 0.3 and s["max_margin_violation"] <= 0 and s["solver_failures"] == 0


def test_unconverged_ipopt_is_reported_and_never_applied():
    ctrl = uam_nmpc(1, max_iter=2)
    res = run_uam(ctrl, uam_scenario(1, duration=1.0))
    assert res.summary()["solver_failures"] > 0
    assert any("Maximum_Iterations_Exceeded" in f for f in res.fallback)
    assert np.isfinite(res.u).all() and np.all(np.abs(res.u[:, 0]) <= 10)


def test_compare_meets_the_accuracy_targets_on_case1():
    s, ltv, nmpc = compare(case=1, solver="clarabel")
    assert s["max_abs_dtheta_deg"] <= 0.01
    assert abs(s["cost_ratio"] - 1) <= 0.01
    assert s["ltv"]["max_margin_violation"] <= 0 and s["nmpc"]["max_margin_violation"] <= 0
    assert s["first_input_rel_error"]["max"] < 1e-3
    assert np.isfinite(ltv.u_shadow).all()


def test_compare_cli_writes_json_and_overlay(tmp_path):
    j, p = tmp_path / "c.json", tmp_path / "c.png"
    assert main(["compare", "--solver", "piqp", "--case", "2", "--duration", "1", "--json", str(j),
                 "--plot", str(p), "--no-progress"]) == 0
    s = json.loads(j.read_text())
    for k in ("solver", "case", "max_abs_dtheta_deg", "rms_dtheta_deg", "cost_ratio", "first_input_rel_error",
              "ltv_step_time_ms", "nmpc_step_time_ms", "speed_ratio"):
        assert k in s
    assert set(s["first_input_rel_error"]) == {"median", "max"}
    assert set(s["ltv_step_time_ms"]) == {"median", "p99"} and s["speed_ratio"] > 0
    # both controllers timed side by side on the LTV loop's 50 calls; the ratio is of those medians
    assert s["timing_block"] == 25 and s["timing_repeats"] == 3 and s["timing_failures"] == {"ltv": 0, "nmpc": 0}
    assert s["speed_ratio"] == pytest.approx(s["nmpc_step_time_ms"]["median"] / s["ltv_step_time_ms"]["median"])
    assert s["ltv_run_compute_s"] > 0 and s["nmpc_run_compute_s"] > 0
    assert set(s["nmpc_closed_loop_step_time_ms"]) == {"median", "p99"}
    import matplotlib.image
    assert matplotlib.image.imread(p).shape[:2] == (round(14.6 * 110), 12 * 110)  # overlay + difference row


def test_compare_rejects_a_bad_timing_setting_by_name():
    from ltvmpc import ConfigurationError
    with pytest.raises(ConfigurationError, match="timing_repeats must be an integer >= 1, got 0"):
        compare(case=1, solver="osqp", duration=0.1, timing_repeats=0)
    with pytest.raises(SystemExit) as exc:  # (argparse's range check: one line naming the option, exit 2)
        main(["compare", "--timing-block", "0", "--duration", "0.1", "--no-progress"])
    assert exc.value.code == 2


def test_call_recorder_forwards_and_the_timing_replay_reproduces_the_loop():
    from ltvmpc.timing import CallRecorder, replay_interleaved
    rec = CallRecorder(uam_controller(1, solver="osqp"))
    res = run_uam(rec, uam_scenario(1, duration=0.4))
    assert len(rec.calls) == 20 and rec.solver_name == "osqp" and rec.horizon == 7
    np.testing.assert_array_equal(rec.calls[0][0], res.y[0])
    assert rec.calls[0][1].shape == (7, 1)
    # replaying the recorded calls (reset first) gives the loop's own inputs, whatever the interleaving
    other = uam_controller(1, solver="piqp")
    out = replay_interleaved({"osqp": rec.controller, "piqp": other}, rec.calls, block=3)
    assert out["osqp"][0].shape == (20,) and out["osqp"][2] == 0 and np.all(out["piqp"][0] > 0)
    np.testing.assert_allclose(rec.controller._plan.u, res.u[-1], atol=1e-12)


def test_compare_cli_takes_the_condensed_formulation(tmp_path):
    j = tmp_path / "c.json"
    assert main(["compare", "--solver", "qpsolvers:daqp", "--formulation", "condensed", "--case", "1",
                 "--duration", "1", "--json", str(j), "--plot", str(tmp_path / "c.png"), "--no-progress"]) == 0
    s = json.loads(j.read_text())
    assert s["formulation"] == "condensed" and s["ltv"]["solver_failures"] == 0
    assert s["max_abs_dtheta_deg"] <= 0.01


def test_observer_mode_runs_with_the_nmpc_reference():
    """The NMPC takes input references, so the offset-free observer wraps it like the LTV controller."""
    res = run_uam(uam_nmpc(2), uam_scenario(2, wind_knowledge="observer", duration=0.2))
    assert not any(res.fallback) and np.isfinite(res.x).all()


def test_timing_replay_takes_each_controllers_own_calls_of_one_length():
    from ltvmpc import ShapeError
    from ltvmpc.timing import replay_interleaved
    a, b = uam_controller(1, solver="osqp"), uam_controller(1, solver="osqp", horizon=5)
    calls_a = [(np.array([0.2, 0.0]), np.full((7, 1), 2.0))] * 4
    calls_b = [(np.array([0.2, 0.0]), np.full((5, 1), 2.0))] * 4
    out = replay_interleaved({"a": a, "b": b}, {"a": calls_a, "b": calls_b}, block=2)
    assert out["a"][0].shape == out["b"][0].shape == (4,) and out["a"][2] == out["b"][2] == 0
    with pytest.raises(ShapeError, match="same number of calls, got \\[3, 4\\]"):
        replay_interleaved({"a": a, "b": b}, {"a": calls_a, "b": calls_b[:3]})
