"""``python -m solvers_bench`` command line."""

from __future__ import annotations

import argparse
import sys

from ltvmpc.cli import HelpFormatter


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "speed":
        p = argparse.ArgumentParser(prog="python -m solvers_bench speed",
                                    description="Step and solve time of every backend on the same recorded "
                                                "states, the NMPC reference, and scaling in the horizon.",
                                    formatter_class=HelpFormatter)
        p.add_argument("--json", default="bench-out/speed.json", help="output JSON path")
        p.add_argument("--backends", nargs="*", help="backend names (default: every installed one)")
        p.add_argument("--steps", type=int, default=500, help="recorded states replayed per backend")
        p.add_argument("--block", type=int, default=25,
                       help="controllers alternate every BLOCK recorded states (1: at every state)")
        p.add_argument("--no-rss", action="store_true", help="skip the N = 400 peak-memory run")
        p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
        from .speed import main as speed_main
        return speed_main(p.parse_args(argv[1:]))
    from .suite import main as suite_main
    return suite_main(argv[1:] if argv and argv[0] == "run" else argv)


if __name__ == "__main__":
    sys.exit(main())
