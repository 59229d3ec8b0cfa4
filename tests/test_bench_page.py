"""The speed benchmark's page and data as users read them: the committed Markdown is what the committed JSON
renders to, the benchmark page fits on two screens above its method, and the installed ``solvers_bench``
holds no probes of the host machine (those are ``tools/host_probe.py``, outside the wheel)."""

import json
import math
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "docs"))

#: the host probes that moved to tools/host_probe.py: no name of them is left in the installed package
HOST_PROBES = ("clock_gaps", "machine_stalls", "task_floor", "interrupted_pass", "cpu_interrupts", "idle_steps",
               "cold_steps", "cold_call_floor", "repeat_jitter", "solo_jitter", "CodeWarmed", "block_gap_ms",
               "/proc/interrupts", "RUSAGE_THREAD", "sched_setaffinity")

#: rendered characters per line of the page (the docs' theme shows about this many on a laptop screen)
LINE_CHARS = 100
#: two screens of rendered text
TWO_SCREENS = 100


def test_the_committed_speed_markdown_is_the_committed_json_rendered():
    """docs/_data/speed.md is speed_markdown of docs/_data/speed.json (the JSON's old host-probe keys ignored):
    the Markdown was regenerated from the data, not edited."""
    from solvers_bench.speed import speed_markdown
    res = json.loads((ROOT / "docs" / "_data" / "speed.json").read_text())
    assert (ROOT / "docs" / "_data" / "speed.md").read_text() == speed_markdown(res)


def test_the_speed_markdown_ignores_the_host_probes_of_an_earlier_result():
    """A JSON of an earlier run still carries host probes (now tools/host_probe.py); the page shows none of
    them: the same page comes out with them and without."""
    from solvers_bench.speed import speed_markdown
    clean = json.loads((ROOT / "docs" / "_data" / "speed.json").read_text())
    old = ("machine_stalls", "idle_steps", "cold_steps", "jitter_floor", "block_starts_code_warmed", "block_gap_ms")
    res = {**clean, **{k: {"median_us": 1.0, "gaps_per_s": 5.0, "spun_ms": [1.0]} for k in old}}
    md = speed_markdown(res)
    for words in ("gaps per second", "interrupt", "spun", "evicted", "preempted", "code warmed"):
        assert words not in md, words
    assert md == speed_markdown(clean)


def _rendered_lines(markdown: str) -> int:
    """Lines of rendered text of a MyST page: a table row, a list item's or a paragraph's wrapped lines (at
    LINE_CHARS characters), a heading, a code line, a blank line between blocks counted as half a line."""
    lines, para, blanks, fence = 0.0, "", 0, False
    for raw in markdown.splitlines() + [""]:
        line = raw.rstrip()
        if line.startswith("```"):
            fence = not fence
            continue
        if fence or line.startswith("|") or line.startswith("#"):
            if line.startswith("|---"):
                continue
            lines += math.ceil(len(para) / LINE_CHARS) if para else 0
            para = ""
            lines += 1
            continue
        if not line or line.startswith("<!--"):
            lines += math.ceil(len(para) / LINE_CHARS) if para else 0
            para = ""
            blanks += 1
            continue
        para = (para + " " + line.strip()) if para else line.strip()
    return int(lines + blanks / 2)


def test_the_benchmark_page_fits_on_two_screens_above_its_method(tmp_path):
    """The page opens with the speed benchmark's tables, rendered from the committed JSON, and its method
    follows them: the part above the first method heading is at most two screens of rendered text."""
    from _bench_pages import write_pages
    write_pages(ROOT / "docs" / "_data", tmp_path)
    text = (ROOT / "docs" / "benchmarks.md").read_text()
    top = text[:text.index("\n### How the speed benchmark measures")]
    expanded = re.sub(r"```\{include\} _generated/(\w+)\.md\n```",
                      lambda m: (tmp_path / f"{m.group(1)}.md").read_text(), top)
    assert "| `riccati+jit` |" in expanded and "| target | this run | bound | met |" in expanded
    assert expanded.index("| backend | step median") < 1000  # (the first table opens the page)
    assert _rendered_lines(expanded) <= TWO_SCREENS, _rendered_lines(expanded)
    assert "interrupt" not in expanded and "stall" not in expanded


def test_the_installed_benchmark_package_holds_no_host_probes():
    """No module of solvers_bench defines or names a host probe; tools/host_probe.py has them all."""
    import solvers_bench
    package = Path(solvers_bench.__file__).parent
    for path in sorted(package.glob("*.py")):
        src = path.read_text()
        for name in HOST_PROBES:
            assert name not in src, (path.name, name)
    tool = (ROOT / "tools" / "host_probe.py").read_text()
    for name in HOST_PROBES[:12]:
        assert re.search(rf"^(def|class) {name}\b", tool, re.M), name


def test_tools_is_not_a_package_of_the_wheel():
    """pyproject.toml's package search (the wheel's packages) finds ltvmpc and solvers_bench, not tools/."""
    setuptools = pytest.importorskip("setuptools")
    tomllib = pytest.importorskip("tomllib")  # (Python 3.11+)
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]["find"]
    found = setuptools.find_packages(where=str(ROOT), include=cfg["include"])
    assert "solvers_bench" in found and "ltvmpc" in found
    assert not [p for p in found if p.split(".")[0] in ("tools", "tests", "docs")], found
    # and the same search over every folder, namespace packages included, still leaves tools/ out
    found_all = setuptools.find_namespace_packages(where=str(ROOT), include=cfg["include"])
    assert not [p for p in found_all if p.startswith("tools")], found_all


def test_the_deploy_page_shows_the_embedded_json_and_judges_its_targets():
    """docs/deploy.md's measurements are generated from docs/_data/embedded.json (they were copied by hand),
    with the issue's targets judged from the same numbers."""
    import copy
    import json
    import sys
    from pathlib import Path
    from solvers_bench.embedded import targets
    root = Path(__file__).resolve().parents[1]
    sys.path.insert(0, str(root / "docs"))
    from _bench_pages import embedded_page
    res = json.loads((root / "docs" / "_data" / "embedded.json").read_text())
    page = embedded_page(res)
    uam = res["controllers"]["uam_case2"]
    assert f"{uam['cortex_m4f_float']['library']['text']:,d}" in page and res["machine"]["cpu"] in page
    t = targets(res)
    assert t["uam_text"]["met"] is (uam["cortex_m4f_float"]["library"]["text"] <= 65536)
    assert t["uam_host_ratio"]["met"] is (uam["host"]["ratio_exported_over_python"] <= 0.6)
    other = copy.deepcopy(res)
    other["controllers"]["uam_case2"]["host"]["ratio_exported_over_python"] = 0.5
    del other["controllers"]["uam_case2"]["emulated"]
    t2 = targets(other)
    assert t2["uam_host_ratio"]["met"] is True and t2["uam_agreement"]["met"] is None
    assert "not measured" in embedded_page(other)
    assert "_generated/embedded.md" in (root / "docs" / "deploy.md").read_text()
