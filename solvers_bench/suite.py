"""The closed-loop benchmark suite: scenarios x solvers x tolerance profiles, with the NMPC reference.

One *row* per (scenario, solver, settings). Each scenario is one task: the NMPC reference runs first (its
trajectory is the accuracy yardstick), then every pending solver/profile row of that scenario. Rows are
appended to ``results.csv`` as tasks finish, so an interrupted run resumes without redoing finished rows.

Metrics of a row (defined again in ``report.md``): ``success_rate`` - steps whose QP answer was applied
(backend success and feasibility check passed, no fallback) / steps; step and solve time (median, p99,
max); ``deadline_misses`` - steps whose controller step took longer than Ts; ``primal_residual``,
``dual_residual``, ``duality_gap`` - qpsolvers' definitions, worst step; ``max_abs_dtheta_deg`` and
``cost_ratio`` - closed-loop tilt difference and cost ratio against the NMPC reference on the same scenario;
``max_margin_violation`` - worst of the four margins on the true plant (<= 0: never violated).
"""

from __future__ import annotations

import csv
import time
from pathlib import Path

import numpy as np

from ltvmpc.cli import HelpFormatter
from ltvmpc import available_backends
from ltvmpc.parallel import run_tasks
from ltvmpc.uam import CASE_WEIGHTS, run_uam, uam_controller, uam_nmpc, uam_scenario
from ltvmpc.solvers import Backend

from . import scenarios as sc_mod
from .profiles import PROFILES, settings

REQUIRED = ("osqp", "clarabel", "piqp", "proxsuite")
COLUMNS = ["scenario", "case", "horizon", "ts", "theta0_deg", "seed", "duration", "solver", "settings", "steps",
           "success_rate", "inaccurate_steps", "fallbacks", "step_time_median_ms", "step_time_p99_ms",
           "step_time_max_ms", "solve_time_median_ms", "solve_time_p99_ms", "solve_time_max_ms", "deadline_misses",
           "primal_residual", "dual_residual", "duality_gap", "max_abs_dtheta_deg", "cost_ratio",
           "max_margin_violation", "final_tilt_deg", "nmpc_step_time_median_ms", "speed_vs_nmpc", "parallel_load",
           "error"]


class RowBudgetExceeded(RuntimeError):
    """A row's solver spent more than its time budget; the row is recorded with this as its error."""


class Recording(Backend):
    """Transparent proxy around a real backend: keeps each step's residual callable, status, and (optionally)
    the QPs for export. Adds one function call to the timed path, nothing else.

    ``budget_s``: total solver wall time allowed for the row; once spent, the next call raises
    :class:`RowBudgetExceeded` (a solver without its own time limit, such as ProxSuite, can otherwise take
    minutes per row on the long horizons under loose tolerances)."""

    def __init__(self, inner: Backend, keep_qps: int = 0, budget_s: float | None = None):
        self.inner = inner
        self.name, self.path, self.native_cones = inner.name, inner.path, inner.native_cones
        self.warm_start, self.formulations = inner.warm_start, inner.formulations
        self.polygon_facets = inner.polygon_facets
        inner.compute_residuals = True
        self.records, self.qps, self.keep_qps = [], [], keep_qps
        self.budget_s, self.spent = budget_s, 0.0

    def solve(self, qp, initvals=None):
        if self.budget_s is not None and self.spent > self.budget_s:
            raise RowBudgetExceeded(f"row budget of {self.budget_s:g} s of solver time spent after "
                                    f"{len(self.records)} steps ({self.spent:.1f} s)")
        sol = self.inner.solve(qp, initvals)
        self.spent += sol.solve_time
        self.records.append((sol.status, sol.info.get("residuals")))
        if len(self.qps) < self.keep_qps:
            self.qps.append(qp)
        return sol

    def reset(self):
        self.inner.reset()


def _ms(a):
    a = 1e3 * np.asarray(a, float)
    return float(np.median(a)), float(np.percentile(a, 99)), float(a.max())


def _row(sc, solver, profile, res, rec, nmpc_res, parallel):
    s = res.summary()
    n = res.t.size
    fallbacks = sum(bool(f) for f in res.fallback)
    inacc = sum(1 for st in res.status if st == "optimal_inaccurate")
    resid = np.array([r() for st, r in rec.records if r is not None]) if rec is not None else np.zeros((0, 3))
    resid = resid[np.isfinite(resid).all(axis=1)] if resid.size else resid
    Q, R = CASE_WEIGHTS[sc.case]["Q"], CASE_WEIGHTS[sc.case]["R"]
    st, so = _ms(res.times["total"]), _ms(res.times["solve"])
    nmpc_med = float(np.median(1e3 * nmpc_res.times["total"]))
    return {**sc.as_dict(), "scenario": sc.name, "solver": solver, "settings": profile, "steps": n,
            "success_rate": (n - fallbacks) / n, "inaccurate_steps": inacc, "fallbacks": fallbacks,
            "step_time_median_ms": st[0], "step_time_p99_ms": st[1], "step_time_max_ms": st[2],
            "solve_time_median_ms": so[0], "solve_time_p99_ms": so[1], "solve_time_max_ms": so[2],
            "deadline_misses": int(np.sum(res.times["total"] > sc.ts)),
            "primal_residual": float(resid[:, 0].max()) if len(resid) else float("nan"),
            "dual_residual": float(resid[:, 1].max()) if len(resid) else float("nan"),
            "duality_gap": float(resid[:, 2].max()) if len(resid) else float("nan"),
            "max_abs_dtheta_deg": float(np.rad2deg(np.abs(res.x[:, 0] - nmpc_res.x[:, 0])).max()),
            "cost_ratio": res.cost(Q, R) / nmpc_res.cost(Q, R),
            "max_margin_violation": s["max_margin_violation"], "final_tilt_deg": s["final_tilt_deg"],
            "nmpc_step_time_median_ms": nmpc_med, "speed_vs_nmpc": nmpc_med / st[0], "parallel_load": parallel,
            "error": ""}


def run_scenario(sc, pending, parallel=False, export_dir=None, export_steps=0,
                 row_budget_s: float | None = None) -> list[dict]:
    """Run the NMPC reference and the pending ``(solver, profile)`` rows of one scenario (each row's solver
    limited to ``row_budget_s`` seconds in total, see :class:`Recording`)."""
    scenario = uam_scenario(sc.case, theta0_deg=sc.theta0_deg, duration=sc.duration, seed=sc.seed, ts=sc.ts)
    nmpc_res = run_uam(uam_nmpc(sc.case, horizon=sc.horizon, ts=sc.ts), scenario)
    rows = []
    for solver, profile in pending:
        if solver == "nmpc":
            rows.append(_row(sc, "nmpc", profile, nmpc_res, None, nmpc_res, parallel))
            continue
        try:
            ctrl = uam_controller(sc.case, solver=solver, horizon=sc.horizon, ts=sc.ts,
                                  solver_options=settings(solver, profile))
            keep = export_steps if export_dir else 0
            rec = Recording(ctrl.backend, keep_qps=keep, budget_s=row_budget_s)
            ctrl.backend = rec
            res = run_uam(ctrl, scenario)
            rows.append(_row(sc, solver, profile, res, rec, nmpc_res, parallel))
            if keep:
                from .export import save_qps
                save_qps(rec.qps, Path(export_dir), f"{sc.name}_{solver.replace(':', '-')}_{profile}")
        except Exception as exc:  # one broken solver must not stop the suite; the row says why
            rows.append({**sc.as_dict(), "scenario": sc.name, "solver": solver, "settings": profile,
                         "success_rate": 0.0, "parallel_load": parallel, "error": f"{type(exc).__name__}: {exc}"})
    return rows


def read_done(path: Path) -> set:
    if not path.exists():
        return set()
    with path.open() as fh:
        return {(r["scenario"], r["solver"], r["settings"]) for r in csv.DictReader(fh)}


def append_rows(path: Path, rows: list[dict]) -> None:
    new = not path.exists()
    with path.open("a", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS, extrasaction="ignore")
        if new:
            w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k, "") for k in COLUMNS})


def plan_tasks(scenarios, solvers, profiles, done):
    tasks = []
    for sc in scenarios:
        pending = [("nmpc", "default")] + [(s, p) for s in solvers for p in profiles]
        pending = [(s, p) for s, p in pending if (sc.name, s, p) not in done]
        if pending:
            tasks.append((sc, pending))
    return tasks


def run_suite(out: Path, scenarios, solvers, profiles, jobs: int = 1, dask_scheduler: str | None = None,
              export_dir=None, export_steps: int = 3, progress: bool = True,
              row_budget_s: float | None = 120.0) -> Path:
    """Run every pending row, appending to ``out/results.csv``; then write the report and plots."""
    from tqdm import tqdm
    out.mkdir(parents=True, exist_ok=True)
    path = out / "results.csv"
    tasks = plan_tasks(scenarios, solvers, profiles, read_done(path))
    parallel = jobs > 1 or dask_scheduler is not None
    bar = tqdm(total=sum(len(p) for _, p in tasks), desc="solvers_bench", unit="row", disable=not progress)
    args = [(sc, pending, parallel, export_dir, export_steps, row_budget_s) for sc, pending in tasks]
    for rows in run_tasks(run_scenario, args, jobs=jobs, dask_scheduler=dask_scheduler):
        append_rows(path, rows)
        bar.update(len(rows))
    bar.close()
    from .report import write_report
    write_report(out)
    return path


def default_solvers() -> list[str]:
    """The four required native backends plus every other solver qpsolvers finds (its generic path)."""
    names = available_backends()
    return [s for s in REQUIRED if s in names] + [s for s in names if s.startswith("qpsolvers:")]


def main(argv=None) -> int:
    from ltvmpc.cli import COUNT, NONNEGATIVE, ArgumentParser
    p = ArgumentParser(
        prog="python -m solvers_bench",
        description="Closed-loop benchmark of ltvmpc's solver backends on the paper's UAM scenarios, against "
                    "the NMPC reference. `python -m solvers_bench speed --help` for the speed benchmark.",
        formatter_class=HelpFormatter)
    p.add_argument("--out", type=Path, default=Path("bench-out"), help="output folder")
    p.add_argument("--quick", action="store_true",
                   help="cases 1 and 2 at the paper's defaults, the four required solvers, default settings, NMPC")
    p.add_argument("--scenarios", choices=("full", "quick", "paper", "long", "seeds"), default="full")
    p.add_argument("--solvers", nargs="*", help="backend names (default: required natives + every qpsolvers one)")
    p.add_argument("--profiles", nargs="*", choices=PROFILES, default=list(PROFILES), help="tolerance profiles")
    p.add_argument("--jobs", type=COUNT, default=1, help="local worker processes (timings then marked parallel_load)")
    p.add_argument("--dask-scheduler", default=None, help="address of an existing Dask distributed scheduler")
    p.add_argument("--export-qps", type=Path, default=None,
                   help="folder to save solved QPs as a qpbenchmark-loadable test set")
    p.add_argument("--export-steps", type=COUNT, default=3, help="QPs saved per row with --export-qps")
    p.add_argument("--row-budget", type=NONNEGATIVE, default=120.0,
                   help="solver seconds allowed per row; a row over it is recorded with an error (0: no budget)")
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args(argv)
    if a.quick:
        scen, solvers, profiles = sc_mod.quick(), list(REQUIRED), ["default"]
    else:
        scen = {"full": sc_mod.full, "quick": sc_mod.quick, "paper": sc_mod.paper, "long": sc_mod.long_horizons,
                "seeds": sc_mod.seeds}[a.scenarios]()
        solvers, profiles = (a.solvers or default_solvers()), a.profiles
    unknown = [s for s in solvers if s not in available_backends()]
    if unknown:
        p.error(f"unknown solver(s) {', '.join(unknown)}; installed: {', '.join(available_backends())}")
    from ltvmpc.cli import check_outputs
    check_outputs(a.out / "results.csv", a.out / "report.md")  # (before any run: exit code 2 otherwise)
    t0 = time.perf_counter()
    path = run_suite(a.out, scen, solvers, profiles, jobs=a.jobs, dask_scheduler=a.dask_scheduler,
                     export_dir=a.export_qps, export_steps=a.export_steps, progress=not a.no_progress,
                     row_budget_s=a.row_budget if a.row_budget > 0 else None)
    if a.export_qps:
        from .export import write_test_set
        write_test_set(a.export_qps)
    print(f"wrote {path}, {a.out / 'report.md'} and plots in {time.perf_counter() - t0:.0f} s")
    return 0
