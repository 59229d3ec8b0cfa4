"""Sparse horizon QP of the LTV-MPC with a fixed sparsity pattern.

Decision vector (``N`` stages, interleaved for a banded KKT system)::

    z = [x_0, u_0, x_1, u_1, ..., x_{N-1}, u_{N-1}, x_N,  s_path, s_state, s_term,  w]

* ``s_stage (N)``: one slack per stage ``j``, shared by the soft path rows of stage ``j`` (``g_r <= s_j``) and
  the bounds of the state it leads to (``lb - s_j <= x_{j+1} <= ub + s_j``); its penalty is on the stage's
  largest violation (an L-infinity norm, still an exact penalty: its dual is the L1 norm of the stage's
  multipliers, far below ``slack_weight``). One shared slack instead of one per row cuts the QP from
  ``N (nx + nu) + N (n_soft + n_bounded) + ...`` to ``N (nx + nu + 1) + ...`` variables (N = 7 UAM: 68 -> 47),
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
from .exceptions import ShapeError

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
        n_ss = N if (self.n_soft or bounded.size) else 0
        n_st = 1 if beta is not None else 0
        self.i_sstage = self.nw + np.arange(n_ss)
        self.i_sterm = self.nw + n_ss if n_st else None
        self.n_slack = n_ss + n_st
        self.slacks = slice(self.nw, self.nw + self.n_slack)
        # terminal auxiliary w = L' (x_N - x_ref): the cone acts on w with unit normals (well conditioned)
        self.i_w = self.nw + self.n_slack + np.arange(nx) if n_st else np.zeros(0, dtype=np.int64)
        self.n = self.nw + self.n_slack + self.i_w.size
        self.L_terminal_t = self._cholesky_t(P_terminal) if n_st else None  # P = L L'

        self._P_dense = None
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
        c_s = np.repeat(self.i_sstage, self.n_soft)
        rows = [r_Gx, r_Gu, r_s]
        cols = [c_Gx, c_Gu, c_s]
        alpha = self.slack_scale
        vals_const = [np.full(r_s.size, -alpha)]
        h_state = []
        row0 = N * ng
        m = self.model
        for jj in range(1, N + 1):
            for i in self.bounded:
                for sign, bound in ((1.0, m.x_ub[i]), (-1.0, -m.x_lb[i])):
                    if np.isfinite(bound):
                        rows.append(np.array([row0, row0]))
                        cols.append(np.array([self.ix[jj, i], self.i_sstage[jj - 1]]))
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

        return ConicQP(self.P, self.cost_vector(U_ref), Aeq, beq, G, h, self.lb, self.ub, self.cones,
                       structure=self)

    def from_values(self, A_data, b, G_data, h, U_ref=None) -> ConicQP:
        """The QP from values already in the fixed pattern's order (e.g. from :mod:`ltvmpc.compiled`):
        ``A_data``, ``G_data`` the CSC data of the equality and inequality matrices, ``b``, ``h`` the right
        hand sides."""
        Aeq = (A_data, self._eq_indices, self._eq_indptr, (self.m_eq, self.n))
        G = (G_data, self._in_indices, self._in_indptr, (self.m_in, self.n))
        return ConicQP(self.P, self.cost_vector(U_ref), Aeq, b, G, h, self.lb, self.ub, self.cones,
                       structure=self)

    def cost_vector(self, U_ref=None) -> np.ndarray:
        """Linear cost ``q (n,)`` of the QP for input targets ``U_ref (N, nu)`` (default 0)."""
        q = self._q_const.copy()
        if U_ref is not None:
            q[self.iu.ravel()] = (-2.0 * U_ref @ self.R).reshape(-1)
        return q

    def objective(self, z: np.ndarray, U_ref=None, q=None) -> float:
        """Objective ``1/2 z'Pz + q'z`` of the sparse QP at ``z`` (whichever formulation solved it); ``q (n,)``
        the QP's linear cost if already built, else it is built for ``U_ref``."""
        if self._P_dense is None:
            self._P_dense = self.P.toarray() if self.n <= 200 else self.P  # dense products are faster when small
        if q is None:
            q = self._q_const if U_ref is None else self.cost_vector(U_ref)
        return float(0.5 * z @ (self._P_dense @ z) + q @ z)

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
    """Condensed (state-eliminated) QPs of a :class:`HorizonQP`, built straight from the linearisation.

    The dynamics fix the states given the inputs: ``x_k = Gamma_k U + omega_k`` (``Gamma (N+1, nx, N nu)``,
    ``omega (N+1, nx)`` the free response from ``x_0``), computed by forward substitution, one stage at a
    time. :meth:`build` returns the dense QP in ``y = [u_0, ..., u_{N-1}, slacks]`` (no equality rows; the
    inequality rows in the sparse QP's order, the terminal cone on ``w = L'(Gamma_N U + omega_N - x_ref)``),
    without building the sparse QP at all; :meth:`expand` maps its solution back to the sparse ``z``.

    Cost per step grows like ``N^2`` (the dense rows) to ``N^3`` (the Hessian), so this is the formulation
    for short horizons and dense solvers (daqp, quadprog, ProxQP dense); the speed benchmark shows where
    the sparse one overtakes it. :meth:`condense` (the same QP by eliminating the states of an assembled
    sparse QP with a dense solve) is the slow reference the tests check :meth:`build` against.
    """

    def __init__(self, layout: HorizonQP):
        L = layout
        self.layout = L
        nx, nu, N = L.nx, L.nu, L.N
        dep = np.concatenate([L.ix.ravel(), L.i_w])
        self.dep = np.sort(dep)
        mask = np.ones(L.n, bool)
        mask[self.dep] = False
        self.ind = np.flatnonzero(mask)  # = [u_0 .. u_{N-1}, slacks, ...] in z order
        self.nU = N * nu
        self.ny = self.ind.size
        # state weights per stage: 2Q (k < N), terminal 2 sigma P + the w regularisation (w = L'(x_N - x_ref))
        W = np.zeros((N + 1, nx, nx))
        W[:N] = 2.0 * L.Q
        W[N] = 2.0 * L.sigma * L.P_terminal
        if L.i_w.size:
            Lt = L.L_terminal_t
            W[N] += W_REGULARIZATION * Lt.T @ Lt
        self._W = sp.block_diag(list(W), format="csr").toarray()
        Pd = L.P.toarray()
        self._H_const = Pd[np.ix_(self.ind, self.ind)]  # 2R blocks and the slack curvature
        # constant slack columns of the inequality rows, and the state-bound rows (stage, state, sign, bound)
        zeros = lambda *s: np.zeros(s)
        probe = L.assemble(np.zeros(nx), zeros(N, nx, nx), zeros(N, nx, nu), zeros(N, nx), zeros(N, L.ng),
                           zeros(N, L.ng, nx), zeros(N, L.ng, nu), zeros(N, nx), zeros(N, nu))
        self._G_slack = probe.G.toarray()[:, self.ind[self.nU:]]
        m = L.model
        rows = [(jj, i, sgn, bnd) for jj in range(1, N + 1) for i in L.bounded
                for sgn, bnd in ((1.0, m.x_ub[i]), (-1.0, -m.x_lb[i])) if np.isfinite(bnd)]
        self._sb_stage = np.array([r[0] for r in rows], dtype=np.int64)
        self._sb_state = np.array([r[1] for r in rows], dtype=np.int64)
        self._sb_sign = np.array([r[2] for r in rows], float)
        self._sb_bound = np.array([r[3] for r in rows], float)
        self._ar = np.arange(N)
        # where B_k goes in propagate's [Gamma | omega]: stage k + 1, row a, column k nu + b
        k, a, b = np.meshgrid(np.arange(N), np.arange(nx), np.arange(nu), indexing="ij")
        self._bi_stage, self._bi_row, self._bi_col = (k + 1).ravel(), a.ravel(), (k * nu + b).ravel()
        self._lb, self._ub = L.lb[self.ind], L.ub[self.ind]
        self._e = np.zeros(self.ny)
        if L.i_sterm is not None:
            self._e[int(np.flatnonzero(self.ind == L.i_sterm)[0])] = L.slack_scale
        self._q_slack = L._q_const[self.ind[self.nU:]]
        self._x_ref = np.tile(L.x_ref, N + 1)
        self._no_rows, self._no_rhs = np.zeros((0, self.ny)), np.zeros(0)

    def propagate(self, x0, A, B, c):
        """``(Gamma (N+1, nx, N nu), omega (N+1, nx))`` with ``x_k = Gamma_k U + omega_k``.

        Forward substitution on ``[Gamma_k | omega_k]`` (one matrix product per stage): stage ``k + 1`` is
        ``A_k [Gamma_k | omega_k]`` plus ``B_k`` in the columns of ``u_k`` and ``c_k`` in the last column.
        """
        L = self.layout
        N, nx, nU = L.N, L.nx, self.nU
        M = np.zeros((N + 1, nx, nU + 1))
        M[self._bi_stage, self._bi_row, self._bi_col] = B.reshape(-1)
        M[1:, :, nU] = c
        M[0, :, nU] = x0
        for k in range(N):
            M[k + 1] += A[k] @ M[k]
        return M[:, :, :nU], M[:, :, nU]

    def build(self, x0, A, B, c, g, Gx, Gu, Xbar, Ubar, U_ref=None):
        """The condensed :class:`~ltvmpc.qp.ConicQP` (dense arrays) and the basis ``(Gamma, omega)`` for
        :meth:`expand`. Arguments as :meth:`HorizonQP.assemble`."""
        L = self.layout
        N, nx, nu, ng, nU = L.N, L.nx, L.nu, L.ng, self.nU
        Gam, om = self.propagate(x0, A, B, c)
        Gf = Gam.reshape((N + 1) * nx, nU)
        WG = self._W @ Gf
        H = self._H_const.copy()
        H[:nU, :nU] += Gf.T @ WG
        q = np.empty(self.ny)
        q[:nU] = (om.reshape(-1) - self._x_ref) @ WG
        if U_ref is not None:
            q[:nU] -= 2.0 * (U_ref @ L.R).reshape(-1)
        q[nU:] = self._q_slack
        # path rows: Gx_j (Gamma_j U + omega_j - xbar_j) + Gu_j (u_j - ubar_j) + g_j <= alpha s
        G = np.empty((L.m_in, self.ny))
        Gp = G[:L.m_path, :nU].reshape(N, ng, nU)  # a view: the path rows' input columns
        np.einsum("jri,jik->jrk", Gx, Gam[:N], out=Gp)
        Gp.reshape(N, ng, N, nu)[self._ar, :, self._ar, :] += Gu
        hp = -g - np.einsum("jri,ji->jr", Gx, om[:N] - Xbar) + np.einsum("jri,ji->jr", Gu, Ubar)
        # state-bound rows: sign * x_jj[i] - alpha s <= bound
        st, si, sg = self._sb_stage, self._sb_state, self._sb_sign
        G[L.m_path:, :nU] = sg[:, None] * Gam[st, si]
        G[:, nU:] = self._G_slack
        h = np.concatenate([hp.reshape(-1), self._sb_bound - sg * om[st, si]])
        cones = []
        if L.i_w.size:
            Lt = L.L_terminal_t
            F = np.zeros((nx, self.ny))
            F[:, :nU] = Lt @ Gam[N]
            cones.append(SecondOrderCone(F=F, f=Lt @ (om[N] - L.x_ref), e=self._e, d=float(np.sqrt(L.beta))))
        qp = ConicQP(H, q, np.zeros((0, self.ny)), np.zeros(0), G, h, self._lb, self._ub, cones)
        qp.dense = True
        return qp, (Gam, om)

    def from_values(self, values, U_ref=None, polygon=None):
        """The condensed QP and its basis from :meth:`ltvmpc.compiled.CompiledStep.condensed`'s arrays
        ``(H, q, G, h[, F, f], Gamma, omega)`` (``q`` without the input-target term, added here).

        ``polygon = (facets, scale)`` says that ``G, h`` end with the terminal ellipse's inscribed polygon
        rows for ``facets``; they become the QP's :meth:`~ltvmpc.qp.ConicQP.linear_part` for that count."""
        L = self.layout
        N, nx = L.N, L.nx
        H, q, G, h = values[:4]
        G_lin = h_lin = None
        if polygon is None and G.shape[0] != L.m_in:
            raise ShapeError(f"condensed values have {G.shape[0]} rows in G, expected {L.m_in} (rows followed by "
                             f"polygon rows need polygon=(facets, scale))")
        if polygon is not None:
            G_lin, h_lin = G, h
            G, h = G[:L.m_in], h[:L.m_in]
        if U_ref is not None:
            q[:self.nU] -= 2.0 * (U_ref @ L.R).reshape(-1)
        cones = []
        if L.i_w.size:
            F, f = values[4:6]
            cones.append(SecondOrderCone(F=F, f=f, e=self._e, d=float(np.sqrt(L.beta))))
        Gam, om = values[-2:]
        qp = ConicQP(H, q, self._no_rows, self._no_rhs, G, h, self._lb, self._ub, cones)
        qp.dense = True
        if polygon is not None:
            qp.set_linear_part(polygon[0], G_lin, h_lin, 1.0 - polygon[1])
        return qp, (Gam.reshape(N + 1, nx, self.nU), om.reshape(N + 1, nx))

    def expand(self, y: np.ndarray, basis) -> np.ndarray:
        """The sparse QP's ``z`` from the condensed solution ``y`` and :meth:`build`'s basis."""
        L = self.layout
        Gam, om = basis
        U = y[:self.nU]
        X = Gam @ U + om
        z = np.empty(L.n)
        z[L.ix] = X
        z[self.ind] = y
        if L.i_w.size:
            z[L.i_w] = L.L_terminal_t @ (X[-1] - L.x_ref)
        return z

    def restrict(self, z: np.ndarray | None) -> np.ndarray | None:
        """The free part ``y`` of a full vector ``z`` (e.g. a warm start)."""
        return None if z is None else z[self.ind]

    def condense(self, qp: ConicQP):
        """Slow reference: ``(dense ConicQP in y, S (n, n_y), s0 (n,))`` of an assembled sparse ``qp``, by a
        dense solve of its equality rows for the states (``z = S y + s0``)."""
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
        Pc = S.T @ (qp.P @ S)
        Pc = 0.5 * (Pc + Pc.T)
        qc = S.T @ (qp.P @ s0 + qp.q)
        Gc = qp.G @ S
        hc = qp.h - qp.G @ s0
        cones = [SecondOrderCone(F=np.asarray(c.F @ S), f=c.f + c.F @ s0, e=S.T @ c.e, d=float(c.d + c.e @ s0))
                 for c in qp.cones]
        out = ConicQP(Pc, qc, np.zeros((0, ny)), np.zeros(0), np.asarray(Gc), hc, qp.lb[self.ind],
                      qp.ub[self.ind], cones)
        out.dense = True
        return out, S, s0
