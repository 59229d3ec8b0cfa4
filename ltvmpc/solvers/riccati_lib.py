"""The ``riccati`` solver's native library: building (or finding) it, binding its entry points with
``ctypes``, its settings and their ranges, and its workspace and buffers.

:func:`library` returns the library for a controller's stage sizes (compiled for them when a C compiler is at
hand, see :mod:`ltvmpc.native`, else the generic one built at install), cached per size in
:data:`LIBRARIES`. :mod:`ltvmpc.solvers.riccati` (the backend and its stage map), :mod:`ltvmpc.native_step`
and :mod:`ltvmpc.condensed_step` call it.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

from typing import Any

import numpy as np

from ..arena import Arena
from ..exceptions import ConfigurationError

#: the C source of the solver, shipped next to this module
SOURCE = Path(__file__).with_name("riccati_ipm.c")
#: the bound libraries built so far, by stage sizes ``(nx, nu)`` (and ``"native"`` when host-tuned) or ``("generic",)``
LIBRARIES: dict = {}
#: the solver's default settings (see :mod:`ltvmpc.solvers.riccati`)
DEFAULTS = {"tol": 1e-9, "tol_gap": 1e-9, "max_iter": 50, "reg": 1e-12, "mu0": 100.0, "t_min": 0.1, "refine": 3,
             "polish": 1}
#: Starting points ``(mu0, t_min)`` tried in turn when a solve does not converge (plain Mehrotra steps can
#: stall from an unlucky start: from ``lam = 1``, ``t_min = 1`` with ``polish=0``, 1 of 250 recorded QPs did not
#: converge in 50 iterations). On those 250 QPs, recorded from cases 1 and 2 at N = 7, 25 and 100, the default
#: start converged every time (3.3 iterations on average, at most 10), and so did each of these alone (6.4 and
#: 3.5 on average); ``python examples/riccati_checks.py`` reproduces these counts.
RETRY_STARTS = ((10.0, 1.0), (1000.0, 1.0))
#: Reduced tolerances (primal residual; dual residual relative to the gradient scale ``max(1, |g|)``;
#: complementarity gap relative to ``max(1, |objective|)``, as Clarabel's relative gap) under which a solve
#: that stopped short is returned as ``"optimal_inaccurate"``.
INACCURATE_TOL = 1e-6
STATUS = {1: "iteration limit", -1: "reduced Hessian not positive definite", -2: "workspace too small",
           -3: "non-finite iterate", -4: "library compiled for other sizes", -5: "a substituted row on no stage",
           -6: "invalid options", -7: "diverged: the QP is infeasible (or its hard rows nearly so)"}
#: status of a divergence (infeasible QP): the other starts are not tried, the answer would be the same
DIVERGED = -7


def bind(lib: ctypes.CDLL) -> Any:
    """The solver entry point of ``lib`` with its argument types, and the library's other entry points as its
    attributes (``fill``, ``qp``, ``memsize``, ``native_step``, ``condensed``)."""
    fn = lib.ltvmpc_riccati_ipm
    fn.restype = ctypes.c_int
    fn.argtypes = ([ctypes.c_int] * 4 + [ctypes.c_void_p] * 12 + [ctypes.c_int] + [ctypes.c_void_p] * 6
                   + [ctypes.c_longlong])
    fill = lib.ltvmpc_stage_fill
    fill.restype = None
    fill.argtypes = [ctypes.c_void_p] * 7
    fn.fill = fill  # type: ignore[attr-defined]  # the stage-data gather of the same library (StageMap._fill_c)
    qp = lib.ltvmpc_riccati_qp
    qp.restype = ctypes.c_int
    dbl = ctypes.POINTER(ctypes.c_double)
    qp.argtypes = [ctypes.c_void_p] * 2 + [dbl] * 5 + [ctypes.c_void_p, dbl, ctypes.c_void_p]
    fn.qp = qp  # type: ignore[attr-defined]  # gather, solve and scatter in one call (StageMap.solve_into)
    memsize = lib.ltvmpc_riccati_memsize
    memsize.restype = ctypes.c_longlong
    memsize.argtypes = [ctypes.c_int, ctypes.c_void_p, ctypes.c_int, ctypes.c_int]
    fn.memsize = memsize  # type: ignore[attr-defined]  # workspace bytes for (N, rows per stage, nx, nu)
    step = lib.ltvmpc_native_step
    step.restype = ctypes.c_int
    step.argtypes = [ctypes.c_void_p, ctypes.c_double]
    fn.native_step = step  # type: ignore[attr-defined]  # a whole controller step (ltvmpc.native_step)
    pre, post = lib.ltvmpc_condensed_pre, lib.ltvmpc_condensed_post
    pre.restype, pre.argtypes = None, [ctypes.c_void_p] * 2
    post.restype, post.argtypes = ctypes.c_int, [ctypes.c_void_p] * 2 + [ctypes.c_double] * 2
    fn.condensed = (pre, post)  # type: ignore[attr-defined]  # products of ltvmpc.condensed_step
    return fn


def installed_library_path() -> Path | None:
    """The generic solver library that ``pip install`` compiled next to this module (any stage sizes), or
    None when the installation has none."""
    import importlib.machinery
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        path = SOURCE.with_name("_riccati_generic" + suffix)
        if path.is_file():
            return path
    return None


def stage_sizes(layout: Any) -> tuple[int, int]:
    """``(nx, nu)`` of the stage-wise form of a :class:`~ltvmpc.problem.HorizonQP`: its states, and its inputs
    plus the stage slack when the layout has one."""
    return int(layout.nx), int(layout.nu) + (1 if layout.i_sstage.size else 0)


def library(nx: int, nu: int, specialize: bool | None = None, host_tuned: bool = False) -> Any:
    """The solver for stage sizes ``nx``, ``nu``: with ``specialize`` (default: when a C compiler is at hand)
    a library compiled for exactly these sizes, so that its small loops unroll (built once per size in the
    cache, see :mod:`ltvmpc.native`, with the portable :func:`~ltvmpc.native.arch_flags`, or with
    ``host_tuned`` the host CPU's :func:`~ltvmpc.native.host_flags`), else the generic library built at
    install."""
    from ..native import arch_flags, c_compiler, host_flags
    if specialize is None:
        specialize = c_compiler() is not None
    key: tuple = ((int(nx), int(nu), "native") if host_tuned else (int(nx), int(nu))) if specialize else ("generic",)
    if key not in LIBRARIES:
        if specialize:
            from ..native import load_library
            lib = load_library(SOURCE, f"ltvmpc_riccati_ipm_nx{key[0]}_nu{key[1]}",
                               ("-O3", *(host_flags() if host_tuned else arch_flags()), f"-DNX={key[0]}",
                                f"-DNU={key[1]}"), "solver 'riccati' (specialize=True)")
        else:
            path = installed_library_path()
            if path is None:
                raise ConfigurationError(
                    "solver 'riccati': this installation has no compiled solver (reinstall ltvmpc with a C "
                    "compiler present: pip install -e . builds it), and specialize=False")
            lib = ctypes.CDLL(str(path))
        LIBRARIES[key] = bind(lib)
    return LIBRARIES[key]


#: valid range of each setting: (lower, upper, lower bound inclusive, integer)
RANGES = {"tol": (0.0, 1.0, False, False), "tol_gap": (0.0, 1.0, False, False), "max_iter": (1, 10_000, True, True),
           "reg": (0.0, 1.0, True, False), "mu0": (0.0, 1e12, True, False), "t_min": (0.0, 1e12, False, False),
           "refine": (0, 20, True, True), "polish": (0, 1, True, True)}


def checked_options(options: dict) -> dict:
    """``options`` with each value checked against :data:`RANGES`; a bad one raises
    :class:`ConfigurationError` naming it and its valid range (the C code would otherwise compute with
    infinities: e.g. ``t_min <= 0`` gives ``lam = mu0 / 0``)."""
    out = {}
    for key, value in options.items():
        lo, hi, closed, integer = RANGES[key]
        ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
        ok = ok and np.isfinite(value) and (value >= lo if closed else value > lo) and value <= hi
        if integer:
            ok = ok and float(value).is_integer()
        if not ok:
            kind = "an integer" if integer else "a number"
            raise ConfigurationError(f"solver 'riccati': {key} must be {kind} in {'[' if closed else '('}{lo:g}, "
                                     f"{hi:g}], got {value!r}")
        out[key] = int(value) if integer else float(value)
    return out


def workspace(lib: Any, nx: int, nu: int, N: int, m: np.ndarray,
              arena: Arena | None = None) -> tuple[np.ndarray, int]:
    """The workspace of solver library ``lib`` for ``N`` stages with ``m (N + 1,)`` rows each: ``(buffer,
    bytes)``, allocated once per problem structure (a solve allocates nothing), in ``arena`` when given."""
    nbytes = int(lib.memsize(int(N), np.ascontiguousarray(m, dtype=np.int32).ctypes.data, int(nx), int(nu)))
    if nbytes < 0:
        raise ConfigurationError(f"solver 'riccati': the library takes no stages of {nx} states and {nu} inputs")
    size = max(1, -(-nbytes // 8))
    return (np.zeros(size) if arena is None else arena.zeros(size)), nbytes


def opt_values(options: dict, M: int) -> tuple:
    """The solver's ``opts`` array (see ``riccati_ipm.c``) for ``options`` and ``M`` rows."""
    o = options
    return (o["tol"], o["tol_gap"] / max(M, 1), o["max_iter"], o["reg"], o["mu0"], o["t_min"], o["refine"], o["polish"])


F64 = np.dtype(np.float64)
DOUBLE = ctypes.c_double


def as_buffer(a: np.ndarray, size: int, out: bool = False) -> Any:
    """``a``'s memory as a ``ctypes.c_double`` (passed by reference), checked to be ``size`` float64 values;
    a read-only or non-contiguous input is copied first (an output must be neither)."""
    if a.size != size:
        raise ConfigurationError(f"solver 'riccati': an array of {a.size} values where {size} were expected")
    if size == 0:  # (no rows: ctypes cannot take an empty buffer, and the solver reads none of it)
        return DOUBLE(0.0)
    if a.dtype == F64:
        try:  # (a read-only or non-contiguous array refuses a writable contiguous buffer)
            return DOUBLE.from_buffer(a)  # type: ignore[arg-type]  # an ndarray exports the buffer protocol
        except (TypeError, ValueError, BufferError):
            pass
    if out:
        raise ConfigurationError("solver 'riccati': the output must be a writable contiguous float64 array")
    return DOUBLE.from_buffer(np.array(a, dtype=np.float64))  # type: ignore[arg-type]


def riccati_solve(x0: np.ndarray, A: np.ndarray, B: np.ndarray, b: np.ndarray, H: np.ndarray, g: np.ndarray,
                  D: np.ndarray, d: np.ndarray, m: np.ndarray, opts: dict | None = None,
                  z0: np.ndarray | None = None, specialize: bool | None = None) -> tuple[np.ndarray, int, np.ndarray]:
    """Solve a stage-wise QP (see ``riccati_ipm.c``) directly (``specialize``: see :func:`library`).

    Shapes (``N`` stages, ``nz = nx + nu``; the terminal stage ``N`` has ``nz`` variables too, the first
    ``nx`` being ``x_N``): ``x0 (nx,)``, ``A (N, nx, nx)``, ``B (N, nx, nu)``, ``b (N, nx)``, ``H (N + 1, nz,
    nz)``, ``g (N + 1, nz)``, ``D (M, nz)`` and ``d (M,)`` the rows ``D_k z_k <= d_k`` stacked by stage,
    ``m (N + 1,)`` the row count per stage. Returns ``(Z (N + 1, nz), status, info (8,))``; ``status`` 0 is
    converged (``info = iterations, mu, primal residual, dual residual, status, largest violation, gradient
    scale, 0``).
    """
    N, nx, nu = A.shape[0], A.shape[1], B.shape[2]
    fn = library(nx, nu, specialize)
    nz = nx + nu
    c = lambda a: np.ascontiguousarray(a, dtype=np.float64)
    x0, A, B, b, H, g, D, d = map(c, (x0, A, B, b, H, g, D, d))
    m = np.ascontiguousarray(m, dtype=np.int32)
    opt = np.array(opt_values({**DEFAULTS, **(opts or {})}, D.shape[0]), float)
    Z = np.zeros((N + 1, nz)) if z0 is None else np.array(z0, float).reshape(N + 1, nz)
    info = np.zeros(8)
    p = lambda a: a.ctypes.data
    D, d = D.copy(), d.copy()  # (the solver may modify them in place)
    work, nbytes = workspace(fn, nx, nu, N, m)
    st = fn(N, nx, nu, nu, p(m), p(x0), p(A), p(B), p(b), p(H[:N]), p(g[:N]), p(H[N]), p(g[N]), p(D), p(d), p(opt),
            0, None, None, None, p(Z), p(info), p(work), nbytes)
    return Z, int(st), info
