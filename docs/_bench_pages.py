"""Write the documentation's benchmark pages from the benchmark JSON files in ``docs/_data``.

``speed.json`` is written by ``python -m solvers_bench speed --json docs/_data/speed.json``; the page
``_generated/speed.md`` shows its tables (rendered by the benchmark's own ``speed_markdown``) under the
date, CPU, Python and package versions recorded in the same file. Called by ``conf.py`` at every build.
"""

from __future__ import annotations

import json
from pathlib import Path

from solvers_bench.speed import speed_markdown

SPEED_COMMAND = "python -m solvers_bench speed --json docs/_data/speed.json"


def provenance(res: dict, command: str) -> str:
    """Markdown lines naming the command, date, machine and package versions of a benchmark result."""
    m, v = res.get("machine", {}), res.get("versions", {})
    lines = [f"Measured by `{command}` on {m.get('date', '?')}: {m.get('cpu', '?')} ({m.get('cores', '?')} "
             f"cores), Python {m.get('python', '?')}, {m.get('platform', '?')}.", "",
             "| package | version |", "|---|---|"]
    lines += [f"| {name} | {ver} |" for name, ver in sorted(v.items())]
    return "\n".join(lines) + "\n"


def speed_page(res: dict) -> str:
    b = res["backends"][res["best_backend"]]
    head = [
        "<!-- generated from docs/_data/speed.json by docs/_bench_pages.py; do not edit -->",
        "",
        provenance(res, SPEED_COMMAND),
        f"Fastest backend in this run: `{res['best_backend']}`, median step "
        f"{b['step_time_median_us']:.0f} us against the NMPC reference's {res['nmpc_step_time_median_us']:.0f} us "
        f"(speed ratio {res['speed_ratio_vs_nmpc']:.1f}).",
        "",
        "Microseconds per control step at N = 7 (first table), milliseconds per step against the horizon "
        "(second table), and the benchmark's targets judged on this run (last table):",
        "",
    ]
    return "\n".join(head) + "\n" + speed_markdown(res)


def write_pages(data: Path, out: Path) -> list[Path]:
    """Render every known benchmark JSON in ``data`` to a Markdown page in ``out``; returns the pages."""
    out.mkdir(parents=True, exist_ok=True)
    written = []
    speed = data / "speed.json"
    page = out / "speed.md"
    if speed.exists():
        page.write_text(speed_page(json.loads(speed.read_text())))
    else:
        page.write_text(f"No speed result in this build: run `{SPEED_COMMAND}` and build again.\n")
    written.append(page)
    return written
