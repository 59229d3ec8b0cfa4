"""LTV-MPC: relinearise along the shifted previous plan, solve one sparse conic QP, apply the first input.

Data flow of :meth:`LTVMPC.step` (one control step)::

    x, D, references -> trajectory (previous plan shifted one stage; first step: x held, u = u_ref)
         -> StageData (A_k, B_k, c_k and the path rows C_k x + D_k u <= d_k, by NumPy or one compiled call)
         -> HorizonQP.assemble / Condensed.build (values into a fixed sparsity pattern; references change
            only vectors)
         -> backend.solve -> Plan (first input checked against the hard constraints on the true model)

A failed, NaN or hard-constraint-violating solve never reaches the plant: the step is marked failed and a
safe input is applied instead (the shifted previous plan, else the LQR law), projected onto the hard
constraints at the measured state.
"""

from __future__ import annotations

import threading
import time
import warnings
from dataclasses import dataclass, field

from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import ArrayLike

from .exceptions import ConditioningWarning, ConfigurationError, ModelFaultWarning, NonFiniteError, ShapeError
from .models.base import state_bound_flags
from .models.checks import check_model
from .problem import HorizonQP
from .safety import project_input, safe_input
from .qp import ConicQP
from .solvers import Backend, QPSolution, get_backend
from .solvers import base as _solver_base
from .solvers.base import ACCEPT_TOL
from .stages import References, StageData, linearize_stages
from .terminal import lqr_gain, lqr_terminal, operating_point_of
from .validation import _F64, all_finite, as_vector, as_weight, positive, positive_int

if TYPE_CHECKING:
    from .models.base import Model

class _Exclusive:
    """Holds a controller's lock for one call, non-blocking (see :meth:`ControllerBase.exclusive`)."""

    __slots__ = ("lock", "who", "what")

    def __init__(self, lock: threading.Lock, who: str, what: str) -> None:
        self.lock, self.who, self.what = lock, who, what

    def __enter__(self) -> None:
        if not self.lock.acquire(blocking=False):
            raise ConfigurationError(
                f"{self.who}.{self.what} was called while another call of this controller is running (from "
                f"another thread, or from inside its own model): a controller keeps one plan and one solver "
                f"workspace, so it cannot serve two threads; build one controller per thread")

    def __exit__(self, *exc: object) -> None:
        self.lock.release()


#: the default of ``LTVMPC._trajectory``'s ``previous``: the controller's own last plan
_OWN_PLAN = object()
MIN_STEP = 1.0 / 64  # smallest line-search step of the sequential QP (iterations > 1)


#: Condition number of the terminal weight above which a controller warns (ConditioningWarning): beyond it
#: backends start to fail on feasible QPs (``python -m solvers_bench random``, shown on the docs' robustness
#: page, splits its counts at this limit).
COND_LIMIT = 1e8


@dataclass
class Plan:
    """What one controller step returns.

    Its arrays are read-only (``plan.u.flags.writeable`` is False) on every path: they are also the plan the
    controller shifts at its next step and falls back on, so changing them would change later inputs. Take
    ``plan.u.copy()`` to get an array of your own.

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
        QPs solved this step (1 = real-time iteration), including a failed last one.
    times : dict
        Wall times in seconds: ``linearize``, ``assemble``, ``solve``, ``total``.
    converged : bool
        For ``iterations > 1``: the iteration stopped at a stationary point (last step below ``tol``, or no
        merit decrease with the step below ``sqrt(tol)``) and the plan meets the nonlinear model
        (``violation <= sqrt(tol)``). Always True for the real-time iteration.
    step_norm : float
        Largest change of the predicted inputs and states in the last iteration (max norm).
    violation : float
        Largest violation of the nonlinear model by the plan: dynamics defect ``|x_{k+1} - F(x_k, u_k, d_k)|``
        and hard path rows (their units); computed for ``iterations > 1``.
    iteration_status : list of str
        The status of every QP of this step, in order.
    solver_iterations : int or None
        Iterations the solver took on the last QP of this step (all starts, for a backend that retries),
        where the solver reports them; the main cause of a step's time varying from step to step.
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
    converged: bool = True
    step_norm: float = 0.0
    violation: float = 0.0
    iteration_status: list = field(default_factory=list)
    solver_iterations: int | None = None

    @property
    def ok(self) -> bool:
        """True when the applied input is the QP solution."""
        return not self.fallback


class Controller(Protocol):
    """What :func:`~ltvmpc.simulate` needs of a controller: :class:`LTVMPC`, :class:`~ltvmpc.NMPC` and the
    wrappers (offset-free observer, call recorder) all have it."""

    @property
    def model(self) -> Model: ...

    @property
    def horizon(self) -> int: ...

    def step(self, x: ArrayLike, d: ArrayLike | None = None, *, x_ref: ArrayLike | None = None,
             u_ref: ArrayLike | None = None, u_prev: ArrayLike | None = None) -> Plan: ...

    def reset(self) -> None: ...


class ControllerBase:
    """What every controller in ltvmpc shares: weights, terminal ingredients, references, disturbance handling,
    the hard check of the applied input and the safe fallback. Subclasses implement :meth:`step`.

    Attributes: ``model``, ``N`` (horizon), ``Q``, ``R``, ``P``, ``K`` (LQR gain at the operating point),
    ``sigma``, ``beta``, ``slack_weight``, ``slack_quadratic``, ``operating_point`` ``(x, u, d)``, ``R_delta``,
    ``du_max``, ``soft_state_bounds`` (nx,), ``terminal_constraints``.
    """

    #: the horizon problem's layout (shapes, slacks, references), set by the subclass's constructor
    _layout: HorizonQP

    def _setup_common(self, model: Model, horizon: int, Q: ArrayLike | None, R: ArrayLike | None, sigma: float,
                      beta: float | None, P: ArrayLike | None, slack_weight: float, slack_quadratic: float,
                      operating_point: tuple | None = None, R_delta: ArrayLike | None = None,
                      du_max: ArrayLike | None = None, soft_state_bounds: bool | ArrayLike | None = None,
                      terminal_constraints: bool = False) -> None:
        self.model = model
        nx, nu = model.nx, model.nu
        self.N = positive_int(horizon, "horizon")
        self.Q = as_weight(np.eye(nx) if Q is None else Q, "Q", nx, definite=False)
        self.R = as_weight(np.eye(nu) if R is None else R, "R", nu, definite=True)
        self.sigma = positive(sigma, "sigma", strict=False)
        self.beta = None if beta is None else positive(beta, "beta")
        self.slack_weight = positive(slack_weight, "slack_weight")
        self.slack_quadratic = positive(slack_quadratic, "slack_quadratic", strict=False)
        self.operating_point = operating_point_of(model, operating_point)
        check_model(model, self.operating_point)
        if P is None:
            self.P, self.K = lqr_terminal(model, self.Q, self.R, *self.operating_point)
        else:  # given: no DARE; the fallback's gain from one Riccati step with this P
            self.P = as_weight(P, "P", nx, definite=False)
            self.K = lqr_gain(model, self.P, self.R, *self.operating_point)
        self._check_terminal_weight(given=P is not None)
        self.R_delta = None if R_delta is None else as_weight(R_delta, "R_delta", nu, definite=False)
        self.du_max = None
        if du_max is not None:
            du = as_vector(np.broadcast_to(np.asarray(du_max, float), (nu,)) if np.ndim(du_max) == 0 else du_max,
                           "du_max", nu, allow_inf=True)
            if np.any(du <= 0):
                raise ConfigurationError(f"du_max (largest input change per step) must be > 0 (inf: no bound), "
                                         f"got {du.tolist()}")
            self.du_max = du
        self.soft_state_bounds = (np.asarray(model.soft_state_bounds, bool) if soft_state_bounds is None
                                  else state_bound_flags(soft_state_bounds, nx))
        self.terminal_constraints = bool(terminal_constraints)
        self._plan: Plan | None = None
        self._u_applied: np.ndarray | None = None
        self._hard_index = np.flatnonzero(~np.asarray(model.soft_constraints, bool))
        #: held while a step (or reset, warm) runs: a second thread entering raises instead of corrupting
        #: the plan, the solver's workspace or the native buffers (see :meth:`exclusive`)
        self._busy = threading.Lock()
        self._fault_warned = False

    def exclusive(self, what: str = "step()") -> _Exclusive:
        """A context manager that holds this controller for one call of ``what``; a second thread that enters
        while it is held gets a :class:`~ltvmpc.ConfigurationError` at once (nothing is changed). A controller
        keeps one plan, one solver workspace and one set of native buffers, so two threads stepping it
        would mix their states; give each thread a controller of its own."""
        return _Exclusive(self._busy, type(self).__name__, what)

    def _keep(self, plan: Plan) -> Plan:
        """Make ``plan`` the controller's last plan (shifted at the next step) with read-only arrays of its
        own, and its input the applied one; returns it."""
        for name in ("u", "X", "U"):
            a = getattr(plan, name)
            if a.flags.writeable:  # (the one native call already returns read-only copies)
                a = np.array(a, dtype=float)
                a.flags.writeable = False
                setattr(plan, name, a)
        self._plan = plan
        self._u_applied = plan.u
        return plan

    def _fault_plan(self, exc: Exception, x: ArrayLike, d: ArrayLike | None, x_ref: ArrayLike | None,
                    u_ref: ArrayLike | None, u_prev: ArrayLike | None) -> Plan:
        """The safe fallback of a step in which the model (or anything else after the arguments were checked)
        raised ``exc``: the exception in ``plan.status`` and ``plan.fallback``, one
        :class:`~ltvmpc.exceptions.ModelFaultWarning` per controller until :meth:`reset`. The arguments are
        validated again (a bad one raises as usual)."""
        xv = as_vector(x, "state x", self.model.nx)
        D = self.disturbance_stack(d)
        refs = self.references(x_ref, u_ref, u_prev)
        status = f"exception in the step ({type(exc).__name__}: {exc})"
        if not self._fault_warned:
            self._fault_warned = True
            warnings.warn(f"{type(self).__name__}.step: {status}; the safe fallback input was applied (pass "
                          f"on_model_error='raise' to debug); later ones are reported in plan.status only",
                          ModelFaultWarning, stacklevel=3)
        return self._keep(self._fallback(xv, D, status, 0, refs))

    def _check_terminal_weight(self, given: bool) -> None:
        """Refuse a singular terminal weight under a terminal ellipse, naming what the user passed; warn (a
        :class:`~ltvmpc.exceptions.ConditioningWarning`) when its condition number exceeds
        :data:`COND_LIMIT`."""
        w = np.linalg.eigvalsh(self.P)
        names = self.model.state_names
        scale = max(float(w.max()), 1e-300)
        singular = float(w.min()) <= 1e-12 * scale
        if singular and self.beta is not None:
            if given:
                raise ConfigurationError(
                    f"the terminal ellipse (beta={self.beta:g}) needs a positive definite terminal weight, but the P "
                    f"you passed has eigenvalues {np.round(w, 12).tolist()}; pass a positive definite P, or "
                    f"beta=None for no terminal ellipse")
            qw = np.diag(self.Q)
            zero = [names[i] for i in np.flatnonzero(qw <= 1e-12 * max(float(qw.max()), 1e-300))]
            why = (f"Q gives no weight to {', '.join(zero)}" if zero else
                   f"Q is singular (eigenvalues {np.round(np.linalg.eigvalsh(self.Q), 12).tolist()})")
            raise ConfigurationError(
                f"the terminal ellipse (beta={self.beta:g}) needs a positive definite terminal weight, but the DARE "
                f"solution for your Q is singular ({why}); give Q positive weight on every state, pass P=, or "
                f"beta=None for no terminal ellipse")
        if not singular:
            cond = scale / float(w.min())
            if cond > COND_LIMIT:
                import warnings
                source = "the P you passed" if given else (
                    "the DARE solution at the operating point (the model linearised there is weakly "
                    "controllable, or Q nearly singular)")
                warnings.warn(
                    f"terminal weight P has condition number {cond:.1e} (> {COND_LIMIT:.0e}), from {source}: "
                    f"solvers may fail on feasible QPs; scale the states, give Q more weight, or pass a better-"
                    f"conditioned P", ConditioningWarning, stacklevel=4)

    @property
    def horizon(self) -> int:
        """Prediction horizon N."""
        return self.N

    def reset(self) -> None:
        """Forget the previous plan and the previously applied input."""
        self._plan = None
        self._u_applied = None
        self._fault_warned = False

    def step(self, x: ArrayLike, d: ArrayLike | None = None, *, x_ref: ArrayLike | None = None,
             u_ref: ArrayLike | None = None, u_prev: ArrayLike | None = None) -> Plan:  # pragma: no cover - interface
        raise NotImplementedError

    def disturbance_stack(self, d: ArrayLike | None) -> np.ndarray:
        """Disturbance over the horizon as ``(N, nd)`` from ``None`` (zeros), ``(nd,)`` (held) or ``(N, nd)``."""
        nd, N = self.model.nd, self.N
        if d is None:
            return np.zeros((N, nd))
        D = d if type(d) is np.ndarray and d.dtype is _F64 else np.asarray(d, float)
        if D.shape == (nd,) or (nd == 1 and D.ndim == 0):
            D = np.tile(D.reshape(1, nd), (N, 1))
        if D.shape != (N, nd):
            raise ShapeError(f"disturbance d must have shape ({nd},) or ({N}, {nd}), got {D.shape}")
        if not all_finite(D):
            raise NonFiniteError(f"disturbance d must be finite, got {D.tolist()}")
        return D

    def _rollout(self, x: np.ndarray, U: np.ndarray, D: np.ndarray) -> np.ndarray:
        """States ``(N+1, nx)`` of the model simulated from ``x`` along ``U (N, nu)``."""
        m = self.model
        X = np.empty((self.N + 1, m.nx))
        X[0] = x
        for j in range(self.N):
            X[j + 1] = m.step(X[j], U[j], D[j])
        return X

    def references(self, x_ref: ArrayLike | None = None, u_ref: ArrayLike | None = None,
                   u_prev: ArrayLike | None = None) -> References:
        """The validated references of one step (see :meth:`LTVMPC.step`); ``u_prev`` defaults as described
        there. ``self._layout`` is the controller's :class:`~ltvmpc.problem.HorizonQP` (its shapes and slacks)."""
        if x_ref is None and u_ref is None and u_prev is None and self.R_delta is None and self.du_max is None:
            return self._layout.zero_references  # shared and never modified: no rate term reads u_prev
        refs = self._layout.references(x_ref, u_ref)
        refs.u_prev = self._previous_input(u_prev, None if u_ref is None else refs.u)
        return refs

    def _previous_input(self, u_prev: ArrayLike | None, U_ref: np.ndarray | None) -> np.ndarray:
        """``u_{-1}`` of the rate terms: ``u_prev`` if given, else the input applied at the previous step, else
        (first step) ``u_ref[0]`` or the operating point's input, clipped to the input box."""
        m = self.model
        if u_prev is not None:
            return as_vector(u_prev, "u_prev", m.nu)
        if self._u_applied is not None:
            return self._u_applied
        u = U_ref[0] if U_ref is not None else self.operating_point[1]
        return np.clip(u, m.u_lb, m.u_ub)

    def _input_box(self, u_prev: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The hard box of the applied input: the input bounds, within ``du_max`` of ``u_prev``."""
        m = self.model
        if self.du_max is None:
            return m.u_lb, m.u_ub
        return np.maximum(m.u_lb, u_prev - self.du_max), np.minimum(m.u_ub, u_prev + self.du_max)

    def _hard_rows(self, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Hard path rows at stage 0 as ``Gu u <= h`` (exact: the rows are linear in u)."""
        hard = self._hard_index
        g, _, Gu = self.model.constraint_jacobians(x, u, d)
        return Gu[hard], (Gu[hard] @ u - g[hard])

    def _checked_input(self, x: np.ndarray, u0: np.ndarray, d: np.ndarray, box: tuple[np.ndarray, np.ndarray],
                       rows: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray | None:
        """``u0`` projected within tolerance onto the hard constraints, or None if it violates them.

        ``box = (lo, hi)`` the input's hard box; ``rows = (Gu (ng, nu), h (ng,))`` all path rows at stage 0 as
        ``Gu u <= h`` (from the stage data), else they are evaluated with the model at ``(x, u0, d)``."""
        lo, hi = box
        # the box within ACCEPT_TOL scaled to the bound (a NaN fails the comparison); clipped onto it, the input
        # to return if the hard rows hold
        clipped = np.minimum(np.maximum(u0, lo), hi)
        gap = np.abs(clipped - u0)
        g = float(gap.max(initial=0.0))
        if not g <= ACCEPT_TOL:  # (NaN fails) beyond the unscaled tolerance: each input against its bound's scale
            if g != g or not bool(np.all(gap <= ACCEPT_TOL * (1.0 + np.abs(clipped)))):
                return None
        hard = self._hard_index
        if not hard.size:
            return clipped
        if rows is None:
            Gu, h = self._hard_rows(x, u0, d)
            r = Gu @ u0 - h
        else:  # every row's value first, then the hard ones (one selection instead of two)
            r = rows[0] @ u0 - rows[1]
            if hard.size < r.size:
                r = r[hard]
        worst = float(r.max())
        if worst <= 0.0:  # inside the hard rows: only the box clip (within ACCEPT_TOL) is left to do
            return clipped
        if rows is not None:
            Gu, h = rows[0][hard], rows[1][hard]
        if not bool(np.all(r <= ACCEPT_TOL * (1.0 + np.abs(h)))):  # NaN fails too
            return None
        return project_input(u0, lo, hi, Gu, h)  # (exactly onto the hard constraints)

    def _fallback(self, x: np.ndarray, D: np.ndarray, status: str, it: int, refs: References) -> Plan:
        N = self.N
        if self._plan is not None:
            U = np.vstack([self._plan.U[1:], self._plan.U[-1:]])
            cause = "shifted previous plan"
        else:
            U = np.tile(refs.u[0] - self.K @ (x - refs.x[0]), (N, 1))
            cause = "LQR law"
        box = self._input_box(refs.u_prev)
        try:  # (the model's own code: if it raises here too, the input is held to the box alone)
            Gu, h = self._hard_rows(x, U[0], D[0])
        except Exception:
            Gu, h = np.zeros((0, self.model.nu)), np.zeros(0)
            cause += ", the model's rows failed: input clipped to its box"
        u0, feasible = safe_input(U[0], *box, Gu, h)
        if not feasible:  # no input meets the hard rows here: the least-violating one, and the plan says so
            cause += ", no input meets the hard rows: least-violating input"
        U[0] = u0
        try:
            X = self._rollout(x, U, D)
        except Exception:
            X = np.tile(x, (N + 1, 1))
        if not np.isfinite(X).all():
            X = np.tile(x, (N + 1, 1))
        return Plan(u=u0, X=X, U=U, status=status, fallback=f"{cause} ({status})", iterations=it)


class LTVMPC(ControllerBase):
    """Linear-time-varying MPC on a sparse conic QP with a swappable solver backend.

    At every :meth:`step` the model is linearised along the previous plan shifted one stage, and one QP
    (or, with ``iterations > 1``, a few) is solved for

    ``sum_k (x_k - x_ref_k)' Q (x_k - x_ref_k) + (u_k - u_ref_k)' R (u_k - u_ref_k) + du_k' R_delta du_k
    + sigma (x_N - x_ref_N)' P (x_N - x_ref_N) + slack penalties``, with ``du_k = u_k - u_{k-1}``,

    subject to the linearised dynamics, the input bounds (hard), the state bounds (soft or hard), the path
    rows ``g(x, u, d) <= 0`` (soft or hard), optional rate bounds ``|du_k| <= du_max`` and an optional soft
    terminal ellipse ``(x_N - x_ref_N)' P (x_N - x_ref_N) <= beta``.

    Parameters
    ----------
    model : Model
        Prediction model (your own :class:`~ltvmpc.models.Model` subclass, or e.g.
        :class:`~ltvmpc.models.UAMPipeModel`).
    horizon : int
        Prediction horizon ``N`` (stages), >= 1.
    Q : array (nx, nx) or (nx,)
        State weight (symmetric positive semidefinite; a vector is a diagonal). Default identity.
    R : array (nu, nu) or (nu,)
        Input weight (symmetric positive definite). Default identity.
    sigma : float
        Terminal cost scale (default 1: the LQR cost-to-go).
    beta : float or None
        Terminal ellipse level ``x' P x <= beta`` around ``x_ref_N`` (soft, exact L1 penalty); default
        ``None``: no terminal set.
    P : array (nx, nx), optional
        Terminal weight; when given no DARE is solved. Default the DARE solution of the model linearised at
        ``operating_point``.
    solver : str or Backend
        Backend name (see ``ltvmpc solvers``) or an instance.
    slack_weight : float
        L1 penalty on slacks of soft rows (state bounds, soft path rows, terminal ellipse); exact when it
        exceeds the constraints' multipliers.
    slack_quadratic : float
        Extra quadratic slack penalty ``s^2 / 2`` (zero slope at 0, so exactness is kept; helps ADMM/ALM solvers).
    polygon_facets : int
        Facets of the inscribed polygon used by QP-only backends for the terminal ellipse.
    iterations : int
        QPs per step, at most: 1 is the real-time iteration; more make a sequential QP method that
        converges to the NMPC's solution (see ``globalization``, :attr:`Plan.converged`).
    tol : float
        Stop iterating when the predicted inputs and states change by less than ``tol`` (max norm).
    globalization : str
        For ``iterations > 1``: ``"line_search"`` (default) keeps dynamically feasible iterates (the model
        simulated along the inputs) and backtracks along each later QP's input step until an exact-penalty
        merit function (cost, soft-row penalties with the QP's slacks, ``slack_weight`` times the hard rows'
        violations) does not increase; it stops when the QP's step is below ``tol``, or when no step
        decreases the merit (converged if the step is below ``sqrt(tol)``). ``"none"`` takes every full
        step (which can cycle near active constraints).
    solver_options : dict, optional
        Settings passed to the backend's solver.
    time_limit : float, optional
        Per-step solver time limit (s). A solve that takes longer counts as failed (status
        ``"time_limit (...)"``, with the solver's own status) and the safe fallback input is applied. It is also
        the backend's time budget (:meth:`~ltvmpc.solvers.Backend.set_time_budget`): every solver and retry
        chain stops within it (OSQP, Clarabel and DAQP by their own time limits, PIQP and ProxSuite by an
        iteration limit sized from their measured time per iteration, riccati and qpsolvers by stopping
        their retries). Default None: no limit, and a budget of
        :data:`~ltvmpc.solvers.base.DEFAULT_BUDGET_SAMPLES` sample times.
    formulation : str
        ``"sparse"`` (states kept as variables, banded QP; linear cost in N) or ``"condensed"`` (states
        eliminated, dense QP in the inputs and slacks; for short horizons and dense solvers such as
        ``daqp``, ``quadprog``, ``qpsolvers:proxqp``).
    evaluation : str
        How the per-step stage data are computed: ``"compiled"`` (one CasADi function with exact
        derivatives, built once from the model's ``f_symbolic``/``constraints_symbolic``, see
        :mod:`ltvmpc.compiled`), ``"numpy"`` (the model's ``linearize_all``), ``"auto"`` (a
        :class:`~ltvmpc.LinearModel`'s stage data built once at construction, reported as
        ``evaluation == "constant"``; else compiled when the model supports it), or ``"jit"`` (compiled,
        then generated as C and built with the system's C compiler, cached on disk; the first build takes a
        few seconds). All give the same QP (checked at construction).
    operating_point : tuple, optional
        ``(x, u)`` or ``(x, u, d)`` where the DARE for ``P`` is solved (an equilibrium, e.g. a hover
        thrust). Default the model's ``operating_point``, else the origin.
    R_delta : array (nu, nu) or (nu,), optional
        Input-rate weight on ``u_k - u_{k-1}`` (``u_{-1}``: the input applied at the previous step).
    du_max : float or array (nu,), optional
        Hard bound on ``|u_k - u_{k-1}|`` per input and step (``inf``: none for that input).
    soft_state_bounds : bool or array of bool (nx,), optional
        Which state bounds are soft; default the model's ``soft_state_bounds`` (all soft unless it says).
    terminal_constraints : bool
        Also impose the path rows at the terminal state ``x_N`` (with ``u_{N-1}`` held).
    native_step : bool or None
        Take each step by a fast path instead of the general Python step, where one applies (with
        ``iterations=1``):

        * one native call (:mod:`ltvmpc.native_step`), with ``solver="riccati"`` and stage data from a
          :class:`~ltvmpc.LinearModel` or the compiled stage function (``evaluation`` ``"constant"``,
          ``"compiled"`` or ``"jit"``): the QP's vectors, the solve and the check of the first input in C;
        * maps built once (:mod:`ltvmpc.condensed_step`), for a :class:`~ltvmpc.LinearModel` with
          ``formulation="condensed"`` and ``solver="daqp"``: the condensed QP's vectors and the plan as
          matrix-vector products around one DAQP solve.

        Any step the fast path does not accept outright goes through the Python step, so the plans are the
        same. Default None: when possible (:attr:`native_step` says whether it is used); True: required
        (:class:`ConfigurationError` naming why not); False: never.
    on_model_error : str
        ``"fallback"`` (default): an exception raised inside :meth:`step` by the model's own code (or by
        anything else once the arguments are checked), or a wrong shape it returns, gives the safe fallback
        input, with the exception in ``plan.status`` and ``plan.fallback`` and one
        :class:`~ltvmpc.exceptions.ModelFaultWarning` per controller; ``"raise"``: the exception propagates,
        for debugging a model. Bad arguments to :meth:`step` always raise.

    A controller serves one thread: :meth:`step`, :meth:`warm` and :meth:`reset` entered from a second thread
    while one runs raise :class:`ConfigurationError` (one controller per thread). It cannot be copied or
    pickled (it holds compiled code and solver workspaces): build another with the same arguments.
    """

    def __init__(self, model: Model, horizon: int = 7, Q: ArrayLike | None = None, R: ArrayLike | None = None,
                 sigma: float = 1.0, beta: float | None = None, P: ArrayLike | None = None,
                 solver: str | Backend = "clarabel", slack_weight: float = 1e3, slack_quadratic: float = 1.0,
                 polygon_facets: int = 16,
                 iterations: int = 1, tol: float = 1e-8, solver_options: dict | None = None,
                 time_limit: float | None = None, formulation: str = "sparse", evaluation: str = "auto",
                 operating_point: tuple | None = None, R_delta: ArrayLike | None = None,
                 du_max: ArrayLike | None = None, soft_state_bounds: bool | ArrayLike | None = None,
                 terminal_constraints: bool = False, globalization: str = "line_search",
                 native_step: bool | None = None, on_model_error: str = "fallback") -> None:
        self._setup_common(model, horizon, Q, R, sigma, beta, P, slack_weight, slack_quadratic, operating_point,
                           R_delta, du_max, soft_state_bounds, terminal_constraints)
        self.iterations = positive_int(iterations, "iterations")
        if on_model_error not in ("fallback", "raise"):
            raise ConfigurationError(f"on_model_error must be 'fallback' or 'raise', got {on_model_error!r}")
        #: what a step does when the model raises (or returns a wrong shape) inside it: ``"fallback"`` applies
        #: the safe input (the exception in ``plan.status``, one ModelFaultWarning), ``"raise"`` re-raises
        self.on_model_error = on_model_error
        if globalization not in ("line_search", "none"):
            raise ConfigurationError(f"globalization must be 'line_search' or 'none', got {globalization!r}")
        self.globalization = globalization
        self.tol = positive(tol, "tol")
        # (the fast path, set below; the time limit's setter writes through to its one call)
        self._native: NativeStep | CondensedStep | None = None
        self.time_limit = time_limit
        if isinstance(solver, Backend):
            self.backend = solver
        elif isinstance(solver, str):
            self.backend = get_backend(solver, polygon_facets=polygon_facets, **dict(solver_options or {}))
        else:
            raise ConfigurationError(f"solver must be a backend name or a Backend, got {type(solver).__name__}")
        if (self.R_delta is not None or self.du_max is not None) and not getattr(self.backend, "stage_coupling",
                                                                                   True):
            raise ConfigurationError(
                f"solver {self.backend.name!r} takes no terms that couple neighbouring stages' inputs; R_delta "
                f"and du_max need another solver (e.g. piqp, clarabel, osqp)")
        self.qp = HorizonQP(model, self.N, self.Q, self.R, self.P, self.sigma, self.beta, self.slack_weight,
                            slack_quadratic=self.slack_quadratic, R_delta=self.R_delta, du_max=self.du_max,
                            soft_state=self.soft_state_bounds, terminal_rows=self.terminal_constraints)
        self._layout = self.qp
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
        from .models.linear import LinearModel
        self._compiled = None
        #: a LinearModel's stage data, built once (``evaluation="constant"``): no relinearisation per step
        self._constant: StageData | None = None
        self._constant_E: tuple[np.ndarray, np.ndarray] | None = None
        if isinstance(model, LinearModel) and evaluation == "auto":
            self._constant = self._constant_stages(model)
        elif evaluation != "numpy":
            if supports_compilation(model):
                facets = None if getattr(self.backend, "native_cones", True) else self.backend.polygon_facets
                self._compiled = CompiledStep(self.qp, self._condensed, jit=evaluation == "jit",
                                              polygon_facets=facets)
            elif evaluation in ("compiled", "jit"):
                raise ConfigurationError(
                    f"evaluation={evaluation!r} needs a model with f_symbolic (or step_symbolic, for a model with "
                    f"its own step) and constraints_symbolic; {type(model).__name__} has not; use "
                    f"evaluation='auto' or 'numpy'")
        #: how the stage data is computed: ``"constant"`` (a LinearModel's, built once), ``"compiled"``,
        #: ``"jit"`` or ``"numpy"``
        self.evaluation = ("constant" if self._constant is not None else "numpy" if self._compiled is None
                           else "jit" if self._compiled.jit else "compiled")
        self._no_disturbance = np.zeros((self.N, 1))
        self.backend.prepare(self.qp)  # native code is built now (ConfigurationError if it cannot be), never in step
        # every solve, with its retries, ends within the time limit, or without one within a few sample times
        samples = _solver_base.DEFAULT_BUDGET_SAMPLES  # (read now: None turns the default budget off)
        self.backend.set_time_budget(self.time_limit if self.time_limit is not None
                                     else None if samples is None else samples * model.ts)
        from .condensed_step import CondensedStep, condensed_step_unavailable
        from .native_step import NativeStep, native_step_unavailable
        if native_step not in (None, True, False):
            raise ConfigurationError(f"native_step must be None, True or False, got {native_step!r}")
        reason = native_step_unavailable(self)
        fast: type[NativeStep] | type[CondensedStep] = NativeStep
        if reason is not None:
            reason_c = condensed_step_unavailable(self)
            if reason_c is None:
                reason, fast = None, CondensedStep
            else:
                reason = f"{reason} for the native step, and {reason_c} for the condensed step"
        if native_step and reason is not None:
            raise ConfigurationError(f"native_step=True: {reason}")
        self._native = fast(self) if native_step is not False and reason is None else None
        #: whether steps take a fast path (one native call with solver 'riccati', see :mod:`ltvmpc.native_step`,
        #: or the condensed maps with solver 'daqp', see :mod:`ltvmpc.condensed_step`)
        self.native_step = self._native is not None
        # a step as one call of the extension (ltvmpc.native_step, StepCall), with or without references;
        # without them the shared zero references (riccati takes no rate terms, which would read the previous
        # input)
        self._step_call = getattr(self._native, "call", None)

    @property
    def time_limit(self) -> float | None:
        """Per-step solver time limit (s), or None (see the class's parameters). Set between steps, it changes
        which solves count as failed (validated: a positive number or None); the backend's time budget for
        its retries stays the one the constructor gave it."""
        return self._time_limit

    @time_limit.setter
    def time_limit(self, value: float | None) -> None:
        self._time_limit = None if value is None else positive(value, "time_limit (s)")
        call = getattr(self._native, "call", None)
        if call is not None:  # (the one call returns a step over the limit as its parts, for the fallback)
            call.time_limit = np.inf if self._time_limit is None else self._time_limit

    def working_set(self) -> list[np.ndarray]:
        """The arrays the one native call of a step reads and writes (``solver="riccati"`` with
        ``native_step``; see :meth:`ltvmpc.native_step.NativeStep.working_set`), side by side in memory but for
        the stage function's own buffers: for a real-time loop that locks or touches them ahead of a step, or
        to measure their footprint. Empty for any other controller."""
        ws = getattr(self._native, "working_set", None)  # (the condensed step has none)
        return ws() if ws is not None else []

    @property
    def can_warm(self) -> bool:
        """Whether :meth:`warm` is available: the step is one native call (``solver="riccati"`` with
        ``native_step`` and a :class:`~ltvmpc.LinearModel`, or ``evaluation="jit"``)."""
        return self._step_call is not None

    def warm(self) -> None:
        """Run the step once more on the data of the last step, without changing anything the next step
        reads or returns, so that the next step finds the controller's code and data in the CPU's caches.

        A control loop that sleeps between its steps returns to caches that served other work in the meantime
        (on a shared or virtual machine, within milliseconds), and its step then takes several times as long
        as back to back. Calling ``warm()`` shortly before the tick (a fraction of a millisecond: the caches
        are lost again over longer waits) takes that reload off the path from the measurement to the input.
        Costs one step; the next step's plan is exactly the one it would have been without the call
        (``tests/test_native_step.py``). Raises :class:`~ltvmpc.ConfigurationError` for a controller whose
        step is not one native call (see :attr:`can_warm`)."""
        if self._step_call is None:
            raise ConfigurationError(
                "warm() needs a step that is one native call: solver='riccati' with native_step, on a "
                f"LinearModel or with evaluation='jit'; this controller has solver={self.solver_name!r}, "
                f"evaluation={self.evaluation!r}, native_step={self.native_step}")
        with self.exclusive("warm()"):
            self._native.warm()  # type: ignore[union-attr]  # (a NativeStep: only it has the one call)

    @property
    def solver_name(self) -> str:
        """Name of the backend in use."""
        return self.backend.name

    def reset(self) -> None:
        """Forget the previous plan and applied input (the next step linearises around ``x`` held, ``u =
        u_ref``)."""
        with self.exclusive("reset()"):
            super().reset()
            self.backend.reset()
            fast = getattr(self, "_native", None)  # (reset also runs during construction)
            if fast is not None:
                fast.reset()

    def __deepcopy__(self, memo: dict) -> LTVMPC:
        raise ConfigurationError("an LTVMPC cannot be copied (it holds compiled code, native buffers and solver "
                                 "workspaces): build another with the same arguments")

    def __reduce_ex__(self, protocol: Any) -> Any:
        raise ConfigurationError("an LTVMPC cannot be pickled (it holds compiled code, native buffers and "
                                 "solver workspaces): pickle the arguments you built it with, and build it "
                                 "again where it is needed")

    def next_qp(self, x: ArrayLike, d: ArrayLike | None = None, *, x_ref: ArrayLike | None = None,
                u_ref: ArrayLike | None = None, u_prev: ArrayLike | None = None) -> ConicQP:
        """The sparse horizon QP that the next :meth:`step` from ``x`` solves first (linearised along the
        shifted previous plan), without solving it or changing the controller; to inspect a step or hand the
        same QP to another backend (``backend.solve(qp)``). Arguments as in :meth:`step`; a condensed
        controller solves the condensed form of this QP."""
        x = as_vector(x, "state x", self.model.nx)
        D = self.disturbance_stack(d)
        refs = self.references(x_ref, u_ref, u_prev)
        Xbar, Ubar, _ = self._trajectory(x, refs)
        return self.qp.assemble(self.stage_data(x, Xbar, Ubar, D), refs)

    def _trajectory(self, x: np.ndarray, refs: References, out: tuple[np.ndarray, np.ndarray] | None = None,
                    previous: Any = _OWN_PLAN) -> tuple[np.ndarray, np.ndarray, bool]:
        """``(Xbar (N+1, nx), Ubar (N, nu), warm)``: the previous plan shifted one stage (first step: ``x`` held,
        ``u = u_ref``); ``warm`` is False on the first step. Written into ``out = (Xbar, Ubar)`` when given
        (the compiled stage function's argument buffer, for the native step), else into new arrays.
        ``previous`` (anything with ``X (N+1, nx)``, ``U (N, nu)``, or None for none) stands in for the
        controller's own last plan, for the native step's check of its own shift."""
        N = self.N
        Xw, Ubar = (np.empty((N + 1, self.model.nx)), np.empty((N, self.model.nu))) if out is None else out
        plan = self._plan if previous is _OWN_PLAN else previous
        if plan is None:
            Xw[:] = x
            Ubar[:] = refs.u
            return Xw, Ubar, False
        X, U = plan.X, plan.U
        Xw[0], Xw[1:N], Xw[N] = x, X[2:], X[N]  # [x, x_2, ..., x_N, x_N]: the previous prediction shifted
        Ubar[:-1], Ubar[-1] = U[1:], U[-1]
        return Xw, Ubar, True

    def step(self, x: ArrayLike, d: ArrayLike | None = None, *, x_ref: ArrayLike | None = None,
             u_ref: ArrayLike | None = None, u_prev: ArrayLike | None = None) -> Plan:
        """One control step from measured state ``x (nx,)``.

        Parameters
        ----------
        x : array (nx,)
            Measured state.
        d : array (nd,) or (N, nd), optional
            Disturbance forecast: held over the horizon, or one value per stage; default zero.
        x_ref : array (nx,) or (N+1, nx), optional
            State reference (held, or one per stage ``k = 0..N``); default zero. May change every step.
        u_ref : array (nu,) or (N, nu), optional
            Input reference (held, or one per stage); default zero.
        u_prev : array (nu,), optional
            Input applied before this step, for ``R_delta`` and ``du_max``; default the input this controller
            applied at its previous step (first step: ``u_ref[0]``, else the operating point's input, each
            clipped to the input box).

        Returns a :class:`Plan` (read-only arrays); ``plan.u`` is safe to apply whatever the solver, or the
        model (see ``on_model_error``), did. Raises :class:`~ltvmpc.exceptions.ShapeError` /
        :class:`~ltvmpc.exceptions.NonFiniteError` naming a bad argument, and
        :class:`~ltvmpc.ConfigurationError` when another thread is inside this controller.
        """
        t_start = time.perf_counter()
        with self.exclusive():
            try:
                return self._step(t_start, x, d, x_ref, u_ref, u_prev)
            except ConfigurationError:  # (a bad argument: ShapeError, NonFiniteError, ...)
                raise
            except Exception as exc:  # the model's own fault: the safe input, not a crashed loop
                if self.on_model_error == "raise":
                    raise
                return self._fault_plan(exc, x, d, x_ref, u_ref, u_prev)

    def _step(self, t_start: float, x: ArrayLike, d: ArrayLike | None, x_ref: ArrayLike | None,
              u_ref: ArrayLike | None, u_prev: ArrayLike | None) -> Plan:
        """:meth:`step` once the controller is held: the fast path's one call, else the Python step."""
        native = self._native is not None
        call = self._step_call
        if call is not None:
            ns: Any = self._native  # (a NativeStep: only it has the one call)
            if ns.shifts and self._plan is not ns.seen:  # the call shifts another plan than its own last one
                ns.follow(self._plan)
            no_refs = x_ref is None and u_ref is None and u_prev is None
            if no_refs:
                if not ns.zero_refs_written:
                    ns.clear_references()
                # a Plan: accepted; None: an argument not in the call's form (validated below); int: not accepted
                out = call(t_start, x, d)
            else:
                ns.zero_refs_written = False  # (the call writes them, or leaves them to the Python step)
                out = call(t_start, x, d, x_ref, u_ref, u_prev)  # (riccati has no rate terms: no term reads u_prev)
            if type(out) is Plan:  # (built by the call, its times included, its arrays read-only copies)
                ns.seen = self._plan = out  # (the plan the call wrote into its buffers, to shift next)
                self._u_applied = out.u
                return out
            if type(out) is tuple:  # accepted, but the solve took longer than time_limit: the fallback
                # (references validated there, only for a step with them: the fallback's LQR law is around them)
                return self._native_accepted(out, x, d, self._layout.zero_references if no_refs else None, t_start,
                                             x_ref, u_ref, u_prev)
            native = out is None  # (a return code: the native call ran on these data, the Python step follows)
        x = as_vector(x, "state x", self.model.nx)
        D = self.disturbance_stack(d)
        refs = self.references(x_ref, u_ref, u_prev)
        box = self._input_box(refs.u_prev)
        if native:
            plan = self._native_plan(x, D, refs, box, t_start)
            if plan is not None:
                return plan
        Xbar, Ubar, shifted = self._trajectory(x, refs)
        t_lin = t_asm = t_sol = 0.0
        sol = None
        good = None  # (solution, qp, iteration, stage-0 rows, unpacked X, U, S) of the last successful iteration
        it = 0
        # the shifted previous plan as the solver's starting point, for backends that use one (a wrapping
        # backend declares what it wraps: FaultInjectingBackend, the benchmark suite's proxy)
        warm = (self.qp.pack(Xbar, Ubar, x_ref_N=None if refs.zero else refs.x[self.N])
                if shifted and self.backend.warm_start else None)
        statuses: list[str] = []
        step_norm, converged = 0.0, self.iterations == 1
        merit = np.inf  # (set by the first iteration before any comparison)
        for it in range(1, self.iterations + 1):
            t0 = time.perf_counter()
            qp, basis, rows, t1 = self._build_qp(x, Xbar, Ubar, D, refs)
            t2 = time.perf_counter()
            if basis is None:
                sol = self.backend.solve(qp, warm)
            else:
                assert self._condensed is not None  # a basis comes only from the condensed formulation
                sol = self.backend.solve(qp, self._condensed.restrict(warm))
                if sol.ok and sol.z is not None:
                    sol.z = self._condensed.expand(sol.z, basis, refs)
                    sol.info["objective"] = self.qp.objective(sol.z, refs)
            t3 = time.perf_counter()
            if self.time_limit is not None and t3 - t2 > self.time_limit:
                sol.status = f"time_limit ({t3 - t2:.3g} s > {self.time_limit:g} s; solver: {sol.status})"
            t_lin += t1 - t0
            t_asm += t2 - t1
            t_sol += t3 - t2
            statuses.append(sol.status)
            if not sol.ok or sol.z is None:
                converged = False  # (a failed later iteration leaves the last good QP solution, not converged)
                break
            X, U, S = self.qp.unpack(sol.z)
            good = (sol, qp, it, rows, (X, U, S))
            if self.iterations == 1:
                break
            step_norm = max(float(np.max(np.abs(U - Ubar))), float(np.max(np.abs(X - Xbar))))
            if it > 1 and step_norm < self.tol:
                converged = True
                break
            if it == self.iterations:
                break
            if self.globalization == "line_search":
                # iterates are dynamically feasible (the model simulated along the inputs), so the merit's
                # dynamics term vanishes and full steps near the solution are not rejected for their
                # second-order defect (the Maratos effect); from the second QP on, backtrack along the input
                # step until the merit decreases
                if it == 1:
                    Xbar, Ubar = self._rollout(x, U, D), U
                    merit = self._merit(Xbar, Ubar, D, refs)[0]
                else:
                    alpha, accepted = 1.0, False
                    while alpha >= MIN_STEP:
                        Ua = Ubar + alpha * (U - Ubar)
                        Xa = self._rollout(x, Ua, D)
                        trial = self._merit(Xa, Ua, D, refs)[0]
                        if trial <= merit:
                            accepted = True
                            break
                        alpha *= 0.5
                    if not accepted:  # no decrease along this step: stationary to rounding when the step is small
                        converged = step_norm <= np.sqrt(self.tol)
                        break
                    Xbar, Ubar, merit = Xa, Ua, trial
            else:
                Xbar, Ubar = np.vstack([x[None], X[1:]]), U
            warm = sol.z
        times = {"linearize": t_lin, "assemble": t_asm, "solve": t_sol}
        plan = self._accept(x, D, box, *good) if good is not None else None
        if plan is None:
            plan = self._fallback(x, D, sol.status if sol is not None else "not solved", it, refs)
        elif self.iterations > 1:
            plan.violation = self._merit(plan.X, plan.U, D, refs)[1]
            plan.converged = converged and plan.violation <= np.sqrt(self.tol)
        plan.iterations = it
        plan.step_norm = step_norm
        plan.iteration_status = statuses
        plan.solver_iterations = sol.iterations if sol is not None else None
        plan.times = times
        plan.times["total"] = time.perf_counter() - t_start
        return self._keep(plan)

    def _native_plan(self, x: np.ndarray, D: np.ndarray, refs: References, box: tuple[np.ndarray, np.ndarray],
                     t_start: float) -> Plan | None:
        """The step by the fast path (:mod:`ltvmpc.native_step` or :mod:`ltvmpc.condensed_step`): the plan when
        it solved the QP and accepted its first input (the fallback when that solve took longer than
        ``time_limit``), else None (the Python step then takes it: retries, the projection onto the hard rows,
        the fallback)."""
        ns = self._native
        assert ns is not None
        ns.load(x, D, refs, box)
        if ns.shifts:  # the call shifts the last plan and evaluates the stage function itself
            ns.follow(self._plan)  # type: ignore[union-attr]  # (a NativeStep: the condensed step never shifts)
        elif not ns.constant:  # CasADi's virtual machine linearises along the shifted plan first
            ns.linearize(x, D, refs)  # type: ignore[union-attr]
        if ns.run() != 0:
            return None
        return self._native_accepted((*ns.plan_parts(), *ns.times.tolist()), x, D, refs, t_start)

    def _native_accepted(self, parts: tuple, x: ArrayLike, d: ArrayLike | None, refs: References | None,
                         t_start: float, x_ref: ArrayLike | None = None, u_ref: ArrayLike | None = None,
                         u_prev: ArrayLike | None = None) -> Plan:
        """The plan of a native call that accepted its step: ``parts = (u, X, U, largest slack, objective,
        solver iterations, assemble seconds, solve seconds)``; the fallback instead when the solve took longer
        than ``time_limit`` (failed, as in the Python step). ``x``, ``d`` as the step was given them; ``refs``
        its validated references, or None for those of ``x_ref``, ``u_ref``, ``u_prev`` (validated only for the
        fallback)."""
        u, X, U, slack_max, objective, iterations, assemble, solve = parts
        times = {"linearize": 0.0, "assemble": assemble, "solve": solve}
        ns = self._native
        assert ns is not None
        if self.time_limit is not None and solve > self.time_limit:
            status = f"time_limit ({solve:.3g} s > {self.time_limit:g} s; solver: optimal)"
            if refs is None:
                refs = self.references(x_ref, u_ref, u_prev)
            plan = self._fallback(as_vector(x, "state x", self.model.nx), self.disturbance_stack(d), status, 1, refs)
            plan.iteration_status = [status]
            plan.solver_iterations = int(iterations)
            plan.times = times
        else:
            plan = Plan(u, X, U, "optimal", slack_max=slack_max, objective=objective, iteration_status=["optimal"],
                        solver_iterations=iterations, times=times)
            ns.accepted(plan)
        times["total"] = time.perf_counter() - t_start
        return self._keep(plan)

    def _merit(self, X: np.ndarray, U: np.ndarray, D: np.ndarray, refs: References) -> tuple[float, float]:
        """``(merit, violation)`` of a trajectory ``X (N+1, nx)``, ``U (N, nu)`` on the nonlinear model.

        ``merit`` is the exact-penalty function of the optimal control problem: the cost (tracking, rate and
        terminal terms), the soft rows' penalty with each stage's optimal slack (as in the QP: one slack per
        stage, and one for the terminal ellipse), and ``slack_weight`` times the L1 norm of the dynamics
        defect and of the hard rows' and hard bounds' violations. ``violation`` is the largest of those
        defects and violations (their own units)."""
        m, N, L = self.model, self.N, self.qp
        e, eu = X[:N] - refs.x[:N], U - refs.u
        cost = float(np.einsum("ki,ij,kj->", e, self.Q, e) + np.einsum("ki,ij,kj->", eu, self.R, eu))
        if self.R_delta is not None:
            dU = np.diff(np.vstack([refs.u_prev, U]), axis=0)
            cost += float(np.einsum("ki,ij,kj->", dU, self.R_delta, dU))
        eN = X[N] - refs.x[N]
        cost += self.sigma * float(eN @ self.P @ eN)
        soft = np.asarray(m.soft_constraints, bool)
        stage_s = np.zeros(N)
        hard_v: list[np.ndarray] = []
        defect = 0.0
        worst = 0.0
        for j in range(N):
            dyn = np.abs(X[j + 1] - m.step(X[j], U[j], D[j]))
            defect += float(dyn.sum())
            worst = max(worst, float(dyn.max(initial=0.0)))
            if m.ng:
                g = np.asarray(m.constraints(X[j], U[j], D[j]), float)
                stage_s[j] = max(stage_s[j], float(g[soft].max(initial=0.0)))
                hard_v.append(np.maximum(g[~soft], 0.0))
        if L.terminal_rows:
            g = np.asarray(m.constraints(X[N], U[N - 1], D[N - 1]), float)
            stage_s[N - 1] = max(stage_s[N - 1], float(g[soft].max(initial=0.0)))
            hard_v.append(np.maximum(g[~soft], 0.0))
        for jj, i, sign, bound, is_soft in L.state_rows:
            v = max(0.0, sign * X[jj, i] - bound)
            if is_soft:
                stage_s[jj - 1] = max(stage_s[jj - 1], v)
            else:
                hard_v.append(np.array([v]))
        slacks: list[float] = stage_s.tolist() if L.i_sstage.size else []
        if self.beta is not None:
            # (in sqrt(P) units, as the QP's unpack: ||L' e|| = ell ||L_terminal_t e||)
            slacks.append(max(0.0, L.terminal_norm * float(np.linalg.norm(L.L_terminal_t @ eN))
                              - float(np.sqrt(self.beta))))
        s = np.asarray(slacks, float)
        hv = np.concatenate(hard_v) if hard_v else np.zeros(0)
        worst = max(worst, float(hv.max(initial=0.0)))
        merit = (cost + self.slack_weight * float(s.sum()) + 0.5 * self.slack_quadratic * float(s @ s)
                 + self.slack_weight * (defect + float(hv.sum())))
        return merit, worst

    def _constant_stages(self, model: Any) -> StageData:
        """A :class:`~ltvmpc.models.LinearModel`'s stage data with zero disturbance (its arrays do not depend on
        the trajectory); with ``nd > 0`` the disturbance terms ``E_k d_k`` and ``-F d_k`` are added per step."""
        N, nx, nu = self.N, model.nx, model.nu
        E = model.stacked(N)[3]  # (raises for per-stage matrices of another length)
        data = linearize_stages(model, np.zeros(nx), np.zeros((N + 1, nx)), np.zeros((N, nu)),
                                np.zeros((N, model.nd)), self.qp.terminal_rows)
        if model.nd:
            self._constant_E = (E, model.F)
        data.flat_values()
        return data

    def stage_data(self, x: np.ndarray, Xbar: np.ndarray, Ubar: np.ndarray, D: np.ndarray) -> StageData:
        """The :class:`~ltvmpc.stages.StageData` of one iteration along ``Xbar (N+1, nx)``, ``Ubar (N, nu)``
        with disturbances ``D (N, nd)`` from ``x (nx,)``, by the controller's evaluation."""
        const = self._constant
        if const is not None:
            if self._constant_E is None:  # (shares the constant arrays and their flat vector)
                return StageData(x, const.A, const.B, const.c, const.C, const.D, const.d, flat=const.flat)
            E, F = self._constant_E
            d = const.d.copy()
            d[:self.N] -= D @ F.T
            if d.shape[0] > self.N:  # terminal rows: the last stage's disturbance held
                d[self.N] -= F @ D[-1]
            return StageData(x, const.A, const.B, const.c + np.einsum("kij,kj->ki", E, D), const.C, const.D, d)
        comp = self._compiled
        if comp is not None:
            return comp.stages(x, Xbar, Ubar, D if D.shape[1] else self._no_disturbance)
        return linearize_stages(self.model, x, Xbar, Ubar, D, self.qp.terminal_rows)

    def _build_qp(self, x: np.ndarray, Xbar: np.ndarray, Ubar: np.ndarray, D: np.ndarray,
                  refs: References) -> tuple[ConicQP, Any, tuple[np.ndarray, np.ndarray] | None, float]:
        """The QP of one iteration: ``(qp, condensed basis or None, stage-0 rows (Gu0, h0), t)`` with ``t``
        the time at which the linearisation ended (the rest is assembly); the stage-0 rows are
        ``Gu0 u <= h0`` at the measured state."""
        comp = self._compiled
        if comp is not None and self._condensed is not None and comp.condensed_compiled:
            out = comp.condensed(x, Xbar, Ubar, D if D.shape[1] else self._no_disturbance, refs.x)
            t1 = time.perf_counter()
            qp, basis = self._condensed.from_values(out[:-2], refs, comp.polygon)
            return qp, basis, (out[-2], out[-1]), t1
        data = self.stage_data(x, Xbar, Ubar, D)
        t1 = time.perf_counter()
        rows = self.qp.stage0_rows(data, x) if self.model.ng else None
        if self._condensed is None:
            return self.qp.assemble(data, refs), None, rows, t1
        qp, basis = self._condensed.build(data, refs)
        return qp, basis, rows, t1

    def _accept(self, x: np.ndarray, D: np.ndarray, box: tuple[np.ndarray, np.ndarray], sol: QPSolution,
                qp: ConicQP, it: int, rows: tuple[np.ndarray, np.ndarray] | None,
                unpacked: tuple[np.ndarray, np.ndarray, np.ndarray]) -> Plan | None:
        X, U, S = unpacked
        u0 = self._checked_input(x, U[0], D[0], box, rows)
        if u0 is None or sol.z is None:
            return None
        if "objective" in sol.info:
            obj = sol.info["objective"]
        elif qp.structure is self.qp:  # the horizon QP's own P (dense when small): the same value, faster
            obj = self.qp.objective(sol.z, q=qp.q)
        else:
            obj = qp.objective(sol.z)
        return Plan(u=u0, X=X, U=U, status=sol.status, slack_max=float(S.max(initial=0.0)),
                    objective=obj, iterations=it)
