"""The sequential QP's merit function and rollout as one compiled CasADi function each.

``LTVMPC(iterations > 1)`` evaluates the exact-penalty merit of :func:`ltvmpc.sqp.merit_of` on the nonlinear
model two to eight times per step (the line search's trials and the plan's violation), each time simulating
the model along the inputs. In NumPy that is ``N`` calls of the model's ``step`` and ``constraints`` per
trial, which for the paper's model at N = 7 cost about 3 ms, 60x the whole one-iteration step. For a model
with a symbolic step (the models the compiled evaluation takes, :func:`~ltvmpc.compiled.supports_compilation`)
the same lines are built once as CasADi ``SX`` graphs and called through CasADi's function buffer:

* :meth:`CompiledMerit.rollout_merit`: ``(x0, U, D, references)`` to the states ``X`` simulated from ``x0``
  along ``U`` and their merit (the dynamics defect is zero by construction, as in the line search);
* :meth:`CompiledMerit.merit`: ``(X, U, D, references)`` to ``(merit, violation)`` of any trajectory, the
  dynamics defect included, as :func:`~ltvmpc.sqp.merit_of`.

The stage weights (and, with an output cost, its weights and references) are the functions' parameters, so
``step(Q=, R=, W=, y_ref=)`` changes them without a rebuild. The cost is :func:`ltvmpc.ocp.objective` with
``ops = casadi``, the slack rule :func:`~ltvmpc.ocp.path_row_slack`
and :func:`~ltvmpc.ocp.state_bound_slack`: the problem is stated once, and ``tests/test_sqp.py`` checks both
functions against the NumPy merit on random trajectories. Each :class:`CompiledMerit` also checks itself
once at construction, at a random point, against the model's numeric ``step`` and the NumPy merit: a model
whose numeric and symbolic steps disagree is refused with a :class:`~ltvmpc.exceptions.ModelError` (the
line search would otherwise simulate a model other than the plant's, silently).
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import TYPE_CHECKING, Any

import numpy as np

from .compiled import BufferedFunction
from .exceptions import ModelError
from .ocp import objective, path_row_slack, state_bound_slack

if TYPE_CHECKING:
    from .controller import LTVMPC
    from .stages import References


class CompiledMerit:
    """:func:`~ltvmpc.sqp.merit_of` and the model's rollout for one controller, compiled (see the module
    docstring). ``ctrl`` is an :class:`~ltvmpc.LTVMPC` whose model has a symbolic step and symbolic rows."""

    def __init__(self, ctrl: LTVMPC) -> None:
        import casadi as ca
        m, N = ctrl.model, ctrl.N
        nx, nu, nd = m.nx, m.nu, max(m.nd, 1)
        self.N, self.nx, self.nu, self.nd = N, nx, nu, nd
        self.ctrl = ctrl
        x0 = ca.SX.sym("x0", nx)
        X, U, D = ca.SX.sym("X", nx, N + 1), ca.SX.sym("U", nu, N), ca.SX.sym("D", nd, N)
        xr, ur, up = ca.SX.sym("xr", nx, N + 1), ca.SX.sym("ur", nu, N), ca.SX.sym("up", nu)
        # the stage weights are parameters (step(Q=, R=, W=) changes them at run time), each column one stage's
        # matrix (symmetric: CasADi's column-major reshape of a row-major flattening is the same matrix)
        Qp, Rp = ca.SX.sym("Q", nx * nx, N), ca.SX.sym("R", nu * nu, N)
        weights = {"Q_stages": [ca.reshape(Qp[:, k], nx, nx) for k in range(N)],
                   "R_stages": [ca.reshape(Rp[:, k], nu, nu) for k in range(N)]}
        params = [Qp, Rp]
        #: whether the merit holds the output cost (the controller's ``W``, with the model's symbolic outputs)
        self.outputs = ctrl.output_cost is not None
        ny = m.ny if self.outputs else 0
        Wp, yr = ca.SX.sym("W", ny * ny, N), ca.SX.sym("yr", ny, N)
        if self.outputs:
            weights["W_stages"] = [ca.reshape(Wp[:, k], ny, ny) for k in range(N)]
            params += [Wp, yr]
        w = SimpleNamespace(R_delta=ctrl.R_delta, sigma=ctrl.sigma, P=ctrl.P, slack_weight=ctrl.slack_weight,
                            slack_quadratic=ctrl.slack_quadratic, **weights)
        step = lambda x, u, d: ca.vertcat(*m.step_symbolic(x, u, d, ca))
        cols = [x0]
        for j in range(N):
            cols.append(step(cols[-1], U[:, j], D[:, j]))
        Xr = ca.horzcat(*cols)
        merit_r, _ = self._merit(ctrl, w, ca, Xr, U, D, xr, ur, up, yr, defect=False)
        # (one input vector of the parts' columns, CasADi's vec: a NumPy stack of stages as rows (K, n), flattened
        # row by row, is the vec of its (n, K) matrix of stages as columns, so the stacks go in as they are)
        vec = lambda parts: [ca.vec(v) for v in parts]
        n_X = (N + 1) * nx
        self._rollout = BufferedFunction(ca, vec([x0, U, D, xr, ur, up, *params]), [ca.vec(Xr), merit_r],
                                         [(n_X,), (1,)], "ltvmpc_rollout_merit")
        merit_x, worst = self._merit(ctrl, w, ca, X, U, D, xr, ur, up, yr, defect=True)
        self._merit_fn = BufferedFunction(ca, vec([X, U, D, xr, ur, up, *params]), [merit_x, worst], [(1,), (1,)],
                                          "ltvmpc_merit")
        self.no_disturbance = np.zeros((N, 1))
        xs, us, ds = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("d", nd)
        self._check(ctrl, BufferedFunction(ca, [xs, us, ds], [step(xs, us, ds)], [(nx,)], "ltvmpc_step"))

    def _check(self, ctrl: LTVMPC, step: BufferedFunction) -> None:
        """Compare with the model's numeric ``step`` and :func:`~ltvmpc.sqp.numpy_merit` at one random point
        inside the bounds; refuse a model whose numeric and symbolic steps (or rows) disagree with a
        :class:`~ltvmpc.exceptions.ModelError`: the line search would otherwise simulate another model than the
        plant's (and than ``evaluation="numpy"``), silently. (The compiled stage function's own check compares
        ``linearize_all``, which a model may give analytically, not ``step``.)"""
        from .models.checks import sample_box
        from .sqp import numpy_merit
        from .stages import References
        m, N = ctrl.model, self.N
        rng = np.random.default_rng(2718)
        X = sample_box(rng, m.x_lb, m.x_ub, np.zeros(m.nx), count=N + 1)
        U = sample_box(rng, m.u_lb, m.u_ub, np.zeros(m.nu), count=N)
        D = rng.uniform(0.0, 1.0, (N, m.nd))
        Dc = self._disturbance(D)
        pairs = [(step.flat(X[j], U[j], Dc[j]), np.asarray(m.step(X[j], U[j], D[j]), float)) for j in range(N)]
        refs = References(X + 0.1 * rng.standard_normal(X.shape), np.zeros((N, m.nu)), np.zeros(m.nu))
        pairs.append((np.array(self.merit(X, U, D, refs)), np.array(numpy_merit(ctrl, X, U, D, refs))))
        for got, want in pairs:
            tol = 1e-6 * max(1.0, float(np.abs(want).max(initial=0.0)))
            if got.shape != want.shape or not np.allclose(got, want, rtol=1e-5, atol=tol):
                raise ModelError(
                    f"{type(m).__name__}: the numeric model (step, constraints) and the symbolic one (step_symbolic, "
                    f"constraints_symbolic) disagree at a random point inside the bounds (largest difference "
                    f"{np.abs(got - want).max(initial=0.0):.3g}); LTVMPC(iterations > 1) simulates the line "
                    f"search on the symbolic model, compiled; fix the model, or use LTVMPC(evaluation='numpy') "
                    f"(the numeric model throughout)")

    @staticmethod
    def _merit(ctrl: LTVMPC, w: Any, ca: Any, X: Any, U: Any, D: Any, xr: Any, ur: Any, up: Any, yr: Any,
               defect: bool) -> tuple[Any, Any]:
        """The merit and the violation of ``X (nx, N+1)``, ``U (nu, N)`` as CasADi expressions, line by line
        as :func:`~ltvmpc.sqp.numpy_merit` (without the dynamics defect unless ``defect``), with the weights
        ``w`` (stage weights as CasADi parameters) and, with an output cost, the output references ``yr``."""
        m, N, L = ctrl.model, ctrl.N, ctrl.qp
        soft = np.flatnonzero(np.asarray(m.soft_constraints, bool)).tolist()
        hard = np.flatnonzero(~np.asarray(m.soft_constraints, bool)).tolist()
        zero = ca.SX(0.0)
        stage_s = [zero] * N
        hard_v: list[Any] = []
        total_defect, worst = zero, zero

        def rows(j: int, x: Any, u: Any, d: Any) -> None:
            g = ca.vertcat(*m.constraints_symbolic(x, u, d, ca))
            k = path_row_slack(j, N)
            if soft:
                stage_s[k] = ca.fmax(stage_s[k], ca.fmax(ca.mmax(g[soft]), 0.0))
            if hard:
                hard_v.append(ca.fmax(g[hard], 0.0))

        for j in range(N):
            if defect:
                dyn = ca.fabs(X[:, j + 1] - ca.vertcat(*m.step_symbolic(X[:, j], U[:, j], D[:, j], ca)))
                total_defect = total_defect + ca.sum1(dyn)
                worst = ca.fmax(worst, ca.mmax(dyn))
            if m.ng:
                rows(j, X[:, j], U[:, j], D[:, j])
        if L.terminal_rows:
            rows(N, X[:, N], U[:, N - 1], D[:, N - 1])
        for jj, i, sign, bound, is_soft in L.state_rows:
            v = ca.fmax(0.0, sign * X[i, jj] - bound)
            if is_soft:
                k = state_bound_slack(jj)
                stage_s[k] = ca.fmax(stage_s[k], v)
            else:
                hard_v.append(v)
        slacks = list(stage_s) if L.i_sstage.size else []
        if ctrl.beta is not None:  # (in sqrt(P) units, as merit_of)
            eN = X[:, N] - xr[:, N]
            slacks.append(ca.fmax(0.0, L.terminal_norm * ca.norm_2(ca.mtimes(ca.DM(L.L_terminal_t), eN))
                                  - float(np.sqrt(ctrl.beta))))
        s = ca.vertcat(*slacks) if slacks else ca.SX(0, 1)
        hv = ca.vertcat(*hard_v) if hard_v else ca.SX(0, 1)
        if hard_v:
            worst = ca.fmax(worst, ca.mmax(hv))
        xs = [X[:, k] for k in range(N + 1)]
        us = [U[:, k] for k in range(N)]
        ys = ([ca.vertcat(*m.outputs_symbolic(X[:, k], U[:, k], D[:, k], ca)) for k in range(N)]
              if hasattr(w, "W_stages") else None)
        cost = objective(w, ca, xs, us, [xr[:, k] for k in range(N + 1)], [ur[:, k] for k in range(N)], up, s,
                         ys, None if ys is None else [yr[:, k] for k in range(N)])
        return cost + ctrl.slack_weight * (total_defect + ca.sum1(hv)), worst

    def _refs(self, refs: References) -> tuple[np.ndarray, ...]:
        """This step's references and the controller's current weights, in the functions' input order."""
        u_prev = refs.u_prev if refs.u_prev is not None else np.zeros(self.nu)
        c = self.ctrl
        out: tuple[np.ndarray, ...] = (refs.x, refs.u, u_prev, c.Q_stages, c.R_stages)
        if self.outputs:
            oc = c.output_cost
            out += (oc.W_stages, oc.y_ref)
        return out

    def _disturbance(self, D: np.ndarray) -> np.ndarray:
        return D if D.shape[1] else self.no_disturbance

    def rollout_merit(self, x: np.ndarray, U: np.ndarray, D: np.ndarray,
                      refs: References) -> tuple[np.ndarray, float]:
        """``(X (N+1, nx), merit)``: the model simulated from ``x (nx,)`` along ``U (N, nu)`` with ``D (N, nd)``,
        and that trajectory's merit."""
        out = self._rollout.flat(x, U, self._disturbance(D), *self._refs(refs))
        n = (self.N + 1) * self.nx
        return out[:n].reshape(self.N + 1, self.nx), float(out[n])

    def merit(self, X: np.ndarray, U: np.ndarray, D: np.ndarray, refs: References) -> tuple[float, float]:
        """``(merit, violation)`` of ``X (N+1, nx)``, ``U (N, nu)``, as :func:`~ltvmpc.sqp.merit_of`."""
        out = self._merit_fn.flat(X, U, self._disturbance(D), *self._refs(refs))
        return float(out[0]), float(out[1])


def compiled_merit(ctrl: LTVMPC, compiled: bool) -> CompiledMerit | None:
    """The :class:`CompiledMerit` of ``ctrl`` when its steps iterate (``iterations > 1``) and its stage data are
    compiled (``compiled``: the model has the symbolic step the compiled evaluation took) and, with an output
    cost, the model has symbolic outputs; else None (the merit is then :func:`ltvmpc.sqp.numpy_merit`)."""
    if not compiled or ctrl.iterations == 1:
        return None
    from .outputs import symbolic_outputs
    if ctrl.output_cost is not None and symbolic_outputs(ctrl.model) is None:
        return None  # (numeric outputs only: the merit's output cost stays NumPy's)
    return CompiledMerit(ctrl)
