"""Sparse horizon QP of the LTV-MPC with a fixed sparsity pattern.

Decision vector (``N`` stages, interleaved for a banded KKT system)::

    z = [x_0, u_0, x_1, u_1, ..., x_{N-1}, u_{N-1}, x_N,  s_path, s_state, s_term,  w]

* ``s_path (N * n_soft)``: one slack per stage and soft path-constraint row (``g_r <= s``),
* ``s_state (N * n_bounded)``: one slack per stage 1..N and bounded state (``lb - s <= x <= ub + s``),
* ``s_term (1)``: slack of the terminal ellipse ``|| w || <= sqrt(beta) + s``,
* ``w (nx)``: terminal auxiliary ``w = L' (x_N - x_ref)`` with ``P = L L'`` (an equality row), so the cone and
  its inscribed polygon act on ``w`` with unit normals; without it OSQP stalls on most first steps.

Slacks enter the QP scaled, as ``s / slack_scale`` (see :class:`HorizonQP`); :meth:`HorizonQP.unpack`
returns them in row units.

Every slack is >= 0 and costs ``slack_weight * s + slack_quadratic * s^2 / 2``. The L1 part is an exact
penalty (slacks are zero whenever the hard problem is feasible and the weight exceeds the constraint's
multiplier); the small quadratic part has zero slope at ``s = 0``, so it keeps that exactness while giving
the slack block curvature (ProxQP and OSQP converge much better with it). Input bounds and hard path rows
are never relaxed.

Rows: equality ``x_0 = x_meas``, ``x_{j+1} - A_j x_j - B_j u_j = c_j``; inequality, the path rows
linearised along the trajectory ``(Xbar, Ubar)``: ``g + Gx (x - xbar) + Gu (u - ubar) <= s``.

The pattern (CSC ``indices``/``indptr``) is computed once in the constructor; :meth:`HorizonQP.assemble`
only writes the values of ``A_j, B_j, Gx_j, Gu_j`` into preallocated ``data`` arrays.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .qp import ConicQP, SecondOrderCone

#: Hessian weight on the terminal auxiliary ``w`` (see :class:`HorizonQP`).
W_REGULARIZATION = 1e-9


def _csc_pattern(rows: np.ndarray, cols: np.ndarray, shape):
    """CSC structure of a COO pattern and the permutation taking COO-ordered values to CSC ``data``."""
    m = sp.coo_matrix((np.arange(1, rows.size + 1, dtype=float), (rows, cols)), shape=shape).tocsc()
    m.sort_indices()
    if m.nnz != rows.size:
        raise AssertionError("duplicate entries in a fixed QP pattern")
    perm = m.data.astype(np.int64) - 1
    return m.indices.copy(), m.indptr.copy(), perm


class HorizonQP:
    """Fixed-pattern QP builder for an ``N``-stage horizon of a :class:`~ltvmpc.models.Model`.

    Parameters
    ----------
    model : Model
        Provides sizes, bounds and the soft-row mask.
    horizon : int
        Number of stages ``N``.
    Q (nx, nx), R (nu, nu) : arrays
        Stage weights on ``x - x_ref`` and ``u - u_ref``.
    P_terminal (nx, nx) : array
        Terminal weight matrix ``P``; the terminal cost is ``sigma (x_N - x_ref)' P (x_N - x_ref)``.
    sigma : float
        Terminal cost scale.
    beta : float or None
        Terminal ellipse level ``(x_N - x_ref)' P (x_N - x_ref) <= beta``; ``None`` for no terminal set.
    slack_weight : float
        L1 penalty on every slack.
    slack_quadratic : float
        Quadratic penalty ``s^2 / 2`` weight on every slack (>= 0).
    slack_scale : float
        The QP variable of each slack is ``s / slack_scale`` (a change of variables that leaves the optimum
        unchanged; 0.1 keeps the slack duals near the size of the other duals, which OSQP needs to converge).
    x_ref (nx,) : array
        State target (default 0).
    """

    def __init__(self, model, horizon: int, Q, R, P_terminal, sigma: float, beta, slack_weight: float,
                 x_ref=None, slack_quadratic: float = 1.0, slack_scale: float = 0.1):
        self.model = model
        nx, nu, N, ng = model.nx, model.nu, int(horizon), model.ng
        self.nx, self.nu, self.N, self.ng = nx, nu, N, ng
        self.Q, self.R, self.P_terminal = Q, R, P_terminal
        self.sigma, self.beta, self.slack_weight = float(sigma), beta, float(slack_weight)
        self.slack_quadratic = float(slack_quadratic)
        self.slack_scale = float(slack_scale)
        self.x_ref = np.zeros(nx) if x_ref is None else np.asarray(x_ref, float)
        stride = nx + nu
        self.nw = N * stride + nx
        self.ix = (np.arange(N + 1)[:, None] * stride + np.arange(nx)[None, :])  # (N+1, nx)
        self.iu = (np.arange(N)[:, None] * stride + nx + np.arange(nu)[None, :])  # (N, nu)

        soft = np.flatnonzero(model.soft_constraints)
        self.soft_rows = soft
        self.n_soft = soft.size
        bounded = np.flatnonzero(np.isfinite(model.x_lb) | np.isfinite(model.x_ub))
        self.bounded = bounded
        n_sp, n_ss = N * self.n_soft, N * bounded.size
        n_st = 1 if beta is not None else 0
        self.i_spath = self.nw + np.arange(n_sp).reshape(N, self.n_soft)
        self.i_sstate = self.nw + n_sp + np.arange(n_ss).reshape(N, bounded.size)
        self.i_sterm = self.nw + n_sp + n_ss if n_st else None
        self.n_slack = n_sp + n_ss + n_st
        self.slacks = slice(self.nw, self.nw + self.n_slack)
        # terminal auxiliary w = L' (x_N - x_ref): the cone acts on w with unit normals (well conditioned)
        self.i_w = self.nw + self.n_slack + np.arange(nx) if n_st else np.zeros(0, dtype=np.int64)
        self.n = self.nw + self.n_slack + self.i_w.size
        self.L_terminal_t = self._cholesky_t(P_terminal) if n_st else None  # P = L L'

        self._build_cost()
        self._build_bounds()
        self._build_equality_pattern()
        self._build_inequality_pattern()
        self._build_cones()

    @staticmethod
    def _cholesky_t(P):
        try:
            return np.linalg.cholesky(P).T
        except np.linalg.LinAlgError as exc:
            from .exceptions import ConfigurationError
            raise ConfigurationError(f"terminal weight P must be positive definite for the terminal ellipse, "
                                     f"got eigenvalues {np.linalg.eigvalsh(P)}") from exc

    # ------------------------------------------------------------------ constant parts
    def _build_cost(self):
        N, n = self.N, self.n
        rows, cols, vals = [], [], []

        def block(idx_a, M):
            r, c = np.meshgrid(idx_a, idx_a, indexing="ij")
            rows.append(r.ravel())
            cols.append(c.ravel())
            vals.append(M.ravel())

        for j in range(N):
            block(self.ix[j], 2.0 * self.Q)
            block(self.iu[j], 2.0 * self.R)
        block(self.ix[N], 2.0 * self.sigma * self.P_terminal)
        if self.i_w.size:
            # w is fixed by its equality row; a 1e-9 weight makes the Hessian strictly positive definite for
            # solvers that require it (quadprog) and changes the terminal cost by 1e-9 x'Px (negligible)
            rows.append(self.i_w)
            cols.append(self.i_w)
            vals.append(np.full(self.i_w.size, W_REGULARIZATION))
        if self.slack_quadratic > 0.0:
            idx = np.arange(self.nw, self.nw + self.n_slack)
            rows.append(idx)
            cols.append(idx)
            vals.append(np.full(idx.size, self.slack_quadratic * self.slack_scale ** 2))
        self.P = sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))
        self.P.sort_indices()
        self._q_const = np.zeros(n)
        self._q_const[self.ix[:N].ravel()] = np.tile(-2.0 * self.Q @ self.x_ref, N)
        self._q_const[self.ix[N]] = -2.0 * self.sigma * self.P_terminal @ self.x_ref
        self._q_const[self.slacks] = self.slack_weight * self.slack_scale

    def _build_bounds(self):
        m = self.model
        self.lb = np.full(self.n, -np.inf)
        self.ub = np.full(self.n, np.inf)
        self.lb[self.iu.ravel()] = np.tile(m.u_lb, self.N)
        self.ub[self.iu.ravel()] = np.tile(m.u_ub, self.N)
        self.lb[self.slacks] = 0.0

    def _build_equality_pattern(self):
        nx, nu, N = self.nx, self.nu, self.N
        j = np.arange(N)[:, None, None]
        a = np.arange(nx)[None, :, None]
        r_id = np.arange((N + 1) * nx)
        c_id = self.ix.ravel()
        r_A = ((j + 1) * nx + a + 0 * np.arange(nx)[None, None, :]).ravel()
        c_A = np.broadcast_to(self.ix[:N][:, None, :], (N, nx, nx)).ravel()
        r_B = ((j + 1) * nx + a + 0 * np.arange(nu)[None, None, :]).ravel()
        c_B = np.broadcast_to(self.iu[:, None, :], (N, nx, nu)).ravel()
        r_w = c_w = r_L = c_L = v_L = np.zeros(0, dtype=np.int64)
        self._b_w = np.zeros(0)
        if self.i_w.size:  # w - L' x_N = -L' x_ref
            r_w = (N + 1) * nx + np.arange(nx)
            c_w = self.i_w
            r_L = np.repeat(r_w, nx)
            c_L = np.tile(self.ix[N], nx)
            v_L = -self.L_terminal_t.ravel()
            self._b_w = -self.L_terminal_t @ self.x_ref
        rows = np.concatenate([r_id, r_A, r_B, r_w, r_L])
        cols = np.concatenate([c_id, c_A, c_B, c_w, c_L])
        self.m_eq = (N + 1) * nx + self.i_w.size
        self._eq_indices, self._eq_indptr, self._eq_perm = _csc_pattern(rows, cols, (self.m_eq, self.n))
        self._eq_vals = np.empty(rows.size)
        self._eq_vals[:r_id.size] = 1.0
        nconst = r_id.size + r_A.size + r_B.size
        self._eq_vals[nconst:nconst + r_w.size] = 1.0
        self._eq_vals[nconst + r_w.size:] = v_L
        self._eq_slice_A = slice(r_id.size, r_id.size + r_A.size)
        self._eq_slice_B = slice(r_id.size + r_A.size, nconst)

    def _build_inequality_pattern(self):
        nx, nu, N, ng = self.nx, self.nu, self.N, self.ng
        j = np.arange(N)[:, None, None]
        r = np.arange(ng)[None, :, None]
        r_Gx = (j * ng + r + 0 * np.arange(nx)[None, None, :]).ravel()
        c_Gx = np.broadcast_to(self.ix[:N][:, None, :], (N, ng, nx)).ravel()
        r_Gu = (j * ng + r + 0 * np.arange(nu)[None, None, :]).ravel()
        c_Gu = np.broadcast_to(self.iu[:, None, :], (N, ng, nu)).ravel()
        r_s = (np.arange(N)[:, None] * ng + self.soft_rows[None, :]).ravel()
        c_s = self.i_spath.ravel()
        rows = [r_Gx, r_Gu, r_s]
        cols = [c_Gx, c_Gu, c_s]
        alpha = self.slack_scale
        vals_const = [np.full(r_s.size, -alpha)]
        h_state = []
        row0 = N * ng
        m = self.model
        for jj in range(1, N + 1):
            for k, i in enumerate(self.bounded):
                for sign, bound in ((1.0, m.x_ub[i]), (-1.0, -m.x_lb[i])):
                    if np.isfinite(bound):
                        rows.append(np.array([row0, row0]))
                        cols.append(np.array([self.ix[jj, i], self.i_sstate[jj - 1, k]]))
                        vals_const.append(np.array([sign, -alpha]))
                        h_state.append(bound)
                        row0 += 1
        rows = np.concatenate(rows)
        cols = np.concatenate(cols)
        self.m_in = row0
        self.m_path = N * ng
        self._in_indices, self._in_indptr, self._in_perm = _csc_pattern(rows, cols, (self.m_in, self.n))
        self._in_vals = np.empty(rows.size)
        self._in_slice_Gx = slice(0, r_Gx.size)
        self._in_slice_Gu = slice(r_Gx.size, r_Gx.size + r_Gu.size)
        self._in_vals[r_Gx.size + r_Gu.size:] = np.concatenate(vals_const)
        self._h = np.zeros(self.m_in)
        self._h[self.m_path:] = np.asarray(h_state, float)

    def _build_cones(self):
        self.cones = []
        if self.beta is None:
            return
        F = sp.csc_matrix((np.ones(self.nx), (np.arange(self.nx), self.i_w)), shape=(self.nx, self.n))
        e = np.zeros(self.n)
        e[self.i_sterm] = self.slack_scale
        self.cones.append(SecondOrderCone(F=F, f=np.zeros(self.nx), e=e, d=float(np.sqrt(self.beta))))

    # ------------------------------------------------------------------ per-step values
    def assemble(self, x0, A, B, c, g, Gx, Gu, Xbar, Ubar, U_ref=None) -> ConicQP:
        """Write one step's values into the fixed pattern and return the :class:`~ltvmpc.qp.ConicQP`.

        Parameters: ``x0 (nx,)`` measured state; ``A (N, nx, nx)``, ``B (N, nx, nu)``, ``c (N, nx)`` the
        affine dynamics per stage; ``g (N, ng)``, ``Gx (N, ng, nx)``, ``Gu (N, ng, nu)`` path constraints
        and Jacobians at ``(Xbar (N, nx), Ubar (N, nu))``; ``U_ref (N, nu)`` input targets (default 0).
        """
        ev = self._eq_vals
        ev[self._eq_slice_A] = -A.reshape(-1)
        ev[self._eq_slice_B] = -B.reshape(-1)
        Aeq = (ev[self._eq_perm], self._eq_indices, self._eq_indptr, (self.m_eq, self.n))
        beq = np.concatenate([x0, c.reshape(-1), self._b_w])

        iv = self._in_vals
        iv[self._in_slice_Gx] = Gx.reshape(-1)
        iv[self._in_slice_Gu] = Gu.reshape(-1)
        G = (iv[self._in_perm], self._in_indices, self._in_indptr, (self.m_in, self.n))
        h = self._h.copy()
        h[:self.m_path] = (-g + np.einsum("jri,ji->jr", Gx, Xbar) + np.einsum("jri,ji->jr", Gu, Ubar)).reshape(-1)

        q = self._q_const.copy()
        if U_ref is not None:
            q[self.iu.ravel()] = (-2.0 * U_ref @ self.R).reshape(-1)
        return ConicQP(self.P, q, Aeq, beq, G, h, self.lb, self.ub, self.cones, structure=self)

    def unpack(self, z: np.ndarray):
        """Split a solution into ``X (N+1, nx)``, ``U (N, nu)`` and the slacks ``(n_slack,)`` in row units."""
        return z[self.ix], z[self.iu], self.slack_scale * z[self.slacks]

    def pack(self, X: np.ndarray, U: np.ndarray, slacks: np.ndarray | None = None) -> np.ndarray:
        """Inverse of :meth:`unpack` (slacks default 0), e.g. to build a warm start."""
        z = np.zeros(self.n)
        z[self.ix] = X
        z[self.iu] = U
        if slacks is not None:
            z[self.slacks] = np.asarray(slacks, float) / self.slack_scale
        if self.i_w.size:
            z[self.i_w] = self.L_terminal_t @ (X[-1] - self.x_ref)
        return z


class Condensed:
    """Condensed (state-eliminated) version of a :class:`HorizonQP`'s QPs.

    The equality rows fix the states (and the terminal auxiliary ``w``) given the inputs and slacks:
    ``z = S y + s0`` with ``y = [u_0, ..., u_{N-1}, slacks]``. :meth:`condense` returns the dense QP in
    ``y`` (no equality rows; cost, inequalities, bounds and cones mapped through ``S``); :meth:`expand`
    maps its solution back to ``z``. Dense in ``y``: for short horizons and dense solvers (daqp, quadprog,
    ProxQP dense); the cost of condensing grows with N^2-N^3, which the speed benchmark measures.
    """

    def __init__(self, layout: HorizonQP):
        self.layout = layout
        n = layout.n
        dep = np.concatenate([layout.ix.ravel(), layout.i_w])
        self.dep = np.sort(dep)
        mask = np.ones(n, bool)
        mask[self.dep] = False
        self.ind = np.flatnonzero(mask)

    def condense(self, qp: ConicQP):
        """``(dense ConicQP in y, S (n, n_y), s0 (n,))`` for one assembled sparse ``qp``."""
        A = qp.A.toarray()
        A_dep, A_ind = A[:, self.dep], A[:, self.ind]
        T = -np.linalg.solve(A_dep, A_ind)
        t = np.linalg.solve(A_dep, qp.b)
        n, ny = qp.n, self.ind.size
        S = np.zeros((n, ny))
        S[self.dep] = T
        S[self.ind, np.arange(ny)] = 1.0
        s0 = np.zeros(n)
        s0[self.dep] = t
        P = qp.P @ S
        Pc = S.T @ P
        Pc = 0.5 * (Pc + Pc.T)
        qc = S.T @ (qp.P @ s0 + qp.q)
        G = qp.G
        Gc = G @ S
        hc = qp.h - G @ s0
        cones = [SecondOrderCone(F=sp.csc_matrix(c.F @ S), f=c.f + c.F @ s0, e=S.T @ c.e, d=float(c.d + c.e @ s0))
                 for c in qp.cones]
        empty = sp.csc_matrix((0, ny))
        out = ConicQP(sp.csc_matrix(Pc), qc, empty, np.zeros(0), sp.csc_matrix(Gc), hc, qp.lb[self.ind],
                      qp.ub[self.ind], cones, structure=None)
        out.dense = True
        return out, S, s0

    def restrict(self, z: np.ndarray | None) -> np.ndarray | None:
        """The free part ``y`` of a full vector ``z`` (e.g. a warm start)."""
        return None if z is None else z[self.ind]

    @staticmethod
    def expand(y: np.ndarray, S: np.ndarray, s0: np.ndarray) -> np.ndarray:
        """``z = S y + s0``."""
        return S @ y + s0
