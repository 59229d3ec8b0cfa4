"""The documentation's code and generated pages: the README example and the tutorial run as written, the
benchmark page shows what its JSON says, and the README stays a newcomer's page."""

import json
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "docs"))


def test_readme_example_runs_as_written():
    text = (ROOT / "README.md").read_text()
    code = text[text.index("## Your own model"):].split("```python")[1].split("```")[0]
    scope: dict = {}
    exec(compile(code, "README.md", "exec"), scope)
    s = scope["res"].tracking_summary()
    assert s["solver_failures"] == 0 and s["max_hard_violation"] == 0.0
    assert s["final_error"] < 0.05  # the pendulum holds 0.8 rad with the holding torque as u_ref
    assert abs(scope["plan"].u[0]) <= 4.0


def test_tutorial_runs_as_written_and_draws_its_figure(tmp_path):
    from _tutorial import python_blocks, tutorial_figure
    assert len(python_blocks(ROOT / "docs" / "tutorial.md")) >= 7
    png = tutorial_figure(ROOT / "docs", tmp_path)
    import matplotlib.image
    img = matplotlib.image.imread(png)
    assert img.shape[:2] == (round((1.9 * 3 + 0.8) * 100), 800)  # two states and one input
    assert img[..., :3].std() > 0.05


def test_benchmark_page_is_generated_from_the_json(tmp_path):
    from _bench_pages import write_pages
    res = json.loads((ROOT / "docs" / "_data" / "speed.json").read_text())
    res["machine"]["date"] = "2031-01-02T03:04:05"
    res["versions"]["numpy"] = "9.9.9"
    best = res["best_backend"]
    res["backends"][best]["step_time_median_us"] = 123456.0
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "speed.json").write_text(json.dumps(res))
    page = write_pages(tmp_path / "data", tmp_path / "out")[0].read_text()
    assert "2031-01-02T03:04:05" in page and res["machine"]["cpu"] in page
    assert "numpy 9.9.9" in page
    assert f"| `{best}` | 123456 |" in page  # the table row comes from the JSON, not from a copy
    for t in res["targets"].values():
        assert t["description"] in page


def test_the_control_loop_table_is_generated_from_the_json(tmp_path):
    """Every row of the control-loop page's table comes from the speed JSON: changed figures there appear in
    the page (with their share of the sample time)."""
    from _bench_pages import write_pages
    res = json.loads((ROOT / "docs" / "_data" / "speed.json").read_text())
    res["jitter_solo"]["median_us"], res["jitter_solo"]["p99_us"] = 11.2, 33.7
    res["block_starts"]["first_median_us"] = 77.7
    res["nmpc_step_time_median_us"] = 4000.0
    res["paced_steps"] = {"median_us": 130.5, "p99_us": 450.5, "max_us": 900.0, "p99_over_median": 3.45,
                          "parts": {"solve_us": 33.0, "assemble_us": 11.0, "python_us": 73.0}, "period_s": 0.02}
    res["paced_steps_warmed"] = {**res["paced_steps"], "median_us": 44.4, "p99_us": 99.9, "warm_lead_ms": 0.3,
                                 "warm_median_us": 80.0}
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "speed.json").write_text(json.dumps(res))
    page = write_pages(tmp_path / "data", tmp_path / "out")[1].read_text()
    assert "| 11.2 | 33.7 | 0.06 % |" in page
    assert "sleeping until each tick (a control loop) | 130.5 | 450.5 | 0.65 % |" in page
    assert "the same loop calling `ctrl.warm()` 0.3 ms before each tick | 44.4 | 99.9 | 0.22 % |" in page
    assert "| 77.7 | - | 0.39 % |" in page
    # an earlier run's host probes (now tools/host_probe.py) are not rows any more
    for probe in ("machine_stalls", "idle_steps", "cold_steps"):
        res[probe] = {"median_us": 1.0, "stall_fraction": 0.5}
    (tmp_path / "data" / "speed.json").write_text(json.dumps(res))
    page = write_pages(tmp_path / "data", tmp_path / "out")[1].read_text()
    assert "stalls" not in page and "spun" not in page and "evicted" not in page
    assert "| 4000.0 | - | 20.00 % |" in page
    assert res["machine"]["date"] in page


def test_the_control_loop_page_runs_as_written():
    if __import__("ltvmpc.native", fromlist=["c_compiler"]).c_compiler() is None:
        pytest.skip("evaluation='jit' needs a C compiler")
    from _tutorial import run_page
    ns = run_page(ROOT / "docs" / "realtime.md")
    assert ns["ctrl"].native_step and ns["ctrl"].time_limit == 0.005


def test_the_committed_benchmark_json_names_its_machine_and_versions():
    res = json.loads((ROOT / "docs" / "_data" / "speed.json").read_text())
    assert {"date", "cpu", "cores", "python", "platform"} <= set(res["machine"])
    assert {"ltvmpc", "numpy", "clarabel", "osqp", "piqp", "proxsuite", "casadi"} <= set(res["versions"])


def test_readme_is_a_newcomers_page():
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 200
    for phrase in ("latest run", "used to ", "tried once", "issue", "shared/", "session"):
        assert phrase not in text.lower(), phrase
    # no measured figure without a command: the README quotes no timings or speed ratios
    assert not re.search(r"\d+(\.\d+)?\s*(us|µs|ms)\b.*(per step|step median)", text)
    assert not re.search(r"\d+(\.\d+)?x faster", text)


@pytest.mark.parametrize("page", ["index", "getting_started", "tutorial", "solvers", "realtime", "deploy", "nmpc", "robustness",
                                  "uam", "benchmarks", "cli"])
def test_docs_pages_exist_and_link_only_to_existing_pages(page):
    docs = ROOT / "docs"
    text = (docs / f"{page}.md").read_text()
    for target in re.findall(r"\{doc\}`(?:[^<`]*<)?([^>`]+)>?`", text):
        assert (docs / f"{target}.md").exists() or (docs / f"{target}.rst").exists() or \
            target.startswith("auto_examples"), (page, target)
