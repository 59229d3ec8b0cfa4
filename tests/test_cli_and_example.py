"""The CLI writes what it promises; the interface closes the loop on a second, user-written model."""

import json
import re

import numpy as np
import pytest

from ltvmpc.cli import main

SUMMARY_KEYS = {"solver", "case", "horizon", "ts", "theta0_deg", "duration", "final_tilt_deg",
                "settling_time_s", "max_margin_violation", "solver_failures", "step_time_ms", "solve_time_ms"}


def test_simulate_writes_plot_csv_and_json(tmp_path, capsys):
    out = tmp_path / "o"
    code = main(["simulate", "--solver", "piqp", "--case", "2", "--duration", "1.0", "--no-progress",
                 "--plot", str(tmp_path / "c2.png"), "--json", str(tmp_path / "c2.json"), "--out", str(out)])
    assert code == 0
    s = json.loads((tmp_path / "c2.json").read_text())
    assert SUMMARY_KEYS <= set(s)
    assert s["solver"] == "piqp" and s["case"] == 2 and s["horizon"] == 7 and s["theta0_deg"] == 25.0
    for k in ("step_time_ms", "solve_time_ms"):
        assert set(s[k]) == {"median", "p99", "max"} and s[k]["median"] > 0
    import matplotlib.image
    img = matplotlib.image.imread(tmp_path / "c2.png")
    assert img.shape[:2] == (round(12.3 * 110), 12 * 110)  # the ten-panel UAM figure (ltvmpc.uam.figures.figure_uam)
    assert img[..., :3].std() > 0.05
    rows = (out / "case2_piqp.csv").read_text().splitlines()
    assert len(rows) == 51 and rows[0].startswith("t,theta,theta_deg,theta_dot")
    assert "final tilt" in capsys.readouterr().out


def test_solvers_command_lists_required_backends(capsys):
    assert main(["solvers", "--json"]) == 0
    names = {row["name"] for row in json.loads(capsys.readouterr().out)}
    assert {"osqp", "clarabel", "piqp", "proxsuite"} <= names


def test_help_reads_like_a_cli(capsys):
    with pytest.raises(SystemExit) as e:
        main(["simulate", "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    for flag in ("--solver", "--case", "--horizon", "--ts", "--theta0", "--duration", "--seed",
                 "--wind-knowledge", "--plot", "--csv", "--json"):
        assert flag in out


def _no_cc():
    from ltvmpc.compiled import c_compiler
    return c_compiler() is None


@pytest.mark.parametrize("solver", ["clarabel", "piqp", pytest.param("riccati", marks=pytest.mark.skipif(
    _no_cc(), reason="riccati needs a C compiler"))])
def test_cartpole_example_closes_the_loop(solver):
    """(riccati: without iterative refinement 2 of its steps stalled and fell back.)"""
    import cartpole
    res = cartpole.run(solver, phi0=0.3, duration=6.0)
    assert abs(res.x[-1, 2]) < 2e-3 and abs(res.x[-1, 0] - 0.4) < 1e-2  # the cart moved to its new reference
    assert all(not f for f in res.fallback)
    model = cartpole.CartPole()
    e = res.u[:, 0] + model.k * res.x[:-1, 1]
    assert np.all(np.abs(e) <= model.force_max + 1e-6)  # hard motor rows held on the true plant


@pytest.mark.parametrize("solver", ["daqp", pytest.param("riccati", marks=pytest.mark.skipif(
    _no_cc(), reason="riccati needs a C compiler"))])
def test_linear_model_example_tracks_the_wave_it_sees_coming(solver):
    import linear_model
    res = linear_model.run(solver, duration=6.0)
    assert res.metadata["fast_path"]  # (daqp: the condensed step; riccati: the native step)
    assert all(not f for f in res.fallback)
    assert np.abs(res.u).max() <= 1.5 + 1e-9 and np.abs(res.x[:, 3]).max() <= 0.6 + 1e-6  # hard, on the plant
    assert np.abs(res.x[:, 3]).max() >= 0.6 - 1e-3  # (the speed limit is reached)
    assert res.x[38, 2] < 0.3  # at t = 3.8 s, before the wave switches at 4 s, the cart is on its way (preview)
    assert abs(res.x[-1, 2] + 0.5) < 0.15


def test_paper_experiments_script_writes_a_png_and_a_csv_per_sweep(tmp_path, capsys):
    import matplotlib.image
    import paper_experiments  # examples/ is on sys.path (conftest)
    paper_experiments.main(["--case", "2", "--solver", "osqp", "--duration", "0.2", "--out", str(tmp_path),
                            "--no-progress"])
    for sweep, values in paper_experiments.SWEEPS[2].items():
        stem = tmp_path / f"case2_{sweep}"
        assert matplotlib.image.imread(stem.with_suffix(".png"))[..., :3].std() > 0.05
        rows = stem.with_suffix(".csv").read_text().splitlines()
        assert rows[0].startswith("run,final_tilt_deg,settling_time_s,max_margin_violation")
        assert [r.split(",")[0] for r in rows[1:]] == [f"{sweep} = {v:g}" for v in values]
        assert all(r.split(",")[4] == "0" for r in rows[1:])  # no solver failures
    assert "case2_ts.png" in capsys.readouterr().out


def test_paper_table_script_prints_the_readme_table(capsys):
    import paper_table
    paper_table.main(["--solvers", "osqp", "nosuchsolver", "--duration", "0.2"])
    out = capsys.readouterr().out
    assert "(skipped nosuchsolver: not installed)" in out
    rows = [r for r in out.splitlines() if r.startswith("| ")]
    assert rows[0].startswith("| case | controller |") and len(rows) == 1 + 2 * 3
    assert sum("ltvmpc LTV-MPC (`osqp`)" in r for r in rows) == 2
    assert sum("ltvmpc NMPC reference (IPOPT)" in r for r in rows) == 2



def test_riccati_checks_script_runs(capsys):
    """examples/riccati_checks.py (the README's riccati numbers): its cart-pole part prints the failed steps
    of the interior point alone without refinement, and none fail with refinement or with the defaults.
    (How many fail without refinement depends on the CPU's rounding: 0 of 250 on an AMD EPYC; only that the
    line is printed is checked.)"""
    from ltvmpc.compiled import c_compiler
    if c_compiler() is None:
        pytest.skip("riccati needs a C compiler")
    import riccati_checks
    riccati_checks.cartpole()
    out = capsys.readouterr().out
    assert "refine=3: failed steps 0 of 250" in out
    assert re.search(r"refine=0: failed steps \d+ of 250", out)
    assert "defaults (refine=3, polish=1): failed steps 0 of 250" in out
    riccati_checks.random_problems(seeds=6, steps=5)  # (the documented run: 60 seeds, 20 steps)
    out = capsys.readouterr().out
    assert "random problems (6 seeds x 5 steps" in out
    assert "QPs that converge with polish=0 and fail with the polish: 0" in out


def test_sqp_convergence_script_prints_both_globalisations(capsys):
    """examples/sqp_convergence.py (the README's SQP table): the full step cycles on the unicycle case and the
    line search converges to the NMPC's input, within sqrt(tol) = 3.2e-5 (the script's tol is 1e-9): the
    distance its converged flag bounds (see test_sqp.py)."""
    import sqp_convergence
    sqp_convergence.main()
    rows = [line.split() for line in capsys.readouterr().out.splitlines()[1:]]
    assert len(rows) == 4
    unicycle_none, unicycle_ls = rows[0], rows[1]
    assert unicycle_none[-6] == "False" and unicycle_ls[-6] == "True"
    assert float(unicycle_ls[-3]) <= np.sqrt(1e-9) and float(unicycle_none[-3]) > 0.1


@pytest.mark.parametrize("flag,path", [("--json", "/dev/null/x.json"), ("--plot", "/proc/x.png"),
                                       ("--csv", "/dev/null/sub/x.csv")])
def test_bad_output_path_is_exit_code_2_before_any_simulation(flag, path, tmp_path, capsys, monkeypatch):
    import ltvmpc.uam as uam
    monkeypatch.setattr(uam, "run_uam", lambda *a, **k: pytest.fail("the simulation started"))
    code = main(["simulate", "--case", "1", "--duration", "0.1", "--no-progress", "--out", str(tmp_path), flag,
                 path])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and path in err[0]


def test_campaign_with_json_only_writes_both_outputs(tmp_path, monkeypatch):
    """--json without --plot in an empty folder: the default plot's folder (ltvmpc-out) did not exist and the
    campaign died after all its runs with FileNotFoundError."""
    monkeypatch.chdir(tmp_path)
    code = main(["campaign", "--runs", "2", "--duration", "0.1", "--json", "camp.json", "--no-progress"])
    assert code == 0
    assert json.loads((tmp_path / "camp.json").read_text())["runs"] == 2
    import matplotlib.image
    assert matplotlib.image.imread(tmp_path / "ltvmpc-out" / "campaign.png").ndim == 3


@pytest.mark.skipif(_no_cc(), reason="evaluation='jit' needs a C compiler")
def test_control_loop_example_runs_both_loops_at_the_ticks_with_the_same_inputs(tmp_path, capsys):
    """examples/control_loop.py: both loops step once per tick of the real clock, the warmed one calls
    warm() before each step, both apply exactly the same inputs and swing the pendulum towards 0.8 rad; the
    summary, the JSON and the plot are written; a lead outside [0, ts) is exit code 2 before any loop."""
    import control_loop
    t0 = __import__("time").perf_counter()
    res = control_loop.run(duration=0.6, lead_ms=0.3)
    assert __import__("time").perf_counter() - t0 >= 2 * 30 * 0.02 * 0.98  # (two loops of 30 real ticks)
    assert res["same_inputs"] and len(res["plain"]["u"]) == len(res["warmed"]["u"]) == 30
    assert len(res["warmed"]["warm_us"]) == 30 and len(res["plain"]["warm_us"]) == 0
    assert res["warmed"]["phi"][-1] > 0.2  # (rising from 0 towards the reference)
    assert np.all(np.abs(res["warmed"]["u"]) <= 4.0 + 1e-9)
    out = control_loop.main(["--duration", "0.3", "--json", str(tmp_path / "l.json"), "--plot",
                             str(tmp_path / "l.png")])
    text = capsys.readouterr().out
    assert "same inputs in both loops: True" in text and "warm() itself" in text
    assert json.loads((tmp_path / "l.json").read_text()) == out and out["same_inputs"]
    assert (tmp_path / "l.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for bad in (["--lead-ms", "20"], ["--lead-ms", "-1"], ["--duration", "0"]):
        with pytest.raises(SystemExit) as exc:
            control_loop.main(bad)
        assert exc.value.code == 2
        assert ("--lead-ms" if "--lead-ms" in bad else "--duration") in capsys.readouterr().err
