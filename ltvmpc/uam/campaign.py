"""Monte Carlo campaigns: many closed-loop runs with random initial tilt, plant mass, wind and noise.

Run ``i`` of a campaign with base seed ``S`` uses seed ``S + i``: from ``numpy.random.default_rng(S + i)``
it draws ``theta0 ~ U[-30, 30]`` deg and ``mass_factor ~ U[0.9, 1.1]``; the same seed drives the random
wind and the measurement noise (case 2 noise, std 1e-4). Every run can therefore be replayed alone with
``ltvmpc simulate --case 2 --seed <seed> --theta0 <theta0> --mass-factor <m> ...`` (the JSON lists the
exact command for any failed run).

A run is *stabilised* when ``|theta| < 0.3 deg`` over its last second and the tilt never left the state set
``|theta| <= 30 deg`` (:func:`ltvmpc.uam.metrics.uam_summary`). ``hard_violations`` counts steps where
the true plant violated an input bound or one of the four margins g1..g4.

A campaign interrupted by Ctrl-C (:class:`KeyboardInterrupt`) keeps the runs that finished: its summary
then has ``interrupted: true`` and ``runs`` < ``runs_requested``, and covers the finished runs only.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..exceptions import ConfigurationError
from ..parallel import run_tasks
from .model import UAMPipeModel
from .presets import uam_controller
from .scenario import run_uam, uam_scenario


@dataclass(frozen=True)
class CampaignRun:
    """One drawn run (all it needs to be replayed)."""

    seed: int
    theta0_deg: float
    mass_factor: float


def draw_runs(runs: int, seed: int = 0) -> list[CampaignRun]:
    """The campaign's runs: run ``i`` drawn from ``default_rng(seed + i)``."""
    out = []
    for i in range(runs):
        rng = np.random.default_rng(seed + i)
        out.append(CampaignRun(seed + i, float(np.round(rng.uniform(-30.0, 30.0), 6)),
                               float(np.round(rng.uniform(0.9, 1.1), 6))))
    return out


def run_one(run: CampaignRun, solver: str = "piqp", wind_knowledge: str = "observer", duration: float = 10.0,
            no_slip_margin: float = 0.11) -> dict:
    """Simulate one campaign run and return its record."""
    res = run_uam(uam_controller(2, solver=solver, no_slip_margin=no_slip_margin),
                  uam_scenario(2, theta0_deg=run.theta0_deg, seed=run.seed, duration=duration,
                               mass_factor=run.mass_factor, wind_knowledge=wind_knowledge))
    s = res.summary()
    m = UAMPipeModel()
    bad = (res.violation > 0) | np.any(res.u < m.u_lb - 1e-9, axis=1) | np.any(res.u > m.u_ub + 1e-9, axis=1)
    return {**asdict(run), "final_tilt_deg": s["final_tilt_deg"], "settling_time_s": s["settling_time_s"],
            "stabilised": s["stabilised"], "hard_violation_steps": int(bad.sum()),
            "max_margin_violation": s["max_margin_violation"], "fallbacks": s["solver_failures"]}


def _replay_cmd(r: dict, solver: str, wind_knowledge: str, duration: float, margin: float) -> str:
    return (f"ltvmpc simulate --case 2 --solver {solver} --seed {r['seed']} --theta0 {r['theta0_deg']} "
            f"--mass-factor {r['mass_factor']} --wind-knowledge {wind_knowledge} --duration {duration:g} "
            f"--no-slip-margin {margin:g}")


def campaign(runs: int, seed: int = 0, solver: str = "piqp", wind_knowledge: str = "observer",
             duration: float = 10.0, no_slip_margin: float = 0.11, jobs: int = 1,
             dask_scheduler: str | None = None, progress: bool = True) -> tuple[dict, list[dict]]:
    """Run a campaign; returns ``(summary dict, per-run records)``.

    On :class:`KeyboardInterrupt` (Ctrl-C) the runs that finished are kept: the summary covers them, with
    ``interrupted`` True and ``runs_requested`` the number asked for (the caller decides the exit code).
    When no run had finished, the ``KeyboardInterrupt`` is re-raised.
    """
    from tqdm import tqdm

    from ..validation import positive_int
    runs = positive_int(runs, "runs")
    jobs = positive_int(jobs, "jobs")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigurationError(f"seed must be an integer >= 0 (NumPy seeds are non-negative), got {seed!r}")
    seed = int(seed)
    todo = draw_runs(runs, seed)
    kw = dict(solver=solver, wind_knowledge=wind_knowledge, duration=duration, no_slip_margin=no_slip_margin)
    records: list[dict] = []
    interrupted = False
    bar = tqdm(total=len(todo), desc="campaign", unit="run", disable=not progress)
    try:
        for rec in run_tasks(run_one, [(r,) for r in todo], jobs=jobs, dask_scheduler=dask_scheduler, **kw):
            records.append(rec)
            bar.update()
    except KeyboardInterrupt:
        if not records:
            raise
        interrupted = True
    finally:
        bar.close()
    records.sort(key=lambda r: r["seed"])
    settle = np.array([r["settling_time_s"] if r["settling_time_s"] is not None else np.inf for r in records])
    failed = [r for r in records if not r["stabilised"] or r["hard_violation_steps"] > 0]
    fin = settle[np.isfinite(settle)]
    summary = {
        "runs": len(records), "runs_requested": runs, "interrupted": interrupted,
        "seed": seed, "solver": solver, "wind_knowledge": wind_knowledge,
        "duration": duration, "no_slip_margin": no_slip_margin,
        "stabilised_rate": float(np.mean([r["stabilised"] for r in records])),
        "hard_violations": int(sum(r["hard_violation_steps"] for r in records)),
        "runs_with_hard_violations": int(sum(r["hard_violation_steps"] > 0 for r in records)),
        "fallbacks": int(sum(r["fallbacks"] for r in records)),
        "settling_time_s": {"median": float(np.median(fin)) if fin.size else None,
                            "p95": float(np.percentile(fin, 95)) if fin.size else None,
                            "max": float(fin.max()) if fin.size else None,
                            "never_settled": int(np.sum(~np.isfinite(settle)))},
        "worst_final_tilt_deg": float(max(r["final_tilt_deg"] for r in records)),
        "failed_runs": [{**r, "replay": _replay_cmd(r, solver, wind_knowledge, duration, no_slip_margin)}
                        for r in failed],
    }
    return summary, records


def save_campaign(summary: dict, records: list, json_path: str | Path,
                  plot_path: str | Path | None = None) -> None:
    """Write the JSON summary (with every run's record) and a histogram PNG, each to a temporary file
    renamed into place (an interrupted write leaves any previous file as it was)."""
    from ..atomic import write_text
    write_text(json_path, json.dumps({**summary, "records": records}, indent=2) + "\n")
    if plot_path:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        from ..plotting import save_figure
        fig, ax = plt.subplots(1, 3, figsize=(14, 4))
        ax[0].hist([r["final_tilt_deg"] for r in records], bins=40)
        ax[0].set_xlabel("final tilt (deg, max |theta| in the last 1 s)")
        st = [r["settling_time_s"] for r in records if r["settling_time_s"] is not None]
        ax[1].hist(st, bins=40)
        ax[1].set_xlabel("settling time (s, ``|theta| < 0.3 deg``)")
        ax[2].scatter([r["theta0_deg"] for r in records], [r["mass_factor"] for r in records], s=6,
                      c=["r" if (not r["stabilised"] or r["hard_violation_steps"]) else "g" for r in records])
        ax[2].set_xlabel("theta0 (deg)")
        ax[2].set_ylabel("plant mass / nominal")
        ax[2].set_title("runs (red: not stabilised or hard violation)")
        for a in ax[:2]:
            a.set_ylabel("runs")
        part = (f" (interrupted: {summary['runs']} of {summary['runs_requested']} runs)"
                if summary.get("interrupted") else "")
        fig.suptitle(f"Campaign: {summary['runs']} runs, stabilised {summary['stabilised_rate']:.3f}, "
                     f"hard violations {summary['hard_violations']}{part}")
        save_figure(fig, plot_path, dpi=100)
