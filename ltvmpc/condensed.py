"""The condensed (state-eliminated) QP of a :class:`~ltvmpc.problem.HorizonQP`, built from stage-wise data (see
:class:`Condensed`)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.sparse as sp

from .exceptions import ShapeError
from .qp import ConicQP, SecondOrderCone
from .stages import References, StageData

if TYPE_CHECKING:
    from .problem import HorizonQP

__all__ = ["Condensed"]


class Condensed:
    """Condensed (state-eliminated) QPs of a :class:`HorizonQP`, built straight from the stage data.

    The dynamics fix the states given the inputs: ``x_k = Gamma_k U + omega_k`` (``Gamma (N+1, nx, N nu)``,
    ``omega (N+1, nx)`` the free response from ``x_0``), computed by forward substitution, one stage at a
    time. :meth:`build` returns the dense QP in ``y = [u_0, ..., u_{N-1}, slacks]`` (no equality rows; the
    inequality rows in the sparse QP's order, the terminal cone on ``w = L'(Gamma_N U + omega_N - x_ref_N)``),
    without building the sparse QP at all; :meth:`expand` maps its solution back to the sparse ``z``.

    Cost per step grows like ``N^2`` (the dense rows) to ``N^3`` (the Hessian), so this is the formulation
    for short horizons and dense solvers (daqp, quadprog, ProxQP dense); the speed benchmark shows where
    the sparse one overtakes it. :meth:`condense` (the same QP by eliminating the states of an assembled
    sparse QP with a dense solve) is the slow reference the tests check :meth:`build` against.
    """

    def __init__(self, layout: HorizonQP):
        L = layout
        self.layout = L
        self.refresh_cost()
        self._setup_rows()

    def refresh_cost(self) -> None:
        """(Re)build the condensed Hessian's constant parts from the layout's current stage weights (called at
        construction and after :meth:`~ltvmpc.problem.HorizonQP.set_weights`)."""
        from .problem import W_REGULARIZATION
        L = self.layout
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
        W[:N] = 2.0 * L.Q_stages
        W[N] = 2.0 * L.sigma * L.P_terminal
        if L.i_w.size:
            Lt = L.L_terminal_t
            assert Lt is not None
            W[N] += W_REGULARIZATION * Lt.T @ Lt
        self.W = sp.block_diag(list(W), format="csr").toarray()
        Pd = L.P.toarray()
        self.H_const = Pd[np.ix_(self.ind, self.ind)]  # 2R (and rate) blocks and the slack curvature

    def _setup_rows(self) -> None:
        L = self.layout
        nx, nu, N = L.nx, L.nu, L.N
        # constant parts of the inequality rows: the slack columns, and the input columns of the rate rows
        zeros = lambda *s: np.zeros(s)
        probe = L.assemble(StageData(np.zeros(nx), zeros(N, nx, nx), zeros(N, nx, nu), zeros(N, nx),
                                     zeros(L.n_blocks, L.ng, nx), zeros(L.n_blocks, L.ng, nu),
                                     zeros(L.n_blocks, L.ng)))
        Gp = probe.G.toarray()
        self.G_slack = Gp[:, self.ind[self.nU:]]
        self.rate = L.rate_slice
        self.G_rate = Gp[self.rate][:, self.ind[:self.nU]]
        self.h_rate = L.h_base[self.rate]
        rows = L.state_rows
        self.sb_stage = np.array([r[0] for r in rows], dtype=np.int64)
        self.sb_state = np.array([r[1] for r in rows], dtype=np.int64)
        self.sb_sign = np.array([r[2] for r in rows], float)
        self.sb_bound = np.array([r[3] for r in rows], float)
        self._ar = np.arange(N)
        # where B_k goes in propagate's [Gamma | omega]: stage k + 1, row a, column k nu + b
        k, a, b = np.meshgrid(np.arange(N), np.arange(nx), np.arange(nu), indexing="ij")
        self._bi_stage, self._bi_row, self._bi_col = (k + 1).ravel(), a.ravel(), (k * nu + b).ravel()
        self._lb, self._ub = L.lb[self.ind], L.ub[self.ind]
        self.e = np.zeros(self.ny)
        if L.i_sterm is not None:
            self.e[int(np.flatnonzero(self.ind == L.i_sterm)[0])] = L.slack_scale  # (in the units of w)
        self.q_slack = L.q_const[self.ind[self.nU:]]
        self._no_rows, self._no_rhs = np.zeros((0, self.ny)), np.zeros(0)

    def propagate(self, x0: np.ndarray, A: np.ndarray, B: np.ndarray,
                  c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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

    def _input_cost(self, refs: References | None) -> np.ndarray | None:
        """The sparse QP's linear cost on the inputs ``(N nu,)`` for ``refs`` (None when it is zero)."""
        L = self.layout
        if refs is None or (refs.zero and L.R_delta is None):
            return None
        return L.cost_vector(refs)[L.iu].reshape(-1)

    def build(self, data: StageData, refs: References | None = None,
              stage_terms: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[ConicQP, Any]:
        """The condensed :class:`~ltvmpc.qp.ConicQP` (dense arrays) and the basis ``(Gamma, omega)`` for
        :meth:`expand`, from one step's stage data and references (default zero). ``stage_terms = (H (N, nz,
        nz), g (N, nz))``, ``nz = nx + nu``, add ``1/2 z_k' H_k z_k + g_k' z_k`` on ``z_k = [x_k; u_k]`` per stage
        (an output cost's Gauss-Newton terms, :meth:`ltvmpc.outputs.OutputCost.terms`)."""
        L = self.layout
        N, nx, nu, ng, nU, nb = L.N, L.nx, L.nu, L.ng, self.nU, L.n_blocks
        Gam, om = self.propagate(data.x0, data.A, data.B, data.c)
        Gf = Gam.reshape((N + 1) * nx, nU)
        WG = self.W @ Gf
        H = self.H_const.copy()
        H[:nU, :nU] += Gf.T @ WG
        q = np.empty(self.ny)
        xr = None if refs is None or refs.zero else refs.x
        q[:nU] = (om.reshape(-1) if xr is None else (om - xr).reshape(-1)) @ WG
        qu = self._input_cost(refs)
        if qu is not None:
            q[:nU] += qu
        q[nU:] = self.q_slack
        if stage_terms is not None:  # z_k = M_k U + m_k with M_k = [Gamma_k; E_k], m_k = [omega_k; 0]
            Hs, gs = stage_terms
            M = np.zeros((N, nx + nu, nU))
            M[:, :nx] = Gam[:N]
            for i in range(nu):
                M[self._ar, nx + i, self._ar * nu + i] = 1.0
            HM = np.einsum("kij,kjc->kic", Hs, M)
            H[:nU, :nU] += np.einsum("kia,kib->ab", M, HM)
            q[:nU] += np.einsum("kia,ki->a", M, np.einsum("kij,kj->ki", Hs[:, :, :nx], om[:N]) + gs)        # path rows: C_k (Gamma_k U + omega_k) + D_k u_k <= d_k + alpha s (block N: x_N and u_{N-1})
        G = np.empty((L.m_in, self.ny))
        Gp = G[:L.m_path, :nU].reshape(nb, ng, nU)  # a view: the path rows' input columns
        np.einsum("jri,jik->jrk", data.C, Gam[:nb], out=Gp)
        Gp[:N].reshape(N, ng, N, nu)[self._ar, :, self._ar, :] += data.D[:N]
        if nb > N:
            Gp[N].reshape(ng, N, nu)[:, N - 1, :] += data.D[N]
        hp = data.d - np.einsum("jri,ji->jr", data.C, om[:nb])
        # state-bound rows: sign * x_jj[i] - alpha s <= bound
        st, si, sg = self.sb_stage, self.sb_state, self.sb_sign
        G[L.m_path:self.rate.start, :nU] = sg[:, None] * Gam[st, si]
        G[self.rate, :nU] = self.G_rate
        G[:, nU:] = self.G_slack
        h = np.concatenate([hp.reshape(-1), self.sb_bound - sg * om[st, si],
                            L.rate_rhs(L.zero_references if refs is None else refs)])
        cones = []
        if L.i_w.size:
            Lt = L.L_terminal_t
            F = np.zeros((nx, self.ny))
            F[:, :nU] = Lt @ Gam[N]
            f = Lt @ (om[N] if xr is None else om[N] - xr[N])
            cones.append(SecondOrderCone(F=F, f=f, e=self.e, d=L.terminal_level))  # (cone only with beta)
        qp = ConicQP(H, q, np.zeros((0, self.ny)), np.zeros(0), G, h, self._lb, self._ub, cones)
        qp.dense = True
        return qp, (Gam, om)

    def from_values(self, values: Any, refs: References | None = None,
                    polygon: tuple[Any, float] | None = None) -> tuple[ConicQP, Any]:
        """The condensed QP and its basis from :meth:`ltvmpc.compiled.CompiledStep.condensed`'s arrays
        ``(H, q, G, h[, F, f], Gamma, omega)`` (``q`` with the state references' term but without the
        inputs' linear cost, and ``h`` with the rate rows' constant rhs: both are completed here).

        ``polygon = (facets, scale)`` says that ``G, h`` end with the terminal ellipse's inscribed polygon
        rows for ``facets``; they become the QP's :meth:`~ltvmpc.qp.ConicQP.linear_part` for that count."""
        L = self.layout
        N, nx = L.N, L.nx
        H, q, G, h = values[:4]
        G_lin = h_lin = None
        if polygon is None and G.shape[0] != L.m_in:
            raise ShapeError(f"condensed values have {G.shape[0]} rows in G, expected {L.m_in} (rows followed by "
                             f"polygon rows need polygon=(facets, scale))")
        if L.rate0[0].size and refs is not None:
            h[self.rate] = L.rate_rhs(refs)
        if polygon is not None:
            G_lin, h_lin = G, h
            G, h = G[:L.m_in], h[:L.m_in]
        qu = self._input_cost(refs)
        if qu is not None:
            q[:self.nU] += qu
        cones = []
        if L.i_w.size:
            F, f = values[4:6]
            cones.append(SecondOrderCone(F=F, f=f, e=self.e, d=L.terminal_level))  # (cone only with beta)
        Gam, om = values[-2:]
        qp = ConicQP(H, q, self._no_rows, self._no_rhs, G, h, self._lb, self._ub, cones)
        qp.dense = True
        if polygon is not None:
            assert G_lin is not None and h_lin is not None
            qp.set_linear_part(polygon[0], G_lin, h_lin, 1.0 - polygon[1])
        return qp, (Gam.reshape(N + 1, nx, self.nU), om.reshape(N + 1, nx))

    def expand(self, y: np.ndarray, basis: Any, refs: References | None = None) -> np.ndarray:
        """The sparse QP's ``z`` from the condensed solution ``y``, :meth:`build`'s basis and the references."""
        L = self.layout
        Gam, om = basis
        U = y[:self.nU]
        X = Gam @ U + om
        z = np.empty(L.n)
        z[L.ix] = X
        z[self.ind] = y
        if L.i_w.size:
            xN = X[-1] if refs is None or refs.zero else X[-1] - refs.x[L.N]
            z[L.i_w] = L.L_terminal_t @ xN
        return z

    def restrict(self, z: np.ndarray | None) -> np.ndarray | None:
        """The free part ``y`` of a full vector ``z`` (e.g. a warm start)."""
        return None if z is None else z[self.ind]

    def condense(self, qp: ConicQP) -> tuple[ConicQP, np.ndarray, np.ndarray]:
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
