"""Command-line interface: ``ltvmpc simulate``, ``compare``, ``campaign`` and ``solvers``.

Run ``ltvmpc --help`` or ``ltvmpc <command> --help`` for the options. Every value is checked before any
run starts (numeric options by :class:`Number`, output paths by :func:`check_outputs`, run lengths by
:func:`check_steps`): bad input is one line on stderr and exit code 2. Ctrl-C exits with code 130
(:data:`EXIT_INTERRUPTED`); outputs are written to a temporary file renamed into place
(:mod:`ltvmpc.atomic`), so an interrupted write never leaves a truncated file.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, NoReturn

from .exceptions import ConfigurationError, LTVMPCError

#: The longest run the CLI accepts, in control steps (``duration / ts``, rounded). A step's log of the UAM
#: (states, measurements, inputs, margins, times, references, status) takes about 220 bytes of memory and
#: 290 bytes of CSV (measured), so the longest run keeps about 0.22 GB in memory and writes about 0.3 GB;
#: 10^6 steps are 5.6 h of simulated time at the default Ts = 0.02 s. Longer runs (e.g. ``--ts 1e-9``) are
#: refused before anything is allocated.
MAX_STEPS = 1_000_000

#: Exit code of a command interrupted by Ctrl-C (128 + SIGINT, the shell's convention).
EXIT_INTERRUPTED = 130


@dataclass(frozen=True)
class Number:
    """argparse ``type`` of a numeric option: parses the text as ``kind`` (``int`` or ``float``), and
    refuses non-finite values and values outside ``minimum`` .. ``maximum`` (each excluded when ``above``,
    resp. ``below``, is set) with a message naming the range. ``None`` bounds are open."""

    kind: type = float
    minimum: float | None = None
    maximum: float | None = None
    above: bool = False
    below: bool = False

    def describe(self) -> str:
        """The accepted values in words, e.g. ``an integer >= 1`` or ``a number in [-30, 30]``."""
        what = "an integer" if self.kind is int else "a number"
        lo, hi = self.minimum, self.maximum
        if lo is not None and hi is not None:
            return f"{what} in {'(' if self.above else '['}{lo:g}, {hi:g}{')' if self.below else ']'}"
        if lo is not None:
            return f"{what} {'>' if self.above else '>='} {lo:g}"
        if hi is not None:
            return f"{what} {'<' if self.below else '<='} {hi:g}"
        return "an integer" if self.kind is int else "a finite number"

    def accepts(self, value: float) -> bool:
        """True when ``value`` (already parsed) is finite and within the bounds."""
        if isinstance(value, float) and not math.isfinite(value):
            return False
        lo, hi = self.minimum, self.maximum
        return not ((lo is not None and (value <= lo if self.above else value < lo))
                    or (hi is not None and (value >= hi if self.below else value > hi)))

    def __call__(self, text: str) -> int | float:
        try:
            value: int | float = int(text) if self.kind is int else float(text)
        except (TypeError, ValueError):
            raise argparse.ArgumentTypeError(f"must be {self.describe()}, got {text!r}") from None
        if not self.accepts(value):
            raise argparse.ArgumentTypeError(f"must be {self.describe()}, got {text!r}")
        return value


#: the option types used across the CLI and ``python -m solvers_bench``
COUNT = Number(int, 1)            # horizons, runs, jobs, steps, repeats: at least 1
COUNT0 = Number(int, 0)           # counts that may be zero
SEED = Number(int, 0)             # NumPy seeds are non-negative integers
POSITIVE = Number(float, 0.0, above=True)
NONNEGATIVE = Number(float, 0.0)
NO_SLIP_MARGIN = Number(float, 0.0, 1.0, below=True)  # relative tightening, the model's [0, 1)


class ArgumentParser(argparse.ArgumentParser):
    """argparse's parser, except that a bad option is reported like every other bad input of the CLI:
    one line on stderr (``<prog>: error: <message>``) and exit code 2, without the usage block."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Appends ``(default: X)`` to an option's help unless the help already names its default or there is
    none (a ``None`` default means "depends on other options", which the help text then says)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if isinstance(action.type, Number) and action.type.describe() not in text:
            text = f"{text}; {action.type.describe()}" if text else action.type.describe()
        if "default" in text or action.default is None or action.default is argparse.SUPPRESS \
                or action.nargs == 0:  # (flags: store_true, help, version)
            return text
        if "%(default)" in text or not (action.option_strings or action.nargs in (argparse.OPTIONAL,
                                                                                 argparse.ZERO_OR_MORE)):
            return text
        return f"{text} (default: %(default)s)"


def check_steps(duration: float, ts: float, what: str = "the run") -> int:
    """The number of control steps of a run of ``duration`` s at sample time ``ts`` s (as
    :func:`ltvmpc.uam.run_uam` counts them); raises :class:`ConfigurationError` (exit code 2) when it
    exceeds :data:`MAX_STEPS`, before anything is allocated."""
    ratio = float(duration) / float(ts)
    if not ratio <= MAX_STEPS + 0.5:
        raise ConfigurationError(
            f"{what} would have {ratio:.3g} control steps (duration {duration:g} s / Ts {ts:g} s); the CLI "
            f"accepts at most {MAX_STEPS:,} (MAX_STEPS): shorten --duration or raise --ts")
    return max(1, int(round(ratio)))


def _scenario_args(p: argparse.ArgumentParser, wind_modes: tuple[str, ...] = ("preview", "hold", "observer")) -> None:
    """The flags that define one closed-loop scenario of the paper's system (simulate, compare)."""
    p.add_argument("--solver", default="clarabel", help="solver backend name (see `ltvmpc solvers`)")
    p.add_argument("--case", type=int, choices=(1, 2), default=1,
                   help="1: wind only; 2: wind + plant mass 1.1x nominal + measurement noise")
    p.add_argument("--horizon", "-N", type=COUNT, default=7, help="prediction horizon N (stages)")
    p.add_argument("--ts", type=POSITIVE, default=0.02, help="sample time Ts (s)")
    p.add_argument("--theta0", type=Number(float, -30.0, 30.0), default=25.0, help="initial tilt (deg)")
    p.add_argument("--duration", type=POSITIVE, default=10.0,
                   help=f"simulated time (s); duration / Ts is at most {MAX_STEPS:,} steps")
    p.add_argument("--seed", type=SEED, default=0, help="seed of the random wind and the measurement noise")
    p.add_argument("--wind-knowledge", choices=wind_modes, default="preview",
                   help="preview: exact future wind force over the horizon; hold: current force held"
                        + ("; observer: no wind knowledge, an EKF estimates the disturbance (offset-free MPC)"
                           if "observer" in wind_modes else ""))


def _add_simulate(sub: Any) -> None:
    p = sub.add_parser(
        "simulate", help="closed-loop simulation of the paper's UAM-on-a-pipe case",
        description="Simulate the UAM balancing on a pipe under wind (case 1) or wind + 10% mass error + "
                    "sensor noise (case 2), controlled by LTV-MPC with the chosen solver. Writes a PNG plot, "
                    "a per-step CSV log and a JSON summary, and prints the summary.",
        formatter_class=HelpFormatter)
    _scenario_args(p)
    p.add_argument("--sigma", type=NONNEGATIVE, default=1.0,
                   help="terminal cost scale (the paper's 0.15 stalls the loop, see the docs' UAM case study)")
    p.add_argument("--beta", type=POSITIVE, default=1.1, help="terminal ellipse level x'Px <= beta")
    p.add_argument("--mass-factor", type=POSITIVE, default=None,
                   help="plant mass / nominal (default: 1.0 in case 1, 1.1 in case 2)")
    p.add_argument("--noise-std", type=NONNEGATIVE, default=None,
                   help="measurement noise std, rad and rad/s (default: 0 in case 1, 1e-4 in case 2)")
    p.add_argument("--polygon-facets", type=Number(int, 3), default=16,
                   help="facets of the inscribed polygon replacing the ellipse for QP-only solvers")
    p.add_argument("--iterations", type=COUNT, default=1,
                   help="relinearisations per step (1 = real-time iteration)")
    p.add_argument("--no-slip-margin", type=NO_SLIP_MARGIN, default=0.01,
                   help="relative tightening of the hard no-slip rows (0.11 covers a +-10%% mass error)")
    p.add_argument("--formulation", choices=("sparse", "condensed"), default="sparse",
                   help="sparse: states kept (banded QP); condensed: states eliminated (dense QP, for daqp, quadprog)")
    p.add_argument("--evaluation", choices=("auto", "compiled", "jit", "numpy"), default="auto",
                   help="per-step linearisation and QP values: one CasADi function (jit: also compiled to C "
                        "with the system compiler, cached), or NumPy")
    p.add_argument("--time-limit", type=POSITIVE, default=None,
                   help="per-step solver time limit (s); a slower solve counts as failed and falls back")
    p.add_argument("--normal-force", choices=("paper", "physical"), default="paper",
                   help="the controller's normal-force model: the paper's eq. 22, or with the physical wind sign "
                        "and the centripetal term")
    p.add_argument("--plant-normal-force", choices=("paper", "physical"), default=None,
                   help="the simulated plant's normal-force model (default: the controller's)")
    p.add_argument("--plot", type=Path, help="figure path, PNG (or .pdf, .svg, ...: any format matplotlib "
                                             "writes; default: <out>/case<C>_<solver>.png)")
    p.add_argument("--csv", type=Path, help="per-step CSV log path (default: <out>/case<C>_<solver>.csv)")
    p.add_argument("--json", type=Path, help="JSON summary path (default: <out>/case<C>_<solver>.json)")
    p.add_argument("--out", type=Path, default=Path("ltvmpc-out"),
                   help="folder for the outputs not given a path explicitly")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.set_defaults(func=_cmd_simulate)


def check_outputs(*paths: str | Path | None, figures: tuple[str | Path | None, ...] = ()) -> None:
    """Make sure every output path can be written before any long work starts: it is not a folder, its
    folder exists or is created, and a file can be created in it; no two outputs share a path. ``figures``
    are further output paths that matplotlib writes: their extension (``.png``, ``.pdf``, ``.svg``, ...)
    must name a format matplotlib supports. Raises :class:`ConfigurationError` (exit code 2) naming the
    path otherwise."""
    import tempfile
    for f in figures:
        if f is not None:
            check_figure_path(f)
    given = [Path(p) for p in (*paths, *figures) if p is not None]
    seen: set[Path] = set()
    for p in given:
        key = p.resolve()
        if key in seen:
            raise ConfigurationError(f"two outputs share the path {p}; give each its own file")
        seen.add(key)
        if p.is_dir():
            raise ConfigurationError(f"output path {p} is a folder; give a file path")
        try:
            p.parent.mkdir(parents=True, exist_ok=True)
            with tempfile.NamedTemporaryFile(dir=p.parent, prefix=".ltvmpc-write-check-"):
                pass
        except OSError as exc:
            raise ConfigurationError(f"cannot write {p}: {exc.strerror or exc} (its folder {p.parent} must exist "
                                     f"or be creatable, and be writable)") from None


def check_figure_path(path: str | Path) -> None:
    """Raise :class:`ConfigurationError` unless matplotlib can write a figure to ``path``: its extension
    names a supported format (no extension: matplotlib's default, PNG)."""
    from .atomic import figure_format, supported_figure_formats
    fmt, formats = figure_format(path), supported_figure_formats()
    if fmt not in formats:
        raise ConfigurationError(f"cannot write a figure to {path}: matplotlib does not write '.{fmt}' files; "
                                 f"use one of {', '.join('.' + k for k in sorted(formats))} (e.g. .png)")


def _cmd_simulate(args: argparse.Namespace) -> int:
    from .uam import UAMParams, run_uam, uam_controller, uam_scenario  # (the UAM case, loaded by its commands only)
    stem = f"case{args.case}_{args.solver.replace(':', '-')}"
    paths = {"plot": args.plot or args.out / f"{stem}.png", "csv": args.csv or args.out / f"{stem}.csv",
             "json": args.json or args.out / f"{stem}.json"}
    check_steps(args.duration, args.ts)
    check_outputs(paths["csv"], paths["json"], figures=(paths["plot"],))
    plant_nf = args.plant_normal_force or args.normal_force
    scenario = uam_scenario(case=args.case, theta0_deg=args.theta0, duration=args.duration, seed=args.seed,
                            wind_knowledge=args.wind_knowledge, ts=args.ts, mass_factor=args.mass_factor,
                            noise_std=args.noise_std, params=UAMParams(normal_force=plant_nf))
    ctrl = uam_controller(case=args.case, solver=args.solver, horizon=args.horizon, ts=args.ts,
                          sigma=args.sigma, beta=args.beta, polygon_facets=args.polygon_facets,
                          iterations=args.iterations, no_slip_margin=args.no_slip_margin,
                          time_limit=args.time_limit, formulation=args.formulation, evaluation=args.evaluation,
                          params=UAMParams(normal_force=args.normal_force))
    res = run_uam(ctrl, scenario, progress=not args.no_progress,
                  metadata={"solver": args.solver, "backend": ctrl.solver_name})
    res.plot(paths["plot"])
    res.save_csv(paths["csv"])
    res.save_json(paths["json"])
    s = res.summary()
    settle = "never" if s["settling_time_s"] is None else f"{s['settling_time_s']:.2f} s"
    print(f"ltvmpc simulate: case {s['case']}, solver {s['solver']}, N = {s['horizon']}, Ts = {s['ts']} s, "
          f"theta0 = {s['theta0_deg']} deg, {s['duration']} s")
    print(f"  final tilt (max |theta|, last 1 s): {s['final_tilt_deg']:.4g} deg")
    print(f"  settling time (|theta| < 0.3 deg):  {settle}")
    if s["left_state_set"]:
        e = s["left_state_set"]
        print(f"  NOT STABILISED: the tilt left the state set |theta| <= 30 deg at t = {e['t_s']:.2f} s "
              f"({e['tilt_deg']:.2f} deg)")
    elif not s["stabilised"]:
        print(f"  NOT STABILISED: final tilt {s['final_tilt_deg']:.3g} deg is outside the 0.3 deg band")
    print(f"  max margin violation (<= 0 ok):     {s['max_margin_violation']:.4g}")
    print(f"  solver failures (fallback steps):   {s['solver_failures']} of {s['steps']}")
    print(f"  step time median / p99 / max:       {s['step_time_ms']['median']:.3f} / "
          f"{s['step_time_ms']['p99']:.3f} / {s['step_time_ms']['max']:.3f} ms (Ts = {1e3 * s['ts']:g} ms)")
    print(f"  wrote {paths['plot']}, {paths['csv']}, {paths['json']}")
    return 0


def _add_compare(sub: Any) -> None:
    p = sub.add_parser(
        "compare", help="LTV-MPC against the full NMPC reference (IPOPT) on the identical scenario",
        description="Run LTV-MPC and the NMPC reference closed loop on the same scenario (same wind, noise "
                    "and mass draws), and solve the NMPC in shadow on every state the LTV loop visits. "
                    "Writes a JSON summary (accuracy, cost ratio, step times, speed ratio measured in this "
                    "run) and a PNG overlaying both trajectories.",
        formatter_class=HelpFormatter)
    _scenario_args(p, wind_modes=("preview", "hold"))
    p.add_argument("--iterations", type=COUNT, default=1, help="LTV relinearisations per step (1 = RTI)")
    p.add_argument("--polygon-facets", type=Number(int, 3), default=16,
                   help="ellipse polygon facets for QP-only solvers")
    p.add_argument("--formulation", choices=("sparse", "condensed"), default="sparse",
                   help="LTV QP formulation: sparse (states kept) or condensed (states eliminated, dense QP)")
    p.add_argument("--timing-repeats", type=COUNT, default=3,
                   help="times both controllers replay the LTV loop side by side for the step times (pooled)")
    p.add_argument("--timing-block", type=COUNT, default=25,
                   help="consecutive steps each controller runs in turn during that replay")
    p.add_argument("--json", type=Path, help="JSON summary path (default: <out>/compare_case<C>_<solver>.json)")
    p.add_argument("--plot", type=Path,
                   help="figure path (PNG, or another matplotlib format): both runs overlaid and their "
                        "difference (default: <out>/compare_case<C>_<solver>.png)")
    p.add_argument("--out", type=Path, default=Path("ltvmpc-out"),
                   help="folder for the outputs not given a path explicitly")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bars")
    p.set_defaults(func=_cmd_compare)


def _cmd_compare(args: argparse.Namespace) -> int:
    from .uam.compare import compare, save_comparison  # (the UAM case, loaded by its commands only)
    stem = f"compare_case{args.case}_{args.solver.replace(':', '-')}"
    args.json = args.json or args.out / f"{stem}.json"
    args.plot = args.plot or args.out / f"{stem}.png"
    check_steps(args.duration, args.ts)
    check_outputs(args.json, figures=(args.plot,))
    s, ltv, nmpc = compare(case=args.case, solver=args.solver, horizon=args.horizon, ts=args.ts,
                           theta0_deg=args.theta0, duration=args.duration, seed=args.seed,
                           wind_knowledge=args.wind_knowledge, iterations=args.iterations,
                           polygon_facets=args.polygon_facets, progress=not args.no_progress,
                           formulation=args.formulation, timing_block=args.timing_block,
                           timing_repeats=args.timing_repeats)
    save_comparison(s, ltv, nmpc, args.json, args.plot)
    print(f"ltvmpc compare: case {s['case']}, LTV solver {s['solver']} ({s['formulation']}, "
          f"{s['iterations']} iteration(s)) vs NMPC (IPOPT)")
    print(f"  max |theta_LTV - theta_NMPC|: {s['max_abs_dtheta_deg']:.3g} deg (rms {s['rms_dtheta_deg']:.3g})")
    print(f"  closed-loop cost ratio LTV/NMPC: {s['cost_ratio']:.8f}")
    print(f"  first-input rel. error (shadow): median {s['first_input_rel_error']['median']:.3g}, "
          f"max {s['first_input_rel_error']['max']:.3g}")
    print(f"  step time median: LTV {s['ltv_step_time_ms']['median']:.3f} ms, NMPC "
          f"{s['nmpc_step_time_ms']['median']:.3f} ms, speed ratio {s['speed_ratio']:.2f}")
    print(f"  margins (<= 0 ok): LTV {s['ltv']['max_margin_violation']:.3g}, NMPC {s['nmpc']['max_margin_violation']:.3g}; "
          f"failures LTV {s['ltv']['solver_failures']}, NMPC {s['nmpc']['solver_failures']}")
    print(f"  wrote {args.json}, {args.plot}")
    return 0


def _add_campaign(sub: Any) -> None:
    p = sub.add_parser(
        "campaign", help="Monte Carlo campaign: random theta0, plant mass, wind and noise",
        description="Many case-2 runs with theta0 ~ U[-30, 30] deg, plant mass ~ U[0.9, 1.1] x nominal and "
                    "seeded wind and noise. Reports the stabilised rate, hard violations on the true plant, "
                    "fallbacks, settling times, and a replay command for every failed run.",
        formatter_class=HelpFormatter)
    p.add_argument("--runs", type=COUNT, default=100, help="number of runs")
    p.add_argument("--seed", type=SEED, default=0, help="base seed (run i uses seed + i)")
    p.add_argument("--solver", default="piqp", help="solver backend name")
    p.add_argument("--wind-knowledge", choices=("preview", "hold", "observer"), default="observer")
    p.add_argument("--duration", type=POSITIVE, default=10.0,
                   help=f"simulated time per run (s); at most {MAX_STEPS:,} steps of the UAM's Ts")
    p.add_argument("--no-slip-margin", type=NO_SLIP_MARGIN, default=0.11,
                   help="no-slip tightening; 0.11 covers the campaign's +-10%% mass range")
    p.add_argument("--jobs", type=COUNT, default=1, help="local worker processes")
    p.add_argument("--dask-scheduler", default=None, help="address of an existing Dask distributed scheduler")
    p.add_argument("--json", type=Path, help="JSON output (default: <out>/campaign.json)")
    p.add_argument("--plot", type=Path,
                   help="histogram figure, PNG or another matplotlib format (default: <out>/campaign.png)")
    p.add_argument("--out", type=Path, default=Path("ltvmpc-out"),
                   help="folder for the outputs not given a path explicitly")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_cmd_campaign)


def _cmd_campaign(args: argparse.Namespace) -> int:
    from .uam import UAMScenario  # (the UAM case, loaded by its commands only)
    from .uam.campaign import campaign, save_campaign
    args.json = args.json or args.out / "campaign.json"
    args.plot = args.plot or args.out / "campaign.png"
    check_steps(args.duration, UAMScenario.ts, "each run")
    check_outputs(args.json, figures=(args.plot,))
    try:
        s, recs = campaign(args.runs, seed=args.seed, solver=args.solver, wind_knowledge=args.wind_knowledge,
                           duration=args.duration, no_slip_margin=args.no_slip_margin, jobs=args.jobs,
                           dask_scheduler=args.dask_scheduler, progress=not args.no_progress)
    except KeyboardInterrupt:
        print(f"ltvmpc campaign: interrupted before any of the {args.runs} runs finished; nothing written",
              file=sys.stderr)
        return EXIT_INTERRUPTED
    save_campaign(s, recs, args.json, args.plot)
    st = s["settling_time_s"]
    print(f"ltvmpc campaign: {s['runs']} runs, stabilised rate {s['stabilised_rate']:.4f}, "
          f"hard violations {s['hard_violations']} (in {s['runs_with_hard_violations']} runs), "
          f"fallbacks {s['fallbacks']}")
    fmt = lambda v: "never" if v is None else f"{v:.2f}"
    print(f"  settling time median / p95 / max: {fmt(st['median'])} / {fmt(st['p95'])} / {fmt(st['max'])} s; "
          f"worst final tilt {s['worst_final_tilt_deg']:.4g} deg")
    for r in s["failed_runs"][:10]:
        print(f"  failed: {r['replay']}")
    print(f"  wrote {args.json}, {args.plot}")
    if s["interrupted"]:
        print(f"ltvmpc campaign: interrupted after {s['runs']} of {s['runs_requested']} runs; the finished runs "
              f"are in {args.json}", file=sys.stderr)
        return EXIT_INTERRUPTED
    return 0


def _add_solvers(sub: Any) -> None:
    p = sub.add_parser("solvers", help="list installed solver backends",
                       description="List the solver names accepted by --solver on this machine, which API "
                                   "path each uses, and whether it takes cones natively, warm-starts and "
                                   "keeps its factorisation between steps.")
    p.add_argument("--json", action="store_true", help="print the table as JSON")
    p.set_defaults(func=_cmd_solvers)


def _cmd_solvers(args: argparse.Namespace) -> int:
    from .solvers import backend_infos
    infos = backend_infos()
    if args.json:
        print(json.dumps([i.__dict__ for i in infos], indent=2))
        return 0
    yn = {True: "yes", False: "no"}
    w = max(len(i.name) for i in infos)
    print(f"{'name':<{w}}  {'path':<9}  cones  warm  persistent  description")
    for i in infos:
        print(f"{i.name:<{w}}  {i.path:<9}  {yn[i.native_cones]:<5}  {yn[i.warm_start]:<4}  "
              f"{yn[i.persistent]:<10}  {i.description}")
    return 0


#: The subcommands, in the order ``ltvmpc --help`` lists them: each function adds its parser to the
#: subparsers object, with the options (numeric ones typed by :class:`Number`) and ``func`` set to the
#: command, which returns the exit code. A new command is one more entry.
def _add_export(sub: Any) -> None:
    from .export.cli import add_export  # (ltvmpc export: the C99 export, imported when the parser is built)
    add_export(sub)


COMMANDS: list[Callable[[Any], None]] = [_add_simulate, _add_compare, _add_campaign, _add_solvers, _add_export]


def build_parser() -> argparse.ArgumentParser:
    """The ``ltvmpc`` argument parser."""
    from . import __version__
    parser = ArgumentParser(
        prog="ltvmpc", description="Fast LTV-MPC of constrained nonlinear systems with swappable QP solvers. "
                                   "Flagship case: a wheeled aerial manipulator balancing on a pipe in wind.")
    parser.add_argument("--version", action="version", version=f"ltvmpc {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for add in COMMANDS:
        add(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``ltvmpc`` console script; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args))
    except LTVMPCError as exc:
        print(f"ltvmpc {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # (outputs are written atomically: any previous file is left as it was)
        print(f"ltvmpc {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
