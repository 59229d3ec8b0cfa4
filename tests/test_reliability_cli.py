"""Issue 33, item 10: the CLI refuses bad values before any run, writes every output atomically, and an
interrupted campaign keeps the runs it finished.

Bad input is one line on stderr and exit code 2 (the CLI's convention); the run functions are replaced by
ones that fail the test, so "refused before the run" is checked, not assumed. Interruptions are real: a
KeyboardInterrupt raised while the PNG encoder or the CSV writer is half way through the file, a write
refused by the operating system past a file-size limit, and a campaign whose third run is interrupted
(the real controller and simulation, only the run is wrapped).
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import re
import sys
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest

import ltvmpc.simulation as simulation
import ltvmpc.uam as uam
import ltvmpc.uam.campaign as campaign_mod
import ltvmpc.uam.compare as compare_mod
from ltvmpc.cli import MAX_STEPS, Number, build_parser, check_steps, main

ROOT = Path(__file__).resolve().parents[1]


def _no_run(monkeypatch):
    """Make every long run of the CLI fail the test if it starts."""
    def started(*a, **k):
        pytest.fail("the run started")
    monkeypatch.setattr(uam, "run_uam", started)
    monkeypatch.setattr(compare_mod, "compare", started)
    monkeypatch.setattr(campaign_mod, "campaign", started)


def _exit(cli, argv):
    """The exit code of ``cli(argv)``: its return value, or the code argparse exits with."""
    try:
        return cli(argv)
    except SystemExit as exc:
        return exc.code


def _refused(code, capsys, *words):
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2, err
    assert len(err) == 1, err
    for w in words:
        assert w in err[0], (w, err[0])
    assert "Traceback" not in err[0]
    return err[0]


def _files(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file()}


# ---------------------------------------------------------------------------------------------- paths
@pytest.mark.parametrize("command", [["simulate"], ["compare", "--timing-repeats", "1"], ["campaign", "--runs", "1"]])
def test_a_figure_path_matplotlib_cannot_write_is_refused_before_the_run(command, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    _no_run(monkeypatch)
    code = _exit(main, command + ["--duration", "0.1", "--no-progress", "--plot", "x.txt", "--out", "o"])
    _refused(code, capsys, "x.txt", ".txt", ".png")
    assert _files(tmp_path) == set()  # nothing written, no CSV, no JSON


def test_figure_formats_other_than_png_are_accepted(tmp_path):
    from ltvmpc.cli import check_figure_path
    for name in ("a.png", "a.PDF", "a.svg", "noextension"):
        check_figure_path(tmp_path / name)


def test_two_outputs_on_one_path_are_refused(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    _no_run(monkeypatch)
    _refused(_exit(main, ["simulate", "--csv", "same.out", "--json", "same.out", "--no-progress"]), capsys, "same.out")


@pytest.mark.parametrize("flag", ["--csv", "--json", "--plot"])
def test_a_folder_or_a_file_in_the_folders_place_is_refused(flag, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    _no_run(monkeypatch)
    Path("adir.png").mkdir()
    Path("afile").write_text("x")
    _refused(_exit(main, ["simulate", flag, "adir.png", "--no-progress"]), capsys, "adir.png", "folder")
    _refused(_exit(main, ["simulate", flag, "afile/x.png", "--no-progress"]), capsys, "afile")


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0, reason="root writes into read-only folders")
def test_a_read_only_folder_is_refused(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    _no_run(monkeypatch)
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        _refused(_exit(main, ["simulate", "--json", "ro/s.json", "--no-progress"]), capsys, "ro/s.json")
    finally:
        ro.chmod(0o700)


# ---------------------------------------------------------------------------------------------- numbers
def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            return dict(a.choices)
    return {}


def _bench_parsers() -> dict[str, argparse.ArgumentParser]:
    from solvers_bench.__main__ import PARSERS
    return {name: build() for name, build in PARSERS.items()}


def _numeric_actions(parser: argparse.ArgumentParser) -> list[argparse.Action]:
    return [a for a in parser._actions if a.option_strings and (a.type in (int, float) or isinstance(a.type, Number))
            and not a.choices]


def _bad_values(t: Number) -> list[str]:
    bad = ["nan", "inf", "-inf", "abc", ""]
    if t.kind is int:
        bad.append("1.5")
    if t.minimum is not None:
        bad.append(repr(t.minimum if t.above else t.minimum - (1 if t.kind is int else 1e-3)))
    if t.maximum is not None:
        bad.append(repr(t.maximum if t.below else t.maximum + (1 if t.kind is int else 1e-3)))
    return bad


def test_every_numeric_option_of_every_command_is_range_checked():
    """No int/float option is left to argparse's bare ``int``/``float`` (which take -1, 0, nan, inf)."""
    parsers = {f"ltvmpc {k}": v for k, v in _subparsers(build_parser()).items()}
    parsers.update({f"solvers_bench {k}": v for k, v in _bench_parsers().items()})
    unchecked = [(name, a.option_strings[0]) for name, p in parsers.items() for a in _numeric_actions(p)
                 if not isinstance(a.type, Number)]
    assert unchecked == []
    counted = sum(len(_numeric_actions(p)) for p in parsers.values())
    assert counted >= 30  # (the sweep below really covers the options)


def _ltvmpc_cases():
    for cmd, p in _subparsers(build_parser()).items():
        for a in _numeric_actions(p):
            if isinstance(a.type, Number):
                for v in _bad_values(a.type):
                    yield pytest.param(cmd, a.option_strings[0], v, id=f"{cmd} {a.option_strings[0]} {v!r}")


@pytest.mark.parametrize("command, flag, value", list(_ltvmpc_cases()))
def test_ltvmpc_refuses_a_bad_number_before_the_run(command, flag, value, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    _no_run(monkeypatch)
    _refused(_exit(main, [command, f"{flag}={value}", "--no-progress"]), capsys, flag)
    assert _files(tmp_path) == set()


def _bench_cases():
    for cmd, p in _bench_parsers().items():
        for a in _numeric_actions(p):
            for v in _bad_values(a.type):
                yield pytest.param([cmd, f"{a.option_strings[0]}={v}"], a.option_strings[0],
                                   id=f"{cmd} {a.option_strings[0]} {v!r}")
    for flag, values in (("--jobs", ["0", "-1", "2.5"]), ("--export-steps", ["0", "-3"]),
                         ("--row-budget", ["-1", "nan", "inf"])):
        for v in values:
            yield pytest.param([f"{flag}={v}"], flag, id=f"suite {flag} {v!r}")


@pytest.fixture
def no_bench_run(monkeypatch):
    import solvers_bench.peers as peers
    import solvers_bench.random_problems as rp
    import solvers_bench.speed as speed
    import solvers_bench.suite as suite
    for mod, name in ((rp, "run"), (peers, "run"), (speed, "run_speed"), (suite, "run_suite")):
        monkeypatch.setattr(mod, name, lambda *a, **k: pytest.fail("the benchmark started"))


@pytest.mark.parametrize("argv, flag", list(_bench_cases()))
def test_solvers_bench_refuses_a_bad_number_before_the_run(argv, flag, no_bench_run, tmp_path, monkeypatch, capsys):
    from solvers_bench.__main__ import main as bench
    monkeypatch.chdir(tmp_path)
    _refused(_exit(bench, argv + ["--no-progress"]), capsys, flag)
    assert _files(tmp_path) == set()


@pytest.mark.parametrize("argv", [["simulate", "--seed", "-1"], ["compare", "--seed", "-1"],
                                  ["campaign", "--seed", "-5"], ["campaign", "--jobs", "0"],
                                  ["campaign", "--jobs", "-1"], ["campaign", "--runs", "0"]])
def test_the_issues_values_are_refused(argv, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    _no_run(monkeypatch)
    _refused(_exit(main, argv + ["--no-progress"]), capsys, argv[1], ">= ")


@pytest.mark.parametrize("argv", [["random", "--problems", "0"], ["random", "--problems", "-1"]])
def test_the_issues_benchmark_values_are_refused(argv, no_bench_run, tmp_path, monkeypatch, capsys):
    from solvers_bench.__main__ import main as bench
    monkeypatch.chdir(tmp_path)
    _refused(_exit(bench, argv), capsys, "--problems", ">= 1")


def test_the_campaign_function_refuses_negative_seeds_and_zero_jobs():
    from ltvmpc.exceptions import ConfigurationError
    with pytest.raises(ConfigurationError, match="seed"):
        campaign_mod.campaign(1, seed=-1, progress=False)
    with pytest.raises(ConfigurationError, match="jobs"):
        campaign_mod.campaign(1, jobs=0, progress=False)


# ---------------------------------------------------------------------------------------------- run length
@pytest.mark.parametrize("argv", [["simulate", "--ts", "1e-9"], ["simulate", "--duration", "1e12"],
                                  ["compare", "--ts", "1e-9"], ["compare", "--duration", "1e300"],
                                  ["campaign", "--duration", "1e12"]])
def test_runs_over_the_step_limit_are_refused_before_any_allocation(argv, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    _no_run(monkeypatch)
    monkeypatch.setattr(simulation.SimulationResult, "allocate",
                        classmethod(lambda *a, **k: pytest.fail("a log was allocated")))
    _refused(_exit(main, argv + ["--no-progress"]), capsys, "MAX_STEPS", f"{MAX_STEPS:,}")
    assert _files(tmp_path) == set()


def test_the_step_limit_is_the_documented_one():
    assert check_steps(MAX_STEPS * 0.02, 0.02) == MAX_STEPS
    assert check_steps(0.001, 0.02) == 1  # (a run shorter than Ts is one step, as run_uam counts it)
    from ltvmpc.exceptions import ConfigurationError
    with pytest.raises(ConfigurationError, match="MAX_STEPS"):
        check_steps((MAX_STEPS + 1) * 0.02, 0.02)
    help_text = " ".join(build_parser().format_help().split())
    sim_help = " ".join(_subparsers(build_parser())["simulate"].format_help().split())
    assert f"{MAX_STEPS:,}" in sim_help and "ltvmpc" in help_text
    assert f"{MAX_STEPS:,}" in (ROOT / "docs" / "cli.md").read_text()


# ---------------------------------------------------------------------------------------------- atomic writes
def _leftovers(folder: Path, keep: set[str]) -> set[str]:
    return {p.name for p in folder.iterdir()} - keep


def test_atomic_write_keeps_the_old_file_when_interrupted_and_replaces_it_otherwise(tmp_path):
    from ltvmpc.atomic import atomic_write, write_text
    p = tmp_path / "out.json"
    p.write_text("old\n")
    with pytest.raises(KeyboardInterrupt):
        with atomic_write(p) as fh:
            fh.write("new but half")
            raise KeyboardInterrupt
    assert p.read_text() == "old\n" and _leftovers(tmp_path, {"out.json"}) == set()
    write_text(p, "new\n")
    assert p.read_text() == "new\n" and _leftovers(tmp_path, {"out.json"}) == set()
    plain = tmp_path / "plain"
    plain.write_text("x")  # the permissions a plain open() gives under this umask
    assert (p.stat().st_mode & 0o777) == (plain.stat().st_mode & 0o777)


@pytest.fixture(scope="module")
def short_run():
    ctrl = uam.uam_controller(1, solver="piqp")
    return uam.run_uam(ctrl, uam.uam_scenario(1, duration=0.2), metadata={"solver": "piqp"})


def _interrupt_png_encoder(monkeypatch):
    """Make Pillow's PNG encoder raise KeyboardInterrupt after the PNG header is in the file (the moment a
    Ctrl-C truncates the output)."""
    import PIL.ImageFile

    def interrupted(im, fp, tile, *a, **k):
        fp.write(b"\0" * 64)  # (part of the image data)
        raise KeyboardInterrupt
    monkeypatch.setattr(PIL.ImageFile, "_save", interrupted)


def test_an_interrupted_png_leaves_the_previous_one(short_run, tmp_path, monkeypatch):
    png = tmp_path / "run.png"
    short_run.plot(png)
    good = png.read_bytes()
    _interrupt_png_encoder(monkeypatch)
    with pytest.raises(KeyboardInterrupt):
        short_run.plot(png)
    assert png.read_bytes() == good
    assert _leftovers(tmp_path, {"run.png"}) == set()


def test_simulate_interrupted_while_writing_exits_130_and_keeps_the_old_png(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    argv = ["simulate", "--solver", "piqp", "--duration", "0.1", "--no-progress", "--out", "o"]
    assert main(argv) == 0
    good = Path("o/case1_piqp.png").read_bytes()
    capsys.readouterr()
    _interrupt_png_encoder(monkeypatch)
    try:
        code = main(argv)
    except KeyboardInterrupt:
        pytest.fail("the interrupt escaped main() as a traceback")
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 130 and len(err) == 1 and "interrupted" in err[0]
    assert Path("o/case1_piqp.png").read_bytes() == good
    assert _leftovers(tmp_path / "o", {"case1_piqp.png", "case1_piqp.csv", "case1_piqp.json"}) == set()


class _CtrlC:
    """A status string whose conversion raises KeyboardInterrupt: the CSV writer is interrupted half way."""

    def __str__(self) -> str:
        raise KeyboardInterrupt


def test_an_interrupted_csv_leaves_the_previous_one(short_run, tmp_path):
    path = tmp_path / "run.csv"
    short_run.save_csv(path)
    good = path.read_text()
    res = copy.copy(short_run)
    res.status = list(short_run.status)
    res.status[len(res.status) // 2] = _CtrlC()
    with pytest.raises(KeyboardInterrupt):
        res.save_csv(path)
    assert path.read_text() == good
    assert _leftovers(tmp_path, {"run.csv"}) == set()


@pytest.fixture
def file_size_limit():
    """Let the operating system refuse writes past 200 bytes (EFBIG, as a full disk would) while the test
    writes; restored afterwards."""
    resource = pytest.importorskip("resource")
    import signal
    if not hasattr(signal, "SIGXFSZ"):
        pytest.skip("no SIGXFSZ on this system")
    old_handler = signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)

    class Limit:
        def __enter__(self):
            resource.setrlimit(resource.RLIMIT_FSIZE, (200, hard))

        def __exit__(self, *exc):
            resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
    try:
        yield Limit()
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
        signal.signal(signal.SIGXFSZ, old_handler)


def test_a_write_refused_half_way_leaves_every_previous_json(short_run, tmp_path, file_size_limit):
    from solvers_bench.system import write_result
    recs = [{"seed": i, "theta0_deg": 1.0, "mass_factor": 1.0, "final_tilt_deg": 0.1, "settling_time_s": 1.0,
             "stabilised": True, "hard_violation_steps": 0, "max_margin_violation": -1.0, "fallbacks": 0}
            for i in range(5)]
    summary = {"runs": 5, "runs_requested": 5, "interrupted": False, "stabilised_rate": 1.0, "hard_violations": 0}
    writers = {
        "run.json": lambda p: short_run.save_json(p),
        "bench.json": lambda p: write_result({"data": list(range(200)), "machine": {}, "versions": {}}, p),
        "campaign.json": lambda p: campaign_mod.save_campaign(summary, recs, p),
    }
    for name, write in writers.items():
        path = tmp_path / name
        write(path)
        good = path.read_text()
        assert len(good) > 200
        with file_size_limit, pytest.raises(OSError):
            write(path)
        assert path.read_text() == good, name
    assert _leftovers(tmp_path, set(writers)) == set()


def test_every_writer_goes_through_the_atomic_helper():
    """Source check: files are written only by ltvmpc/atomic.py; the listed exceptions are not outputs
    replaced by a run (the compile cache's digest, the suite's row-by-row append, QPs saved by qpsolvers)."""
    allowed = {("ltvmpc/native.py", "write_text"), ("solvers_bench/suite.py", 'open("a"'),
               ("solvers_bench/export.py", "write_text"), ("solvers_bench/export.py", ".save("),
               ("solvers_bench/embedded.py", "write_text")}  # (the embedded run's scratch sources in a temp folder)
    pattern = re.compile(r"savefig\(|\.write_text\(|open\([^)]*\"[wa]b?\"|json\.dump\(|csv\.writer\(|\.save\(")
    found = set()
    for folder in ("ltvmpc", "solvers_bench"):
        for f in (ROOT / folder).rglob("*.py"):
            rel = f.relative_to(ROOT).as_posix()
            if rel == "ltvmpc/atomic.py":
                continue
            for line in f.read_text().splitlines():
                code = line.split("#")[0]
                for m in pattern.finditer(code):
                    found.add((rel, m.group(0)))
    unexpected = {(rel, hit) for rel, hit in found
                  if not any(rel == a and (hit.startswith(h) or h in hit) for a, h in allowed)}
    # csv.writer on the atomic file object is fine: result.py opens it with atomic_write
    unexpected -= {("ltvmpc/result.py", "csv.writer(")}
    assert unexpected == set()
    assert "atomic_write(" in (ROOT / "ltvmpc" / "result.py").read_text()


# ---------------------------------------------------------------------------------------------- campaigns
def _interrupt_run(monkeypatch, n: int) -> list[int]:
    """Run the real ``run_one`` (real controller, real simulation), but raise KeyboardInterrupt as the
    ``n``-th run (1-based) starts."""
    real, started = campaign_mod.run_one, []

    def run_one(run, **kw):
        started.append(run.seed)
        if len(started) == n:
            raise KeyboardInterrupt
        return real(run, **kw)
    monkeypatch.setattr(campaign_mod, "run_one", run_one)
    return started


def test_an_interrupted_campaign_keeps_its_finished_runs(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    started = _interrupt_run(monkeypatch, 3)
    try:
        code = main(["campaign", "--runs", "5", "--seed", "7", "--duration", "0.2", "--no-progress",
                     "--json", "k.json", "--plot", "k.png"])
    except KeyboardInterrupt:
        pytest.fail("the interrupt escaped main(): the finished runs were lost")
    out = capsys.readouterr()
    err = out.err.strip().splitlines()
    assert code == 130 and len(err) == 1 and "interrupted after 2 of 5 runs" in err[0] and "k.json" in err[0]
    assert started == [7, 8, 9]  # (the fourth and fifth runs never started)
    s = json.loads(Path("k.json").read_text())
    assert s["interrupted"] is True and s["runs"] == 2 and s["runs_requested"] == 5
    assert [r["seed"] for r in s["records"]] == [7, 8]
    assert all(np.isfinite(r["final_tilt_deg"]) for r in s["records"])
    assert matplotlib.image.imread("k.png").ndim == 3
    assert "2 runs" in out.out


def test_a_campaign_interrupted_before_any_run_finished_writes_nothing(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    _interrupt_run(monkeypatch, 1)
    try:
        code = main(["campaign", "--runs", "3", "--duration", "0.2", "--no-progress", "--out", "o"])
    except KeyboardInterrupt:
        pytest.fail("the interrupt escaped main()")
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 130 and len(err) == 1 and "nothing written" in err[0]
    assert _files(tmp_path) == set()


def test_a_finished_campaign_says_it_was_not_interrupted(tmp_path):
    s, recs = campaign_mod.campaign(1, duration=0.2, progress=False)
    assert s["interrupted"] is False and s["runs"] == s["runs_requested"] == 1 == len(recs)


def _touch_and_wait(folder: str, k: int) -> int:
    """A task of the pool test: leave a marker that it ran, then take a while."""
    import time
    Path(folder, f"ran{k}").touch()
    time.sleep(0.25)
    return k


@pytest.mark.skipif(sys.platform == "win32", reason="the pool test imports this module in fork-started workers")
def test_an_interrupted_process_pool_drops_the_tasks_not_started(tmp_path):
    """With ``--jobs`` > 1, Ctrl-C must not leave the pool to run every queued task before returning: the
    pool only holds a few tasks beyond its workers, so far fewer than the 40 tasks ever start."""
    from ltvmpc.parallel import run_tasks
    gen = run_tasks(_touch_and_wait, [(str(tmp_path), k) for k in range(40)], jobs=2)
    next(gen)
    with pytest.raises(KeyboardInterrupt):
        gen.throw(KeyboardInterrupt)
    assert len(list(tmp_path.glob("ran*"))) < 20
