"""``riccati``: ltvmpc's own Riccati-structured interior-point QP solver for the sparse horizon QP.

The sparse QP of :class:`~ltvmpc.problem.HorizonQP` is an optimal-control problem in disguise: stage ``k``
holds ``z_k = [x_k; u_k; s_k]`` (state, inputs, stage slack), the dynamics link only neighbouring stages,
and every row touches one stage (or one stage and the next state, which the dynamics substitute). General
sparse solvers (OSQP, PIQP, Clarabel) factorise the whole KKT matrix with a sparse LDL' and cannot exploit
that. This backend rewrites the QP stage-wise (:class:`StageMap`) and solves it with a Mehrotra
predictor-corrector interior-point method whose Newton systems are solved by one backward Riccati
recursion and one forward pass (``riccati_ipm.c``; the method of HPIPM, in plain C for the small blocks of
this problem). The cost per iteration is linear in the horizon ``N`` with small dense blocks, so it is the
fastest backend for long horizons.

* With a C compiler (``$CC``, else ``gcc``/``cc``: :func:`~ltvmpc.native.c_compiler`) the C source shipped with
  ltvmpc is compiled for the controller's stage sizes when it is built (never in a step) and cached (see
  :mod:`ltvmpc.native`). Without one (a ``$CC`` naming no program counts as none) it uses the generic library
  built at install, and raises :class:`~ltvmpc.exceptions.ConfigurationError` when it is created only if the
  installation has none or ``specialize=True`` was asked for.
* Takes the sparse formulation only (``formulation="sparse"``), the terminal ellipse as its inscribed
  polygon (``polygon_facets``), like the other QP-only backends. Its stage map and buffers are built once
  per QP structure; every solve starts from ``z = 0``: no warm start from the shifted previous solution
  shortened the solves on every benchmark problem without lengthening the slowest ones
  (``solvers_bench.floor.warm_start_study``, run by ``python -m solvers_bench speed`` and ``peers``; the
  numbers are on the docs' solver page).
* Settings: ``tol`` (1e-9, absolute on the primal and dual residuals), ``tol_gap`` (1e-9, on the
  complementarity gap ``t'lam``, which bounds the objective's distance from the optimum), ``max_iter`` (50 per
  start), ``reg`` (1e-12, added to each reduced input Hessian),
  ``mu0`` (100) and ``t_min`` (0.1) for the starting point ``t = max(d - D z, t_min)``, ``lam = mu0 / t``; a
  start that does not converge is retried from :data:`RETRY_STARTS` (counted in ``info["retries"]``).
* ``polish`` (1): once the complementarity has fallen 100x from the start, guess the active rows, solve the
  equality-constrained QP they give with the same Riccati recursion and stop there if that point passes the
  convergence test (strictly inside the active rows, so the controller's check of stage 0's hard rows holds);
  otherwise the interior point goes on. ``QPSolution.iterations`` counts its factorisations too. On the recorded
  QPs of ``python examples/riccati_checks.py`` it takes 3.3 iterations on average instead of 4.8 (at most 10
  instead of 12); ``polish=0`` is the interior point alone.
* Once barrier weights exceed 1e8, each Newton direction gets up to ``refine`` (3) steps of iterative
  refinement with the same factors (``riccati_ipm.c``): with ``refine=0``, rounding keeps the dual residual
  at 1e-4 on two cart-pole steps until the factorisation fails (``examples/riccati_checks.py``).
"""

from __future__ import annotations

import ctypes
from pathlib import Path
from types import MappingProxyType

from typing import Any

import numpy as np
import scipy.sparse as sp

from ..arena import Arena
from ..qp import ConicQP
from ..exceptions import ConfigurationError
from .base import Backend, QPSolution

_SOURCE = Path(__file__).with_name("riccati_ipm.c")
_LIBS: dict = {}
_DEFAULTS = {"tol": 1e-9, "tol_gap": 1e-9, "max_iter": 50, "reg": 1e-12, "mu0": 100.0, "t_min": 0.1, "refine": 3,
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
_STATUS = {1: "iteration limit", -1: "reduced Hessian not positive definite", -2: "workspace too small",
           -3: "non-finite iterate", -4: "library compiled for other sizes", -5: "a substituted row on no stage",
           -6: "invalid options", -7: "diverged: the QP is infeasible (or its hard rows nearly so)"}
#: status of a divergence (infeasible QP): the other starts are not tried, the answer would be the same
DIVERGED = -7


def _bind(lib: ctypes.CDLL) -> Any:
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
        path = _SOURCE.with_name("_riccati_generic" + suffix)
        if path.is_file():
            return path
    return None


def stage_sizes(layout: Any) -> tuple[int, int]:
    """``(nx, nu)`` of the stage-wise form of a :class:`~ltvmpc.problem.HorizonQP`: its states, and its inputs
    plus the stage slack when the layout has one."""
    return int(layout.nx), int(layout.nu) + (1 if layout.i_sstage.size else 0)


def _library(nx: int, nu: int, specialize: bool | None = None, host_tuned: bool = False) -> Any:
    """The solver for stage sizes ``nx``, ``nu``: with ``specialize`` (default: when a C compiler is at hand)
    a library compiled for exactly these sizes, so that its small loops unroll (built once per size in the
    cache, see :mod:`ltvmpc.native`, with the portable :func:`~ltvmpc.native.arch_flags`, or with
    ``host_tuned`` the host CPU's :func:`~ltvmpc.native.host_flags`), else the generic library built at
    install."""
    from ..native import arch_flags, c_compiler, host_flags
    if specialize is None:
        specialize = c_compiler() is not None
    key: tuple = ((int(nx), int(nu), "native") if host_tuned else (int(nx), int(nu))) if specialize else ("generic",)
    if key not in _LIBS:
        if specialize:
            from ..native import load_library
            lib = load_library(_SOURCE, f"ltvmpc_riccati_ipm_nx{key[0]}_nu{key[1]}",
                               ("-O3", *(host_flags() if host_tuned else arch_flags()), f"-DNX={key[0]}",
                                f"-DNU={key[1]}"), "solver 'riccati' (specialize=True)")
        else:
            path = installed_library_path()
            if path is None:
                raise ConfigurationError(
                    "solver 'riccati': this installation has no compiled solver (reinstall ltvmpc with a C "
                    "compiler present: pip install -e . builds it), and specialize=False")
            lib = ctypes.CDLL(str(path))
        _LIBS[key] = _bind(lib)
    return _LIBS[key]


#: valid range of each setting: (lower, upper, lower bound inclusive, integer)
_RANGES = {"tol": (0.0, 1.0, False, False), "tol_gap": (0.0, 1.0, False, False), "max_iter": (1, 10_000, True, True),
           "reg": (0.0, 1.0, True, False), "mu0": (0.0, 1e12, True, False), "t_min": (0.0, 1e12, False, False),
           "refine": (0, 20, True, True), "polish": (0, 1, True, True)}


def _checked_options(options: dict) -> dict:
    """``options`` with each value checked against :data:`_RANGES`; a bad one raises
    :class:`ConfigurationError` naming it and its valid range (the C code would otherwise compute with
    infinities: e.g. ``t_min <= 0`` gives ``lam = mu0 / 0``)."""
    out = {}
    for key, value in options.items():
        lo, hi, closed, integer = _RANGES[key]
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


def _opt_values(options: dict, M: int) -> tuple:
    """The solver's ``opts`` array (see ``riccati_ipm.c``) for ``options`` and ``M`` rows."""
    o = options
    return (o["tol"], o["tol_gap"] / max(M, 1), o["max_iter"], o["reg"], o["mu0"], o["t_min"], o["refine"], o["polish"])


_F64 = np.dtype(np.float64)
_DOUBLE = ctypes.c_double


def _buffer(a: np.ndarray, size: int, out: bool = False) -> Any:
    """``a``'s memory as a ``ctypes.c_double`` (passed by reference), checked to be ``size`` float64 values;
    a read-only or non-contiguous input is copied first (an output must be neither)."""
    if a.size != size:
        raise ConfigurationError(f"solver 'riccati': an array of {a.size} values where {size} were expected")
    if size == 0:  # (no rows: ctypes cannot take an empty buffer, and the solver reads none of it)
        return _DOUBLE(0.0)
    if a.dtype == _F64:
        try:  # (a read-only or non-contiguous array refuses a writable contiguous buffer)
            return _DOUBLE.from_buffer(a)  # type: ignore[arg-type]  # an ndarray exports the buffer protocol
        except (TypeError, ValueError, BufferError):
            pass
    if out:
        raise ConfigurationError("solver 'riccati': the output must be a writable contiguous float64 array")
    return _DOUBLE.from_buffer(np.array(a, dtype=np.float64))  # type: ignore[arg-type]


def _inaccurate_ok(info: list, M: int, qp: ConicQP, z: np.ndarray) -> bool:
    """Whether a solve that stopped short (``info`` as :func:`riccati_solve` returns it, ``M`` rows, ``z`` the
    QP's variables) meets the reduced tolerances :data:`INACCURATE_TOL`. The gap is judged against the
    objective: with a soft terminal ellipse on a badly conditioned terminal weight the slack's gradient is
    1e6 and its multiplier with it, and the factorisation breaks down at a total gap above an absolute 1e-6
    but far below the objective's scale (random problem 115; the docs' robustness page shows the command
    that prints its figures)."""
    if not (info[2] <= INACCURATE_TOL and info[3] <= INACCURATE_TOL * info[6]):
        return False
    objective = qp.objective(z)
    return bool(np.isfinite(objective) and info[1] * M <= INACCURATE_TOL * max(1.0, abs(objective)))


def riccati_solve(x0: np.ndarray, A: np.ndarray, B: np.ndarray, b: np.ndarray, H: np.ndarray, g: np.ndarray,
                  D: np.ndarray, d: np.ndarray, m: np.ndarray, opts: dict | None = None,
                  z0: np.ndarray | None = None, specialize: bool | None = None) -> tuple[np.ndarray, int, np.ndarray]:
    """Solve a stage-wise QP (see ``riccati_ipm.c``) directly (``specialize``: see :func:`_library`).

    Shapes (``N`` stages, ``nz = nx + nu``; the terminal stage ``N`` has ``nz`` variables too, the first
    ``nx`` being ``x_N``): ``x0 (nx,)``, ``A (N, nx, nx)``, ``B (N, nx, nu)``, ``b (N, nx)``, ``H (N + 1, nz,
    nz)``, ``g (N + 1, nz)``, ``D (M, nz)`` and ``d (M,)`` the rows ``D_k z_k <= d_k`` stacked by stage,
    ``m (N + 1,)`` the row count per stage. Returns ``(Z (N + 1, nz), status, info (8,))``; ``status`` 0 is
    converged (``info = iterations, mu, primal residual, dual residual, status, largest violation, gradient
    scale, 0``).
    """
    N, nx, nu = A.shape[0], A.shape[1], B.shape[2]
    fn = _library(nx, nu, specialize)
    nz = nx + nu
    c = lambda a: np.ascontiguousarray(a, dtype=np.float64)
    x0, A, B, b, H, g, D, d = map(c, (x0, A, B, b, H, g, D, d))
    m = np.ascontiguousarray(m, dtype=np.int32)
    opt = np.array(_opt_values({**_DEFAULTS, **(opts or {})}, D.shape[0]), float)
    Z = np.zeros((N + 1, nz)) if z0 is None else np.array(z0, float).reshape(N + 1, nz)
    info = np.zeros(8)
    p = lambda a: a.ctypes.data
    D, d = D.copy(), d.copy()  # (the solver may modify them in place)
    work, nbytes = workspace(fn, nx, nu, N, m)
    st = fn(N, nx, nu, nu, p(m), p(x0), p(A), p(B), p(b), p(H[:N]), p(g[:N]), p(H[N]), p(g[N]), p(D), p(d), p(opt),
            0, None, None, None, p(Z), p(info), p(work), nbytes)
    return Z, int(st), info


class StageMap:
    """Stage-wise form of the sparse QPs of one :class:`~ltvmpc.problem.HorizonQP` (built once per structure).

    Stage ``k < N`` variables ``[x_k, u_k, s_k]`` (``s_k`` the stage slack when there is one); terminal
    stage ``[x_N, s_term, 0...]`` padded to the same width with unit-Hessian dummies. The terminal auxiliary
    ``w = L'(x_N - x_ref)`` and ``x_0`` are eliminated with their equality rows; every inequality row and
    finite bound is put on the stage of its variables, a row on stage ``k``'s variables and ``x_{k+1}`` on
    stage ``k`` after substituting the dynamics ``x_{k+1} = A_k x_k + B_k u_k + c_k``. The placement is
    computed once per structure from the layout's own entry lists (:meth:`HorizonQP.entries`); per step the
    values come from the QP's stage-value vector (:meth:`solve_from_stages`, no CSC data built) or, for a QP
    without one, from its CSC data. A layout the maps do not fit raises :class:`ConfigurationError`.
    """

    def __init__(self, qp: ConicQP, facets: int, lib: Any = None) -> None:
        L = qp.structure
        self._layout = L
        N, nu0 = L.N, L.nu
        nx, nu = stage_sizes(L)
        ns = nu - nu0
        nz = nx + nu
        if L.i_sterm is not None and nu < 1:
            raise ConfigurationError("solver 'riccati' needs at least one input")
        self.N, self.nx, self.nu, self.nz, self.n = N, nx, nu, nz, L.n
        #: the solver library (see :func:`_library`); default the one for these sizes
        self._lib = lib if lib is not None else _library(nx, nu)
        idx = np.full((N + 1, nz), -1, dtype=np.int64)  # z index of each stage variable (-1: dummy)
        idx[:, :nx] = L.ix
        idx[:N, nx:nx + nu0] = L.iu
        if ns:
            idx[:N, nx + nu0] = L.i_sstage
        if L.i_sterm is not None:
            idx[N, nx] = L.i_sterm
        self.idx = idx
        real = idx >= 0
        self._real = real
        self._gather = np.where(real, idx, 0)
        stage_of = np.full(L.n, -1, dtype=np.int64)
        pos_of = np.full(L.n, -1, dtype=np.int64)
        kk, jj = np.nonzero(real)
        stage_of[idx[kk, jj]], pos_of[idx[kk, jj]] = kk, jj
        Lt = L.L_terminal_t if L.i_w.size else np.zeros((0, nx))
        self._Lt = Lt
        self._iw = L.i_w
        is_w = np.zeros(L.n, bool)
        is_w[L.i_w] = True

        # ---- cost: constant Hessian blocks (P must be block diagonal in the stages, plus the w block)
        P = sp.csr_matrix(L.P)
        H = np.zeros((N + 1, nz, nz))
        for k in range(N + 1):
            ii = idx[k][real[k]]
            blk = P[ii][:, ii].toarray()
            H[k][np.ix_(real[k], real[k])] = blk
        H[N][~real[N], ~real[N]] = 1.0  # dummies: unit curvature, no rows, solve to 0
        Pww = P[L.i_w][:, L.i_w].toarray() if L.i_w.size else np.zeros((0, 0))
        H[N][:nx, :nx] += Lt.T @ Pww @ Lt
        # every nonzero of P must lie in a stage block or the w block
        Pc = P.tocoo()
        ok = (stage_of[Pc.row] == stage_of[Pc.col]) & (stage_of[Pc.row] >= 0) | (is_w[Pc.row] & is_w[Pc.col])
        if not np.all(ok | (Pc.data == 0)):
            raise ConfigurationError("solver 'riccati': the QP's Hessian couples stages (unsupported layout)")
        self.H = H
        self._Pww = Pww
        # the cost's refresh (refresh_cost): H = base (dummies, the w block) + P's stage-block entries
        Hbase = np.zeros_like(H)
        Hbase[N][~real[N], ~real[N]] = 1.0
        Hbase[N][:nx, :nx] += Lt.T @ Pww @ Lt
        keys = np.repeat(np.arange(L.n), np.diff(L.P.indptr)) * L.n + L.P.indices  # (P in sorted CSC)
        kk_, aa, bb = np.nonzero(real[:, :, None] & real[:, None, :])
        want = idx[kk_, bb] * L.n + idx[kk_, aa]  # (column, row) of H[k][a, b]
        at = np.minimum(np.searchsorted(keys, want), keys.size - 1)
        hit = keys[at] == want
        self._H_base, self._H_dst = Hbase, np.ravel_multi_index((kk_, aa, bb), H.shape)[hit]
        self._H_src = at[hit]
        #: the Hessian :attr:`H` was built from (a QP with another one calls :meth:`refresh_cost` first)
        self.cost_source = L.P

        # ---- dynamics from the equality rows: x_{j+1} - A_j x_j - B_j u_j = c_j (rows (j+1) nx + a)
        # the equality and inequality patterns as the layout defines them (no matrix of the QP is parsed)
        r, col, e_vals, pos, e_shape = L.entries("eq")
        dyn = (r >= nx) & (r < (N + 1) * nx)
        j, a = r // nx - 1, r % nx
        sel_next = dyn & (stage_of[col] == j + 1) & (pos_of[col] == a)
        sel_x = dyn & (stage_of[col] == j) & (pos_of[col] < nx)
        sel_u = dyn & (stage_of[col] == j) & (pos_of[col] >= nx) & (pos_of[col] < nx + nu0)
        known = sel_next | sel_x | sel_u | (r < nx) | (r >= (N + 1) * nx)
        if not known.all() or not np.allclose(e_vals[sel_next], 1.0) or sel_next.sum() != N * nx:
            raise ConfigurationError("solver 'riccati': the QP's equality rows are not the horizon dynamics")
        self._A_src, self._A_dst = pos[sel_x], (j * nx * nx + a * nx + pos_of[col])[sel_x]
        self._B_src, self._B_dst = pos[sel_u], (j * nx * nu0 + a * nu0 + (pos_of[col] - nx))[sel_u]
        self._A_size, self._B_size = N * nx * nx, N * nx * nu0

        # ---- inequality rows: G (per-step values), polygon rows and bounds (constant)
        g_rows, g_cols, _, gpos, g_shape = L.entries("in")
        self._sizes = (r.size, e_shape[0], L.n, g_rows.size, g_shape[0])  # of A_data, b, q, G_data, h
        G_poly, h_poly, _ = qp.cone_polytopes(facets)  # (constant: the layout's cones)
        rows_home = self._row_homes(g_rows, g_cols, g_shape[0], stage_of, is_w, N)
        # bounds: finite lb/ub of stage variables (x_0 is fixed: none there)
        b_rows = []  # (stage, position, sign, bound)
        for k in range(N + 1):
            for jp in range(nz):
                i = idx[k, jp]
                if i < 0 or (k == 0 and jp < nx):
                    continue
                if np.isfinite(L.ub[i]):
                    b_rows.append((k, jp, 1.0, L.ub[i]))
                if np.isfinite(L.lb[i]):
                    b_rows.append((k, jp, -1.0, -L.lb[i]))
        poly_home = np.zeros(0, dtype=np.int64)
        if G_poly is not None:
            Pc_ = sp.coo_matrix(G_poly)
            poly_home = self._row_homes(Pc_.row, Pc_.col, G_poly.shape[0], stage_of, is_w, N)
        # order all rows by stage: G rows, then polygon rows, then bounds
        homes = np.concatenate([rows_home, poly_home, np.array([b[0] for b in b_rows], dtype=np.int64)])
        order = np.argsort(homes, kind="stable")
        where = np.empty_like(order)
        where[order] = np.arange(order.size)  # final row of each (G, polygon, bound) row
        M = order.size
        self.M = M
        self.m = np.bincount(homes, minlength=N + 1).astype(np.int32)
        mG, mP = g_shape[0], 0 if G_poly is None else G_poly.shape[0]
        self._rowG = where[:mG]
        D_const = np.zeros((M, nz))
        d_const = np.zeros(M)
        # polygon rows (constant): w -> L' x_N + b_w is applied per step through the rhs (b_w is in qp.b)
        if mP:
            Pp = sp.csr_matrix(G_poly)
            rowsP = where[mG:mG + mP]
            Pdense = Pp.toarray()
            for rr in range(mP):
                cols = np.flatnonzero(Pdense[rr])
                for cc in cols:
                    v = Pdense[rr, cc]
                    if is_w[cc]:
                        D_const[rowsP[rr], :nx] += v * Lt[np.flatnonzero(L.i_w == cc)[0]]
                    else:
                        D_const[rowsP[rr], pos_of[cc]] += v
            self._poly_rows, self._h_poly = rowsP, h_poly
            self._poly_w = Pdense[:, L.i_w]  # rhs correction -G_w b_w per step
        else:
            self._poly_rows, self._h_poly, self._poly_w = np.zeros(0, np.int64), np.zeros(0), np.zeros((0, nx))
        for t, (k, jp, sgn, bnd) in enumerate(b_rows):
            rr = where[mG + mP + t]
            D_const[rr, jp] = sgn
            d_const[rr] = bnd
        # G entries: on the home stage (direct) or on x_{home+1} (substituted through the dynamics)
        home_e = rows_home[g_rows]
        st_e = stage_of[g_cols]
        direct = st_e == home_e
        sub = (st_e == home_e + 1) & (pos_of[g_cols] < nx)
        if not np.all(direct | sub):
            raise ConfigurationError("solver 'riccati': an inequality row spans more than two stages")
        self._Gd_src = gpos[direct]
        self._Gd_dst = self._rowG[g_rows[direct]] * nz + pos_of[g_cols[direct]]
        # substituted rows: unique rows, their stage, and their x_{k+1} coefficients
        sub_rows = np.unique(g_rows[sub])
        self._sub_rows = self._rowG[sub_rows]
        self._sub_stage = rows_home[sub_rows]
        loc = np.searchsorted(sub_rows, g_rows[sub])
        self._Gs_src = gpos[sub]
        self._Gs_dst = loc * nx + pos_of[g_cols[sub]]
        self._n_sub = sub_rows.size
        if (self._sub_stage >= N).any():
            raise ConfigurationError("solver 'riccati': a row on x_{N+1}")
        self._D_const = D_const
        self._d_const = d_const
        self._nu0 = nu0
        self._stage_dummy = ~real
        self._buffers()

    def refresh_cost(self, P: Any) -> None:
        """Rewrite the stage Hessians :attr:`H` in place (their addresses are held by the C calls) from ``P``, a
        Hessian of this structure's pattern with other values (e.g. new stage weights, or an output cost's
        Gauss-Newton terms)."""
        H = self.H.reshape(-1)
        np.copyto(self.H, self._H_base)
        H[self._H_dst] += np.asarray(P.data, float)[self._H_src]
        self.cost_source = P

    @staticmethod
    def _row_homes(rows: np.ndarray, cols: np.ndarray, m: int, stage_of: np.ndarray, is_w: np.ndarray,
                   N: int) -> np.ndarray:
        """Home stage of each row: the lowest stage of its variables (``w`` counts as stage ``N``)."""
        st = np.where(is_w[cols], N, stage_of[cols])
        if (st < 0).any():
            raise ConfigurationError("solver 'riccati': a row on a variable outside the stages")
        home = np.full(m, N + 1, dtype=np.int64)
        np.minimum.at(home, rows, st)
        home[home == N + 1] = N  # an empty row: anywhere (the terminal stage)
        return home

    def _buffers(self) -> None:
        """Per-step arrays, allocated once, with the map (the solver reads them during the call only)."""
        N, nx, nu, nz = self.N, self.nx, self.nu, self.nz
        #: every array the C calls read or write, side by side (see :mod:`ltvmpc.arena`)
        self.arena = ar = Arena()
        self._A = ar.empty((N, nx, nx))
        self._B = ar.zeros((N, nx, nu))  # the slack columns stay 0
        self._B0 = ar.empty((N, nx, self._nu0))
        self._g = ar.empty((N + 1, nz))
        self._D = ar.empty((self.M, nz))
        self._d = ar.empty(self.M)
        self._x0 = ar.empty(nx)
        self._c = ar.empty((N, nx))
        self._Z = ar.zeros((N + 1, nz))
        self._info = ar.zeros(8)
        self._opt = ar.zeros(len(_opt_values(_DEFAULTS, 1)))  # (the solver's opts array, see riccati_ipm.c)
        self.H = ar.array(self.H)
        self.m = ar.array(self.m, np.int32)
        self._C = ar.zeros((self._n_sub, nx))
        self._sub_row32 = ar.array(self._sub_rows, np.int32)
        self._sub_stage32 = ar.array(self._sub_stage, np.int32)
        self._work, self._work_bytes = workspace(self._lib, nx, nu, N, self.m, ar)
        p = lambda a: a.ctypes.data  # the buffers never move: their addresses are taken once
        self._ptrs = tuple(p(a) for a in (self.m, self._x0, self._A, self._B, self._c)) + (
            p(self.H), p(self._g), p(self.H[N]), p(self._g[N]), p(self._D), p(self._d), p(self._opt), self._n_sub,
            p(self._sub_row32), p(self._sub_stage32), p(self._C), p(self._Z), p(self._info), p(self._work),
            self._work_bytes)
        # A and B come from one gather each when the pattern holds every entry (the horizon QP's does)
        self._A_take = self._permutation(self._A_src, self._A_dst, self._A_size)
        self._B_take = self._permutation(self._B_src, self._B_dst, self._B_size)
        # the same gathers in C (ltvmpc_stage_fill), with the index maps' addresses taken once
        self._fill = None
        if self._A_take is not None and self._B_take is not None and self._iw.size <= 64:
            i64 = lambda a: ar.array(a, np.int64)
            f64 = lambda a: ar.array(a, np.float64)
            keep = [i64(self._A_take), i64(self._B_take), i64(np.where(self._real, self.idx, -1)), i64(self._iw),
                    i64(self._Gd_src), i64(self._Gd_dst), i64(self._rowG), i64(self._poly_rows), i64(self._Gs_src),
                    i64(self._Gs_dst), f64(self._D_const), f64(self._d_const), f64(self._h_poly),
                    f64(self._poly_w), f64(self._Lt), f64(self._Pww), self._x0, self._A, self._B, self._c,
                    self._g, self._D, self._d, self._C]
            self._fill_keep = keep  # (the C code holds their addresses)
            self._fill_ptrs = ar.array([a.ctypes.data for a in keep], np.uint64)
            self._fill_dims = ar.array([N, self._iw.size, self._nu0, self.M, self._rowG.size, self._poly_rows.size,
                                        self._Gd_src.size, self._Gs_src.size, self._n_sub, self.n, 1,
                                        self._work_bytes, nx, nu], np.int64)
            self._fill = (self._lib.fill, self._fill_dims.ctypes.data, self._fill_ptrs.ctypes.data)
            # the whole solve in one call (ltvmpc_riccati_qp): the gather's maps and buffers, then the solver's
            extra = [self.m, self.H, self._sub_row32, self._sub_stage32, self._Z, self._work]
            self._qp_keep = keep + extra
            self._qp_ptrs = ar.array([a.ctypes.data for a in self._qp_keep], np.uint64)
            vp = ctypes.c_void_p
            self._qp_call = (self._lib.qp, vp(self._fill_dims.ctypes.data), vp(self._qp_ptrs.ctypes.data),
                             vp(self._info.ctypes.data))
            # the same solve reading A_k, B_k and the rows' coefficients straight from the horizon QP's
            # stage-value vector (ConicQP.stage_values): the maps above composed with the QP's own gathers
            L = self._layout
            ext_keep = list(keep)
            ext_keep[0], ext_keep[1] = i64(L._eq_take[self._A_take]), i64(L._eq_take[self._B_take])
            ext_keep[4], ext_keep[8] = i64(L._in_take[self._Gd_src]), i64(L._in_take[self._Gs_src])
            self._ext_keep = ext_keep + extra
            self._ext_ptrs = ar.array([a.ctypes.data for a in self._ext_keep], np.uint64)
            self._ext_dims = ar.array(self._fill_dims)
            self._ext_dims[10] = 0
            self._ext_size = L._flat_size + nx + L._consts.size
            self._ext_call = (self._lib.qp, vp(self._ext_dims.ctypes.data),
                              vp(self._ext_ptrs.ctypes.data), vp(self._info.ctypes.data))

    def solve_into(self, qp: ConicQP, z: np.ndarray, opts: Any) -> int | None:
        """Gather this step's stage problem, solve it and write the QP's solution into ``z (n,)`` (float64,
        C-contiguous), all in one C call (``ltvmpc_riccati_qp``); ``opts`` is the address of a solver opts array
        (:meth:`opts_address`). Returns the solver's status (``info (8,)`` in ``self._info``, the QP's objective
        in ``info[7]``), or None (nothing done) when this structure has no C map."""
        if self._fill is None:
            return None
        fn, dims, ptrs, info = self._qp_call
        sA, sb, sq, sG, sh = self._sizes
        return fn(dims, ptrs, _buffer(qp.A_data, sA), _buffer(qp.b, sb), _buffer(qp.q, sq), _buffer(qp.G_data, sG),
                  _buffer(qp.h, sh), opts, _buffer(z, self.n, out=True), info)

    def solve_from_stages(self, qp: ConicQP, z: np.ndarray, opts: Any) -> int | None:
        """:meth:`solve_into` reading the stage values from ``qp.stage_values`` (a horizon QP built by
        :meth:`~ltvmpc.problem.HorizonQP.assemble`) instead of the QP's CSC data, which is then never built.
        Returns None (nothing done) when this structure or QP has no such vector."""
        ext = qp.stage_values
        if self._fill is None or ext is None:
            return None
        fn, dims, ptrs, info = self._ext_call
        _, sb, sq, _, sh = self._sizes
        buf = _buffer(ext, self._ext_size)
        return fn(dims, ptrs, buf, _buffer(qp.b, sb), _buffer(qp.q, sq), buf, _buffer(qp.h, sh), opts,
                  _buffer(z, self.n, out=True), info)

    def native_arrays(self) -> list[np.ndarray]:
        """Every array :meth:`solve_from_stages`'s C call reads or writes besides the QP's own vectors: its
        index maps, buffers and workspace, the address and size tables, ``info`` and the opts arrays handed out
        by :meth:`opts_address` (all in :attr:`arena`); empty when this structure has no C map."""
        if self._fill is None:
            return []
        opts = [a for a, _ in self.__dict__.get("_opt_arrays", {}).values()]
        return [*self._ext_keep, self._ext_dims, self._ext_ptrs, self._info, *opts]

    def opts_address(self, options: dict) -> Any:
        """A ``ctypes.c_void_p`` to the solver's opts array for ``options`` (arrays kept per distinct
        settings; a backend uses a handful)."""
        key = _opt_values(options, self.M)
        cache = self.__dict__.setdefault("_opt_arrays", {})
        if key not in cache:
            arr = self.arena.array(key, np.float64)
            cache[key] = (arr, ctypes.c_void_p(arr.ctypes.data))
        return cache[key][1]

    def _fill_c(self, qp: ConicQP) -> bool:
        """:meth:`stage_problem`'s gathers in C; False (nothing done) when this structure has no C map."""
        if self._fill is None:
            return False
        fn, dims, ptrs = self._fill
        f = lambda a: a if a.dtype == np.float64 and a.flags.c_contiguous else np.ascontiguousarray(a, float)
        fn(dims, ptrs, f(qp.A_data).ctypes.data, f(qp.b).ctypes.data, f(qp.q).ctypes.data,
           f(qp.G_data).ctypes.data, f(qp.h).ctypes.data)
        return True

    @staticmethod
    def _permutation(src: np.ndarray, dst: np.ndarray, size: int) -> np.ndarray | None:
        if dst.size != size or np.unique(dst).size != size:
            return None
        take = np.empty(size, dtype=np.int64)
        take[dst] = src
        return take

    def stage_problem(self, qp: ConicQP) -> tuple[np.ndarray, ...]:
        """Write this step's stage problem into the buffers and return ``(x0, A, B, b, H, g, D, d, m)`` (views
        of buffers reused at the next call). The rows listed in ``_sub_rows`` still hold only their stage-k
        part: their ``x_{k+1}`` coefficients are in ``_C``, substituted by the solver (see
        :meth:`substituted`)."""
        N, nx, nu0 = self.N, self.nx, self._nu0
        Ad, bq = qp.A_data, qp.b
        A, B0 = self._A, self._B0
        for out, take, src, dst in ((A, self._A_take, self._A_src, self._A_dst),
                                    (B0, self._B_take, self._B_src, self._B_dst)):
            flat = out.reshape(-1)
            if take is not None:
                np.take(Ad, take, out=flat)
                np.negative(flat, out=flat)
            else:
                flat[:] = 0.0
                flat[dst] = -Ad[src]
        B = self._B
        B[:, :, :nu0] = B0
        x0, c = self._x0, self._c
        x0[:] = bq[:nx]
        c.reshape(-1)[:] = bq[nx:(N + 1) * nx]
        b_w = bq[(N + 1) * nx:]
        g = self._g
        np.take(qp.q, self._gather, out=g)
        g[self._stage_dummy] = 0.0
        if self._iw.size:
            g[N, :nx] += self._Lt.T @ (self._Pww @ b_w + qp.q[self._iw])
        Gd = qp.G_data
        D, d = self._D, self._d
        np.copyto(D, self._D_const)
        D.reshape(-1)[self._Gd_dst] = Gd[self._Gd_src]
        np.copyto(d, self._d_const)
        d[self._rowG] = qp.h
        if self._poly_rows.size:
            d[self._poly_rows] = self._h_poly - self._poly_w @ b_w
        if self._n_sub:  # coefficients on x_{k+1}: the C solver substitutes the dynamics into these rows
            C = self._C.reshape(-1)
            C[self._Gs_dst] = Gd[self._Gs_src]
        return x0, A, B, c, self.H, g, D, d, self.m

    def substituted(self, qp: ConicQP) -> tuple[np.ndarray, ...]:
        """:meth:`stage_problem` with the dynamics substituted into the rows (the QP the C code solves), in
        NumPy: the reference that tests check the solver's input against."""
        x0, A, B, c, H, g, D, d, m = self.stage_problem(qp)
        D, d = D.copy(), d.copy()
        k, r, C = self._sub_stage, self._sub_rows, self._C
        D[r, :self.nx] += np.einsum("ra,rab->rb", C, A[k])
        D[r, self.nx:] += np.einsum("ra,rab->rb", C, B[k])
        d[r] -= np.einsum("ra,ra->r", C, c[k])
        return x0.copy(), A.copy(), B.copy(), c.copy(), H.copy(), g.copy(), D, d, m.copy()

    def solve(self, qp: ConicQP, options: dict,
              z0: np.ndarray | None = None) -> tuple[np.ndarray, int, np.ndarray]:
        """Build this step's stage problem and solve it: ``(Z (N + 1, nz), status, info (8,))``, views of
        buffers that the next call overwrites."""
        if not self._fill_c(qp):
            self.stage_problem(qp)
        fn = self._lib
        opt = _opt_values(options, self.M)
        if opt != getattr(self, "_opt_set", None):
            self._opt[:] = opt
            self._opt_set = opt
        if z0 is None:
            self._Z.fill(0.0)
        else:
            self._Z[:] = z0
        st = fn(self.N, self.nx, self.nu, self.nu, *self._ptrs)
        return self._Z, int(st), self._info

    def full(self, Z: np.ndarray, qp: ConicQP) -> np.ndarray:
        """The sparse QP's ``z (n,)`` (a new array) from the stage solution ``Z (N + 1, nz)``."""
        if not hasattr(self, "_full_src"):
            self._full_src = np.flatnonzero(self._real.ravel())
            self._full_dst = self.idx[self._real]
        z = np.empty(self.n)
        z[self._full_dst] = Z.reshape(-1)[self._full_src]
        if self._iw.size:
            N, nx = self.N, self.nx
            z[self._iw] = self._Lt @ Z[N, :nx] + qp.b[(N + 1) * nx:]
        return z

    def stages(self, z: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`full` (a warm start ``z`` as ``(N + 1, nz)`` stage vectors)."""
        Z = z[self._gather]
        Z[self._stage_dummy] = 0.0
        return Z


class RiccatiBackend(Backend):
    """ltvmpc's Riccati-structured interior-point solver (C, compiled on first use) for the sparse QP."""

    name = "riccati"
    path = "native"
    persistent = True
    warm_start = False
    formulations = ("sparse",)
    stage_coupling = False
    description = ("ltvmpc's own Riccati-structured interior point (C, built at install; specialised to the stage "
                   "sizes when the controller is built if a C compiler is at hand; sparse formulation, ellipse as "
                   "polygon)")

    def __init__(self, polygon_facets: int = 16, specialize: bool | None = None, **settings: Any) -> None:
        super().__init__(polygon_facets=polygon_facets, **settings)
        unknown = sorted(set(settings) - set(_DEFAULTS))
        if unknown:
            raise ConfigurationError(f"unknown setting(s) {unknown} for solver 'riccati'; valid: "
                                     f"{sorted([*_DEFAULTS, 'specialize'])}")
        # read-only: the solver's opts arrays are built from them once per QP structure (see _solve)
        self.options = MappingProxyType(_checked_options({**_DEFAULTS, **settings}))
        from ..native import c_compiler, compiler_problem
        if specialize not in (None, True, False, "native"):
            raise ConfigurationError(f"solver 'riccati': specialize must be None, True, False or 'native', got "
                                     f"{specialize!r}")
        if specialize and not c_compiler():
            raise ConfigurationError(f"solver 'riccati': specialize={specialize!r} needs a C compiler: "
                                     f"{compiler_problem()}; specialize=False uses the library built at install")
        #: the specialised library built for the host CPU (``specialize="native"``: faster, but its rounding
        #: depends on the CPU), else for the architecture
        self.host_tuned = specialize == "native"
        if specialize is None:
            specialize = c_compiler() is not None
        if not specialize and installed_library_path() is None:
            raise ConfigurationError("solver 'riccati': this installation has no compiled solver and no C compiler "
                                     "is at hand (reinstall ltvmpc with a C compiler, or choose another solver, "
                                     "e.g. piqp)")
        #: True: a library compiled for the stage sizes (when the controller is built); False: the generic
        #: library built at install
        self.specialize = bool(specialize)
        self._lib: Any = None
        self._map: StageMap | None = None
        self._structure = None

    @property
    def library(self) -> str:
        """Which solver library this backend uses: ``"specialised"``, ``"specialised (host CPU)"`` or
        ``"installed"``."""
        return ("specialised (host CPU)" if self.host_tuned else "specialised") if self.specialize else "installed"

    def prepare(self, layout: Any) -> None:
        """Load the solver for the stage sizes of ``layout`` (``nx`` states, ``nu`` inputs plus the stage
        slack): compiled now (or loaded from the cache) when :attr:`specialize`, else the installed one; and
        build the :class:`StageMap` of its structure with its buffers (milliseconds, which would otherwise be
        spent in the first step: ``tests/test_riccati.py::test_no_step_builds_the_stage_map``). Raises
        :class:`ConfigurationError`, with the compiler's message when it fails, or when the layout does not fit
        the stage-wise form."""
        self._lib = _library(*stage_sizes(layout), self.specialize, self.host_tuned)
        if hasattr(layout, "zero_stage_data"):
            self.stage_map(layout.assemble(layout.zero_stage_data()))

    def reset(self) -> None:
        """Nothing to forget: every solve starts cold, and the stage map belongs to the QP structure (it is
        rebuilt when the structure changes), not to the steps."""

    def stage_map(self, qp: ConicQP) -> StageMap:
        """The :class:`StageMap` of ``qp``'s structure (built on the first QP of a structure, then kept), with
        the solver's opts arrays for the default start and the retry starts (:attr:`start_addresses`)."""
        if self._map is None or qp.structure is not self._structure:
            if qp.structure is None or getattr(qp, "dense", False):
                raise ConfigurationError("solver 'riccati' takes the sparse formulation (formulation='sparse')")
            L = qp.structure
            lib = self._lib or _library(*stage_sizes(L), self.specialize, self.host_tuned)
            self._map = StageMap(qp, self.polygon_facets, lib)
            self._structure = qp.structure
            # the default start, then the retry starts (self.options is read-only)
            self._starts = [{**self.options, "mu0": mu0, "t_min": t_min}
                            for mu0, t_min in ((self.options["mu0"], self.options["t_min"]),) + RETRY_STARTS]
            self._start_ptrs = [self._map.opts_address(o) for o in self._starts]
        if qp.P is not self._map.cost_source:  # the same structure with other cost values (stage weights)
            self._map.refresh_cost(qp.P)
        return self._map

    @property
    def start_addresses(self) -> list:
        """Addresses of the solver's opts arrays, the default start first, then :data:`RETRY_STARTS` (after
        :meth:`stage_map`)."""
        return list(self._start_ptrs)

    @property
    def start_options(self) -> list[tuple]:
        """The solver's opts arrays (see ``riccati_ipm.c``: tol, tol_mu, max_iter, reg, mu0, t_min, refine,
        polish) of the starts a solve tries in turn, the default start first, then :data:`RETRY_STARTS`, for the
        QP structure of the last :meth:`stage_map` (read-only copies; for :mod:`ltvmpc.export`)."""
        if self._map is None:
            raise ConfigurationError("solver 'riccati': start_options needs a stage map (call prepare first)")
        return [_opt_values(o, self._map.M) for o in self._starts]

    def _solve(self, qp: ConicQP, initvals: np.ndarray | None) -> QPSolution:
        sm = self.stage_map(qp)
        # cold start (z = 0): on the recorded QPs of cases 1 and 2 the shifted previous solution as primal start
        # took 3.2 iterations on average (at most 9) against 3.3 (at most 10) from z = 0
        # (examples/riccati_checks.py; the speed benchmark's warm_start_study measures more starts)
        z = np.empty(sm.n)
        # a solve that stopped short (e.g. the barrier weights grew too large for the factorisation just before
        # the last digits of the dual residual) is returned as "optimal_inaccurate" when it meets reduced
        # tolerances, like other solvers' inaccurate answers (Backend.solve still checks its rows); otherwise
        # the other starting points are tried
        it = retries = 0
        st = -1
        for start, ptr in zip(self._starts, self._start_ptrs):
            code = sm.solve_from_stages(qp, z, ptr)
            if code is None:
                code = sm.solve_into(qp, z, ptr)
            if code is None:  # no C map for this structure: gather in NumPy, then the solver alone
                Z, code, _ = sm.solve(qp, start)
                z = sm.full(Z, qp)
            st = int(code)
            info = sm._info.tolist()
            it += int(info[0])
            if st == 0 or (int(info[4]) in (1, -1) and _inaccurate_ok(info, sm.M, qp, z)):
                break
            if st == DIVERGED:  # infeasible: another start would diverge too
                return QPSolution(None, f"primal_infeasible ({_STATUS[st]}; primal residual {info[2]:.1e})", 0.0,
                                  iterations=it, info={"retries": retries})
            retries += 1
            if self.remaining() <= 0:  # the step's budget is spent: no further start
                return QPSolution(None, f"failed ({_STATUS.get(st, st)}; budget of {self.time_budget:g} s spent after "
                                        f"{retries} start(s))", 0.0, iterations=it, info={"retries": retries - 1})
        else:
            return QPSolution(None, f"failed ({_STATUS.get(st, st)}; primal residual {info[2]:.1e}, "
                                    f"dual residual {info[3]:.1e}, mu {info[1]:.1e})", 0.0, iterations=it,
                              info={"retries": retries - 1})
        # info[5]: the largest violation of the stage-wise rows and dynamics, an exact rewriting of the QP's
        # rows (x_0 and w are substituted exactly), so Backend.solve takes it instead of re-checking
        out = {"mu": info[1], "primal_residual": info[2], "dual_residual": info[3], "violation": info[5],
               "retries": retries}
        if sm._fill is not None:  # ltvmpc_riccati_qp also returned the QP's objective
            out["objective"] = info[7]
        return QPSolution(z, "optimal" if st == 0 else "optimal_inaccurate", 0.0, iterations=it, info=out)
