"""solvers_bench: rows, resume, report, export, parallel runners (short scenarios; the full --quick is slow)."""

import csv
import importlib.util
import json
import time

import numpy as np
import pytest
import qpsolvers

from solvers_bench.profiles import settings
from solvers_bench.report import sgm
from solvers_bench.scenarios import Scenario, full, quick
from solvers_bench.suite import main as suite_main
from solvers_bench.suite import run_suite

SHORT = [Scenario(1, duration=1.0), Scenario(2, duration=1.0)]


def rows(path):
    with path.open() as fh:
        return list(csv.DictReader(fh))


def test_suite_rows_report_plots_and_resume(tmp_path):
    run_suite(tmp_path, SHORT, ["clarabel", "piqp"], ["default", "low"], progress=False)
    r = rows(tmp_path / "results.csv")
    assert len(r) == 2 * (1 + 2 * 2)  # per scenario: NMPC + 2 solvers x 2 profiles
    for row in r:
        assert row["error"] == ""
        assert float(row["success_rate"]) == 1.0
        assert float(row["max_margin_violation"]) <= 0
    default = {x["scenario"] + x["solver"]: x for x in r if x["settings"] == "default"}
    for x in default.values():
        if x["solver"] == "clarabel":  # exact ellipse, like the NMPC: same trajectory
            assert float(x["max_abs_dtheta_deg"]) < 0.01 and abs(float(x["cost_ratio"]) - 1) < 0.01
        if x["solver"] == "piqp":  # 16-gon: a slightly smaller terminal set, costlier while it is active
            assert float(x["max_abs_dtheta_deg"]) < 0.1 and abs(float(x["cost_ratio"]) - 1) < 0.1
        if x["solver"] != "nmpc":
            assert float(x["primal_residual"]) < 1e-6 and float(x["dual_residual"]) < 1e-4
    report = (tmp_path / "report.md").read_text()
    assert "## Settings: default" in report and "Metric definitions" in report and "CPU" in report
    import matplotlib.image
    for png in ("step_time_distribution.png", "accuracy_vs_speed.png"):
        assert matplotlib.image.imread(tmp_path / png)[..., :3].std() > 0.05  # a drawn figure, not blank
    # resume: nothing new is run, nothing duplicated
    run_suite(tmp_path, SHORT, ["clarabel", "piqp"], ["default", "low"], progress=False)
    assert len(rows(tmp_path / "results.csv")) == len(r)
    # adding a solver runs only its rows (NMPC rows are not redone)
    run_suite(tmp_path, SHORT, ["clarabel", "piqp", "osqp"], ["default"], progress=False)
    r2 = rows(tmp_path / "results.csv")
    assert len(r2) == len(r) + 2 and sum(x["solver"] == "nmpc" for x in r2) == 2


def test_a_row_over_its_solver_budget_is_recorded_with_the_reason(tmp_path):
    run_suite(tmp_path, SHORT[:1], ["piqp"], ["default"], progress=False, row_budget_s=1e-9)
    rows = list(csv.DictReader((tmp_path / "results.csv").open()))
    piqp = [r for r in rows if r["solver"] == "piqp"][0]
    assert "row budget of 1e-09 s" in piqp["error"] and float(piqp["success_rate"]) == 0.0
    assert [r for r in rows if r["solver"] == "nmpc"][0]["error"] == ""
    assert "row budget" in (tmp_path / "report.md").read_text()


def test_local_processes_mark_parallel_rows(tmp_path):
    run_suite(tmp_path, SHORT, ["piqp"], ["default"], jobs=2, progress=False)
    r = rows(tmp_path / "results.csv")
    assert len(r) == 4 and all(x["parallel_load"] == "True" for x in r)


@pytest.mark.skipif(importlib.util.find_spec("distributed") is None, reason="dask.distributed not installed")
def test_dask_local_cluster_on_loopback(tmp_path):
    from dask.distributed import LocalCluster
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster:
        run_suite(tmp_path, SHORT[:1], ["piqp"], ["default"], dask_scheduler=cluster.scheduler_address,
                  progress=False)
    r = rows(tmp_path / "results.csv")
    assert len(r) == 2 and all(x["parallel_load"] == "True" and x["error"] == "" for x in r)


def test_export_qps_is_a_loadable_test_set(tmp_path):
    qdir = tmp_path / "qps"
    run_suite(tmp_path / "o", SHORT, ["piqp"], ["default"], export_dir=qdir, export_steps=2, progress=False)
    from solvers_bench.export import write_test_set
    write_test_set(qdir)
    files = sorted(qdir.glob("*.npz"))
    assert len(files) == 4
    spec = importlib.util.spec_from_file_location("ltvmpc_uam", qdir / "ltvmpc_uam.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    problems = list(mod.problems())
    assert len(problems) == 4
    for name, p in problems:
        sol = qpsolvers.solve_problem(p, solver="piqp")
        assert sol.found and np.isfinite(sol.x).all()
    # qpbenchmark's own TestSet API loads the same problems (sparse)
    test_set = mod.LtvmpcUam()
    assert test_set.count_problems() == 4 and test_set.sparse_only
    bench_problems = list(test_set)
    assert {p.name for p in bench_problems} == {n for n, _ in problems}
    assert all(hasattr(p.P, "tocsc") for p in bench_problems)


def test_profiles_and_scenarios_are_well_formed():
    assert settings("osqp", "high") == {"eps_abs": 1e-9, "eps_rel": 0.0}
    assert settings("qpsolvers:clarabel", "low")["tol_gap_abs"] == 1e-3
    assert settings("piqp", "default") == {}
    names = [s.name for s in full()]
    assert len(names) == len(set(names)) and {s.name for s in quick()} <= set(names)
    assert abs(sgm([1.0, 1.0]) - 1.0) < 1e-12 and sgm([0.5, 2.0]) < 1.25


def test_quick_suite_meets_the_done_criterion(tmp_path):
    assert suite_main(["--quick", "--out", str(tmp_path), "--no-progress"]) == 0
    r = rows(tmp_path / "results.csv")
    for s in ("osqp", "clarabel", "piqp", "proxsuite"):
        sel = [x for x in r if x["solver"] == s]
        assert len(sel) == 2 and all(float(x["success_rate"]) == 1.0 for x in sel)
    assert "median speed vs NMPC" in (tmp_path / "report.md").read_text()


def test_block_interleaved_replay_keeps_each_controllers_own_sequence():
    from solvers_bench.replay import record, replay, replay_interleaved
    from ltvmpc.uam import uam_controller
    trace = record(case=2, solver="piqp", duration=0.8)
    alone = uam_controller(2, solver="osqp")
    replay(alone, trace)
    ctrls = {"a": uam_controller(2, solver="osqp"), "b": uam_controller(2, solver="piqp")}
    out = replay_interleaved(ctrls, trace, block=7)
    assert set(out) == {"a", "b"} and out["a"][0].shape == (trace.y.shape[0],)
    assert np.all(out["a"][0] > 0) and out["a"][2] == 0
    # interleaving changes nothing but the timing: osqp ends on the same plan as when run alone
    np.testing.assert_allclose(ctrls["a"]._plan.U, alone._plan.U, atol=1e-9)


def _speed_result(best="riccati+jit", **extra):
    """The least speed result ``speed_markdown`` prints: one backend ``best`` (20 us steps) and the NMPC, with
    the keys in ``extra`` added."""
    row = {"step_time_median_us": 20.0, "step_time_p99_us": 70.0, "solve_time_median_us": 15.0, "failures": 0}
    return {"backends": {best: row}, "nmpc_step_time_median_us": 3000.0, "best_backend": best,
            "speed_ratio_vs_nmpc": 150.0, "overhead_ratio": 1.3, **extra}


@pytest.mark.slow
def test_speed_benchmark_json(tmp_path):
    from solvers_bench.speed import run_speed
    res = run_speed(backends=["piqp", "osqp"], steps=40, scaling_steps=10, horizons=(7, 25, 100), rss=False,
                    progress=False)
    for k in ("backends", "nmpc_step_time_median_us", "best_backend", "speed_ratio_vs_nmpc", "overhead_ratio",
              "horizon_scaling", "scaling_slope"):
        assert k in res
    assert set(res["backends"]["piqp"]) >= {"step_time_median_us", "step_time_p99_us", "solve_time_median_us",
                                             "linearize_median_us", "assemble_median_us"}
    json.dumps(res)
    from solvers_bench.speed_types import SpeedResult  # every key the result has is typed, the required ones there
    assert SpeedResult.__required_keys__ <= set(res) <= SpeedResult.__required_keys__ | SpeedResult.__optional_keys__
    from solvers_bench.speed import speed_markdown
    md = speed_markdown(res)
    assert "`piqp`" in md and "speed ratio vs NMPC" in md and "N = 100" in md


def test_speed_markdown_lists_every_backend_and_the_horizon_table():
    from solvers_bench.speed import speed_markdown
    row = {"step_time_median_us": 200.0, "step_time_p99_us": 400.0, "solve_time_median_us": 120.0, "failures": 0,
           "linearize_median_us": 20.0, "assemble_median_us": 5.0}
    res = {"backends": {"osqp": row, "daqp+condensed": {**row, "step_time_median_us": 150.0}},
           "nmpc_step_time_median_us": 3000.0, "best_backend": "daqp+condensed", "speed_ratio_vs_nmpc": 20.0,
           "overhead_ratio": 1.25, "horizon_scaling_all": {"osqp": {"7": 200.0, "25": 900.0, "100": None,
                                                                      "400": None}},
           "condensed": {"daqp": {"7": 150.0, "25": 1200.0, "100": 50000.0}}, "horizon_scaling_backend": "osqp",
           "scaling_slope": 1.0, "sparse_overtakes_condensed_at_N": 25,
           "condensed_stopped": {"qpsolvers:proxqp": {"100": "step 0 took 15.20 s (limit 1 s)"}}}
    md = speed_markdown(res)
    lines = md.splitlines()
    assert "Stopped (`-` above): `qpsolvers:proxqp` (condensed) at N = 100: step 0 took 15.20 s (limit 1 s)." in md
    assert lines[2].startswith("| `daqp+condensed` | 150 ")  # sorted by step time
    assert "| `osqp` | 0.20 | 0.90 | - | - |" in md and "| `daqp` (condensed) | 0.15 | 1.20 | 50.00 |  |" in md
    assert "**20.0**" in md


def test_speed_targets_are_judged_from_the_result():
    from solvers_bench.speed import speed_markdown, targets
    row = {"step_time_median_us": 150.0, "step_time_p99_us": 400.0, "solve_time_median_us": 100.0, "failures": 0}
    res = {"backends": {"riccati": row}, "best_backend": "riccati", "speed_ratio_vs_nmpc": 25.0,
           "overhead_ratio": 1.5, "scaling_slope": 0.9, "horizon_scaling": {"100": 1200.0, "400": None},
           "nmpc_step_time_median_us": 3750.0}
    t = targets(res)
    assert t["step_median_us"] == {"description": "N = 7 best step median (us)", "value": 150.0,
                                   "target": "<= 100", "met": False}
    assert t["speed_ratio_vs_nmpc"]["met"] and t["overhead_ratio"]["met"] and t["scaling_slope"]["met"]
    assert t["N100_step_ms"]["value"] == 1.2 and t["N100_step_ms"]["met"]
    assert t["peak_rss_mb_N400"]["met"] is None  # not measured in this run
    res["targets"] = t
    md = speed_markdown({**res, "horizon_scaling_all": {}, "condensed": {}})
    assert "| N = 7 best step median (us) | 150 | <= 100 | **no** |" in md
    assert "not measured" in md


def test_recording_proxy_reports_what_it_wraps():
    """The suite's proxy (and the fault wrapper) pass on warm start and formulations of the real backend."""
    from ltvmpc import get_backend
    from ltvmpc.solvers.faults import FaultInjectingBackend
    from solvers_bench.suite import Recording
    for name in ("osqp", "piqp", "daqp"):
        inner = get_backend(name)
        for wrapper in (Recording(inner), FaultInjectingBackend(inner)):
            assert (wrapper.warm_start, wrapper.formulations) == (inner.warm_start, inner.formulations)


def test_replay_stops_at_a_step_over_its_limit():
    """A replay with max_step_s stops at the first slower step (the speed benchmark's guard against a solver
    that runs for seconds per step) and says which step and how long."""
    from ltvmpc import LTVMPC, get_backend
    from ltvmpc.uam import UAMPipeModel
    from ltvmpc.solvers.faults import FaultInjectingBackend
    from solvers_bench.replay import StepTooSlow, record, replay
    trace = record(case=2, solver="piqp", duration=0.2)
    slow = FaultInjectingBackend(get_backend("piqp"), mode="timeout", rate=1.0, delay=0.05)
    ctrl = LTVMPC(UAMPipeModel(), 7, sigma=0.15, beta=1.1, solver=slow)
    with pytest.raises(StepTooSlow) as err:
        replay(ctrl, trace, max_step_s=0.02)
    assert err.value.step == 0 and err.value.seconds >= 0.05 and "step 0 took" in str(err.value)
    total, _, fails = replay(ctrl, trace, max_step_s=10.0)  # within the limit: the whole replay
    assert total.shape == (trace.y.shape[0],) and fails == 0


def test_the_flop_floor_of_riccati_is_below_what_it_measures():
    """floor_of times riccati's interior point on a LinearModel's closed loop and counts its flops: the rate
    it implies stays below one core's peak (a flop count inflated past the machine would break that), and the
    count is linear in the horizon."""
    from ltvmpc import LTVMPC, LinearModel
    from solvers_bench.floor import factorization_flops, floor_of, iteration_flops
    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    B = np.array([[0.005], [0.1]])
    model = LinearModel(A, B, 0.1, [-1.0], [1.0], x_lb=[-5.0, -1.0], x_ub=[5.0, 1.0], C=[[1.0, 1.0]], D=[[0.2]],
                        h=[4.0])
    ctrl = LTVMPC(model, horizon=20, Q=[1.0, 0.1], R=[0.1], solver="riccati")
    states = np.array([[3.0 - 0.1 * k, 0.5] for k in range(30)])
    f = floor_of(ctrl, states)
    assert f["N"] == 20 and f["nx"] == 2 and f["nu"] == 2  # (input and the stage slack)
    assert f["rows_dense"] >= 20 and f["rows_bound"] > 0
    assert 0.0 < f["fraction_of_peak"] < 1.0
    assert f["solve_floor_us"] < f["solve_median_us"]
    assert abs(f["us_per_iteration"] * f["iterations_median"] - f["solve_median_us"]) < 1e-6 * f["solve_median_us"]
    rows = (np.ones(21, int), np.full(21, 3))
    assert 0 < factorization_flops(2, 2, *rows) < iteration_flops(2, 2, *rows)
    long = (np.ones(42, int), np.full(42, 3))
    assert iteration_flops(2, 2, *long) == 2 * iteration_flops(2, 2, *rows)
    from solvers_bench.floor import solo_steps, warm_start_study
    study = warm_start_study(LTVMPC(model, horizon=20, Q=[1.0, 0.1], R=[0.1], solver="riccati"), states[:10],
                             starts=((1.0, 0.01),))
    assert set(study) == {"cold", "warm mu0=1 t_min=0.01"}
    assert study["cold"]["failures"] == 0 and 1.0 <= study["cold"]["mean_iterations"] <= study["cold"]["max_iterations"]
    solo = solo_steps(LTVMPC(model, horizon=20, Q=[1.0, 0.1], R=[0.1], solver="riccati"), states, warmup=2)
    assert 0.0 < solo["median_us"] <= solo["p99_us"] and solo["p99_over_median"] >= 1.0
    assert 1.0 <= solo["iterations_median"] <= solo["iterations_p99"] and solo["per_iteration_p99_over_median"] >= 1.0


def test_the_warm_start_summary_names_the_best_start_that_solved_every_qp():
    from solvers_bench.floor import warm_start_summary
    row = lambda mean, mx, fails: {"mean_iterations": mean, "max_iterations": mx, "failures": fails}
    study = {"cold": row(3.11, 13.0, 0), "warm mu0=10 t_min=0.1": row(2.5, 11.0, 0),
             "warm mu0=1 t_min=0.1": row(2.1, 18.0, 3), "warm mu0=0.1 t_min=0.1": row(None, None, 40)}
    text = warm_start_summary(study, "case 2")
    assert ("case 2, the same QPs from each start: cold 3.11 mean iterations (max 13); the best of the 3 warm "
            "starts, `mu0=10 t_min=0.1`, 2.50 mean iterations (max 11); 2 of them did not converge on some QPs.") == \
        text.split("Warm starts of `riccati`'s interior point, ")[1]
    assert warm_start_summary({"cold": row(3.0, 5.0, 0)}, "x").endswith("cold 3.00 mean iterations (max 5).")


def test_block_starts_split_the_first_and_other_steps_into_their_parts():
    from solvers_bench.speed import block_starts, speed_markdown
    K, block = 50, 10
    first = np.arange(K) % block == 0
    total = np.where(first, 60e-6, 20e-6)
    solve, assemble = np.where(first, 30e-6, 15e-6), np.where(first, 5e-6, 1e-6)
    total[17] = 90e-6  # one slow step that is not a first step
    s = block_starts(total, block, 0, solve, assemble)
    assert s["first_median_us"] == pytest.approx(60.0) and s["others_median_us"] == pytest.approx(20.0)
    assert s["first_parts"] == pytest.approx({"solve_us": 30.0, "assemble_us": 5.0, "python_us": 25.0})
    assert s["others_parts"] == pytest.approx({"solve_us": 15.0, "assemble_us": 1.0, "python_us": 4.0})
    assert "first_parts" not in block_starts(total, block, 0)
    md = speed_markdown(_speed_result(interleave_block=block, block_starts=s))
    assert ("takes 60 us against 20 us for the others (p99 / median 2.96) (interior point / rest of the native call / "
            "Python: 30 / 5 / 25 against 15.0 / 1.0 / 4.0 us).") in md
    md = speed_markdown(_speed_result("osqp", interleave_block=block, block_starts=s))
    assert "(solve / assembly / the rest: 30 / 5 / 25 against" in md


def test_reference_steps_time_every_form_of_references_on_the_same_controller():
    from ltvmpc import LTVMPC, LinearModel
    from solvers_bench.speed import REFERENCE_FORMS, reference_steps, speed_markdown
    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    B = np.array([[0.005], [0.1]])
    model = LinearModel(A, B, 0.1, [-1.0], [1.0], x_lb=[-5.0, -1.0], x_ub=[5.0, 1.0])
    ctrl = LTVMPC(model, horizon=20, Q=[1.0, 0.1], R=[0.1], solver="riccati")
    seen = []
    step = ctrl.step
    ctrl.step = lambda x, d=None, **kw: (seen.append(sorted(kw)), step(x, d, **kw))[1]
    states = np.array([[3.0 - 0.1 * k, 0.5] for k in range(14)])
    r = reference_steps(ctrl, states, np.zeros((14, 20, 0)), warmup=2)
    assert seen[:4] == [[], ["x_ref"], ["x_ref"], ["u_ref", "x_ref"]] and len(seen) == 14
    assert set(r) == set(REFERENCE_FORMS) and all(v > 0.0 for v in r.values())
    md = speed_markdown(_speed_result(reference_steps={"none": 18.0, "x_ref held": 18.4, "x_ref per stage": 18.6,
                                                       "x_ref and u_ref": 18.9}))
    assert "18.4 us with a state reference held over the horizon, 18.6 us with one per stage, 18.9 us" in md


def test_the_converged_step_is_timed_beside_the_one_iteration_step_and_judged():
    """converged_steps replays riccati at iterations=3 and at 1 on the same states; the result, its target
    (ratio <= 4) and its line on the page come from those two medians."""
    from solvers_bench.replay import record
    from solvers_bench.speed import CONVERGED_ITERATIONS, converged_steps, speed_markdown, targets
    trace = record(case=2, solver="piqp", duration=0.3)
    c = converged_steps(trace, steps=8, warmup=2, block=4, evaluation="auto")
    assert c["iterations"] == CONVERGED_ITERATIONS == 3 and c["evaluation"] == "auto"
    assert c["one_iteration_median_us"] > 0.0 and c["converged_median_us"] > 0.0
    assert c["ratio"] == c["converged_median_us"] / c["one_iteration_median_us"]
    assert c["failures"] == 0
    res = _speed_result(converged_steps={**c, "ratio": 5.0, "converged_median_us": 100.0,
                                         "one_iteration_median_us": 20.0})
    t = targets(res)["converged_over_one_iteration"]
    assert t["value"] == 5.0 and t["target"] == "<= 4" and t["met"] is False
    assert "takes 100 us per step against 20.0 us for one iteration on the same states (**5.0x**" in speed_markdown(res)


def test_per_stage_weights_are_timed_beside_constant_ones_and_judged():
    """stage_weight_steps replays riccati with the case's weights held and ramped along the horizon (the last
    stage the case's: the same terminal LQR); the ratio, its target (<= 1.1) and its line on the page."""
    from solvers_bench.replay import record
    from solvers_bench.speed import ramped_weights, speed_markdown, stage_weight_steps, targets
    from ltvmpc.uam import CASE_WEIGHTS
    Q, R = ramped_weights(2, 7)
    assert Q.shape == (7, 2, 2) and R.shape == (7, 3, 3)
    np.testing.assert_array_equal(Q[-1], CASE_WEIGHTS[2]["Q"])
    np.testing.assert_allclose(Q[0], 0.5 * CASE_WEIGHTS[2]["Q"])
    trace = record(case=2, solver="piqp", duration=0.3)
    w = stage_weight_steps(trace, steps=8, warmup=2, block=4, evaluation="auto")
    assert w["constant_median_us"] > 0.0 and w["per_stage_median_us"] > 0.0 and w["failures"] == 0
    assert w["ratio"] == w["per_stage_median_us"] / w["constant_median_us"]
    res = _speed_result(stage_weight_steps={**w, "ratio": 1.2, "per_stage_median_us": 24.0,
                                            "constant_median_us": 20.0})
    t = targets(res)["per_stage_over_constant"]
    assert t["value"] == 1.2 and t["target"] == "<= 1.1" and t["met"] is False
    assert "take 24.0 us per step against 20.0 us with the weights held over it (**1.20x**" in speed_markdown(res)


def test_the_scaling_slope_comes_from_its_horizons_replayed_side_by_side(monkeypatch):
    """run_speed fits the slope to a second replay of the backend fastest at the largest N, at every N >= 25
    interleaved in one replay (the same states), not to the horizon table's replays at different times."""
    import solvers_bench.speed as speed
    calls = []
    real = speed.replay_interleaved

    def recording(ctrls, trace, steps, block=25, breakdown=None):
        calls.append(sorted(ctrls))
        return real(ctrls, trace, steps, block=block, breakdown=breakdown)

    monkeypatch.setattr(speed, "replay_interleaved", recording)
    res = speed.run_speed(backends=["piqp"], steps=12, scaling_steps=8, horizons=(7, 25, 100), rss=False,
                          progress=False)
    assert calls[-1] == ["100", "25"]  # (the slope replay: one controller per horizon, side by side)
    side = res["scaling_slope_replay"]
    assert set(side) == {"25", "100"}
    want = np.polyfit(np.log([25, 100]), np.log([side["25"], side["100"]]), 1)[0]
    assert res["scaling_slope"] == pytest.approx(want)
    assert "its horizons replayed side by side" in speed.speed_markdown(res)


def test_the_working_set_counts_the_native_calls_arrays_bytes_and_pages():
    """speed.working_set: the arrays of LTVMPC.working_set(), their bytes and the 4 KiB pages they span
    (counted from the arrays' addresses); None for a controller without a native call; on the page."""
    from solvers_bench.speed import speed_markdown, working_set
    from ltvmpc.native_step import native_step_unavailable
    from ltvmpc.uam import uam_controller
    ctrl = uam_controller(2, solver="riccati")
    if not ctrl.native_step:
        pytest.skip(f"no native step here: {native_step_unavailable(ctrl)}")
    arrays = ctrl.working_set()
    ws = working_set(ctrl)
    assert arrays and ws["arrays"] == len(arrays) and ws["bytes"] == sum(a.nbytes for a in arrays)
    spans = [(a.__array_interface__["data"][0], a.nbytes) for a in arrays]
    pages = {p for lo, n in spans for p in range(lo // 4096, (lo + max(n, 1) - 1) // 4096 + 1)}
    assert ws["pages"] == len(pages) and -(-ws["bytes"] // 4096) <= ws["pages"]
    assert working_set(uam_controller(2, solver="osqp")) is None
    block = {"first_median_us": 60.0, "others_median_us": 20.0, "others_p99_over_median": 1.8,
             "first_share_of_slowest": 0.5}
    md = speed_markdown(_speed_result(interleave_block=25, block_starts=block,
                                      working_set={"arrays": 90, "bytes": 75 * 1024, "pages": 21}))
    assert "reads and writes 90 arrays, 75 KiB on 21 pages of 4 KiB" in md


def test_paced_steps_warm_the_controller_the_lead_before_each_tick_and_are_reported(monkeypatch):
    """floor.paced_steps with warm_lead: ctrl.warm() runs once per tick, that long before the step (within
    the sample time), its time is reported, a lead outside [0, ts) is refused, and the page and the
    control-loop table report the pass against the loop without it."""
    from ltvmpc import LTVMPC, LinearModel
    from ltvmpc.exceptions import ConfigurationError
    from solvers_bench.floor import paced_steps
    from solvers_bench.speed import speed_markdown
    model = LinearModel(np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.005], [0.1]]), 0.1, [-1.0], [1.0])
    ctrl = LTVMPC(model, horizon=10, Q=[1.0, 0.1], R=[0.1], solver="riccati")
    assert ctrl.can_warm
    events = []
    warm, step = ctrl.warm, ctrl.step
    ctrl.warm = lambda: (events.append(("warm", time.perf_counter())), warm())[1]
    ctrl.step = lambda *a, **k: (events.append(("step", time.perf_counter())), step(*a, **k))[1]
    states = np.array([[1.0 - 0.01 * k, 0.0] for k in range(30)])
    import solvers_bench.floor as floor
    wakes = []  # the times the loop sleeps until (when it wakes is the scheduler's: not asserted)
    real_sleep = floor._sleep_until
    monkeypatch.setattr(floor, "_sleep_until", lambda t: (wakes.append(t), real_sleep(t))[1])
    q = paced_steps(ctrl, states, ts=0.006, warmup=5, warm_lead=0.002)
    kinds = [e[0] for e in events]
    assert kinds == ["warm", "step"] * 30
    assert len(wakes) == 60  # per tick: wake warm_lead before it for warm(), then at the tick for the step
    leads = [wakes[i + 1] - wakes[i] for i in range(0, 60, 2)]
    np.testing.assert_allclose(leads, 0.002, rtol=0, atol=1e-9)
    assert all(events[i][1] < events[i + 1][1] for i in range(59))
    assert q["warm_lead_ms"] == 2.0 and q["warm_median_us"] > 0.0 and q["median_us"] > 0.0
    for bad in (-1e-3, 0.006, float("nan")):
        with pytest.raises(ConfigurationError, match="warm_lead"):
            paced_steps(ctrl, states[:3], ts=0.006, warm_lead=bad)
    row = {"median_us": 22.0, "p99_us": 90.0, "max_us": 400.0, "p99_over_median": 4.1,
           "parts": {"solve_us": 16.0, "assemble_us": 1.5, "python_us": 4.5}, "period_s": 0.02,
           "warm_lead_ms": 0.3, "warm_median_us": 80.0}
    cold = {**row, "median_us": 77.0}
    md = speed_markdown(_speed_result(paced_steps=cold, paced_steps_warmed=row))
    assert ("p99 90 us; calling `ctrl.warm()` 0.3 ms before each tick: median 22.0 us (16 / 2 / 4 us), p99 90 us, "
            "the call itself 80 us before the tick.") in md and "median 77.0 us" in md


def test_paced_steps_start_one_sample_time_apart_and_are_reported():
    """floor.paced_steps: the steps start at the ticks of the sample-time clock (the thread sleeps between
    them), every step's time is counted, and the page and the control-loop table report the pass."""
    from ltvmpc import LTVMPC, LinearModel
    from solvers_bench.floor import paced_steps
    from solvers_bench.speed import speed_markdown
    model = LinearModel(np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.005], [0.1]]), 0.1, [-1.0], [1.0])
    ctrl = LTVMPC(model, horizon=10, Q=[1.0, 0.1], R=[0.1], solver="riccati")
    states = np.array([[1.0 - 0.01 * k, 0.0] for k in range(40)])
    t0 = time.perf_counter()
    q = paced_steps(ctrl, states, ts=0.004, warmup=5)
    elapsed = time.perf_counter() - t0
    assert elapsed >= 40 * 0.004  # (a step never starts before its tick)
    assert 0.0 < 39 * q["period_s"] <= elapsed  # (the mean gap between the 40 starts; no bound on a loaded machine)
    assert q["max_us"] >= q["p99_us"] >= q["median_us"] > 0.0 and q["p99_over_median"] >= 1.0
    assert sum(q["parts"].values()) == pytest.approx(q["median_us"], rel=0.5)
    row = {"median_us": 130.0, "p99_us": 450.0, "max_us": 900.0, "p99_over_median": 3.46,
           "parts": {"solve_us": 33.0, "assemble_us": 11.0, "python_us": 73.0}, "period_s": 0.02}
    md = speed_markdown(_speed_result(paced_steps=row, jitter_solo={
        "median_us": 17.0, "p99_us": 36.0, "p99_over_median": 2.1, "iterations_median": 3.0, "iterations_p99": 4.0,
        "per_iteration_p99_over_median": 2.0}))
    assert ("(a control loop, one step every 20.0 ms): median 130.0 us (interior point / rest of the native call / "
            "Python: 33 / 11 / 73 us), p99 450 us.") in md
    assert "stepping alone, one step after another: median 17.0 us, p99 36.0 us (p99 / median **2.10**), 3 " in md


def test_the_speed_result_with_riccati_has_only_typed_keys_and_no_host_probes():
    """run_speed with riccati (the flop floor, warm starts, the step alone and paced, with moving references):
    every key of the result is a SpeedResult key, the required ones are there, none is a host probe's, and
    the page renders the loop lines."""
    from solvers_bench.speed import jit_available, run_speed, speed_markdown
    from solvers_bench.speed_types import SpeedResult
    if not jit_available():
        pytest.skip("riccati needs a C compiler")
    res = run_speed(backends=["riccati"], steps=20, scaling_steps=8, horizons=(7, 25), rss=False, progress=False)
    keys = set(res)
    assert SpeedResult.__required_keys__ <= keys <= SpeedResult.__required_keys__ | SpeedResult.__optional_keys__
    assert {"flop_floor", "warm_start", "jitter_solo", "paced_steps", "paced_steps_warmed", "reference_steps"} <= keys
    assert not keys & {"machine_stalls", "idle_steps", "cold_steps", "jitter_floor", "block_starts_code_warmed"}
    from solvers_bench.speed_types import SoloSteps
    assert set(res["jitter_solo"]) == SoloSteps.__required_keys__
    md = speed_markdown(json.loads(json.dumps(res)))
    assert "`riccati+jit` stepping alone, one step after another" in md and "calling `ctrl.warm()`" in md
