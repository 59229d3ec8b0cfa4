"""``python -m solvers_bench`` command line."""

from __future__ import annotations

import argparse
import sys

from ltvmpc.cli import COUNT, COUNT0, ArgumentParser, HelpFormatter


def main(argv: list[str] | None = None) -> int:
    """Run a benchmark command; bad input (a solver that is not installed, an output path that cannot be
    written, a count below its minimum) is one line on stderr and exit code 2, before any run starts.
    Ctrl-C is one line and exit code 130; the outputs are written atomically (:mod:`ltvmpc.atomic`)."""
    from ltvmpc.exceptions import LTVMPCError
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        return _dispatch(argv)
    except LTVMPCError as exc:
        print(f"python -m solvers_bench: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        from ltvmpc.cli import EXIT_INTERRUPTED
        print("python -m solvers_bench: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def _parser(command: str, description: str) -> argparse.ArgumentParser:
    """The argument parser of ``python -m solvers_bench <command>``."""
    return ArgumentParser(prog=f"python -m solvers_bench {command}", description=description,
                          formatter_class=HelpFormatter)


def random_parser() -> argparse.ArgumentParser:
    """The parser of ``python -m solvers_bench random``."""
    p = _parser("random", "Seeded random MPC problems: every backend's first step against "
                         "an exact reference on the same QP, and closed loops.")
    p.add_argument("--json", default="bench-out/random.json", help="output JSON path")
    p.add_argument("--problems", type=COUNT, default=300, help="random problems (seeds 0..problems-1)")
    p.add_argument("--loops", type=COUNT0, default=30, help="closed loops per backend (the first seeds)")
    p.add_argument("--steps", type=COUNT, default=50, help="steps per closed loop")
    p.add_argument("--fast", action="store_true", help="small problems only (nx <= 4, nu <= 2, N <= 15)")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return p


def peers_parser() -> argparse.ArgumentParser:
    """The parser of ``python -m solvers_bench peers``."""
    from . import peers
    p = _parser("peers", "ltvmpc against qpmpc, TinyMPC and do-mpc on the LTI cart-pole and the UAM "
                         "linearised at the origin, at N = 7, 25, 100: step time and first-input error "
                         "on the same states (see solvers_bench/peers.py for the conversions).")
    p.add_argument("--json", default="bench-out/peers.json", help="output JSON path")
    p.add_argument("--plot", default=None, help="step time against accuracy (PNG; default: the JSON's path "
                                                "with .png)")
    p.add_argument("--states", type=COUNT, default=200, help="replayed states per horizon")
    p.add_argument("--horizons", type=COUNT, nargs="*", default=[7, 25, 100], help="horizons N")
    p.add_argument("--backends", nargs="*", default=None,
                   help="ltvmpc backends, NAME or NAME-condensed for the condensed formulation (default: "
                        + " ".join(peers.LTVMPC_BACKENDS) + ")")
    p.add_argument("--problems", nargs="*", default=["cart-pole", "uam"], choices=["cart-pole", "uam"],
                   help="benchmark problems")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return p


def speed_parser() -> argparse.ArgumentParser:
    """The parser of ``python -m solvers_bench speed``."""
    p = _parser("speed", "Step and solve time of every backend on the same recorded "
                         "states, the NMPC reference, and scaling in the horizon.")
    p.add_argument("--json", default="bench-out/speed.json", help="output JSON path")
    p.add_argument("--backends", nargs="*", help="backend names (default: every installed one)")
    p.add_argument("--steps", type=COUNT, default=500, help="recorded states replayed per backend")
    p.add_argument("--block", type=COUNT, default=25,
                   help="controllers alternate every BLOCK recorded states (1: at every state)")
    p.add_argument("--no-rss", action="store_true", help="skip the N = 400 peak-memory run")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return p


#: subcommand -> the function building its parser (the suite itself, ``python -m solvers_bench [run]``,
#: parses its own options in :func:`solvers_bench.suite.main`)
PARSERS = {"random": random_parser, "peers": peers_parser, "speed": speed_parser}


def _dispatch(argv: list[str]) -> int:
    from pathlib import Path

    from ltvmpc.cli import check_outputs
    if argv and argv[0] == "random":
        a = random_parser().parse_args(argv[1:])
        check_outputs(a.json)

        from .random_problems import run
        from .system import write_result
        res = run(a.problems, a.loops, a.steps, fast=a.fast, progress=not a.no_progress)
        write_result(res, a.json)
        for name, c in res["backends"].items():
            print(f"  {name:<10} escaped {c['escaped']}  first-step failures on feasible QPs "
                  f"{c['first_step_failures_feasible']}  loop fallbacks on feasible QPs {c['loop_fallbacks_feasible']}"
                  f"  inputs outside the box {c['outside_box']}")
        print(f"wrote {a.json}")
        return 0
    if argv and argv[0] == "embedded":  # (issue 34: the exported C on a Cortex-M4F, see solvers_bench/embedded.py)
        from .embedded import main as embedded_main
        return embedded_main(argv[1:])
    if argv and argv[0] == "peers":
        from . import peers
        a = peers_parser().parse_args(argv[1:])
        plot = a.plot or str(Path(a.json).with_suffix(".png"))
        check_outputs(a.json, figures=(plot,))

        from .system import write_result
        if "cart-pole" in a.problems and not peers.installed("tinympc"):
            from ltvmpc.exceptions import ConfigurationError
            raise ConfigurationError("the cart-pole peer problem needs TinyMPC for the shared terminal weight: pip "
                                     "install --no-deps tinympc (and pip install \"ltvmpc[peers]\" for qpmpc and "
                                     "do-mpc), or run --problems uam")
        res = peers.run(tuple(a.horizons), a.states, tuple(a.backends or peers.LTVMPC_BACKENDS),
                        progress=not a.no_progress, problems=tuple(a.problems))
        write_result(res, a.json)
        peers.plot_peers(res, plot)
        print(peers.peers_markdown(res))
        print(f"wrote {a.json} and {plot}")
        return 0
    if argv and argv[0] == "speed":
        a = speed_parser().parse_args(argv[1:])
        check_outputs(a.json, Path(a.json).with_suffix(".md"))
        from .speed import main as speed_main
        return speed_main(a)
    from .suite import main as suite_main
    return suite_main(argv[1:] if argv and argv[0] == "run" else argv)


if __name__ == "__main__":
    sys.exit(main())
