"""C text helpers of the export: arrays as C initialisers, the solver's copy, CasADi's generated code.

* :func:`c_array` writes a NumPy array as a ``static const`` (or extern-visible ``const``) C array; an
  empty one gets one zero entry (C has no arrays of size 0) and its size is kept apart by the caller.
* :func:`solver_source` copies ``ltvmpc/solvers/riccati_ipm.c`` (the interior point, the stage gather, the
  one-call step) for the folder: without the condensed step's products and the clock (the exported step
  reports no times), its entry points renamed to the export's prefix, and in a float build the refinement
  threshold of :data:`.precision.FLOAT_SOLVER_CONSTANTS`. The solver's arithmetic is the copied
  text itself; only lines named here are removed, each checked to exist.
* :func:`casadi_source` generates a CasADi function as self-contained C (CasADi's code generator, no CasADi
  runtime) that compiles under ``-std=c99 -Wall -Wextra -Werror -pedantic``: parameters a generated function
  does not use are marked used (``(void)name;``).
"""

from __future__ import annotations

import os
import re
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from ..exceptions import ConfigurationError

_SOLVER = Path(__file__).resolve().parent.parent / "solvers" / "riccati_ipm.c"
#: the entry points of the solver copy, renamed ``<prefix>_<suffix>``
_ENTRY_POINTS = {"ltvmpc_riccati_ipm": "riccati_ipm", "ltvmpc_riccati_memsize": "riccati_memsize",
                 "ltvmpc_stage_fill": "stage_fill", "ltvmpc_riccati_qp": "riccati_qp",
                 "ltvmpc_native_step": "native_step"}


def c_number(v: float, real: str = "double") -> str:
    """``v`` as a C literal that reads back exactly (17 significant digits; ``INFINITY`` for infinities)."""
    v = float(v)
    if np.isnan(v):
        raise ConfigurationError("export: a NaN in the controller's tables")
    if np.isinf(v):
        return "INFINITY" if v > 0 else "-INFINITY"
    text = repr(v)
    if "e" not in text and "." not in text and "inf" not in text:
        text += ".0"
    return text + ("f" if real == "float" else "")


def c_array(name: str, values: Any, ctype: str, static: bool = True, per_line: int = 6) -> str:
    """``[static ]const ctype name[n] = {...};`` of the flattened ``values`` (n >= 1)."""
    a = np.asarray(values).ravel()
    if ctype in ("double", "float"):
        items = [c_number(v, ctype) for v in a]
    else:
        items = [str(int(v)) + ("LL" if ctype == "long long" else "") for v in a]
    if not items:
        items = ["0"]
    lines = [", ".join(items[i:i + per_line]) for i in range(0, len(items), per_line)]
    body = ",\n    ".join(lines)
    return f"{'static ' if static else ''}const {ctype} {name}[{len(items)}] = {{\n    {body}\n}};\n"


#: the solver's constants a float build sets otherwise (:data:`.precision.FLOAT_SOLVER_CONSTANTS`): the text
#: each replaces in ``riccati_ipm.c``
_FLOAT_CONSTANTS = {"refine_w": "REFINE_W = 1e8,"}


def solver_source(prefix: str, precision: str = "double") -> str:
    """The solver's C source for an export with name ``prefix`` (see the module docstring); for
    ``precision="float"`` with :data:`.precision.FLOAT_SOLVER_CONSTANTS` (each replaced text checked to
    exist)."""
    from .precision import FLOAT_SOLVER_CONSTANTS
    s = _SOLVER.read_text()
    if precision == "float":
        for key, text in _FLOAT_CONSTANTS.items():
            if s.count(text) != 1:
                raise ConfigurationError(f"export: {_SOLVER.name} does not have the constant {text!r} the float build "
                                         f"sets (update ltvmpc/export/csource.py)")
            s = s.replace(text, f"{text.split('=')[0]}= {FLOAT_SOLVER_CONSTANTS[key]!r},")
    cut = s.find("/* ---- the condensed step's products")
    start, end = s.find("/* seconds on a monotonic clock */"), s.find("typedef int (*casadi_fn)")
    removed = ("#define _POSIX_C_SOURCE 200809L /* clock_gettime under -std=c11 */\n", "#include <time.h>\n",
               "#include <stdlib.h>\n")
    if cut < 0 or start < 0 or end < start or any(r not in s for r in removed):
        raise ConfigurationError(f"export: {_SOLVER.name} does not have the layout the export copies (update "
                                 f"ltvmpc/export/csource.py)")
    s = s[:start] + ("/* (the exported step keeps no clock: the times it reports are 0) */\n"
                     "static double now_s(void) { return 0.0; }\n\n") + s[end:cut]
    for r in removed:
        s = s.replace(r, "")
    renames = "".join(f"#define {old} {prefix}_{new}\n" for old, new in _ENTRY_POINTS.items())
    head = (f"/* {prefix}_solver.c: ltvmpc's Riccati interior point (ltvmpc/solvers/riccati_ipm.c), copied by the "
            f"export and specialised\n * by -DNX, -DNU (see the Makefile); generated, do not edit. */\n"
            f"#include \"{prefix}_internal.h\"\n{renames}\n")
    return head + s


_SIG = re.compile(r"^((?:static |CASADI_SYMBOL_EXPORT )[\w ]+?\**\s*\**(\w+)\((.*)\)) \{$", re.M)


def _mark_used(code: str) -> str:
    """``(void)p;`` for every parameter of every generated function at the start of its body."""
    out = []
    for line in code.splitlines(keepends=True):
        out.append(line)
        m = _SIG.match(line.rstrip("\n"))
        if m and m.group(3).strip() not in ("", "void"):
            names = [re.split(r"[\s\*]+", p.strip())[-1] for p in m.group(3).split(",")]
            names = [n for n in names if re.fullmatch(r"\w+", n)]
            if names:
                out.append("  " + " ".join(f"(void){n};" for n in names) + "\n")
    return "".join(out)


def casadi_source(functions: list, filename: str, real: str = "double") -> str:
    """The C code of CasADi ``functions`` (CasADi's ``CodeGenerator``, ``casadi_int`` = ``long long``, the
    scalar type ``real``), with unused parameters marked used (see the module docstring)."""
    import casadi as ca
    opts: dict[str, Any] = {"with_header": False, "casadi_int": "long long int", "casadi_real": real}
    gen = ca.CodeGenerator(filename, opts)
    for f in functions:
        gen.add(f)
    with tempfile.TemporaryDirectory() as tmp:
        gen.generate(tmp + os.sep)
        code = (Path(tmp) / filename).read_text()
    return _mark_used(code)
