"""Single precision (``precision="float"``): the folder's C computed in ``float`` throughout.

The sources are generated for ``double`` and rewritten by :func:`to_single`: every ``double`` becomes the
export's scalar type ``NAME_real`` (``float``), the libm calls their ``f`` forms (``fabsf``, ``sqrtf``, ...)
and every floating literal outside comments gets the ``f`` suffix, so that nothing is computed in double
(a Cortex-M4F's FPU is single precision; double is emulated in software there). CasADi generates the
stage function with ``casadi_real`` = ``float`` itself.

Single precision cannot meet the double build's tolerances (``tol = 1e-9`` is below float's resolution of
about 1.2e-7 relative), so the float build's interior point stops at :data:`FLOAT_SETTINGS` instead, and the
acceptance and projection tolerances of the driver grow with it (:data:`DRIVER_TOLERANCES`).
"""

from __future__ import annotations

import re

#: the interior point's tolerances of a float build (absolute primal residual, dual residual relative to
#: the gradient scale, and the complementarity gap), and its reduced ("inaccurate") tolerance
FLOAT_SETTINGS = {"tol": 1e-4, "tol_gap": 1e-4, "inaccurate_tol": 1e-3, "reg": 1e-4, "refine": 8}
#: constants of the interior point (``riccati_ipm.c``) that a float build sets otherwise: ``refine_w``, the
#: barrier weight beyond which a Newton direction's stationarity defect is checked and refined (up to
#: ``refine`` steps, :data:`FLOAT_SETTINGS`). Double checks from 1e8, where its rounding (2.2e-16 relative)
#: first shows; float's (1.2e-7) shows ~1e9 times earlier, so a float build checks every direction. On three
#: 150-step cart-pole loops (N = 20) the float build's factorisation ("reduced Hessian not positive
#: definite": the Riccati recursion's cost-to-go turned indefinite by rounding, after directions the
#: factors' rounding had spoilt left the dual residual at 1 - 25 while the barrier weights grew) then failed on
#: 1, 0, 0 steps instead of 17, 7, 2 (threshold 1e3 with 3 steps: 3, 0, 0). A relative diagonal shift of the
#: input Hessians or a clamp of the Schur complement's pivots made it worse (14 to 73 of 150), and so did
#: stopping the interior point at a float-sized complementarity.
FLOAT_SOLVER_CONSTANTS = {"refine_w": 0.0}
#: the driver's tolerances per precision: acceptance of u_0 (box and hard rows, relative to 1 + |bound|),
#: the solution's largest row violation, and the projection's (pivot, active row, direction, rows met)
DRIVER_TOLERANCES = {
    "double": {"pivot": 1e-14, "active": 1e-12, "direction": 1e-14, "meets": 1e-9, "meets_rel": 1e-7, "shrink": 0.0},
    "float": {"pivot": 1e-8, "active": 1e-6, "direction": 1e-8, "meets": 0.0, "meets_rel": 1e-6, "shrink": 1e-6},
}
#: the least-violating input's problem (``ltvmpc.safety.safe_input``): the slacks' curvature per precision
#: (double: safety's own 1e-9; float: 1e-3, since 1 / 1e-9 next to the inputs' unit curvature is below float's
#: resolution; it changes the slacks' weight by 1e-3 s / VIOLATION_WEIGHT, which decides only between inputs of
#: equal total violation)
VIOLATION_CURVATURE = {"double": 1e-9, "float": 1e-3}
#: (``shrink``: the float build projects onto the hard rows tightened by ``shrink (1 + |h|)``, about eight
#: units of float's resolution, so that its rounding does not leave the projected input outside them)
#: the acceptance tolerance of the first input and of the solution's violation in a float build
FLOAT_ACCEPT_TOL = 1e-4

_TOKEN = re.compile(r"(/\*.*?\*/|//[^\n]*|\"(?:\\.|[^\"\\])*\")"
                    r"|((?<![\w.])(?:\d+\.\d*(?:[eE][-+]?\d+)?|\.\d+(?:[eE][-+]?\d+)?|\d+[eE][-+]?\d+)(?![\w.]))",
                    re.S)
_LIBM = re.compile(r"\b(fabs|sqrt|fmax|fmin|exp|log|sin|cos|tan|pow|floor|ceil)\(")


def to_single(text: str, real: str) -> str:
    """``text`` (C generated for double) computing in ``real`` (the export's float typedef): see the module
    docstring. Comments and string literals are left as they are."""
    def repl(m: re.Match) -> str:
        if m.group(1) is not None:  # a comment or a string
            return m.group(1)
        return m.group(2) + "f"
    out = _TOKEN.sub(repl, text)
    out = re.sub(r"\bdouble\b", real, out)
    return _LIBM.sub(lambda m: m.group(1) + "f(", out)


def riccati_work_bytes(N: int, m: list[int], nx: int, nu: int, real_bytes: int) -> int:
    """Bytes of the interior point's workspace (``ltvmpc_riccati_memsize`` of ``riccati_ipm.c``, the same
    counts) for scalars of ``real_bytes`` bytes: ``N`` stages with ``m[k]`` rows (k = 0..N), stage sizes
    ``nx``, ``nu`` (inputs plus the stage slack). The writer checks it against the library's figure for
    double before using it for float."""
    nz = nx + nu
    M = int(sum(m))
    mmax = max([1, *[int(v) for v in m]])
    nv, npi, Ms = (N + 1) * nz, N * nx, max(M, 1)
    total = 4 * nv + 2 * npi + 8 * Ms + 2 * npi + 2 * Ms + 2 * npi + 3 * Ms + nv
    total += 2 * (N + 1) * nx * nx + (N + 1) * nx + (N + 1) * nu * nx + (N + 1) * nu + (N + 1) * nu * nu
    total += nz * nz + nx * nz + (nz + mmax + nx) + Ms * nz + Ms
    n_int = (N + 2) + (N + 1) + Ms
    return total * real_bytes + n_int * 4
