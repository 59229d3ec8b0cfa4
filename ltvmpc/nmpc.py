"""Full nonlinear MPC reference: the same optimal control problem as :class:`~ltvmpc.LTVMPC`, solved by
IPOPT through CasADi with exact derivatives.

The model's discrete step (:meth:`~ltvmpc.models.Model.step_symbolic`: the Euler step of ``f_symbolic``
unless the model gives its own), nonlinear path constraints, the same soft/hard choices and the *same*
slacks and slack penalty as the QP (``slack_weight * s + slack_quadratic * s^2 / 2``), the same weights,
references, terminal cost and disturbance forecast. The NLP solver is built
once per controller (``casadi.nlpsol``) and warm-started from the shifted previous solution.

An IPOPT run that does not end in ``Solve_Succeeded`` is never applied: the step is reported with IPOPT's
status and the same safe fallback as the LTV controller is used.
"""

from __future__ import annotations

import time
from types import SimpleNamespace

from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from .controller import ControllerBase, Plan
from .exceptions import ConfigurationError
from .ocp import objective, path_row_slack, state_bound_slack
from .validation import as_vector, positive, positive_int
from .stages import References
from .weights import stage_weights

if TYPE_CHECKING:
    from .models.base import Model


class NMPC(ControllerBase):
    """Nonlinear MPC reference with the :class:`~ltvmpc.LTVMPC` interface (``step``, ``reset``, ``horizon``).

    It solves the optimal control problem that :class:`~ltvmpc.LTVMPC` linearises: the same cost with the
    same references, rate terms and terminal ingredients, the same softening (one slack per stage shared
    by the stage's soft path rows, the soft bounds of the state it leads to and, for the last stage, the
    soft terminal rows; one slack for the terminal ellipse; each costing ``slack_weight * s +
    slack_quadratic * s^2 / 2``), with the model's nonlinear discrete step and nonlinear path rows.

    Parameters
    ----------
    model : Model
        Must implement ``f_symbolic`` (or ``step_symbolic`` when it has its own discrete ``step``), and
        ``constraints_symbolic`` if it has path constraints.
    horizon, Q, R, sigma, beta, P, slack_weight, slack_quadratic, operating_point, R_delta, du_max, soft_state_bounds, terminal_constraints, W
        As for :class:`~ltvmpc.LTVMPC` (the same defaults). The stage weights ``Q``, ``R``, ``W`` and the output
        reference are parameters of the NLP (``step(..., Q=, R=, W=, y_ref=)`` changes their values); the output
        cost is taken exactly, from the model's ``outputs_symbolic``.
    tol : float
        IPOPT tolerance (default 1e-8).
    max_iter : int
        IPOPT iteration limit per step.
    ipopt_options : dict, optional
        Extra IPOPT options (``{"max_cpu_time": 0.02}`` ...).
    """

    solver_name = "nmpc:ipopt"

    def __init__(self, model: Model, horizon: int = 7, Q: ArrayLike | None = None, R: ArrayLike | None = None,
                 sigma: float = 1.0, beta: float | None = None, P: ArrayLike | None = None,
                 slack_weight: float = 1e3, slack_quadratic: float = 1.0, tol: float = 1e-8,
                 max_iter: int = 500, ipopt_options: dict | None = None, operating_point: tuple | None = None,
                 R_delta: ArrayLike | None = None, du_max: ArrayLike | None = None,
                 soft_state_bounds: bool | ArrayLike | None = None, terminal_constraints: bool = False,
                 W: ArrayLike | None = None) -> None:
        try:
            import casadi as ca
        except ImportError as exc:  # pragma: no cover - casadi is a dependency
            raise ConfigurationError("the NMPC reference needs casadi (pip install casadi)") from exc
        self._setup_common(model, horizon, Q, R, sigma, beta, P, slack_weight, slack_quadratic, operating_point,
                           R_delta, du_max, soft_state_bounds, terminal_constraints)
        #: output weights ``(N, ny, ny)`` (None: no output cost); the cost is taken exactly (outputs_symbolic)
        self.W_stages = None if W is None else stage_weights(W, "W", self.N, model.ny, definite=False)
        if W is not None and model.ny == 0:
            raise ConfigurationError(f"an output cost (W) needs a model with outputs; {type(model).__name__} has ny = 0")
        self._y_ref = np.zeros((self.N, model.ny))
        self.tol = positive(tol, "tol")
        self.max_iter = positive_int(max_iter, "max_iter")
        self._ca = ca
        # the references' validation and defaults are the LTV controller's (one definition of the problem)
        from .problem import HorizonQP
        self.horizon_qp = HorizonQP(model, self.N, self.Q_stages, self.R_stages, self.P, self.sigma, None, self.slack_weight,
                                 soft_state=self.soft_state_bounds, terminal_rows=self.terminal_constraints)
        self._build(dict(ipopt_options or {}))

    # ---------------------------------------------------------------------------------------------------
    def _build(self, extra_opts: dict) -> None:
        ca, m, N = self._ca, self.model, self.N
        nx, nu, nd = m.nx, m.nu, m.nd
        soft = np.flatnonzero(m.soft_constraints)
        hard = np.flatnonzero(~m.soft_constraints)
        L = self.horizon_qp
        n_ss = L.i_sstage.size
        X = ca.SX.sym("X", nx, N + 1)
        U = ca.SX.sym("U", nu, N)
        Ss = ca.SX.sym("Ss", n_ss)
        St = ca.SX.sym("St", 1 if self.beta is not None else 0)
        x0 = ca.SX.sym("x0", nx)
        D = ca.SX.sym("D", nd, N)  # column j = d_j: ca.vec(D) is stage-major, as D (N, nd).ravel()
        Xr = ca.SX.sym("Xr", nx, N + 1)
        Ur = ca.SX.sym("Ur", nu, N)
        up = ca.SX.sym("up", nu)
        g, lbg, ubg = [X[:, 0] - x0], [np.zeros(nx)], [np.zeros(nx)]

        def rows_at(xj: Any, uj: Any, dj: Any, block: int) -> None:
            rows = m.constraints_symbolic(xj, uj, dj, ca)
            for r in soft:
                g.append(rows[r] - (Ss[path_row_slack(block, N)] if n_ss else 0))
            for r in hard:
                g.append(rows[r])
            lbg.append(np.full(m.ng, -np.inf))
            ubg.append(np.zeros(m.ng))

        for j in range(N):
            xj, uj, dj = X[:, j], U[:, j], D[:, j]
            if self.du_max is not None:
                for i in np.flatnonzero(np.isfinite(self.du_max)).tolist():
                    g.append(uj[i] - (up[i] if j == 0 else U[i, j - 1]))
                    lbg.append(np.array([-self.du_max[i]]))
                    ubg.append(np.array([self.du_max[i]]))
            g.append(X[:, j + 1] - ca.vertcat(*m.step_symbolic(xj, uj, dj, ca)))  # the model's discrete step
            lbg.append(np.zeros(nx))
            ubg.append(np.zeros(nx))
            if m.ng:
                rows_at(xj, uj, dj, j)
        for js, i, sign, bound, is_soft in L.state_rows:
            g.append(sign * X[i, js] - (Ss[state_bound_slack(js)] if is_soft else 0))
            lbg.append(np.array([-np.inf]))
            ubg.append(np.array([bound]))
        if L.terminal_rows:
            rows_at(X[:, N], U[:, N - 1], D[:, N - 1], N)
        eN = X[:, N] - Xr[:, N]
        if self.beta is not None:
            w = ca.DM(np.linalg.cholesky(self.P).T) @ eN
            g.append(ca.dot(w, w) - (np.sqrt(self.beta) + St[0]) ** 2)
            lbg.append(np.array([-np.inf]))
            ubg.append(np.array([0.0]))
        S_all = ca.vertcat(Ss, St)
        # the stage weights are parameters of the NLP (step(Q=, R=) changes their values, not the NLP)
        Qp, Rp = ca.SX.sym("Q", nx * nx, N), ca.SX.sym("R", nu * nu, N)
        ny = m.ny if self.W_stages is not None else 0
        Wp, Yr = ca.SX.sym("W", ny * ny, N), ca.SX.sym("Yr", ny, N)
        w_sym = SimpleNamespace(Q_stages=[ca.reshape(Qp[:, j], nx, nx) for j in range(N)],
                                R_stages=[ca.reshape(Rp[:, j], nu, nu) for j in range(N)], R_delta=self.R_delta,
                                sigma=self.sigma, P=self.P, slack_weight=self.slack_weight,
                                slack_quadratic=self.slack_quadratic,
                                W_stages=[ca.reshape(Wp[:, j], ny, ny) for j in range(N)])
        ys = yrs = None
        if ny:  # the output cost, exactly: y_k = h(x_k, u_k, d_k)
            ys = [ca.vertcat(*m.outputs_symbolic(X[:, j], U[:, j], D[:, j], ca)) for j in range(N)]
            yrs = [Yr[:, j] for j in range(N)]
        # the objective, as the merit function of the sequential QP evaluates it (one statement: ltvmpc.ocp)
        cost = objective(w_sym, ca, [X[:, j] for j in range(N + 1)], [U[:, j] for j in range(N)],
                         [Xr[:, j] for j in range(N + 1)], [Ur[:, j] for j in range(N)], up, S_all, ys, yrs)
        wvar = ca.vertcat(ca.vec(X), ca.vec(U), S_all)
        self._nw_x, self._nw_u, self._ns = nx * (N + 1), nu * N, S_all.shape[0]
        opts = {"ipopt.tol": self.tol, "ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                "ipopt.max_iter": self.max_iter}
        opts.update({k if k.startswith("ipopt.") or k in ("print_time",) else f"ipopt.{k}": v
                     for k, v in extra_opts.items()})
        params = ca.vertcat(x0, ca.vec(D), ca.vec(Xr), ca.vec(Ur), up, ca.vec(Qp), ca.vec(Rp), ca.vec(Wp), ca.vec(Yr))
        self._solver = ca.nlpsol("ltvmpc_nmpc", "ipopt", {"x": wvar, "p": params, "f": cost,
                                                           "g": ca.vertcat(*g)}, opts)
        self._lbg, self._ubg = np.concatenate(lbg), np.concatenate(ubg)
        lbx = np.full(wvar.shape[0], -np.inf)
        ubx = np.full(wvar.shape[0], np.inf)
        iu = slice(self._nw_x, self._nw_x + self._nw_u)
        lbx[iu] = np.tile(m.u_lb, N)
        ubx[iu] = np.tile(m.u_ub, N)
        lbx[self._nw_x + self._nw_u:] = 0.0
        self._lbx, self._ubx = lbx, ubx
        self._last_w: np.ndarray | None = None

    def _unpack(self, wv: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        nx, nu, N = self.model.nx, self.model.nu, self.N
        X = wv[:self._nw_x].reshape(N + 1, nx)
        U = wv[self._nw_x:self._nw_x + self._nw_u].reshape(N, nu)
        return X, U, wv[self._nw_x + self._nw_u:]

    def _initial_guess(self, x: np.ndarray, refs: References) -> np.ndarray:
        N = self.N
        if self._last_w is None:
            return np.concatenate([np.tile(x, N + 1), refs.u.ravel(), np.zeros(self._ns)])
        X, U, S = self._unpack(self._last_w)
        Xs = np.vstack([x[None], X[2:], X[-1:]])
        Us = np.vstack([U[1:], U[-1:]])
        return np.concatenate([Xs.ravel(), Us.ravel(), S])

    def reset(self) -> None:
        """Forget the previous plan, applied input and warm start."""
        super().reset()
        self._last_w = None

    def step(self, x: ArrayLike, d: ArrayLike | None = None, *, x_ref: ArrayLike | None = None,
             u_ref: ArrayLike | None = None, u_prev: ArrayLike | None = None, Q: ArrayLike | None = None,
             R: ArrayLike | None = None, y_ref: ArrayLike | None = None, W: ArrayLike | None = None) -> Plan:
        """One NMPC step; the arguments (stage weights ``Q``, ``R`` included: parameters of the NLP, held until
        given again) and the returned :class:`~ltvmpc.Plan` are those of :meth:`LTVMPC.step` (one thread at a
        time, as there)."""
        with self.exclusive():
            previous = (self.Q_stages, self.R_stages, self.W_stages, self._y_ref)
            if (y_ref is not None or W is not None) and self.W_stages is None:
                raise ConfigurationError("y_ref and W need a controller with an output cost (NMPC(..., W=...))")
            # every new weight and reference checked before any is kept (a refused step changes nothing)
            Qs = None if Q is None else stage_weights(Q, "Q", self.N, self.model.nx, definite=False)
            Rs = None if R is None else stage_weights(R, "R", self.N, self.model.nu, definite=True)
            if self.W_stages is not None:
                Y = References.stack(y_ref, "y_ref", self.N, self.model.ny)
                Ws = None if W is None else stage_weights(W, "W", self.N, self.model.ny, definite=False)
                self._y_ref = np.zeros((self.N, self.model.ny)) if Y is None else np.array(Y)
                self.W_stages = self.W_stages if Ws is None else Ws
            self.Q_stages = self.Q_stages if Qs is None else Qs
            self.R_stages = self.R_stages if Rs is None else Rs
            try:
                return self._step(x, d, x_ref, u_ref, u_prev)
            except ConfigurationError:  # (a refused argument changes nothing)
                self.Q_stages, self.R_stages, self.W_stages, self._y_ref = previous
                raise

    def _step(self, x: ArrayLike, d: ArrayLike | None, x_ref: ArrayLike | None, u_ref: ArrayLike | None,
              u_prev: ArrayLike | None) -> Plan:
        t0 = time.perf_counter()
        x = as_vector(x, "state x", self.model.nx)
        D = self.disturbance_stack(d)
        refs = self.references(x_ref, u_ref, u_prev)
        p = np.concatenate([x, D.reshape(-1), refs.x.reshape(-1), refs.u.reshape(-1), refs.u_prev,
                            self.Q_stages.transpose(0, 2, 1).reshape(-1), self.R_stages.transpose(0, 2, 1).reshape(-1)]
                           + ([] if self.W_stages is None else [self.W_stages.transpose(0, 2, 1).reshape(-1),
                                                                self._y_ref.reshape(-1)]))
        w0 = self._initial_guess(x, refs)
        t1 = time.perf_counter()
        try:
            res = self._solver(x0=w0, p=p, lbx=self._lbx, ubx=self._ubx, lbg=self._lbg, ubg=self._ubg)
            stats = self._solver.stats()
            status = str(stats.get("return_status", "unknown"))
            wv = np.asarray(res["x"], float).ravel()
        except Exception as exc:  # IPOPT/CasADi errors must not crash a simulation
            status, wv, stats = f"error: {exc}", None, {}
        t2 = time.perf_counter()
        plan = None
        if status == "Solve_Succeeded" and wv is not None and np.isfinite(wv).all():
            X, U, S = self._unpack(wv)
            u0 = self.checked_input(x, U[0], D[0], self.input_box(refs.u_prev))
            if u0 is not None:
                plan = Plan(u=u0, X=X, U=U, status="optimal", slack_max=float(S.max(initial=0.0)),
                            objective=float(res["f"]), iterations=int(stats.get("iter_count", 0)))
                self._last_w = wv
        if plan is None:
            plan = self._fallback(x, D, status, int(stats.get("iter_count", 0)) if stats else 0, refs)
            self._last_w = None
        plan.times = {"linearize": 0.0, "assemble": t1 - t0, "solve": t2 - t1, "total": time.perf_counter() - t0}
        return self._keep(plan)
