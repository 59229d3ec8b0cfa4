"""tools/host_probe.py, the study of the host machine that is not part of the installed package: its probes
(stalls, interrupts, idle and cold caches, the code-warmed replay) and its command line. The script is
imported by its path, as a user of the source tree runs it."""

import importlib.util
import json
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("host_probe", ROOT / "tools" / "host_probe.py")
hp = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(hp)


def test_code_warmed_replay_steps_its_twin_before_each_block_and_times_its_own_plans():
    """host_probe.CodeWarmed: the twin steps (untimed) before the first step of every block, from the same state;
    the timed controller's plans are those it makes alone, and the probe's words report its first steps."""
    from solvers_bench.replay import record, replay, replay_interleaved
    from ltvmpc.uam import uam_controller
    CodeWarmed = hp.CodeWarmed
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
    starts = lambda first, others: {"first_median_us": first, "others_median_us": others,
                                     "others_p99_over_median": 1.8, "first_share_of_slowest": 0.5}
    md = hp.probe_markdown({"code_warmed": {"plain": starts(66.0, 22.0), "code_warmed": starts(46.0, 23.0),
                                            "block_gap_ms": 300.0}})
    assert "first steps of a block take 66 us (others 22 us), 46 us with the code warmed" in md



INTERRUPTS = """           CPU0       CPU1
 24:          2          0  IO-APIC   5-edge      ACPI:Ged
 36:          0     857285 PCI-MSIX-0000:00:02.0   1-edge      virtio1-req.0
NMI:          0          3   Non-maskable interrupts
LOC:    2607089    5200000   Local timer interrupts
ERR:          0
MIS:          0
"""


def test_the_interrupt_counts_of_one_cpu_are_read_from_proc_interrupts():
    cpu_interrupts = hp.cpu_interrupts
    assert cpu_interrupts(INTERRUPTS, 1) == {
        "24": (0, "IO-APIC 5-edge ACPI:Ged"), "36": (857285, "PCI-MSIX-0000:00:02.0 1-edge virtio1-req.0"),
        "NMI": (3, "Non-maskable interrupts"), "LOC": (5200000, "Local timer interrupts")}
    assert cpu_interrupts(INTERRUPTS, 0)["LOC"] == (2607089, "Local timer interrupts")
    assert cpu_interrupts(INTERRUPTS, 2) == {}  # (no such CPU)


def test_the_interrupted_pass_counts_the_steps_the_guest_kernel_interrupted():
    """host_probe.interrupted_pass: one pass with the thread on one CPU and its interrupt counts read around each
    step; counts that fit together, the thread's CPUs as they were afterwards."""
    import os
    from ltvmpc import LTVMPC, LinearModel
    model = LinearModel(np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.005], [0.1]]), 0.1, [-1.0], [1.0])
    ctrl = LTVMPC(model, horizon=20, Q=[1.0, 0.1], R=[0.1], solver="riccati")
    states = np.array([[3.0 - 0.01 * k, 0.5] for k in range(300)])
    before = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    q = hp.interrupted_pass(ctrl, states, warmup=5)
    if not os.access("/proc/interrupts", os.R_OK) or before is None:
        assert q is None
        return
    assert os.sched_getaffinity(0) == before
    assert q["steps"] == 295 and q["slowest"] == 2 and 0 <= q["interrupted_steps"] <= q["steps"]
    assert 0 <= q["interrupted_of_slowest"] <= min(q["slowest"], q["interrupted_steps"])
    assert sum(q["kinds_of_slowest"].values()) >= q["interrupted_of_slowest"]
    assert q["p99_over_median"] >= 1.0
    assert q["p99_over_median_uninterrupted"] is None or q["p99_over_median_uninterrupted"] >= 1.0


def _task_lengths_by_hand(starts_ns, lengths_ns, begin_ns, task_us):
    """Reference for host_probe.task_floor: each task's end moved on by every gap that begins before it ends."""
    out = []
    for b in begin_ns:
        end = b + 1e3 * task_us
        for s, g in sorted(zip(starts_ns, lengths_ns)):
            if b <= s < end:
                end += g
        out.append((end - b) / 1e3)
    return np.array(out)


def test_a_task_is_lengthened_by_every_stall_that_begins_while_it_runs():
    """host_probe.task_floor: hand-worked cases (a stall under way at the start is not counted; one stall that
    lengthens the task into the next), a direct loop on random stalls, and periodic stalls whose share of
    doubled tasks is the task's length over the period."""
    task_floor = hp.task_floor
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
    """host_probe.machine_stalls on this machine for a moment: counts that fit together; and the probe's words,
    which say p99 / median <= 2 is out of reach only when more than 1 % of the tasks doubled."""
    clock_gaps, machine_stalls = hp.clock_gaps, hp.machine_stalls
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
    md = hp.probe_markdown({"stalls": row})
    assert ("found 4000 gaps per second longer than 3 us (460 longer than 20 us, 95 longer than 100 us), "
            "5.0 % of the time") in md
    assert "twice as long or more 0.90 % of the time, p99 / median 1.72 from the stalls alone." in md
    assert "out of reach" not in md
    md = hp.probe_markdown({"stalls": {**row, "task_doubled_fraction": 0.02}})
    assert "p99 / median <= 2 is out of reach of any code here." in md



def test_block_gap_is_the_other_controllers_time_per_block():
    """host_probe.block_gap_ms: the median over the blocks after the first of the other controllers' step times in
    that block (ms); None when the replay has one block."""
    block_gap_ms = hp.block_gap_ms
    t = lambda v: (np.array(v, float), np.array(v, float), 0)
    timed = {"a": t([1e-6] * 7), "b": t([1e-3, 1e-3, 1e-3, 2e-3, 2e-3, 2e-3, 5e-3]),
             "c": t([0.0, 0.0, 0.0, 1e-3, 1e-3, 1e-3, 4e-3])}
    # blocks of 3: the second block has b + c = 6 + 3 ms, the third (one step) 5 + 4 ms; the first is left out
    assert block_gap_ms(timed, "a", 3) == pytest.approx(9.0)
    assert block_gap_ms(timed, "b", 3) == pytest.approx(0.5 * (3.003 + 4.001))
    assert block_gap_ms(timed, "a", 7) is None



def test_idle_steps_spin_before_each_step_and_are_reported():
    """host_probe.idle_steps: every step follows a spin of its idle length (in turn), every timed step is
    counted once under its length, bad lengths are refused before any step, and the probe's words report it."""
    from ltvmpc import LTVMPC, LinearModel
    from ltvmpc.exceptions import ConfigurationError
    idle_steps = hp.idle_steps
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
    md = hp.probe_markdown({"idle": row})
    assert "after spinning 0 / 1 / 100 ms, step median 20.0 / 21.0 / 70.0 us" in md


def _pendulum_ctrl(horizon=20):
    from ltvmpc import LTVMPC, LinearModel
    A, B = np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.005], [0.1]])
    model = LinearModel(A, B, 0.1, [-1.0], [1.0], x_lb=[-5.0, -1.0], x_ub=[5.0, 1.0], C=[[1.0, 1.0]], D=[[0.2]],
                        h=[4.0])
    return LTVMPC(model, horizon=horizon, Q=[1.0, 0.1], R=[0.1], solver="riccati")


def test_the_jitter_solo_and_cold_probes_measure_a_riccati_controller():
    """repeat_jitter, solo_jitter (passes, preemptions, interrupts) and cold_steps (its parts and the call floor)
    on a LinearModel's riccati controller: figures that fit together."""
    states = np.array([[3.0 - 0.1 * k, 0.5] for k in range(30)])
    ctrl = _pendulum_ctrl()
    j = hp.repeat_jitter(ctrl, states[0], repeats=50)
    assert 0.0 < j["median_us"] <= j["p99_us"] and j["p99_over_median"] >= 1.0
    solo = hp.solo_jitter(_pendulum_ctrl(), states, warmup=2)
    assert solo["median_us"] <= solo["p99_us"] and solo["iterations_median"] >= 1.0
    assert len(solo["slowest"]) == 1 and solo["slowest"][0][1] >= solo["p99_us"]  # (28 steps: the slowest one)
    assert solo["passes"] == 3 and solo["same_work"]  # a reset replays the same work
    assert len(solo["slowest"][0]) == 5 and solo["slowest"][0][4] in (0, 1)
    if solo["preempted_steps"] is not None:  # (Linux: the thread's involuntary context switches)
        assert 0 <= solo["preempted_of_slowest"] <= min(solo["preempted_steps"], len(solo["slowest"]))
        assert solo["preempted_steps"] == 26 or solo["p99_over_median_unpreempted"] >= 1.0
    cs = hp.cold_steps(_pendulum_ctrl(), states, warmup=2, sweep_mb=8)
    for part in ("cold", "warm"):  # the parts add up to the step: the Python part is what the others leave
        assert cs[part]["solve_us"] > 0.0 and cs[part]["python_us"] > 0.0
        assert cs[part]["solve_us"] + cs[part]["assemble_us"] < cs[part]["step_us"]
    assert 0.0 < cs["call_floor"]["warm_us"] and 0.0 < cs["call_floor"]["cold_us"]
    md = hp.probe_markdown({"jitter": j, "solo": solo, "cold": cs})
    assert md.startswith("Jitter: ") and "Alone: step median" in md and "Cold: every cache level" in md


def test_the_command_line_writes_the_json_and_refuses_bad_options(tmp_path, capsys):
    """python tools/host_probe.py --only stalls: the JSON holds the probe, the machine and the versions, and
    the words are printed; a bad option exits 2 before any probe runs."""
    path = tmp_path / "sub" / "host.json"
    assert hp.main(["--only", "stalls", "--seconds", "0.05", "--task-us", "15", "--json", str(path)]) == 0
    res = json.loads(path.read_text())
    assert res["probes"] == ["stalls"] and res["stalls"]["task_us"] == 15.0 and "cpu" in res["machine"]
    assert "Stalls: a thread reading the clock" in capsys.readouterr().out
    for bad in (["--seconds", "0"], ["--steps", "3"], ["--task-us", "-1"], ["--only", "nothing"]):
        with pytest.raises(SystemExit) as exc:
            hp.main(bad)
        assert exc.value.code == 2
