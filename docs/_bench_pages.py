"""Write the documentation's benchmark pages from the benchmark JSON files in ``docs/_data``.

``speed.json`` is written by ``python -m solvers_bench speed --json docs/_data/speed.json``; the page
``_generated/speed.md`` shows its tables (rendered by the benchmark's own ``speed_markdown``) under the
date, CPU, Python and package versions recorded in the same file, and ``_generated/loop.md`` (on the
control-loop page) what the fastest step costs in the situations a loop meets. Keys of the JSON that neither
knows (an earlier run's host probes, now ``tools/host_probe.py``) are ignored. Called by ``conf.py`` at every
build.
"""

from __future__ import annotations

import json
from pathlib import Path

from solvers_bench.speed import speed_markdown

SPEED_COMMAND = "python -m solvers_bench speed --json docs/_data/speed.json"
RANDOM_COMMAND = "python -m solvers_bench random --json docs/_data/random.json"
PEERS_COMMAND = "python -m solvers_bench peers --json docs/_data/peers.json"
EMBEDDED_COMMAND = "python -m solvers_bench embedded --json docs/_data/embedded.json"


def provenance(res: dict, command: str) -> str:
    """Markdown lines naming the command, date, machine and package versions of a benchmark result."""
    m, v = res.get("machine", {}), res.get("versions", {})
    lines = [f"Measured by `{command}` on {m.get('date', '?')}: {m.get('cpu', '?')} ({m.get('cores', '?')} "
             f"cores), Python {m.get('python', '?')}, {m.get('platform', '?')}.", "",
             "| package | version |", "|---|---|"]
    lines += [f"| {name} | {ver} |" for name, ver in sorted(v.items())]
    return "\n".join(lines) + "\n"


def speed_page(res: dict) -> str:
    """The speed benchmark's page: where and when it ran, its tables (:func:`solvers_bench.speed.speed_markdown`),
    and the package versions on one line (the page opens with the tables)."""
    m, v = res.get("machine", {}), res.get("versions", {})
    head = [
        "<!-- generated from docs/_data/speed.json by docs/_bench_pages.py; do not edit -->",
        "",
        f"Measured by `{SPEED_COMMAND}` on {m.get('date', '?')}: {m.get('cpu', '?')} ({m.get('cores', '?')} cores), "
        f"Python {m.get('python', '?')}. Microseconds per control step at N = 7, the paper's case 2, "
        f"{res.get('states', '?')} replayed states:",
        "",
    ]
    tail = ["", f"Packages: {', '.join(f'{name} {ver}' for name, ver in sorted(v.items()))}; "
                f"{m.get('platform', '?')}."]
    return "\n".join(head) + "\n" + speed_markdown(res) + "\n".join(tail) + "\n"


def loop_page(res: dict) -> str:
    """What the fastest path's step costs in the situations a control loop meets, from the speed benchmark's
    result: the controller stepping alone (back to back, and at the sample time with and without
    ``ctrl.warm()`` before each tick), the interleaved replay's blocks (the first step of each after every
    other controller, the others) and the NMPC reference; each also as a share of the sample time. Keys of an
    earlier result that the benchmark no longer writes (its host probes) are ignored."""
    ts_us = 1e6 * res["ts"]
    best, solo = res["best_backend"], res.get("jitter_solo")
    s = res.get("block_starts") or {}
    others = len(res["backends"])  # (the other backends, and the NMPC)
    rows = []
    if solo:
        rows.append(("`riccati+jit` stepping alone, one step after another", solo["median_us"], solo["p99_us"]))
    paced = res.get("paced_steps")
    if paced:
        rows.append(("`riccati+jit` at the sample time, the thread sleeping until each tick (a control loop)",
                     paced["median_us"], paced["p99_us"]))
    warmed = res.get("paced_steps_warmed")
    if warmed:
        rows.append((f"the same loop calling `ctrl.warm()` {warmed['warm_lead_ms']:g} ms before each tick",
                     warmed["median_us"], warmed["p99_us"]))
    if s.get("first_median_us") is not None:
        rows.append((f"`{best}`, the steps after the first of each block of {res['interleave_block']} states "
                     "in the interleaved replay", s["others_median_us"],
                     s["others_median_us"] * s["others_p99_over_median"]))
        rows.append((f"`{best}`, the first step of each block, after the {others} other controllers stepped "
                     "through it", s["first_median_us"], None))
    rows.append(("the NMPC reference (IPOPT), interleaved", res["nmpc_step_time_median_us"], None))
    lines = ["<!-- generated from docs/_data/speed.json by docs/_bench_pages.py; do not edit -->", "",
             f"Measured by `{SPEED_COMMAND}` on {res.get('machine', {}).get('date', '?')} "
             f"({res.get('machine', {}).get('cpu', '?')}): the paper's case 2, N = 7, {res['states']} replayed "
             f"states, sample time {1e3 * res['ts']:g} ms. Medians and 99th percentiles of the whole step "
             "(`plan.times[\"total\"]`), in microseconds and as a share of the sample time.", "",
             "| situation | median (us) | p99 (us) | median / sample time |", "|---|---|---|---|"]
    for what, med, p99 in rows:
        lines.append(f"| {what} | {med:.1f} | {'-' if p99 is None else f'{p99:.1f}'} | {100 * med / ts_us:.2f} % |")
    return "\n".join(lines) + "\n"


def random_page(res: dict) -> str:
    """The random-problem suite's counts per backend (see ``solvers_bench/random_problems.py``)."""
    lines = ["<!-- generated from docs/_data/random.json by docs/_bench_pages.py; do not edit -->", "",
             provenance(res, RANDOM_COMMAND),
             f"{res['problems']} problems ({res['feasible_problems']} with a feasible first QP, "
             f"{res['feasible_well_conditioned']} of them with a terminal weight of condition number below 1e8 "
             f"and {res['feasible_ill_conditioned']} above; {res['weak_unstable']} with a weakly controllable "
             f"unstable mode; {res['with_terminal_ellipse']} with a terminal ellipse); "
             f"{res['loops_per_backend']} closed loops of {res['steps_per_loop']} steps per backend; "
             f"{res['seconds']:.0f} s. The counts in brackets are those on well-conditioned problems, where the "
             "suite requires 0 for `riccati`, `piqp`, `clarabel` and `daqp`. \"All fallbacks\" also counts the closed-loop steps whose QP the reference "
             "finds infeasible (a hard row or bound that no input can meet from that state), where a fallback is "
             "the designed answer.", "",
             "| backend | exceptions escaped | first step: failures on feasible QPs (well-conditioned) | closed "
             "loops: fallbacks on feasible QPs (well-conditioned) | all fallbacks | inputs outside the box | "
             "hard-row violation where feasible | first input vs reference (well / ill-conditioned) |",
             "|---|---|---|---|---|---|---|---|"]
    for name, c in res["backends"].items():
        lines.append(f"| `{name}` | {c['escaped']} | {c['first_step_failures_feasible']} "
                     f"({c['first_step_failures_feasible_well_conditioned']}) | {c['loop_fallbacks_feasible']} "
                     f"({c['loop_fallbacks_feasible_well_conditioned']}) | {c['loop_fallbacks']} | {c['outside_box']} | "
                     f"{c['max_hard_violation_feasible']:.1e} | {c['max_du']:.1e} / "
                     f"{c['max_du_ill_conditioned']:.1e} |")
    failed = [(name, c.get("first_step_failed_seeds_well_conditioned", [])) for name, c in res["backends"].items()]
    failed = [(n, s) for n, s in failed if s and n in ("riccati", "piqp", "clarabel", "daqp")]
    if failed:
        lines += ["", "First steps of feasible, well-conditioned problems that a strict backend failed (seeds; "
                      "`python -m solvers_bench random` draws problem `seed` as `draw(seed)`):", ""]
        lines += [f"- `{n}`: {', '.join(map(str, s))}" for n, s in failed]
    causes = [(name, x) for name, c in res["backends"].items() for x in c["causes"]]
    if causes:
        lines += ["", "Causes of the fallbacks on feasible QPs (at most three per backend):", ""]
        lines += [f"- `{name}`, {x}" for name, x in causes]
    return "\n".join(lines) + "\n"


def write_pages(data: Path, out: Path) -> list[Path]:
    """Render every known benchmark JSON in ``data`` to a Markdown page in ``out``; returns the pages (a page
    whose JSON is missing says which command writes it)."""
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name, data_name, render, what, command in (
            ("speed", "speed", speed_page, "speed", SPEED_COMMAND),
            ("loop", "speed", loop_page, "speed", SPEED_COMMAND),
            ("random", "random", random_page, "random-problem", RANDOM_COMMAND),
            ("peers", "peers", peers_page, "peer", PEERS_COMMAND),
            ("embedded", "embedded", embedded_page, "embedded", EMBEDDED_COMMAND)):
        source, page = data / f"{data_name}.json", out / f"{name}.md"
        if source.exists():
            page.write_text(render(json.loads(source.read_text())))
        else:
            page.write_text(f"No {what} result in this build: run `{command}` and build again.\n")
        written.append(page)
    return written


def embedded_page(res: dict) -> str:
    """The embedded benchmark's tables and targets (``solvers_bench/embedded.py``), under its tools' versions."""
    from solvers_bench.embedded import embedded_markdown
    t = res.get("tools", {})
    tools = ", ".join(str(t[k]) for k in ("host_cc", "arm_none_eabi_gcc", "qemu_system_arm") if t.get(k))
    return "\n".join(["<!-- generated from docs/_data/embedded.json by docs/_bench_pages.py; do not edit -->", "",
                      provenance(res, EMBEDDED_COMMAND), f"Tools: {tools}.", "", embedded_markdown(res)])


def peers_page(res: dict) -> str:
    """The peer benchmark's table and targets (see ``solvers_bench/peers.py``)."""
    from solvers_bench.peers import peers_markdown
    ver = res["versions"]
    tools = ", ".join(f"{k} {ver[k]}" for k in ("qpmpc", "tinympc", "do-mpc", "daqp", "casadi") if k in ver)
    counts = "; ".join(f"{p['problem']['title']}: {p['states']} replayed states per horizon "
                       f"({p['states_left_out']} left out where the reference found no feasible input at some "
                       f"horizon)" for p in res["problems"].values())
    return "\n".join([
        "<!-- generated from docs/_data/peers.json by docs/_bench_pages.py; do not edit -->", "",
        provenance(res, PEERS_COMMAND),
        f"Peer versions: {tools}. {counts}; TinyMPC's rho = {res['rho']:g}. Times are medians and 99th "
        "percentiles over the replay, the tools interleaved in blocks of 20 states; the error is the largest "
        "first-input difference from the reference (Clarabel at 1e-13) over all states.", "",
        peers_markdown(res)])
