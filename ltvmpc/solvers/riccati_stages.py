"""The stage-wise form of the horizon QP that the ``riccati`` solver takes (:class:`StageMap`): where each
variable, cost entry and row of a :class:`~ltvmpc.problem.HorizonQP`'s sparse QP sits on the stages, built once
per structure, and the per-step gathers (in C, ``ltvmpc_stage_fill``/``ltvmpc_riccati_qp``) and scatters
around the solve. The backend itself is :mod:`ltvmpc.solvers.riccati`.
"""

from __future__ import annotations

import ctypes
from typing import Any

import numpy as np
import scipy.sparse as sp

from ..arena import Arena
from ..qp import ConicQP
from ..exceptions import ConfigurationError
from .riccati_lib import (DEFAULTS as _DEFAULTS, as_buffer as _buffer, library as _library,
                          opt_values as _opt_values, stage_sizes, workspace)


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
        #: the solver library (see :func:`~ltvmpc.solvers.riccati_lib.library`); default the one for these sizes
        self.lib = lib if lib is not None else _library(nx, nu)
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
        self.info = ar.zeros(8)
        self._opt = ar.zeros(len(_opt_values(_DEFAULTS, 1)))  # (the solver's opts array, see riccati_ipm.c)
        self.H = ar.array(self.H)
        self.m = ar.array(self.m, np.int32)
        self._C = ar.zeros((self._n_sub, nx))
        self._sub_row32 = ar.array(self._sub_rows, np.int32)
        self._sub_stage32 = ar.array(self._sub_stage, np.int32)
        self._work, self._work_bytes = workspace(self.lib, nx, nu, N, self.m, ar)
        p = lambda a: a.ctypes.data  # the buffers never move: their addresses are taken once
        self._ptrs = tuple(p(a) for a in (self.m, self._x0, self._A, self._B, self._c)) + (
            p(self.H), p(self._g), p(self.H[N]), p(self._g[N]), p(self._D), p(self._d), p(self._opt), self._n_sub,
            p(self._sub_row32), p(self._sub_stage32), p(self._C), p(self._Z), p(self.info), p(self._work),
            self._work_bytes)
        # A and B come from one gather each when the pattern holds every entry (the horizon QP's does)
        self._A_take = self._permutation(self._A_src, self._A_dst, self._A_size)
        self._B_take = self._permutation(self._B_src, self._B_dst, self._B_size)
        # the same gathers in C (ltvmpc_stage_fill), with the index maps' addresses taken once
        self.fill = None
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
            self.fill = (self.lib.fill, self._fill_dims.ctypes.data, self._fill_ptrs.ctypes.data)
            # the whole solve in one call (ltvmpc_riccati_qp): the gather's maps and buffers, then the solver's
            extra = [self.m, self.H, self._sub_row32, self._sub_stage32, self._Z, self._work]
            self._qp_keep = keep + extra
            self._qp_ptrs = ar.array([a.ctypes.data for a in self._qp_keep], np.uint64)
            vp = ctypes.c_void_p
            self._qp_call = (self.lib.qp, vp(self._fill_dims.ctypes.data), vp(self._qp_ptrs.ctypes.data),
                             vp(self.info.ctypes.data))
            # the same solve reading A_k, B_k and the rows' coefficients straight from the horizon QP's
            # stage-value vector (ConicQP.stage_values): the maps above composed with the QP's own gathers
            L = self._layout
            ext_keep = list(keep)
            ext_keep[0], ext_keep[1] = i64(L.eq_take[self._A_take]), i64(L.eq_take[self._B_take])
            ext_keep[4], ext_keep[8] = i64(L.in_take[self._Gd_src]), i64(L.in_take[self._Gs_src])
            self._ext_keep = ext_keep + extra
            self._ext_ptrs = ar.array([a.ctypes.data for a in self._ext_keep], np.uint64)
            self._ext_dims = ar.array(self._fill_dims)
            self._ext_dims[10] = 0
            self._ext_size = L.flat_size + nx + L.consts.size
            self.ext_call = (self.lib.qp, vp(self._ext_dims.ctypes.data),
                              vp(self._ext_ptrs.ctypes.data), vp(self.info.ctypes.data))

    def solve_into(self, qp: ConicQP, z: np.ndarray, opts: Any) -> int | None:
        """Gather this step's stage problem, solve it and write the QP's solution into ``z (n,)`` (float64,
        C-contiguous), all in one C call (``ltvmpc_riccati_qp``); ``opts`` is the address of a solver opts array
        (:meth:`opts_address`). Returns the solver's status (``info (8,)`` in ``self.info``, the QP's objective
        in ``info[7]``), or None (nothing done) when this structure has no C map."""
        if self.fill is None:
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
        if self.fill is None or ext is None:
            return None
        fn, dims, ptrs, info = self.ext_call
        _, sb, sq, _, sh = self._sizes
        buf = _buffer(ext, self._ext_size)
        return fn(dims, ptrs, buf, _buffer(qp.b, sb), _buffer(qp.q, sq), buf, _buffer(qp.h, sh), opts,
                  _buffer(z, self.n, out=True), info)

    def native_arrays(self) -> list[np.ndarray]:
        """Every array :meth:`solve_from_stages`'s C call reads or writes besides the QP's own vectors: its
        index maps, buffers and workspace, the address and size tables, ``info`` and the opts arrays handed out
        by :meth:`opts_address` (all in :attr:`arena`); empty when this structure has no C map."""
        if self.fill is None:
            return []
        opts = [a for a, _ in self.__dict__.get("_opt_arrays", {}).values()]
        return [*self._ext_keep, self._ext_dims, self._ext_ptrs, self.info, *opts]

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
        if self.fill is None:
            return False
        fn, dims, ptrs = self.fill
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
        fn = self.lib
        opt = _opt_values(options, self.M)
        if opt != getattr(self, "_opt_set", None):
            self._opt[:] = opt
            self._opt_set = opt
        if z0 is None:
            self._Z.fill(0.0)
        else:
            self._Z[:] = z0
        st = fn(self.N, self.nx, self.nu, self.nu, *self._ptrs)
        return self._Z, int(st), self.info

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
