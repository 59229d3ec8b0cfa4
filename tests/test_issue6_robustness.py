"""Offset-free observer mode, solver time limit, fault campaign, and random configurations (hypothesis)."""

import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ltvmpc import LTVMPC, LTVMPCError, Model, ModelError, get_backend
from ltvmpc.uam import UAMPipeModel
from ltvmpc.uam.campaign import campaign, draw_runs, run_one
from ltvmpc.cli import main
from ltvmpc.observer import DisturbanceEKF
from ltvmpc.uam import run_uam, uam_controller, uam_scenario
from ltvmpc.solvers.faults import FaultInjectingBackend


def test_observer_mode_is_offset_free_under_wind_and_mass_error():
    """Case 2, no wind knowledge: EKF disturbance estimate + steady-state target."""
    s = run_uam(uam_controller(2, solver="piqp"), uam_scenario(2, wind_knowledge="observer")).summary()
    assert s["final_tilt_deg"] <= 0.01
    assert s["max_margin_violation"] <= 0 and s["solver_failures"] == 0
    preview = run_uam(uam_controller(2, solver="piqp"), uam_scenario(2)).summary()
    assert preview["final_tilt_deg"] > 10 * s["final_tilt_deg"]  # u* = 0 leaves an offset, the target does not


def test_ekf_estimates_a_constant_disturbance():
    """Under a stabilising LQR law that knows nothing of the 3 N disturbance, the EKF recovers it."""
    from ltvmpc.terminal import lqr_terminal
    m = UAMPipeModel()
    _, K = lqr_terminal(m, np.diag([0.5, 0.04]), np.diag([0.1, 0.2, 0.2]))
    ekf = DisturbanceEKF(m, meas_std=1e-4)
    rng = np.random.default_rng(0)
    x, d, u = np.array([0.05, 0.0]), np.array([3.0]), None
    for _ in range(300):
        x_hat, d_hat = ekf.update(x + 1e-4 * rng.standard_normal(2), u)
        u = -K @ x_hat
        x = m.step(x, u, d)
    assert abs(d_hat[0] - 3.0) < 0.05 and np.abs(x_hat - x).max() < 1e-3


def test_time_limit_turns_slow_solves_into_fallbacks():
    """Injected solves take 200 ms against a 50 ms limit (normal ones take about 1 ms), so the check does
    not depend on how loaded the machine is: every injected step must be a time-limit fallback."""
    ctrl = uam_controller(2, solver="piqp", time_limit=0.05)
    ctrl.backend = FaultInjectingBackend(get_backend("piqp"), mode="timeout", rate=0.2, seed=3, delay=0.2)
    res = run_uam(ctrl, uam_scenario(2, duration=3.0))
    n_fb = sum(bool(f) for f in res.fallback)
    assert ctrl.backend.injected > 15 and n_fb >= ctrl.backend.injected
    assert all("time_limit" in f for f in res.fallback if f)
    assert np.all(res.times["solve"][[bool(f) for f in res.fallback]] >= 0.05)
    assert res.final_tilt_deg() < 0.3 and np.all(np.abs(res.u[:, 0]) <= 10)


def test_twenty_percent_injected_failures_with_observer_still_stabilise():
    ctrl = uam_controller(2, solver="osqp")
    ctrl.backend = FaultInjectingBackend(get_backend("osqp"), mode="fail", rate=0.2, seed=11)
    s = run_uam(ctrl, uam_scenario(2, wind_knowledge="observer")).summary()
    assert s["final_tilt_deg"] < 0.3 and s["max_margin_violation"] <= 0 and s["solver_failures"] > 50


def test_campaign_records_and_replay(tmp_path):
    runs = draw_runs(4, seed=10)
    assert runs == draw_runs(4, seed=10) and all(-30 <= r.theta0_deg <= 30 and 0.9 <= r.mass_factor <= 1.1
                                                  for r in runs)
    s, recs = campaign(4, seed=10, duration=4.0, jobs=2, progress=False)
    assert s["runs"] == 4 and set(s["settling_time_s"]) >= {"median", "p95", "max"}
    for k in ("stabilised_rate", "hard_violations", "fallbacks", "worst_final_tilt_deg", "failed_runs"):
        assert k in s
    assert s["stabilised_rate"] == 1.0 and s["hard_violations"] == 0
    # a run is replayable alone: same seed, theta0 and mass give the same record
    again = run_one(runs[2], duration=4.0)
    assert again == next(r for r in recs if r["seed"] == runs[2].seed)


def test_campaign_cli(tmp_path):
    j = tmp_path / "c.json"
    assert main(["campaign", "--runs", "2", "--duration", "2", "--json", str(j), "--plot", str(tmp_path / "c.png"),
                 "--no-progress"]) == 0
    data = json.loads(j.read_text())
    assert data["runs"] == 2 and len(data["records"]) == 2
    import matplotlib.image
    assert matplotlib.image.imread(tmp_path / "c.png")[..., :3].std() > 0.05


def test_model_with_wrong_jacobian_shape_raises_model_error():
    class Broken(Model):
        def __init__(self):
            super().__init__(nx=2, nu=1, nd=0, ts=0.01, u_lb=[-1], u_ub=[1])

        def f(self, x, u, d):
            return np.array([x[1], u[0]])

        def linearize(self, x, u, d):
            return np.eye(3), np.zeros((2, 1)), np.zeros(2)

    with pytest.raises(ModelError, match=r"A of shape \(3, 3\), expected \(2, 2\)"):
        LTVMPC(Broken(), 5, solver="piqp").step([0.1, 0.0])


SOLVER_NAMES = st.sampled_from(["piqp", "osqp", "clarabel", "proxsuite", "qpsolvers:piqp", "nope", ""])
NUMBERS = st.one_of(st.floats(-50, 50), st.just(float("nan")), st.just(float("inf")), st.just(0.0))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=st.sampled_from([0, 1, 2, 3]), horizon=st.integers(-2, 12), ts=st.sampled_from([-0.02, 0.0, 0.01, 0.02, 0.05]),
       theta0=NUMBERS, q0=NUMBERS, r0=st.one_of(st.floats(-1, 1), st.just(float("nan"))), solver=SOLVER_NAMES,
       wk=st.sampled_from(["preview", "hold", "observer", "oracle"]), mass=st.floats(-1, 2))
def test_random_configurations_raise_only_project_errors(case, horizon, ts, theta0, q0, r0, solver, wk, mass):
    try:
        ctrl = uam_controller(case, solver=solver, horizon=horizon, ts=abs(ts) if ts else ts,
                              Q=np.diag([q0, 0.04]), R=np.diag([r0, 0.2, 0.2]))
        res = run_uam(ctrl, uam_scenario(case, theta0_deg=theta0, ts=ctrl.model.ts, duration=0.2,
                                         wind_knowledge=wk, mass_factor=mass))
        assert np.isfinite(res.u).all()
    except LTVMPCError:
        pass


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(argv=st.lists(st.sampled_from(["--solver", "piqp", "nope", "--case", "1", "2", "7", "--horizon", "0", "5",
                                      "-3", "--theta0", "45", "10", "nan", "--ts", "-1", "0.02", "--duration", "0.1",
                                      "--wind-knowledge", "observer", "hold", "--sigma", "-2", "--beta", "0"]),
                     max_size=8))
def test_random_cli_arguments_never_crash(argv, tmp_path_factory, capsys):
    out = tmp_path_factory.mktemp("cli")
    try:
        code = main(["simulate", "--duration", "0.1", "--no-progress", "--out", str(out)] + argv)
    except SystemExit as e:  # argparse rejects malformed flags with exit code 2
        code = e.code
    assert code in (0, 2)
    assert "Traceback" not in capsys.readouterr().err
