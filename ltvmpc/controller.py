"""LTV-MPC: relinearise along the shifted previous plan, solve one sparse conic QP, apply the first input.

Data flow of :meth:`LTVMPC.step` (one control step)::

    x, D -> trajectory (previous plan shifted one stage; first step: x held, u = 0)
         -> model.linearize_batch / constraint_jacobians_batch  (A_j, B_j, c_j, g_j, Gx_j, Gu_j)
         -> HorizonQP.assemble (values into a fixed sparsity pattern)
         -> backend.solve -> Plan (first input checked against the hard constraints on the true model)

A failed, NaN or hard-constraint-violating solve never reaches the plant: the step is marked failed and a
safe input is applied instead (the shifted previous plan, else the LQR law), projected onto the hard
constraints at the measured state.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .exceptions import ConfigurationError, ShapeError
from .problem import HorizonQP
from .safety import project_input
from .solvers import Backend, get_backend
from .terminal import lqr_terminal
from .validation import all_finite, as_vector, as_weight, positive, positive_int

HARD_TOL = 1e-6  # accepted violation of a hard row by a solver solution (units of the row)


@dataclass
class Plan:
    """What one controller step returns.

    Attributes
    ----------
    u : array (nu,)
        Input to apply now (always finite and within the hard bounds).
    X : array (N+1, nx)
        Predicted states (for a fallback step: the shifted previous prediction).
    U : array (N, nu)
        Predicted inputs.
    status : str
        ``"optimal"`` or the failure cause of the solve.
    fallback : str
        ``""`` when the QP solution was applied, else which safe input was used and why.
    slack_max : float
        Largest slack of the soft constraints (0 when the hard problem was feasible).
    objective : float
        QP objective value (NaN on failure).
    iterations : int
        Relinearisation iterations performed (1 = real-time iteration).
    times : dict
        Wall times in seconds: ``linearize``, ``assemble``, ``solve``, ``total``.
    """

    u: np.ndarray
    X: np.ndarray
    U: np.ndarray
    status: str
    fallback: str = ""
    slack_max: float = 0.0
    objective: float = float("nan")
    iterations: int = 1
    times: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """True when the applied input is the QP solution."""
        return not self.fallback


class ControllerBase:
    """What every controller in ltvmpc shares: weights, terminal ingredients, disturbance handling, the hard
    check of the applied input and the safe fallback. Subclasses implement :meth:`step`.

    Attributes: ``model``, ``N`` (horizon), ``Q``, ``R``, ``P``, ``K`` (LQR gain), ``sigma``, ``beta``,
    ``slack_weight``, ``slack_quadratic``.
    """

    def _setup_common(self, model, horizon, Q, R, sigma, beta, P, slack_weight, slack_quadratic):
        self.model = model
        nx, nu = model.nx, model.nu
        self.N = positive_int(horizon, "horizon")
        self.Q = as_weight(np.eye(nx) if Q is None else Q, "Q", nx, definite=False)
        self.R = as_weight(np.eye(nu) if R is None else R, "R", nu, definite=True)
        self.sigma = positive(sigma, "sigma", strict=False)
        self.beta = None if beta is None else positive(beta, "beta")
        self.slack_weight = positive(slack_weight, "slack_weight")
        self.slack_quadratic = positive(slack_quadratic, "slack_quadratic", strict=False)
        P_lqr, K = lqr_terminal(model, self.Q, self.R)
        self.K = K
        self.P = P_lqr if P is None else as_weight(P, "P", nx, definite=self.beta is not None)
        self._plan: Plan | None = None
        self._hard_index = np.flatnonzero(~np.asarray(model.soft_constraints, bool))

    @property
    def horizon(self) -> int:
        """Prediction horizon N."""
        return self.N

    def reset(self) -> None:
        """Forget the previous plan (the next step starts from ``x`` held, ``u = 0``)."""
        self._plan = None

    def step(self, x, d=None, u_ref=None) -> Plan:  # pragma: no cover - interface
        raise NotImplementedError

    def disturbance_stack(self, d) -> np.ndarray:
        """Disturbance over the horizon as ``(N, nd)`` from ``None`` (zeros), ``(nd,)`` (held) or ``(N, nd)``."""
        nd, N = self.model.nd, self.N
        if d is None:
            return np.zeros((N, nd))
        D = np.asarray(d, float)
        if D.shape == (nd,) or (nd == 1 and D.ndim == 0):
            D = np.tile(D.reshape(1, nd), (N, 1))
        if D.shape != (N, nd):
            raise ShapeError(f"disturbance must have shape ({nd},) or ({N}, {nd}), got {D.shape}")
        if not all_finite(D):
            raise ConfigurationError(f"disturbance must be finite, got {D.tolist()}")
        return D

    def _hard_rows(self, x, u, d, rows=None):
        """Hard path rows at stage 0 as ``Gu u <= h`` (exact: the rows are linear in u).

        ``rows = (g, Gu, ubar)`` (rows and their input Jacobian evaluated at ``(x, ubar)``) may be passed to
        skip the model call; then ``h = Gu ubar - g`` (exact for rows linear in ``u``).
        """
        m = self.model
        hard = self._hard_index
        if rows is None:
            g, _, Gu = m.constraint_jacobians(x, u, d)
            return Gu[hard], (Gu[hard] @ u - g[hard])
        g, Gu, ubar = rows
        return Gu[hard], (Gu[hard] @ ubar - g[hard])

    def _checked_input(self, x, u0, d, rows=None) -> np.ndarray | None:
        """``u0`` projected within tolerance onto the hard constraints, or None if it violates them."""
        m = self.model
        # the box within HARD_TOL (a NaN fails the comparison); clipped onto it, the input to return if the
        # hard rows hold
        clipped = np.minimum(np.maximum(u0, m.u_lb), m.u_ub)
        if not float(np.abs(clipped - u0).max(initial=0.0)) <= HARD_TOL:
            return None
        hard = self._hard_index
        if not hard.size:
            return clipped
        hard_rows = None
        if rows is None:
            hard_rows = Gu, h = self._hard_rows(x, u0, d)
            r = Gu @ u0 - h
        else:  # rows linear in u: g(u0) = g(ubar) + Gu (u0 - ubar)
            g, Gu, ubar = rows
            r = Gu @ (u0 - ubar) + g
            if hard.size < r.size:
                r = r[hard]
        worst = float(r.max())
        if not worst <= HARD_TOL:
            return None
        if worst <= 0.0:  # inside the hard rows: only the box clip (within HARD_TOL) is left to do
            return clipped
        Gu, h = hard_rows if hard_rows is not None else self._hard_rows(x, u0, d, rows)
        return project_input(u0, m.u_lb, m.u_ub, Gu, h)

    def _fallback(self, x, D, status, it) -> Plan:
        m, N = self.model, self.N
        if self._plan is not None:
            U = np.vstack([self._plan.U[1:], self._plan.U[-1:]])
            cause = "shifted previous plan"
        else:
            U = np.tile(-self.K @ x, (N, 1))
            cause = "LQR law"
        Gu, h = self._hard_rows(x, U[0], D[0])
        u0 = project_input(U[0], m.u_lb, m.u_ub, Gu, h)
        U[0] = u0
        X = np.empty((N + 1, m.nx))
        X[0] = x
        for j in range(N):
            X[j + 1] = m.step(X[j], U[j], D[j])
        if not np.isfinite(X).all():
            X = np.tile(x, (N + 1, 1))
        return Plan(u=u0, X=X, U=U, status=status, fallback=f"{cause} ({status})", iterations=it)


class LTVMPC(ControllerBase):
    """Linear-time-varying MPC on a sparse conic QP with a swappable solver backend.

    Parameters
    ----------
    model : Model
        Prediction model (e.g. :class:`~ltvmpc.models.UAMPipeModel`).
    horizon : int
        Prediction horizon ``N`` (stages), >= 1.
    Q : array (nx, nx) or (nx,)
        State weight (symmetric positive semidefinite; a vector is a diagonal).
    R : array (nu, nu) or (nu,)
        Input weight (symmetric positive definite).
    sigma : float
        Terminal cost scale: ``V_N(x) = sigma x' P x``.
    beta : float or None
        Terminal ellipse level ``x' P x <= beta`` (soft, exact L1 penalty); ``None`` disables it.
    P : array (nx, nx), optional
        Terminal matrix; default the DARE solution of the model linearised at the target.
    solver : str or Backend
        Backend name (see ``ltvmpc solvers``) or an instance.
    slack_weight : float
        L1 penalty on slacks of soft rows (state bounds, support cone, terminal ellipse); exact when it
        exceeds the constraints' multipliers.
    slack_quadratic : float
        Extra quadratic slack penalty ``s^2 / 2`` (zero slope at 0, so exactness is kept; helps ADMM/ALM solvers).
    polygon_facets : int
        Facets of the inscribed polygon used by QP-only backends for the terminal ellipse.
    iterations : int
        Relinearisations per step (1 = real-time iteration); more iterate towards the NMPC solution.
    tol : float
        Stop iterating when the predicted inputs change by less than ``tol`` (max norm).
    solver_options : dict, optional
        Settings passed to the backend's solver.
    formulation : str
        ``"sparse"`` (states kept as variables, banded QP; linear cost in N) or ``"condensed"`` (states
        eliminated, dense QP in the inputs and slacks; for short horizons and dense solvers such as
        ``daqp``, ``quadprog``, ``qpsolvers:proxqp``).
    evaluation : str
        How the per-step linearisation and QP values are computed: ``"compiled"`` (one CasADi function
        with exact derivatives, built once from the model's ``f_symbolic``/``constraints_symbolic``, see
        :mod:`ltvmpc.compiled`), ``"numpy"`` (the model's ``linearize_all`` and NumPy assembly), or
        ``"auto"`` (compiled when the model supports it), or ``"jit"`` (compiled, then generated as C and
        built with the system's C compiler, cached on disk; the first build takes a few seconds). All give
        the same QP (checked at construction).
    time_limit : float, optional
        Per-step solver time limit (s). A solve that takes longer counts as failed (status
        ``"time_limit"``) and the safe fallback input is applied; OSQP and Clarabel also get it as their own
        time limit so they stop early.
    """

    def __init__(self, model, horizon: int = 7, Q=None, R=None, sigma: float = 0.15, beta: float | None = 1.1,
                 P=None, solver: str | Backend = "clarabel", slack_weight: float = 1e3, slack_quadratic: float = 1.0,
                 polygon_facets: int = 16,
                 iterations: int = 1, tol: float = 1e-8, solver_options: dict | None = None,
                 time_limit: float | None = None, formulation: str = "sparse", evaluation: str = "auto"):
        self._setup_common(model, horizon, Q, R, sigma, beta, P, slack_weight, slack_quadratic)
        self.iterations = positive_int(iterations, "iterations")
        self.tol = positive(tol, "tol")
        self.time_limit = None if time_limit is None else positive(time_limit, "time_limit (s)")
        if isinstance(solver, Backend):
            self.backend = solver
        elif isinstance(solver, str):
            opts = dict(solver_options or {})
            if self.time_limit is not None and solver.split(":")[-1] in ("osqp", "clarabel"):
                opts.setdefault("time_limit", self.time_limit)
            self.backend = get_backend(solver, polygon_facets=polygon_facets, **opts)
        else:
            raise ConfigurationError(f"solver must be a backend name or a Backend, got {type(solver).__name__}")
        self.qp = HorizonQP(model, self.N, self.Q, self.R, self.P, self.sigma, self.beta, self.slack_weight,
                            slack_quadratic=self.slack_quadratic)
        if formulation not in ("sparse", "condensed"):
            raise ConfigurationError(f"formulation must be 'sparse' or 'condensed', got {formulation!r}")
        if formulation not in getattr(self.backend, "formulations", ("sparse", "condensed")):
            raise ConfigurationError(
                f"solver {self.backend.name!r} takes formulation {' or '.join(map(repr, self.backend.formulations))}, "
                f"got formulation={formulation!r}")
        self.formulation = formulation
        self._condensed = None
        if formulation == "condensed":
            from .problem import Condensed
            self._condensed = Condensed(self.qp)
        if evaluation not in ("auto", "compiled", "jit", "numpy"):
            raise ConfigurationError(f"evaluation must be 'auto', 'compiled', 'jit' or 'numpy', got {evaluation!r}")
        from .compiled import CompiledStep, supports_compilation
        self._compiled = None
        if evaluation != "numpy":
            if supports_compilation(model):
                facets = None if getattr(self.backend, "native_cones", True) else self.backend.polygon_facets
                self._compiled = CompiledStep(self.qp, self._condensed, jit=evaluation == "jit",
                                              polygon_facets=facets)
            elif evaluation in ("compiled", "jit"):
                raise ConfigurationError(
                    f"evaluation={evaluation!r} needs a model with f_symbolic (and constraints_symbolic) and "
                    f"the Euler step; {type(model).__name__} has not; use evaluation='auto' or 'numpy'")
        self.evaluation = ("numpy" if self._compiled is None else "jit" if self._compiled.jit else "compiled")
        self._no_disturbance = np.zeros((self.N, 1))

    @property
    def solver_name(self) -> str:
        """Name of the backend in use."""
        return self.backend.name

    def reset(self) -> None:
        """Forget the previous plan (the next step linearises around ``x`` held, ``u = 0``)."""
        self._plan = None
        self.backend.reset()

    def _trajectory(self, x: np.ndarray):
        N, nu = self.N, self.model.nu
        if self._plan is None:
            return np.tile(x, (N, 1)), np.zeros((N, nu)), None
        X, U = self._plan.X, self._plan.U
        Xw = np.empty_like(X)  # [x, x_2, ..., x_N, x_N]: the previous prediction shifted one stage
        Xw[0], Xw[1:N], Xw[N] = x, X[2:], X[N]
        Ubar = np.empty_like(U)
        Ubar[:-1], Ubar[-1] = U[1:], U[-1]
        return Xw[:N], Ubar, Xw

    def step(self, x, d=None, u_ref=None) -> Plan:
        """One control step from measured state ``x (nx,)`` with disturbance forecast ``d``.

        ``d`` is ``None`` (zero), ``(nd,)`` (held over the horizon) or ``(N, nd)`` (one value per stage).
        ``u_ref`` is the input target of the cost ``(u - u_ref)' R (u - u_ref)``: ``None`` (0, the paper's
        ``u* = 0``), ``(nu,)`` or ``(N, nu)``. Returns a :class:`Plan`; ``plan.u`` is safe to apply whatever
        the solver did.
        """
        t_start = time.perf_counter()
        x = as_vector(x, "state x", self.model.nx)
        D = self.disturbance_stack(d)
        U_ref = None
        if u_ref is not None:
            U_ref = np.broadcast_to(np.asarray(u_ref, float), (self.N, self.model.nu))
            if not np.isfinite(U_ref).all():
                raise ConfigurationError(f"u_ref must be finite, got {u_ref!r}")
        Xbar, Ubar, Xwarm = self._trajectory(x)
        t_lin = t_asm = t_sol = 0.0
        sol = None
        good = None  # (solution, qp, iteration, stage-0 rows, unpacked X, U, S) of the last successful iteration
        it = 0
        # the shifted previous plan as the solver's starting point, for backends that use one (a wrapping
        # backend declares what it wraps: FaultInjectingBackend, the benchmark suite's proxy)
        warm = None if Xwarm is None or not self.backend.warm_start else self.qp.pack(Xwarm, Ubar)
        for it in range(1, self.iterations + 1):
            t0 = time.perf_counter()
            qp, basis, rows, t1 = self._build_qp(x, Xbar, Ubar, D, U_ref)
            t2 = time.perf_counter()
            if basis is None:
                sol = self.backend.solve(qp, warm)
            else:
                sol = self.backend.solve(qp, self._condensed.restrict(warm))
                if sol.ok:
                    sol.z = self._condensed.expand(sol.z, basis)
                    sol.info["objective"] = self.qp.objective(sol.z, U_ref)
            t3 = time.perf_counter()
            if self.time_limit is not None and t3 - t2 > self.time_limit:
                sol.status = "time_limit"
            t_lin += t1 - t0
            t_asm += t2 - t1
            t_sol += t3 - t2
            if not sol.ok:
                break
            X, U, S = self.qp.unpack(sol.z)
            good = (sol, qp, it, rows, (X, U, S))
            if it == self.iterations or (it > 1 and float(np.max(np.abs(U - Ubar))) < self.tol):
                break
            Xbar, Ubar = np.vstack([x[None], X[1:self.N]]), U
            warm = sol.z
        times = {"linearize": t_lin, "assemble": t_asm, "solve": t_sol}
        plan = self._accept(x, D, *good) if good is not None else None
        if plan is None:
            plan = self._fallback(x, D, sol.status if sol is not None else "not solved", it)
        plan.times = times
        plan.times["total"] = time.perf_counter() - t_start
        self._plan = plan
        return plan

    def _build_qp(self, x, Xbar, Ubar, D, U_ref):
        """The QP of one iteration: ``(qp, condensed basis or None, stage-0 rows (g0, Gu0, ubar0), t)`` with
        ``t`` the time at which the linearisation ended (the rest is assembly)."""
        comp = self._compiled
        if comp is not None and (self._condensed is None or comp.condensed_compiled):
            Dc = D if D.shape[1] else self._no_disturbance
            if self._condensed is None:
                A_data, b, G_data, h, g0, Gu0 = comp.sparse(x, Xbar, Ubar, Dc)
                t1 = time.perf_counter()
                return self.qp.from_values(A_data, b, G_data, h, U_ref), None, (g0, Gu0, Ubar[0]), t1
            out = comp.condensed(x, Xbar, Ubar, Dc)
            t1 = time.perf_counter()
            qp, basis = self._condensed.from_values(out[:-2], U_ref, comp.polygon)
            return qp, basis, (out[-2], out[-1], Ubar[0]), t1
        A, B, c, g, Gx, Gu = self.model.linearize_all(Xbar, Ubar, D)
        t1 = time.perf_counter()
        rows = (g[0], Gu[0], Ubar[0])
        if self._condensed is None:
            return self.qp.assemble(x, A, B, c, g, Gx, Gu, Xbar, Ubar, U_ref), None, rows, t1
        qp, basis = self._condensed.build(x, A, B, c, g, Gx, Gu, Xbar, Ubar, U_ref)
        return qp, basis, rows, t1

    def _accept(self, x, D, sol, qp, it, rows, unpacked) -> Plan | None:
        X, U, S = unpacked
        u0 = self._checked_input(x, U[0], D[0], rows)
        if u0 is None:
            return None
        if "objective" in sol.info:
            obj = sol.info["objective"]
        elif qp.structure is self.qp:  # the horizon QP's own P (dense when small): the same value, faster
            obj = self.qp.objective(sol.z, q=qp.q)
        else:
            obj = qp.objective(sol.z)
        return Plan(u=u0, X=X, U=U, status=sol.status, slack_max=float(S.max(initial=0.0)),
                    objective=obj, iterations=it)
