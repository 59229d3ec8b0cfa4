"""Sparse horizon QP of the LTV-MPC with a fixed sparsity pattern, built from stage-wise data.

Decision vector (``N`` stages, interleaved for a banded KKT system)::

    z = [x_0, u_0, x_1, u_1, ..., x_{N-1}, u_{N-1}, x_N,  s_stage, s_term,  w]

* ``s_stage (N)``: one slack per stage ``j``, shared by the soft path rows of stage ``j`` (``g_r <= s_j``), the
  soft bounds of the state it leads to (``lb - s_j <= x_{j+1} <= ub + s_j``) and, for ``j = N-1``, the soft
  terminal rows; its penalty is on the stage's largest violation (an L-infinity norm, still an exact
  penalty: its dual is the L1 norm of the stage's multipliers, far below ``slack_weight``). One shared slack
  instead of one per row cuts the QP from ``N (nx + nu) + N (n_soft + n_bounded) + ...`` to
  ``N (nx + nu + 1) + ...`` variables (N = 7 UAM: 68 -> 47),
* ``s_term (1)``: slack of the terminal ellipse ``sqrt((x_N - x_ref_N)' P (x_N - x_ref_N)) <= sqrt(beta) + s``,
* ``w (nx)``: terminal auxiliary ``w = L' (x_N - x_ref_N) / ell`` with ``P = L L'`` (an equality row), so the
  cone ``||w|| <= (sqrt(beta) + s) / ell`` and its inscribed polygon act on ``w`` with unit normals; without
  ``w`` OSQP stalls on most first steps. ``ell = sqrt(eig_max(P))`` when that exceeds
  :data:`TERMINAL_SCALING_FROM` (100), else 1.

Slacks enter the QP scaled, as ``s / slack_scales`` (see :class:`HorizonQP`); :meth:`HorizonQP.unpack`
returns them in row units (the terminal one in ``sqrt(P)`` units, ``s`` above). The stage slacks use
``slack_scale``, the terminal one ``slack_scale * ell``. The division by ``ell`` is the QP's scaling of the
terminal set, where it is needed: without it, a terminal weight with a large eigenvalue (a weakly
controllable mode) puts coefficients of ``sqrt(eig_max(P))`` into the rows of ``w`` and makes the terminal
slack variable that many times larger than a state-unit distance, and interior-point solvers call feasible
QPs infeasible (on a two-mode model with ``cond(P) = 3.6e8`` Clarabel did on 50 of 50 steps, see
``tests/test_conditioning.py``; PIQP on random problems of ``solvers_bench/random_problems.py`` with
``cond(P)`` from 5e6, see ``tests/test_random_problems.py``). Scaled, every row of the terminal set has coefficients of order one and the
terminal slack is a distance in state units; the optimum is unchanged (a change of variables and a
positive row scaling).

Every slack is >= 0 and costs ``slack_weight * s + slack_quadratic * s^2 / 2``. The L1 part is an exact
penalty (slacks are zero whenever the hard problem is feasible and the weight exceeds the constraint's
multiplier); the small quadratic part has zero slope at ``s = 0``, so it keeps that exactness while giving
the slack block curvature (ProxQP and OSQP converge much better with it). Input bounds, hard state bounds,
hard path rows and input-rate bounds are never relaxed.

Rows: equality ``x_0 = x_meas``, ``x_{j+1} - A_j x_j - B_j u_j = c_j``, ``w - L' x_N / ell = -L' x_ref_N / ell``;
inequality, the path rows of the :class:`~ltvmpc.stages.StageData` ``C_k x_k + D_k u_k <= d_k (+ s)``, the
state bounds, the input-rate rows ``+-(u_k - u_{k-1}) <= du_max``.

References (:class:`~ltvmpc.stages.References`) change only vectors: ``q``, the ``w`` row's right-hand side
and the rate rows' right-hand side at stage 0. The pattern (CSC ``indices``/``indptr``) is computed once in
the constructor; :meth:`HorizonQP.assemble` only writes the stage data's values into preallocated arrays.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike

from .exceptions import ShapeError
from .ocp import path_row_slack, state_bound_slack
from .qp import ConicQP, SecondOrderCone
from .stages import References, StageData
from .weights import uniform

if TYPE_CHECKING:
    from .models.base import Model

#: Hessian weight on the terminal auxiliary ``w`` (see :class:`HorizonQP`).
W_REGULARIZATION = 1e-9
#: ``sqrt(eig_max(P))`` above which the terminal set is written in state-distance units (see the module
#: docstring). Below it the rows stay in ``sqrt(P)`` units: there they are well scaled, and OSQP's and
#: ProxSuite's convergence on the shipped examples was tuned to them (scaled at every size, OSQP failed the
#: paper's case 1 and fell back on 90 cart-pole steps).
TERMINAL_SCALING_FROM = 100.0


def _csc_pattern(rows: np.ndarray, cols: np.ndarray,
                 shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """CSC structure of a COO pattern and the permutation taking COO-ordered values to CSC ``data``."""
    m = sp.coo_matrix((np.arange(1, rows.size + 1, dtype=float), (rows, cols)), shape=shape).tocsc()
    m.sort_indices()
    if m.nnz != rows.size:
        raise AssertionError("duplicate entries in a fixed QP pattern")
    perm = m.data.astype(np.int64) - 1
    return m.indices.copy(), m.indptr.copy(), perm


class HorizonQP:
    """Fixed-pattern sparse QP of an ``N``-stage horizon of a :class:`~ltvmpc.models.Model`, built from
    :class:`~ltvmpc.stages.StageData` and :class:`~ltvmpc.stages.References`.

    Parameters
    ----------
    model : Model
        Provides sizes, bounds and the soft-row mask.
    horizon : int
        Number of stages ``N``.
    Q (nx, nx) or (N, nx, nx), R (nu, nu) or (N, nu, nu) : arrays
        Stage weights on ``x_k - x_ref_k`` and ``u_k - u_ref_k`` (held, or stage ``k``'s ``Q[k]``, ``R[k]``;
        validated by the caller, e.g. :func:`~ltvmpc.weights.stage_weights`). They change later by
        :meth:`set_weights` (values only: the pattern holds every entry of each stage block).
    P_terminal (nx, nx) : array
        Terminal weight matrix ``P``; the terminal cost is ``sigma (x_N - x_ref_N)' P (x_N - x_ref_N)``.
    sigma : float
        Terminal cost scale.
    beta : float or None
        Terminal ellipse level ``(x_N - x_ref_N)' P (x_N - x_ref_N) <= beta`` (soft); ``None`` for none.
    slack_weight : float
        L1 penalty on every slack.
    slack_quadratic : float
        Quadratic penalty ``s^2 / 2`` weight on every slack (>= 0).
    slack_scale : float
        The QP variable of each stage slack is ``s / slack_scale`` (a change of variables that leaves the
        optimum unchanged; 0.1 keeps the slack duals near the size of the other duals, which OSQP needs to
        converge). The terminal slack's factor grows with ``sqrt(eig_max(P_terminal))`` beyond 100 (see the
        module docstring); the per-slack factors are :attr:`slack_scales`.
    R_delta (nu, nu) : array, optional
        Input-rate weight: adds ``(u_k - u_{k-1})' R_delta (u_k - u_{k-1})`` per stage, ``u_{-1}`` the
        references' ``u_prev``.
    du_max (nu,) : array, optional
        Hard input-rate bound ``|u_k - u_{k-1}| <= du_max`` (``inf`` = none for that input).
    soft_state (nx,) : array of bool, optional
        Which state bounds are soft (exact L1 penalty); hard ones are never relaxed. Default: the model's
        :attr:`~ltvmpc.models.Model.soft_state_bounds`.
    terminal_rows : bool
        Also impose the path rows at the terminal state ``x_N`` (with the last input ``u_{N-1}`` held).
    cross_terms : bool
        Hold each stage's ``x_k``-``u_k`` Hessian block in the pattern (zero here; an output cost's
        Gauss-Newton term ``S_k`` is written there per step, :mod:`ltvmpc.outputs`).
    """

    def __init__(self, model: Model, horizon: int, Q: np.ndarray, R: np.ndarray, P_terminal: np.ndarray,
                 sigma: float, beta: float | None, slack_weight: float, slack_quadratic: float = 1.0,
                 slack_scale: float = 0.1, R_delta: np.ndarray | None = None, du_max: np.ndarray | None = None,
                 soft_state: np.ndarray | None = None, terminal_rows: bool = False, cross_terms: bool = False) -> None:
        self.model = model
        nx, nu, N, ng = model.nx, model.nu, int(horizon), model.ng
        self.nx, self.nu, self.N, self.ng = nx, nu, N, ng
        Q, R = np.asarray(Q, float), np.asarray(R, float)
        #: stage weights ``(N, nx, nx)``, ``(N, nu, nu)`` (read-only; :meth:`set_weights` replaces them)
        self.Q_stages = np.broadcast_to(Q, (N, nx, nx)) if Q.ndim == 2 else Q
        self.R_stages = np.broadcast_to(R, (N, nu, nu)) if R.ndim == 2 else R
        self.P_terminal = P_terminal
        self._built, self.weights_as_built = (self.Q_stages, self.R_stages), True
        self.sigma, self.beta, self.slack_weight = float(sigma), beta, float(slack_weight)
        self.slack_quadratic = float(slack_quadratic)
        self.slack_scale = float(slack_scale)
        self.R_delta = None if R_delta is None else np.asarray(R_delta, float)
        self.du_max = None if du_max is None else np.asarray(du_max, float)
        self.soft_state = (np.asarray(model.soft_state_bounds, bool) if soft_state is None
                           else np.asarray(soft_state, bool).reshape(nx))
        self.terminal_rows = bool(terminal_rows) and ng > 0
        self.cross_terms = bool(cross_terms)
        #: number of path-row blocks: one per stage, plus the terminal block
        self.n_blocks = N + (1 if self.terminal_rows else 0)
        stride = nx + nu
        self.nw = N * stride + nx
        self.ix = (np.arange(N + 1)[:, None] * stride + np.arange(nx)[None, :])  # (N+1, nx)
        self.iu = (np.arange(N)[:, None] * stride + nx + np.arange(nu)[None, :])  # (N, nu)

        soft = np.flatnonzero(model.soft_constraints)
        self.soft_rows = soft
        self.n_soft = soft.size
        bounded = np.flatnonzero(np.isfinite(model.x_lb) | np.isfinite(model.x_ub))
        self.bounded = bounded
        #: state-bound rows ``sign x_stage[state] <= bound`` as ``(stage 1..N, state, sign, bound, soft)``; a
        #: model in scaled variables (:class:`~ltvmpc.scaling.ScaledModel`) gives ``state_bound_scale`` (its
        #: ``x_scale``), by which each row is multiplied (``sign = +-x_scale``), so that a soft bound's slack
        #: and its penalty stay in the state's physical units
        scale = getattr(model, "state_bound_scale", None)
        c = np.ones(nx) if scale is None else np.asarray(scale, float).reshape(nx)
        self.state_rows = [(jj, int(i), sign * c[i], float(bound * c[i]), bool(self.soft_state[i]))
                           for jj in range(1, N + 1) for i in bounded
                           for sign, bound in ((1.0, model.x_ub[i]), (-1.0, -model.x_lb[i])) if np.isfinite(bound)]
        n_ss = N if (self.n_soft or any(r[4] for r in self.state_rows)) else 0
        n_st = 1 if beta is not None else 0
        self.i_sstage = self.nw + np.arange(n_ss)
        self.i_sterm = self.nw + n_ss if n_st else None
        self.n_slack = n_ss + n_st
        self.slacks = slice(self.nw, self.nw + self.n_slack)
        # terminal auxiliary w = L' (x_N - x_ref_N) / ell: the cone acts on w with unit normals (well conditioned)
        self.i_w = self.nw + self.n_slack + np.arange(nx) if n_st else np.zeros(0, dtype=np.int64)
        self.n = self.nw + self.n_slack + self.i_w.size
        #: ``ell``, the scale of the terminal set: ``sqrt(eig_max(P_terminal)) = ||L'||_2`` when that exceeds
        #: :data:`TERMINAL_SCALING_FROM`, else 1 (and 1 without an ellipse); see the module docstring
        root = float(np.sqrt(np.linalg.eigvalsh(P_terminal).max())) if n_st else 1.0
        self.terminal_norm = root if root > TERMINAL_SCALING_FROM else 1.0
        #: ``L' / ell`` with ``P = L L'``: ``w = L_terminal_t (x_N - x_ref_N)``, ``||w|| <= terminal_level``
        self.L_terminal_t = self._cholesky_t(P_terminal) / self.terminal_norm if n_st else None
        #: ``sqrt(beta) / ell``: the terminal cone's level in the units of ``w``
        self.terminal_level = float(np.sqrt(beta)) / self.terminal_norm if n_st and beta is not None else 0.0
        #: ``(n_slack,)`` factor of each slack's QP variable: ``s = slack_scales * z[slacks]`` in row units
        #: (stage slacks ``slack_scale``; the terminal one ``slack_scale * ell``, see the module docstring)
        self.slack_scales = np.full(self.n_slack, self.slack_scale)
        if n_st:
            self.slack_scales[-1] = self.slack_scale * self.terminal_norm
        #: inputs with a finite rate bound
        self.rate_inputs = (np.zeros(0, dtype=np.int64) if self.du_max is None
                            else np.flatnonzero(np.isfinite(self.du_max)))

        self._P_dense = None
        self._build_cost()
        self._build_bounds()
        self._build_equality_pattern()
        self._build_inequality_pattern()
        self._build_cones()
        self._build_gathers()
        #: the all-zero references, shared by the steps that pass none (never modified)
        self.zero_references = self.references()
        for a in (self.zero_references.x, self.zero_references.u, self.zero_references.u_prev):
            a.setflags(write=False)

    @staticmethod
    def _cholesky_t(P: np.ndarray) -> np.ndarray:
        try:
            return np.linalg.cholesky(P).T
        except np.linalg.LinAlgError as exc:
            from .exceptions import ConfigurationError
            raise ConfigurationError(f"terminal weight P must be positive definite for the terminal ellipse, "
                                     f"got eigenvalues {np.linalg.eigvalsh(P)}") from exc

    # ------------------------------------------------------------------ references
    def references(self, x_ref: ArrayLike | None = None, u_ref: ArrayLike | None = None,
                   u_prev: ArrayLike | None = None) -> References:
        """Validated :class:`~ltvmpc.stages.References`: ``x_ref`` ``(nx,)`` or ``(N+1, nx)``, ``u_ref``
        ``(nu,)`` or ``(N, nu)``, ``u_prev (nu,)``; ``None`` means zero. Raises
        :class:`~ltvmpc.exceptions.ShapeError` / :class:`~ltvmpc.exceptions.NonFiniteError` naming the argument."""
        N, nx, nu = self.N, self.nx, self.nu
        X = References.stack(x_ref, "x_ref", N + 1, nx)
        U = References.stack(u_ref, "u_ref", N, nu)
        up = References.stack(u_prev, "u_prev", 1, nu)
        zero = (X is None or not X.any()) and (U is None or not U.any())
        return References(np.zeros((N + 1, nx)) if X is None else X, np.zeros((N, nu)) if U is None else U,
                          np.zeros(nu) if up is None else up[0], zero)

    # ------------------------------------------------------------------ constant parts
    def _build_cost(self) -> None:
        N, n = self.N, self.n
        rows, cols, vals = [], [], []

        def block(idx_a: np.ndarray, M: np.ndarray, idx_b: np.ndarray | None = None) -> None:
            idx_b = idx_a if idx_b is None else idx_b
            r, c = np.meshgrid(idx_a, idx_b, indexing="ij")
            rows.append(r.ravel())
            cols.append(c.ravel())
            vals.append(M.ravel())

        for j in range(N):
            block(self.ix[j], 2.0 * self.Q_stages[j])
            block(self.iu[j], 2.0 * self.R_stages[j])
        n_QR = sum(r.size for r in rows)  # (the stage weights' entries come first)
        if self.R_delta is not None:  # (u_k - u_{k-1})' Rd (u_k - u_{k-1}), u_{-1} a constant (linear term)
            Rd2 = 2.0 * self.R_delta
            for j in range(N):
                block(self.iu[j], Rd2 * (2.0 if j + 1 < N else 1.0))
                if j:
                    block(self.iu[j], -Rd2, self.iu[j - 1])
                    block(self.iu[j - 1], -Rd2, self.iu[j])
        if self.cross_terms:  # the x_k-u_k blocks of an output cost (values per step)
            for j in range(N):
                block(self.ix[j], np.zeros((self.nx, self.nu)), self.iu[j])
                block(self.iu[j], np.zeros((self.nu, self.nx)), self.ix[j])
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
            vals.append(self.slack_quadratic * self.slack_scales ** 2)
        self.P = sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))
        self.P.sum_duplicates()
        self.P.sort_indices()
        # where each stage weight entry sits in P.data, and P's data without them (set_weights adds them back)
        r_all, c_all, v_all = (np.concatenate(a) for a in (rows, cols, vals))
        self._P_keys = np.repeat(np.arange(n), np.diff(self.P.indptr)) * n + self.P.indices  # (sorted CSC: increasing)
        self._P_pos = self.hessian_positions(r_all[:n_QR], c_all[:n_QR])
        rc = sp.csc_matrix((v_all[n_QR:], (r_all[n_QR:], c_all[n_QR:])), shape=(n, n)).tocoo()
        base = np.zeros(self._P_keys.size)
        np.add.at(base, self.hessian_positions(rc.row, rc.col), rc.data)
        self._P_base = base
        #: the linear cost's constant part ``(n,)``: the slacks' weights (the references add to it per step)
        self.q_const = np.zeros(n)
        self.q_const[self.slacks] = self.slack_weight * self.slack_scales
        self._Pm2 = -2.0 * self.sigma * self.P_terminal
        self._linear_weights()

    def hessian_positions(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """Where the entries ``(rows[i], cols[i])`` of :attr:`P` sit in its CSC ``data`` (each must be in the
        pattern: ValueError otherwise)."""
        n, keys = self.n, self._P_keys
        want = np.asarray(cols, np.int64) * n + np.asarray(rows, np.int64)
        at = np.minimum(np.searchsorted(keys, want), keys.size - 1)
        if not np.array_equal(keys[at], want):
            raise ValueError("an entry outside the horizon QP's Hessian pattern")
        return at

    def _linear_weights(self) -> None:
        """The linear cost's factors ``-2 Q_k``, ``-2 R_k`` (one matrix when every stage has the same)."""
        self.uniform_weights = uniform(self.Q_stages) and uniform(self.R_stages)
        self._Qm2 = -2.0 * (self.Q_stages[0] if self.uniform_weights else self.Q_stages)
        self._Rm2 = -2.0 * (self.R_stages[0] if self.uniform_weights else self.R_stages)

    def set_weights(self, Q: np.ndarray | None = None, R: np.ndarray | None = None) -> bool:
        """Replace the stage weights by validated stacks ``Q (N, nx, nx)``, ``R (N, nu, nu)`` (None: kept).

        Only values change: :attr:`P` becomes a new matrix of the same pattern (so a backend that keeps a
        factorisation sees a new Hessian) and the linear cost's factors are rebuilt; the constraint rows are
        untouched. Returns whether anything changed (equal weights keep :attr:`P` as it is)."""
        Qn = self.Q_stages if Q is None else np.asarray(Q, float)
        Rn = self.R_stages if R is None else np.asarray(R, float)
        if np.array_equal(Qn, self.Q_stages) and np.array_equal(Rn, self.R_stages):
            return False
        self.Q_stages, self.R_stages = Qn, Rn
        #: whether the weights are those the layout was built with (a compiled condensed map holds those)
        self.weights_as_built = bool(np.array_equal(Qn, self._built[0]) and np.array_equal(Rn, self._built[1]))
        data = self._P_base.copy()
        data[self._P_pos] += 2.0 * np.concatenate([np.concatenate([Qn[j].ravel(), Rn[j].ravel()])
                                                   for j in range(self.N)])
        self.P = sp.csc_matrix((data, self.P.indices, self.P.indptr), shape=self.P.shape)
        self._P_dense = None
        self._linear_weights()
        return True

    def _build_bounds(self) -> None:
        m = self.model
        self.lb = np.full(self.n, -np.inf)
        self.ub = np.full(self.n, np.inf)
        self.lb[self.iu.ravel()] = np.tile(m.u_lb, self.N)
        self.ub[self.iu.ravel()] = np.tile(m.u_ub, self.N)
        self.lb[self.slacks] = 0.0

    def _build_equality_pattern(self) -> None:
        nx, nu, N = self.nx, self.nu, self.N
        j = np.arange(N)[:, None, None]
        a = np.arange(nx)[None, :, None]
        r_id = np.arange((N + 1) * nx)
        c_id = self.ix.ravel()
        r_A = ((j + 1) * nx + a + 0 * np.arange(nx)[None, None, :]).ravel()
        c_A = np.broadcast_to(self.ix[:N][:, None, :], (N, nx, nx)).ravel()
        r_B = ((j + 1) * nx + a + 0 * np.arange(nu)[None, None, :]).ravel()
        c_B = np.broadcast_to(self.iu[:, None, :], (N, nx, nu)).ravel()
        r_w = c_w = r_L = c_L = np.zeros(0, dtype=np.int64)
        v_L: np.ndarray = np.zeros(0)
        if self.i_w.size:  # w - L' x_N / ell = -L' x_ref_N / ell (L_terminal_t holds L' / ell)
            r_w = (N + 1) * nx + np.arange(nx)
            c_w = self.i_w
            r_L = np.repeat(r_w, nx)
            c_L = np.tile(self.ix[N], nx)
            assert self.L_terminal_t is not None  # (terminal coordinates exist exactly when i_w does)
            v_L = -self.L_terminal_t.ravel()
        rows = np.concatenate([r_id, r_A, r_B, r_w, r_L])
        cols = np.concatenate([c_id, c_A, c_B, c_w, c_L])
        self.m_eq = (N + 1) * nx + self.i_w.size
        self._eq_rows, self._eq_cols = rows, cols
        self._eq_indices, self._eq_indptr, self._eq_perm = _csc_pattern(rows, cols, (self.m_eq, self.n))
        self._eq_vals = np.empty(rows.size)
        self._eq_vals[:r_id.size] = 1.0
        nconst = r_id.size + r_A.size + r_B.size
        self._eq_vals[nconst:nconst + r_w.size] = 1.0
        self._eq_vals[nconst + r_w.size:] = v_L
        self._eq_slice_A = slice(r_id.size, r_id.size + r_A.size)
        self._eq_slice_B = slice(r_id.size + r_A.size, nconst)

    def _build_inequality_pattern(self) -> None:
        """Rows of ``G z <= h``, in order: the path-row blocks (``block * ng + row``; block ``N`` on ``x_N`` and
        ``u_{N-1}``), the state-bound rows (:attr:`state_rows`), the input-rate rows."""
        nx, nu, N, ng, nb = self.nx, self.nu, self.N, self.ng, self.n_blocks
        j = np.arange(nb)[:, None, None]
        r = np.arange(ng)[None, :, None]
        ix_b = self.ix[:nb]  # block k's state: x_k (block N: x_N)
        iu_b = self.iu[np.minimum(np.arange(nb), N - 1)]  # block k's input: u_k (block N: u_{N-1})
        r_Gx = (j * ng + r + 0 * np.arange(nx)[None, None, :]).ravel()
        c_Gx = np.broadcast_to(ix_b[:, None, :], (nb, ng, nx)).ravel()
        r_Gu = (j * ng + r + 0 * np.arange(nu)[None, None, :]).ravel()
        c_Gu = np.broadcast_to(iu_b[:, None, :], (nb, ng, nu)).ravel()
        rows: list[np.ndarray] = [r_Gx, r_Gu]
        cols: list[np.ndarray] = [c_Gx, c_Gu]
        vals_const: list[np.ndarray] = []
        h_const: list[float] = []
        alpha = self.slack_scale
        if self.i_sstage.size and self.n_soft:  # soft path rows of block k: the stage slack of ocp.path_row_slack
            blk = np.array([path_row_slack(k, N) for k in range(nb)], dtype=np.int64)
            rows.append((np.arange(nb)[:, None] * ng + self.soft_rows[None, :]).ravel())
            cols.append(np.repeat(self.i_sstage[blk], self.n_soft))
            vals_const.append(np.full(rows[-1].size, -alpha))
        row0 = int(nb * ng)
        for jj, i, sign, bound, soft in self.state_rows:  # soft: sign x - alpha s_{jj-1} <= bound (ocp's rule)
            rows.append(np.array([row0, row0] if soft else [row0]))
            cols.append(np.array([self.ix[jj, i], self.i_sstage[state_bound_slack(jj)]] if soft else [self.ix[jj, i]]))
            vals_const.append(np.array([sign, -alpha] if soft else [sign]))
            h_const.append(bound)
            row0 += 1
        self.m_state = len(self.state_rows)
        rate_rows0 = []  # rows of stage 0's rate bound: rhs du_max + sign u_prev per step
        du_max = self.du_max if self.du_max is not None else np.zeros(0)  # (rate_inputs is empty without it)
        for k in range(N):
            for i in self.rate_inputs.tolist():
                for sign in (1.0, -1.0):  # sign (u_k - u_{k-1}) <= du_max
                    if k:
                        rows.append(np.array([row0, row0]))
                        cols.append(np.array([self.iu[k, i], self.iu[k - 1, i]]))
                        vals_const.append(np.array([sign, -sign]))
                    else:
                        rows.append(np.array([row0]))
                        cols.append(np.array([self.iu[0, i]]))
                        vals_const.append(np.array([sign]))
                        rate_rows0.append((row0, int(i), sign))
                    h_const.append(float(du_max[i]))
                    row0 += 1
        in_rows, in_cols = np.concatenate(rows), np.concatenate(cols)
        self.m_in = row0
        self.m_path = nb * ng
        #: the input-rate rows of ``G`` (after the path and state-bound rows)
        self.rate_slice = slice(self.m_path + self.m_state, row0)
        #: the rate rows of stage 0, which read ``u_prev``: (their rows, their input indices)
        self.rate0 = (np.array([r[0] for r in rate_rows0], dtype=np.int64),
                       np.array([r[1] for r in rate_rows0], dtype=np.int64),
                       np.array([r[2] for r in rate_rows0], float))
        self._in_rows, self._in_cols = in_rows, in_cols
        self._in_indices, self._in_indptr, self._in_perm = _csc_pattern(in_rows, in_cols, (self.m_in, self.n))
        self._in_vals = np.empty(in_rows.size)
        self._in_slice_Gx = slice(0, r_Gx.size)
        self._in_slice_Gu = slice(r_Gx.size, r_Gx.size + r_Gu.size)
        self._in_vals[r_Gx.size + r_Gu.size:] = np.concatenate(vals_const) if vals_const else np.zeros(0)
        #: ``h``'s constant part ``(m_in,)`` (bounds' and rate rows'; the path rows' come from the stage data)
        self.h_base = np.zeros(self.m_in)
        self.h_base[self.m_path:] = np.asarray(h_const, float)

    def _build_cones(self) -> None:
        self.cones = []
        if self.beta is None:
            return
        F = sp.csc_matrix((np.ones(self.nx), (np.arange(self.nx), self.i_w)), shape=(self.nx, self.n))
        e = np.zeros(self.n)
        e[self.i_sterm] = self.slack_scale  # (s / ell in the units of w: slack_scales[-1] / terminal_norm)
        self.cones.append(SecondOrderCone(F=F, f=np.zeros(self.nx), e=e, d=self.terminal_level))

    def entries(self, which: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, tuple[int, int]]:
        """The fixed pattern of ``A`` (``which="eq"``) or ``G`` (``"in"``) as the layout defines it:
        ``(rows, cols, values, positions, shape)``, one entry per nonzero, with ``positions`` the entry's index
        in the QP's CSC data and ``values`` the constant ones (entries written per step hold no meaning)."""
        if which == "eq":
            rows, cols, vals, perm, shape = self._eq_rows, self._eq_cols, self._eq_vals, self._eq_perm, (self.m_eq, self.n)
        elif which == "in":
            rows, cols, vals, perm, shape = self._in_rows, self._in_cols, self._in_vals, self._in_perm, (self.m_in, self.n)
        else:
            raise ValueError(f"which must be 'eq' or 'in', got {which!r}")
        positions = np.empty(perm.size, dtype=np.int64)
        positions[perm] = np.arange(perm.size)
        return rows, cols, vals, positions, shape

    # ------------------------------------------------------------------ per-step values
    def _build_gathers(self) -> None:
        """Index maps taking every value of the QP's ``A``/``G`` data and ``b``/``h`` from one vector
        ``[StageData.flat, x0, constants]`` (one gather each per step instead of a write per block)."""
        N, nx, nu, ng, nb = self.N, self.nx, self.nu, self.ng, self.n_blocks
        sizes = [N * nx * nx, N * nx * nu, N * nx, nb * ng * nx, nb * ng * nu, nb * ng]
        oA, oB, oc, oC, oD, od, F = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64).tolist()
        #: entries of the flat stage data ``[A, B, c, C, D, d]`` (:attr:`StageData.flat`)
        self.flat_size = F
        # equality data, all negated once per step (the stage values enter as -A, -B): constants stored negated
        ev = self._eq_vals.copy()
        eq_src = np.empty(ev.size, dtype=np.int64)
        is_a = np.zeros(ev.size, bool)
        is_a[self._eq_slice_A] = True
        is_b = np.zeros(ev.size, bool)
        is_b[self._eq_slice_B] = True
        eq_src[self._eq_slice_A] = oA + np.arange(sizes[0])
        eq_src[self._eq_slice_B] = oB + np.arange(sizes[1])
        consts, base = [], F + nx
        const_eq = ~(is_a | is_b)
        eq_src[const_eq] = base + np.arange(const_eq.sum())
        consts.append(-ev[const_eq])
        base += int(const_eq.sum())
        iv = self._in_vals.copy()
        in_src = np.empty(iv.size, dtype=np.int64)
        stage = np.zeros(iv.size, bool)
        stage[self._in_slice_Gx] = stage[self._in_slice_Gu] = True
        in_src[self._in_slice_Gx] = oC + np.arange(sizes[3])
        in_src[self._in_slice_Gu] = oD + np.arange(sizes[4])
        in_src[~stage] = base + np.arange((~stage).sum())
        consts.append(iv[~stage])
        base += int((~stage).sum())
        # b = [x0, c, b_w (zero here; set per step for nonzero references)], h = [d, constant rows]
        zero = base
        consts.append(np.zeros(1))
        base += 1
        b_src = np.concatenate([F + np.arange(nx), oc + np.arange(sizes[2]), np.full(self.i_w.size, zero)])
        h_rest = self.h_base[self.m_path:]
        h_src = np.concatenate([od + np.arange(sizes[5]), base + np.arange(h_rest.size)])
        #: where ``b`` and then ``h`` are gathered from the stage-value vector ``ext`` (one gather)
        self.bh_src = np.concatenate([b_src, h_src]).astype(np.int64)  # b and h in one gather
        consts.append(h_rest)
        #: stage 0's rows in the flat vector: C_0 (ng, nx), D_0 (ng, nu), d_0 (ng,)
        self._row0 = (slice(oC, oC + ng * nx), slice(oD, oD + ng * nu), slice(od, od + ng))
        #: the ``A`` (equality) and ``G`` (inequality) data gathered from ``ext``, in CSC order
        self.eq_take = eq_src[self._eq_perm]
        self.in_take = in_src[self._in_perm]
        #: the constants at the end of ``ext`` (after the flat data and ``x0``)
        self.consts = np.concatenate(consts)

    def assemble(self, data: StageData, refs: References | None = None) -> ConicQP:
        """One step's :class:`~ltvmpc.stages.StageData` and references in the fixed pattern: the
        :class:`~ltvmpc.qp.ConicQP` (references default zero)."""
        refs = self.zero_references if refs is None else refs
        flat = data.flat_values()
        if flat.size != self.flat_size:
            raise ShapeError(f"stage data have {flat.size} values, expected {self.flat_size} for this horizon QP")
        ext = np.concatenate([flat, data.x0, self.consts])
        bh = ext[self.bh_src]
        b, h = bh[:self.m_eq], bh[self.m_eq:]
        if self.i_w.size and not refs.zero:
            assert self.L_terminal_t is not None  # (terminal coordinates exist exactly when i_w does)
            b[self.m_eq - self.i_w.size:] = -self.L_terminal_t @ refs.x[self.N]
        if self.rate0[0].size:
            h[self.rate_slice] = self.rate_rhs(refs)
        eq_take, in_take = self.eq_take, self.in_take

        def A_data() -> np.ndarray:
            a = ext[eq_take]
            return np.negative(a, out=a)

        # the CSC data of A and G are gathered on first use (the riccati backend reads ext instead)
        qp = ConicQP(self.P, self.cost_vector(refs), (A_data, self._eq_indices, self._eq_indptr, (self.m_eq, self.n)),
                     b, (lambda: ext[in_take], self._in_indices, self._in_indptr, (self.m_in, self.n)), h,
                     self.lb, self.ub, self.cones, structure=self)
        qp.stage_values = ext
        return qp

    def rate_rhs(self, refs: References) -> np.ndarray:
        """Right-hand side of the input-rate rows: ``du_max``, with stage 0's rows measured from
        ``refs.u_prev`` (``du_max + sign u_prev``)."""
        h = self.h_base[self.rate_slice].copy()
        rows, inputs, signs = self.rate0
        h[rows - self.rate_slice.start] += signs * refs.u_prev[inputs]
        return h

    def zero_stage_data(self) -> StageData:
        """:class:`~ltvmpc.stages.StageData` of zeros in this layout's shapes: a QP of the fixed pattern (for a
        backend to set up its structure before the first step; the values are not meaningful)."""
        N, nx, nu, ng, nb = self.N, self.nx, self.nu, self.ng, self.n_blocks
        return StageData(np.zeros(nx), np.zeros((N, nx, nx)), np.zeros((N, nx, nu)), np.zeros((N, nx)),
                         np.zeros((nb, ng, nx)), np.zeros((nb, ng, nu)), np.zeros((nb, ng)))

    def stage0_rows(self, data: StageData, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Stage 0's path rows at the measured state as ``(Gu (ng, nu), h (ng,))`` with ``Gu u <= h``."""
        if data.rows0 is not None:
            return data.rows0
        flat = data.flat_values()
        sC, sD, sd = self._row0
        return flat[sD].reshape(self.ng, self.nu), flat[sd] - flat[sC].reshape(self.ng, self.nx) @ x0

    def cost_vector(self, refs: References | None = None) -> np.ndarray:
        """Linear cost ``q (n,)`` of the QP for the references (``-2 Q x_ref_k``, ``-2 R u_ref_k``,
        ``-2 sigma P x_ref_N``, ``-2 R_delta u_prev`` on ``u_0``, the slack penalties)."""
        q = self.q_const.copy()
        if refs is None or (refs.zero and self.R_delta is None):
            return q
        if not refs.zero:
            N = self.N
            if self.uniform_weights:
                q[self.ix[:N]] = refs.x[:N] @ self._Qm2  # Q symmetric: (-2 Q x)' = x' (-2 Q)
                q[self.iu] = refs.u @ self._Rm2
            else:
                q[self.ix[:N]] = np.einsum("kij,kj->ki", self._Qm2, refs.x[:N])
                q[self.iu] = np.einsum("kij,kj->ki", self._Rm2, refs.u)
            q[self.ix[N]] = self._Pm2 @ refs.x[N]
        if self.R_delta is not None:
            q[self.iu[0]] -= 2.0 * self.R_delta @ refs.u_prev
        return q

    def objective(self, z: np.ndarray, refs: References | None = None, q: np.ndarray | None = None) -> float:
        """Objective ``1/2 z'Pz + q'z`` of the sparse QP at ``z`` (whichever formulation solved it); ``q (n,)``
        the QP's linear cost if already built, else it is built for ``refs``."""
        if self._P_dense is None:
            self._P_dense = self.P.toarray() if self.n <= 200 else self.P  # dense products are faster when small
        if q is None:
            q = self.cost_vector(refs)
        return float(0.5 * z @ (self._P_dense @ z) + q @ z)

    def unpack(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Split a solution into ``X (N+1, nx)``, ``U (N, nu)`` and the slacks ``(n_slack,)`` in row units."""
        return z[self.ix], z[self.iu], self.slack_scales * z[self.slacks]

    def pack(self, X: np.ndarray, U: np.ndarray, slacks: np.ndarray | None = None,
             x_ref_N: np.ndarray | None = None) -> np.ndarray:
        """Inverse of :meth:`unpack` (slacks default 0, ``x_ref_N`` the terminal reference, default 0), e.g.
        to build a warm start."""
        z = np.zeros(self.n)
        z[self.ix] = X
        z[self.iu] = U
        if slacks is not None:
            z[self.slacks] = np.asarray(slacks, float) / self.slack_scales
        if self.i_w.size:
            z[self.i_w] = self.L_terminal_t @ (X[-1] if x_ref_N is None else X[-1] - x_ref_N)
        return z


from .condensed import Condensed  # noqa: E402  (moved to its own module; importable from here too)
