"""The command line shared by the examples of users' own systems: ``--solver``, ``--duration``, ``--json``,
``--plot``; prints the tracking summary and writes the files asked for."""

from __future__ import annotations

import argparse
import json

from ltvmpc.plotting import plot_tracking


def main(doc: str, run, default_duration: float, argv=None, units: dict | None = None,
         default_solver: str = "clarabel") -> dict:
    """Parse ``argv``, call ``run(solver=..., duration=...)`` (a SimulationResult), report; returns the summary."""
    ap = argparse.ArgumentParser(description=(doc or "").strip().split("\n")[0] or None)  # __doc__ is empty under sphinx-gallery
    ap.add_argument("--solver", default=default_solver, help="backend name (ltvmpc solvers lists them)")
    ap.add_argument("--duration", type=float, default=default_duration, help="simulated time (s)")
    ap.add_argument("--json", default=None, help="write the tracking summary as JSON to this path")
    ap.add_argument("--plot", default=None, help="write a PNG of states, references, inputs and bounds")
    a = ap.parse_args(argv)
    res = run(solver=a.solver, duration=a.duration)
    summary = res.tracking_summary()
    print(f"{res.metadata.get('model')} with {a.solver}: tracking rms {summary['tracking_rms']:.4g}, final error "
          f"{summary['final_error']:.3g}, max hard violation {summary['max_hard_violation']:.2g}, "
          f"{summary['solver_failures']} fallback steps, median step {summary['step_time_ms']['median']:.2f} ms")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(summary, fh, indent=2)
        print(f"wrote {a.json}")
    if a.plot:
        plot_tracking(res, a.plot, units=units)
        print(f"wrote {a.plot}")
    return summary
