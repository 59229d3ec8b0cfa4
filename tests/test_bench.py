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
    from ltvmpc.simulation import uam_controller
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


def test_code_warmed_replay_steps_its_twin_before_each_block_and_times_its_own_plans():
    """floor.CodeWarmed: the twin steps (untimed) before the first step of every block, from the same state;
    the timed controller's plans are those it makes alone, and the benchmark page reports its first steps."""
    from solvers_bench.floor import CodeWarmed
    from solvers_bench.replay import record, replay, replay_interleaved
    from solvers_bench.speed import speed_markdown
    from ltvmpc.simulation import uam_controller
    trace = record(case=2, solver="piqp", duration=0.3)
    twin_states = []

    class Twin:
        def reset(self):
            twin_states.clear()

        def step(self, x, d=None):
            twin_states.append(np.array(x))

    alone = uam_controller(2, solver="osqp")
    replay(alone, trace)
    warmed = CodeWarmed(uam_controller(2, solver="osqp"), Twin(), block=4)
    assert warmed.horizon == alone.horizon
    out = replay_interleaved({"w": warmed, "other": uam_controller(2, solver="piqp")}, trace, block=4)
    K = trace.y.shape[0]
    np.testing.assert_array_equal(np.array(twin_states), trace.y[::4])
    assert out["w"][0].shape == (K,) and np.all(out["w"][0] > 0)
    np.testing.assert_allclose(warmed.ctrl._plan.U, alone._plan.U, atol=1e-9)
    res = _speed_result(interleave_block=25,
                        block_starts={"first_median_us": 66.0, "others_median_us": 22.0,
                                      "others_p99_over_median": 1.8, "first_share_of_slowest": 0.5},
                        block_starts_code_warmed={"first_median_us": 46.0, "others_median_us": 23.0,
                                                  "others_p99_over_median": 1.9, "first_share_of_slowest": 0.0})
    md = speed_markdown(res)
    assert "first steps take 46 us against 23 us (2.00 x)" in md and "median 66 us" in md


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
    from ltvmpc import LTVMPC, UAMPipeModel, get_backend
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
    from solvers_bench.floor import repeat_jitter, warm_start_study
    j = repeat_jitter(ctrl, states[0], repeats=50)
    assert 0.0 < j["median_us"] <= j["p99_us"] and j["p99_over_median"] >= 1.0
    study = warm_start_study(LTVMPC(model, horizon=20, Q=[1.0, 0.1], R=[0.1], solver="riccati"), states[:10],
                             starts=((1.0, 0.01),))
    assert set(study) == {"cold", "warm mu0=1 t_min=0.01"}
    assert study["cold"]["failures"] == 0 and 1.0 <= study["cold"]["mean_iterations"] <= study["cold"]["max_iterations"]
    from solvers_bench.floor import solo_jitter
    solo = solo_jitter(LTVMPC(model, horizon=20, Q=[1.0, 0.1], R=[0.1], solver="riccati"), states, warmup=2)
    assert solo["median_us"] <= solo["p99_us"] and solo["iterations_median"] >= 1.0
    assert len(solo["slowest"]) == 1 and solo["slowest"][0][1] >= solo["p99_us"]  # (28 steps: the slowest one)
    assert solo["passes"] == 3 and solo["same_work"]  # a reset replays the same work
    assert len(solo["slowest"][0]) == 5 and solo["slowest"][0][4] in (0, 1)
    if solo["preempted_steps"] is not None:  # (Linux: the thread's involuntary context switches)
        assert 0 <= solo["preempted_of_slowest"] <= min(solo["preempted_steps"], len(solo["slowest"]))
        assert solo["preempted_steps"] == 26 or solo["p99_over_median_unpreempted"] >= 1.0
    from solvers_bench.floor import cold_steps
    cs = cold_steps(LTVMPC(model, horizon=20, Q=[1.0, 0.1], R=[0.1], solver="riccati"), states, warmup=2,
                    sweep_mb=8)
    for part in ("cold", "warm"):  # the parts add up to the step: the Python part is what the others leave
        assert cs[part]["solve_us"] > 0.0 and cs[part]["python_us"] > 0.0
        assert cs[part]["solve_us"] + cs[part]["assemble_us"] < cs[part]["step_us"]
    assert 0.0 < cs["call_floor"]["warm_us"] and 0.0 < cs["call_floor"]["cold_us"]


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
    assert "interior point, the rest of the native call and Python: first steps 30 / 5 / 25 us, the others 15 / 1.0 / " \
        "4.0 us" in md
    md = speed_markdown(_speed_result("osqp", interleave_block=block, block_starts=s))
    assert "Split into the solve, the assembly and the rest (linearisation and Python): first steps 30 / 5" in md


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
    from ltvmpc.simulation import uam_controller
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


INTERRUPTS = """           CPU0       CPU1
 24:          2          0  IO-APIC   5-edge      ACPI:Ged
 36:          0     857285 PCI-MSIX-0000:00:02.0   1-edge      virtio1-req.0
NMI:          0          3   Non-maskable interrupts
LOC:    2607089    5200000   Local timer interrupts
ERR:          0
MIS:          0
"""


def test_the_interrupt_counts_of_one_cpu_are_read_from_proc_interrupts():
    from solvers_bench.floor import cpu_interrupts
    assert cpu_interrupts(INTERRUPTS, 1) == {
        "24": (0, "IO-APIC 5-edge ACPI:Ged"), "36": (857285, "PCI-MSIX-0000:00:02.0 1-edge virtio1-req.0"),
        "NMI": (3, "Non-maskable interrupts"), "LOC": (5200000, "Local timer interrupts")}
    assert cpu_interrupts(INTERRUPTS, 0)["LOC"] == (2607089, "Local timer interrupts")
    assert cpu_interrupts(INTERRUPTS, 2) == {}  # (no such CPU)


def test_the_interrupted_pass_counts_the_steps_the_guest_kernel_interrupted():
    """floor.interrupted_pass: one pass with the thread on one CPU and its interrupt counts read around each
    step; counts that fit together, the thread's CPUs as they were afterwards, and the line on the page."""
    import os
    from ltvmpc import LTVMPC, LinearModel
    from solvers_bench.floor import interrupted_pass
    from solvers_bench.speed import speed_markdown
    model = LinearModel(np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.005], [0.1]]), 0.1, [-1.0], [1.0])
    ctrl = LTVMPC(model, horizon=20, Q=[1.0, 0.1], R=[0.1], solver="riccati")
    states = np.array([[3.0 - 0.01 * k, 0.5] for k in range(300)])
    before = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    q = interrupted_pass(ctrl, states, warmup=5)
    if not os.access("/proc/interrupts", os.R_OK) or before is None:
        assert q is None
        return
    assert os.sched_getaffinity(0) == before
    assert q["steps"] == 295 and q["slowest"] == 2 and 0 <= q["interrupted_steps"] <= q["steps"]
    assert 0 <= q["interrupted_of_slowest"] <= min(q["slowest"], q["interrupted_steps"])
    assert sum(q["kinds_of_slowest"].values()) >= q["interrupted_of_slowest"]
    assert q["p99_over_median"] >= 1.0
    assert q["p99_over_median_uninterrupted"] is None or q["p99_over_median_uninterrupted"] >= 1.0
    solo = {"median_us": 17.0, "p99_us": 36.0, "p99_over_median": 2.1, "iterations_median": 3.0,
            "iterations_p99": 4.0, "per_iteration_p99_over_median": 2.0, "slowest": [[9, 90.0, 3.0, 17.0, 0]],
            "interrupts": {"steps": 495, "interrupted_steps": 8, "slowest": 4, "interrupted_of_slowest": 1,
                           "kinds_of_slowest": {"Local timer interrupts": 1}, "p99_over_median": 2.3,
                           "p99_over_median_uninterrupted": 2.2}}
    md = speed_markdown(_speed_result(jitter_solo=solo))
    assert ("took an interrupt during 8 of 495 steps and during 1 of the 4 slowest (Local timer interrupts: 1); "
            "that pass's p99 / median (its steps start after the reads, colder than above) 2.30, over the steps without an "
            "interrupt **2.20**") in md


def _task_lengths_by_hand(starts_ns, lengths_ns, begin_ns, task_us):
    """Reference for floor.task_floor: each task's end moved on by every gap that begins before it ends."""
    out = []
    for b in begin_ns:
        end = b + 1e3 * task_us
        for s, g in sorted(zip(starts_ns, lengths_ns)):
            if b <= s < end:
                end += g
        out.append((end - b) / 1e3)
    return np.array(out)


def test_a_task_is_lengthened_by_every_stall_that_begins_while_it_runs():
    """floor.task_floor: hand-worked cases (a stall under way at the start is not counted; one stall that
    lengthens the task into the next), a direct loop on random stalls, and periodic stalls whose share of
    doubled tasks is the task's length over the period."""
    from solvers_bench.floor import task_floor
    us = 1000
    starts, lengths = np.array([100 * us, 115 * us]), np.array([10 * us, 10 * us])
    got = task_floor(starts, lengths, 0, 200 * us, 10.0, begin=np.array([95, 96, 101, 50, 116]) * us)
    assert np.allclose(got, [20.0, 30.0, 10.0, 10.0, 10.0])
    assert np.all(task_floor(np.array([], np.int64), np.array([], np.int64), 0, 10**9, 17.0, samples=50) == 17.0)
    rng = np.random.default_rng(3)
    s = np.sort(rng.integers(0, 10**7, 400))
    g = rng.integers(3 * us, 60 * us, 400)
    b = rng.uniform(0, 9 * 10**6, 300)
    assert np.allclose(task_floor(s, g, 0, 10**7, 25.0, begin=b), _task_lengths_by_hand(s, g, b, 25.0))
    period = np.arange(0, 10**9, 1000 * us)  # a 50 us stall every 1000 us over 1 s; tasks of 20 us
    t = task_floor(period, np.full(period.size, 50 * us), 0, 10**9, 20.0)
    assert abs(np.mean(t >= 40.0) - 0.02) < 0.003 and set(np.unique(t)) <= {20.0, 70.0}
    assert np.percentile(t, 99) / np.median(t) == pytest.approx(3.5)


def test_the_machine_stalls_are_counted_and_reported_on_the_page():
    """floor.machine_stalls on this machine for a moment: counts that fit together; and the page's line,
    which says the target is out of reach only when more than 1 % of the tasks doubled."""
    from solvers_bench.floor import clock_gaps, machine_stalls
    from solvers_bench.speed import speed_markdown
    import sys
    import threading
    starts, lengths, t0, t1 = clock_gaps(0.05, 3.0)
    assert t1 - t0 >= 5 * 10**7 and np.all(lengths > 3000) and np.all(np.diff(starts) > 0)
    assert np.all((starts >= t0) & (starts + lengths <= t1))
    # stalls of our own making: a thread that spins holding the GIL takes it for a switch interval (2 ms) at a
    # time, during which the clock loop does not run
    switch = sys.getswitchinterval()
    stop = time.perf_counter() + 0.15
    hog = threading.Thread(target=lambda: [None for _ in iter(lambda: time.perf_counter() > stop, True)])
    try:
        sys.setswitchinterval(0.002)
        hog.start()
        _, lengths, _, _ = clock_gaps(0.1, 1000.0)
    finally:
        hog.join()
        sys.setswitchinterval(switch)
    assert lengths.size >= 5 and np.all(lengths > 10**6) and np.median(lengths) < 2 * 10**7
    m = machine_stalls(17.0, seconds=0.05)
    over = [m["per_s_over_us"][k] for k in ("10", "20", "50", "100", "1000")]
    assert m["stalls_per_s"] >= over[0] and all(a >= b for a, b in zip(over, over[1:]))
    assert 0.0 <= m["stalled_fraction"] < 1.0 and 0.0 <= m["task_doubled_fraction"] <= 1.0
    assert m["task_p99_over_median"] >= 1.0 and m["task_us"] == 17.0
    row = {"seconds": 2.0, "threshold_us": 3.0, "stalls_per_s": 4000.0, "stalled_fraction": 0.05,
           "per_s_over_us": {"10": 570.0, "20": 460.0, "50": 180.0, "100": 95.0, "1000": 0.0}, "task_us": 17.5,
           "task_p99_over_median": 1.72, "task_doubled_fraction": 0.009}
    md = speed_markdown(_speed_result(machine_stalls=row))
    assert ("found 4000 gaps per second longer than 3 us (460 per second longer than 20 us, 95 longer than 100 us), "
            "5.0 % of the time") in md
    assert "twice as long or more 0.90 % of the time and show p99 / median **1.72**" in md
    assert "out of reach of every implementation" not in md
    md = speed_markdown(_speed_result(machine_stalls={**row, "task_doubled_fraction": 0.02}))
    assert "so p99 / median <= 2 is out of reach of every implementation here." in md


def test_block_gap_is_the_other_controllers_time_per_block():
    """speed.block_gap_ms: the median over the blocks after the first of the other controllers' step times in
    that block (ms); None when the replay has one block."""
    from solvers_bench.speed import block_gap_ms
    t = lambda v: (np.array(v, float), np.array(v, float), 0)
    timed = {"a": t([1e-6] * 7), "b": t([1e-3, 1e-3, 1e-3, 2e-3, 2e-3, 2e-3, 5e-3]),
             "c": t([0.0, 0.0, 0.0, 1e-3, 1e-3, 1e-3, 4e-3])}
    # blocks of 3: the second block has b + c = 6 + 3 ms, the third (one step) 5 + 4 ms; the first is left out
    assert block_gap_ms(timed, "a", 3) == pytest.approx(9.0)
    assert block_gap_ms(timed, "b", 3) == pytest.approx(0.5 * (3.003 + 4.001))
    assert block_gap_ms(timed, "a", 7) is None


def test_paced_steps_warm_the_controller_the_lead_before_each_tick_and_are_reported():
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
    q = paced_steps(ctrl, states, ts=0.006, warmup=5, warm_lead=0.002)
    kinds = [e[0] for e in events]
    assert kinds == ["warm", "step"] * 30
    leads = [events[i + 1][1] - events[i][1] for i in range(0, 60, 2)]
    # (the wake-up for the warm call may come late, as any sleep's: the lead is 2 ms at most, and on the median)
    assert all(0.0 < lead < 0.006 for lead in leads) and 0.0015 <= float(np.median(leads)) <= 0.0025
    assert q["warm_lead_ms"] == 2.0 and q["warm_median_us"] > 0.0 and q["median_us"] > 0.0
    for bad in (-1e-3, 0.006, float("nan")):
        with pytest.raises(ConfigurationError, match="warm_lead"):
            paced_steps(ctrl, states[:3], ts=0.006, warm_lead=bad)
    row = {"median_us": 22.0, "p99_us": 90.0, "max_us": 400.0, "p99_over_median": 4.1,
           "parts": {"solve_us": 16.0, "assemble_us": 1.5, "python_us": 4.5}, "period_s": 0.02,
           "warm_lead_ms": 0.3, "warm_median_us": 80.0}
    cold = {**row, "median_us": 77.0}
    md = speed_markdown(_speed_result(paced_steps=cold, paced_steps_warmed=row))
    assert ("The same loop calling `ctrl.warm()` 0.3 ms before each tick (the call itself: median 80 us, off the "
            "path from the measurement to the input): step at the tick median 22.0 us, against 77.0 us without "
            "(3.5 x) (interior point 16, rest of the native call 2, Python 4), p99 90 us, max 400 us.") in md


def test_idle_steps_spin_before_each_step_and_are_reported():
    """floor.idle_steps: every step follows a spin of its idle length (in turn), every timed step is counted
    once under its length, bad lengths are refused before any step, and the page reports the pass (the step
    against the idle time, and how long the interleaved replay's blocks wait)."""
    from ltvmpc import LTVMPC, LinearModel
    from ltvmpc.exceptions import ConfigurationError
    from solvers_bench.floor import idle_steps
    from solvers_bench.speed import idle_markdown, speed_markdown
    model = LinearModel(np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.005], [0.1]]), 0.1, [-1.0], [1.0])
    ctrl = LTVMPC(model, horizon=10, Q=[1.0, 0.1], R=[0.1], solver="riccati")
    states = np.array([[1.0 - 0.01 * k, 0.0] for k in range(32)])
    t0 = time.perf_counter()
    q = idle_steps(ctrl, states, idle_ms=(0.0, 2.0, 4.0), warmup=5)
    assert time.perf_counter() - t0 >= (11 * 0 + 11 * 2 + 10 * 4) * 1e-3  # (steps 0, 3, ... after 0 ms, ...)
    assert q["idle_ms"] == [0.0, 2.0, 4.0] and q["steps"] == [9, 9, 9]  # (steps 5..31, the first 5 left out)
    assert q["spun_ms"][0] == 0.0 and 2.0 <= q["spun_ms"][1] < 4.0 and q["spun_ms"][2] >= 4.0
    assert all(t > 0.0 for t in q["median_us"])
    assert all(sum(p.values()) == pytest.approx(t, rel=0.5) for p, t in zip(q["parts"], q["median_us"]))
    for bad in ((), (1.0, -1.0), (float("nan"),)):
        with pytest.raises(ConfigurationError, match="idle_ms"):
            idle_steps(ctrl, states, idle_ms=bad)
    parts = [{"solve_us": 15.0, "assemble_us": 1.0, "python_us": v} for v in (2.0, 3.0, 30.0)]
    row = {"idle_ms": [0.0, 1.0, 100.0], "steps": [59, 59, 59], "spun_ms": [0.0, 1.0, 100.0],
           "median_us": [20.0, 21.0, 70.0], "parts": parts}
    md = speed_markdown(_speed_result(idle_steps=row, block_gap_ms=371.4))
    assert ("each step after its thread spun for 0 / 1 / 100 ms (a loop reading the clock, which touches none of "
            "the controller's memory): step median 20.0 / 21.0 / 70.0 us (1.0 / 1.1 / 3.5 x; Python part 2 / 3 / "
            "30 us)") in md
    assert "Here the step grows with the idle time, to 3.5 x after 100 ms" in md
    assert "first steps come after 371 ms of the other controllers' steps." in md
    quiet = idle_markdown({**row, "median_us": [20.0, 21.0, 23.0]})
    assert "Here it stays within 20 % of it" in quiet and "grows" not in quiet and "replay" not in quiet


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
    assert time.perf_counter() - t0 >= 40 * 0.004
    assert 0.004 * 0.98 <= q["period_s"] <= 0.004 * 1.5
    assert q["max_us"] >= q["p99_us"] >= q["median_us"] > 0.0 and q["p99_over_median"] >= 1.0
    assert sum(q["parts"].values()) == pytest.approx(q["median_us"], rel=0.5)
    row = {"median_us": 130.0, "p99_us": 450.0, "max_us": 900.0, "p99_over_median": 3.46,
           "parts": {"solve_us": 33.0, "assemble_us": 11.0, "python_us": 73.0}, "period_s": 0.02}
    md = speed_markdown(_speed_result(paced_steps=row, jitter_solo={
        "median_us": 17.0, "p99_us": 36.0, "p99_over_median": 2.1, "iterations_median": 3.0, "iterations_p99": 4.0,
        "per_iteration_p99_over_median": 2.0, "slowest": [[9, 90.0, 3.0]]}))
    assert ("(one step every 20.0 ms): step median 130.0 us, 7.6 x the median of the same steps back to back "
            "(interior point 33, rest of the native call 11, Python 73), p99 450 us, max 900 us, p99 / median "
            "**3.46**") in md
