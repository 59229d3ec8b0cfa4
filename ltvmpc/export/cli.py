"""``ltvmpc export``: write a controller as a C folder (:func:`ltvmpc.export.export_c`) from the command line.

``ltvmpc export --case {1,2} | --factory MODULE:FUNCTION --out DIR [--precision double|float] [--name NAME]``:
``--case`` exports the UAM preset of that case (``ltvmpc.uam.uam_controller`` with
``solver="riccati"``, ``evaluation="jit"``), ``--factory`` the :class:`~ltvmpc.LTVMPC` that
``MODULE.FUNCTION()`` returns (``MODULE`` importable, or a ``.py`` file path).
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys
from pathlib import Path
from typing import Any

from ..exceptions import ConfigurationError


def add_export(sub: Any) -> None:
    """Add the ``export`` subcommand to the ``ltvmpc`` parser's subparsers ``sub``."""
    p = sub.add_parser("export", help="write a riccati controller as a self-contained C99 folder",
                       description="Export an LTV-MPC controller (solver 'riccati') as C: NAME.h, the step, the "
                                   "interior point, a Makefile whose `make test` replays the Python controller's "
                                   "inputs (docs: Deploying as C).")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--case", type=int, choices=(1, 2), help="the UAM preset of this case")
    src.add_argument("--factory", metavar="MODULE:FUNCTION",
                     help="a function returning the LTVMPC to export (MODULE importable or a .py path)")
    p.add_argument("--out", required=True, metavar="DIR", help="folder to write (created if missing)")
    p.add_argument("--precision", choices=("double", "float"), default="double", help="the API's scalar type")
    p.add_argument("--name", default="ltvmpc_ctrl", help="prefix of the C symbols and files")
    p.set_defaults(func=run_export)


def load_factory(spec: str) -> Any:
    """The controller that ``MODULE:FUNCTION`` returns; :class:`ConfigurationError` naming what is wrong."""
    from ..controller import LTVMPC
    mod_name, sep, fn_name = spec.partition(":")
    if not sep or not mod_name or not fn_name:
        raise ConfigurationError(f"--factory must be MODULE:FUNCTION, got {spec!r}")
    try:
        if mod_name.endswith(".py"):
            path = Path(mod_name)
            loader = importlib.util.spec_from_file_location(path.stem, path)
            if loader is None or loader.loader is None or not path.is_file():
                raise ConfigurationError(f"--factory: no Python file {mod_name!r}")
            module = importlib.util.module_from_spec(loader)
            sys.modules[path.stem] = module
            loader.loader.exec_module(module)
        else:
            if "" not in sys.path:
                sys.path.insert(0, "")
            module = importlib.import_module(mod_name)
    except ImportError as exc:
        raise ConfigurationError(f"--factory: cannot import {mod_name!r}: {exc}") from exc
    fn = getattr(module, fn_name, None)
    if not callable(fn):
        raise ConfigurationError(f"--factory: {mod_name!r} has no function {fn_name!r}")
    ctrl = fn()
    if not isinstance(ctrl, LTVMPC):
        raise ConfigurationError(f"--factory: {spec} returned {type(ctrl).__name__}, not an LTVMPC")
    return ctrl


def run_export(args: argparse.Namespace) -> int:
    """Run ``ltvmpc export``; prints the folder and its sizes, returns 0."""
    from .writer import export_c
    if args.case is not None:
        from ..uam import uam_controller
        ctrl = uam_controller(args.case, solver="riccati", evaluation="jit")
    else:
        ctrl = load_factory(args.factory)
    folder = export_c(ctrl, args.out, name=args.name, precision=args.precision)
    print(f"wrote {folder} ({args.name}: nx={ctrl.model.nx}, nu={ctrl.model.nu}, N={ctrl.N}, {args.precision}); "
          f"build with `make -C {folder}`, check with `make -C {folder} test`")
    return 0
