"""``report.md`` and plots from ``results.csv``."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from ltvmpc.atomic import write_text

from .system import machine_info, versions

SGM_SHIFT_MS = 1.0

DEFINITIONS = f"""\
## Metric definitions

- **success rate**: steps whose QP answer was applied / steps. A step counts when the backend reported
  success (`optimal`, or `optimal_inaccurate`: Clarabel's reduced tolerances or ProxQP's "closest primal
  feasible"), its solution passed the feasibility check (row violation <= 1e-5) and the applied input passed
  the hard-row check on the nonlinear model; otherwise a safe fallback input was applied. Under the `low`
  profile (1e-3) some solvers' answers exceed the controller's 1e-5 feasibility check and count as
  failures: that is what a user of that setting gets.
- **step time**: wall time of one controller step (linearise + assemble + solve + checks), median / p99 /
  max over the run, ms. **solve time**: the backend call alone.
- **deadline misses**: steps whose step time exceeded the sample time Ts.
- **shifted geometric mean** (SGM) of the per-scenario median step time, shift {SGM_SHIFT_MS:g} ms, reported
  relative to the best solver of the same settings (1.0 = fastest).
- **primal residual**, **dual residual**, **duality gap**: qpsolvers' definitions (infinity norms of the
  constraint violation and of `Pz + q + A'y + G'z + z_box`, and `|z'Pz + q'z + b'y + h'z + bounds'z_box|`),
  worst step of the run.
- **max |dtheta|**: max over time of |theta_solver - theta_NMPC| (deg), same scenario closed loop.
  **cost ratio**: closed-loop cost `sum x'Qx + u'Ru` of the solver's run / the NMPC reference's.
- **max margin violation**: worst of the paper's four margins on the true plant (<= 0: never violated).
- **speed vs NMPC**: NMPC median step time / solver median step time, both measured in this run.
- Rows with `parallel_load = True` were timed while other workers ran (`--jobs` > 1 or Dask); compare
  timings only within serial rows.
"""


def _read(path: Path) -> list[dict]:
    with path.open() as fh:
        rows = list(csv.DictReader(fh))
    for r in rows:
        for k, v in list(r.items()):
            try:
                r[k] = float(v)
            except (TypeError, ValueError):
                pass
    return rows


def _f(v, fmt=".3g"):
    return "-" if v == "" or (isinstance(v, float) and not np.isfinite(v)) else format(v, fmt)


def _worst(values) -> float:
    """Largest finite value, NaN when there is none (e.g. a solver whose every step failed)."""
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    return float(v.max()) if v.size else float("nan")


def sgm(values, shift=SGM_SHIFT_MS) -> float:
    v = np.asarray(values, float)
    return float(np.exp(np.mean(np.log(v + shift))) - shift)


def write_report(out: Path) -> Path:
    rows = [r for r in _read(out / "results.csv") if not r.get("error")]
    errors = [r for r in _read(out / "results.csv") if r.get("error")]
    mi, ver = machine_info(), versions()
    lines = ["# solvers_bench report", "",
             f"- date: {mi['date']}", f"- CPU: {mi['cpu']} ({mi['cores']} cores)", f"- Python {mi['python']}, {mi['platform']}",
             "- versions: " + ", ".join(f"{k} {v}" for k, v in ver.items()),
             f"- rows: {len(rows)} over {len({r['scenario'] for r in rows})} scenarios", ""]
    for prof in sorted({r["settings"] for r in rows}):
        sel = [r for r in rows if r["settings"] == prof or (r["solver"] == "nmpc" and prof == "default")]
        solvers = sorted({r["solver"] for r in sel}, key=lambda s: (s != "nmpc", s))
        stats = {}
        for s in solvers:
            rs = [r for r in sel if r["solver"] == s]
            stats[s] = {"succ": np.mean([r["success_rate"] for r in rs]),
                        "sgm": sgm([r["step_time_median_ms"] for r in rs]),
                        "p99": max(r["step_time_p99_ms"] for r in rs),
                        "miss": sum(r["deadline_misses"] for r in rs),
                        "dth": max(r["max_abs_dtheta_deg"] for r in rs),
                        "cost": max(abs(r["cost_ratio"] - 1) for r in rs),
                        "viol": max(r["max_margin_violation"] for r in rs),
                        "speed": float(np.median([r["speed_vs_nmpc"] for r in rs])),
                        "pres": _worst([r["primal_residual"] for r in rs]) if s != "nmpc" else float("nan"),
                        "n": len(rs)}
        best = min(v["sgm"] for k, v in stats.items() if k != "nmpc") if len(stats) > 1 else 1.0
        lines += [f"## Settings: {prof}", "",
                  "| solver | scenarios | success rate | SGM step time (rel.) | worst p99 step (ms) | deadline misses | "
                  "max \\|dtheta\\| (deg) | max \\|cost ratio - 1\\| | worst margin | median speed vs NMPC | worst primal residual |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
        for s in solvers:
            v = stats[s]
            lines.append(f"| {s} | {v['n']} | {v['succ']:.4f} | {v['sgm']:.3f} ms ({v['sgm'] / best:.2f}) | "
                         f"{v['p99']:.3f} | {v['miss']:.0f} | {_f(v['dth'])} | {_f(v['cost'])} | {_f(v['viol'])} | "
                         f"{v['speed']:.2f} | {_f(v['pres'])} |")
        lines.append("")
    for key, title, fmt in (("step_time_median_ms", "median step time (ms)", ".3f"),
                            ("success_rate", "success rate", ".4f"),
                            ("max_abs_dtheta_deg", "max |dtheta| against NMPC (deg)", ".2e")):
        lines += [f"## By metric: {title} per scenario and solver", ""] + _metric_table(rows, key, fmt) + [""]
    if errors:
        lines += ["## Rows that raised", ""] + [f"- {r['scenario']} / {r['solver']} / {r['settings']}: {r['error']}"
                                                    for r in errors]
    peers_json = out / "peers.json"
    if peers_json.exists():  # python -m solvers_bench peers --json <out>/peers.json
        import json

        from .peers import peers_markdown, plot_peers
        res = json.loads(peers_json.read_text())
        lines += ["## Peers (python -m solvers_bench peers)", "", peers_markdown(res),
                  "![step time against first-input error](peers.png)", ""]
        plot_peers(res, out / "peers.png")
    lines += ["", DEFINITIONS]
    path = write_text(out / "report.md", "\n".join(lines) + "\n")
    _plots(rows, out)
    return path


def _metric_table(rows, key: str, fmt: str) -> list[str]:
    """Markdown table of ``key``: one line per scenario, one column per (solver, settings)."""
    cols = sorted({(r["solver"], r["settings"]) for r in rows}, key=lambda c: (c[0] != "nmpc", c))
    cell = {(r["scenario"], r["solver"], r["settings"]): r[key] for r in rows}
    out = ["| scenario | " + " | ".join(f"{s} ({p})" for s, p in cols) + " |", "|---" * (len(cols) + 1) + "|"]
    for sname in sorted({r["scenario"] for r in rows}):
        vals = [cell.get((sname, s, p)) for s, p in cols]
        out.append(f"| {sname} | " + " | ".join("-" if v is None else format(v, fmt) for v in vals) + " |")
    return out


def _plots(rows, out: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ltvmpc.plotting import save_figure  # (lays out, writes atomically, closes)
    default = [r for r in rows if r["settings"] == "default"]
    solvers = sorted({r["solver"] for r in default}, key=lambda s: (s != "nmpc", s))
    fig, ax = plt.subplots(figsize=(max(6, 1.1 * len(solvers)), 4.5))
    ax.boxplot([[r["step_time_median_ms"] for r in default if r["solver"] == s] for s in solvers])
    ax.set_xticks(range(1, len(solvers) + 1), solvers, rotation=30, ha="right")
    ax.set_yscale("log")
    ax.set_ylabel("median step time per scenario (ms)")
    ax.set_title("Step-time distribution over scenarios (default settings)")
    ax.grid(True, alpha=0.3)
    save_figure(fig, out / "step_time_distribution.png", dpi=110)
    fig, ax = plt.subplots(figsize=(7, 5))
    for s in solvers:
        if s == "nmpc":
            continue
        rs = [r for r in rows if r["solver"] == s]
        ax.scatter([r["step_time_median_ms"] for r in rs], [max(r["max_abs_dtheta_deg"], 1e-9) for r in rs],
                   label=s, s=18)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("median step time (ms)")
    ax.set_ylabel("max |theta - theta_NMPC| (deg)")
    ax.set_title("Accuracy against NMPC vs speed (every scenario and profile)")
    ax.grid(True, alpha=0.3)
    if ax.get_legend_handles_labels()[0]:  # no LTV row finished (e.g. all over their budget): no legend
        ax.legend(fontsize=7)
    else:
        ax.text(0.5, 0.5, "no finished LTV-MPC rows", transform=ax.transAxes, ha="center")
    save_figure(fig, out / "accuracy_vs_speed.png", dpi=110)
