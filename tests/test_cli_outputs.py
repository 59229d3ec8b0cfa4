"""Every CLI command, run in an empty folder with each combination of its output flags, writes exactly the
files it names (given paths, else ``<out>/<default name>``), says so, and exits 0."""

import itertools
import json
from pathlib import Path

import matplotlib.image
import pytest

from ltvmpc.cli import main

SIM = {"--json": "s.json", "--plot": "s.png", "--csv": "s.csv"}
SIM_DEFAULT = {"--json": "case1_piqp.json", "--plot": "case1_piqp.png", "--csv": "case1_piqp.csv"}


def _combos(flags):
    return [c for r in range(len(flags) + 1) for c in itertools.combinations(flags, r)]


def _expected(given, with_out, names, defaults, out="o"):
    folder = Path(out if with_out else "ltvmpc-out")
    return {flag: Path(f"sub/{names[flag]}") if flag in given else folder / defaults[flag] for flag in names}


def _argv(given, with_out, names, out="o"):
    argv = [a for flag in given for a in (flag, f"sub/{names[flag]}")]
    return argv + (["--out", out] if with_out else [])


def _check(files, out):
    for flag, path in files.items():
        assert path.is_file(), (flag, path)
        assert str(path) in out, (flag, path, out)  # the command says what it wrote
        if path.suffix == ".json":
            json.loads(path.read_text())
        elif path.suffix == ".png":
            assert matplotlib.image.imread(path)[..., :3].std() > 0.05
        else:
            assert len(path.read_text().splitlines()) > 1
    written = {p for p in Path(".").rglob("*") if p.is_file()}
    assert written == set(files.values()), written ^ set(files.values())  # and nothing else


CMP = {"--json": "c.json", "--plot": "c.png"}
CAMP = {"--json": "k.json", "--plot": "k.png"}
#: command -> (its argv without output flags, its output flags with the names the test gives, its defaults)
COMMANDS = {
    "simulate": (["simulate", "--solver", "piqp", "--duration", "0.1", "--no-progress"], SIM, SIM_DEFAULT),
    "compare": (["compare", "--solver", "piqp", "--duration", "0.1", "--timing-repeats", "1", "--no-progress"], CMP,
                {"--json": "compare_case1_piqp.json", "--plot": "compare_case1_piqp.png"}),
    "campaign": (["campaign", "--runs", "1", "--duration", "0.1", "--no-progress"], CAMP,
                 {"--json": "campaign.json", "--plot": "campaign.png"}),
}


@pytest.mark.parametrize("command, given, with_out", [
    (command, given, with_out) for command, (_, names, _) in COMMANDS.items()
    for given in _combos(tuple(names)) for with_out in (False, True)])
def test_every_command_writes_what_it_says(command, given, with_out, tmp_path, monkeypatch, capsys):
    base, names, defaults = COMMANDS[command]
    monkeypatch.chdir(tmp_path)
    assert main(base + _argv(given, with_out, names)) == 0
    _check(_expected(given, with_out, names, defaults), capsys.readouterr().out)


@pytest.mark.parametrize("given", [(), ("--json",)])
def test_the_random_benchmark_writes_what_it_says(given, tmp_path, monkeypatch, capsys):
    from solvers_bench.__main__ import main as bench
    monkeypatch.chdir(tmp_path)
    argv = ["random", "--problems", "2", "--loops", "1", "--steps", "3", "--fast", "--no-progress"]
    path = Path("sub/r.json") if given else Path("bench-out/random.json")
    assert bench(argv + (["--json", str(path)] if given else [])) == 0
    _check({"--json": path}, capsys.readouterr().out)


@pytest.mark.parametrize("argv", [["speed", "--json", "/dev/null/x.json"], ["--quick", "--out", "/proc/x"],
                                  ["random", "--json", "/dev/null/r.json"], ["peers", "--json", "/dev/null/p.json"],
                                  ["peers", "--plot", "/proc/x/p.png"]])
def test_benchmark_output_paths_are_checked_before_any_run(argv, capsys, monkeypatch):
    import solvers_bench.peers as peers
    import solvers_bench.random_problems as rp
    import solvers_bench.speed as speed
    import solvers_bench.suite as suite
    monkeypatch.setattr(rp, "run", lambda *a, **k: pytest.fail("the benchmark started"))
    monkeypatch.setattr(peers, "run", lambda *a, **k: pytest.fail("the benchmark started"))
    monkeypatch.setattr(speed, "run_speed", lambda *a, **k: pytest.fail("the benchmark started"))
    monkeypatch.setattr(suite, "run_suite", lambda *a, **k: pytest.fail("the benchmark started"))
    from solvers_bench.__main__ import main as bench
    assert bench(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot write" in err[0]
