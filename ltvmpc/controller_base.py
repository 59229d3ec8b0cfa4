"""What every controller of ltvmpc shares (:class:`ControllerBase`): weights and terminal ingredients, the
references and the disturbance forecast, the one acceptance rule of the applied input (the input box within
``du_max`` of the previous input, and the hard path rows at the measured state, each within
:data:`~ltvmpc.solvers.base.ACCEPT_TOL` scaled by ``1 + |bound|``), the safe fallback, and holding the
controller for one thread (:meth:`ControllerBase.exclusive`).
"""

from __future__ import annotations

import threading
import warnings
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from .diagnostics import CheckReport, PlanContext
from .exceptions import ConditioningWarning, ConfigurationError, ModelFaultWarning, NonFiniteError, ShapeError
from .models.base import state_bound_flags
from .models.checks import check_model
from .plan import Plan
from .safety import project_input, safe_input
from .solvers.base import ACCEPT_TOL
from .stages import References
from .terminal import lqr_gain, lqr_terminal, operating_point_of
from .validation import F64, all_finite, as_vector, as_weight, positive, positive_int
from .weights import stage_weights

if TYPE_CHECKING:
    from .models.base import Model
    from .problem import HorizonQP
    from .scaling import Scaling


#: Condition number of the terminal weight above which a controller warns (ConditioningWarning): beyond it
#: backends start to fail on feasible QPs (``python -m solvers_bench random``, shown on the docs' robustness
#: page, splits its counts at this limit).
COND_LIMIT = 1e8


def busy_error(who: str, what: str) -> ConfigurationError:
    """The error of a call ``what`` of a controller of class ``who`` made while another call holds it."""
    return ConfigurationError(
        f"{who}.{what} was called while another call of this controller is running (from another thread, or "
        f"from inside its own model): a controller keeps one plan and one solver workspace, so it cannot serve "
        f"two threads; build one controller per thread")


class _Exclusive:
    """Holds a controller's lock for one call, non-blocking (see :meth:`ControllerBase.exclusive`)."""

    __slots__ = ("lock", "who", "what")

    def __init__(self, lock: threading.Lock, who: str, what: str) -> None:
        self.lock, self.who, self.what = lock, who, what

    def __enter__(self) -> None:
        if not self.lock.acquire(blocking=False):
            raise busy_error(self.who, self.what)

    def __exit__(self, *exc: object) -> None:
        self.lock.release()


class ControllerBase:
    """What every controller in ltvmpc shares: weights, terminal ingredients, references, disturbance handling,
    the hard check of the applied input and the safe fallback. Subclasses implement :meth:`step`.

    Attributes: ``model``, ``N`` (horizon), ``Q_stages`` (N, nx, nx), ``R_stages`` (N, nu, nu), ``Q``, ``R`` (the
    last stage's, which the terminal LQR and the fallback's gain use), ``P``, ``K`` (LQR gain at the operating point),
    ``sigma``, ``beta``, ``slack_weight``, ``slack_quadratic``, ``operating_point`` ``(x, u, d)``, ``R_delta``,
    ``du_max``, ``soft_state_bounds`` (nx,), ``terminal_constraints``, ``plan_context`` (what every plan's
    :meth:`~ltvmpc.Plan.report` reads: a :class:`~ltvmpc.diagnostics.PlanContext`).
    """

    #: the horizon problem's layout (shapes, slacks, references), set by the subclass's constructor
    #: the controller's horizon QP layout (:class:`~ltvmpc.problem.HorizonQP`: its shapes, slacks, references)
    horizon_qp: HorizonQP
    #: the variable scaling (:mod:`ltvmpc.scaling`): None but on a :class:`~ltvmpc.scaled_controller.ScaledLTVMPC`
    scaling: Scaling | None = None

    def _setup_common(self, model: Model, horizon: int, Q: ArrayLike | None, R: ArrayLike | None, sigma: float,
                      beta: float | None, P: ArrayLike | None, slack_weight: float, slack_quadratic: float,
                      operating_point: tuple | None = None, R_delta: ArrayLike | None = None,
                      du_max: ArrayLike | None = None, soft_state_bounds: bool | ArrayLike | None = None,
                      terminal_constraints: bool = False) -> None:
        self.model = model
        nx, nu = model.nx, model.nu
        self.N = positive_int(horizon, "horizon")
        #: stage weights ``(N, nx, nx)`` and ``(N, nu, nu)``: stage ``k`` costs ``Q_stages[k]``, ``R_stages[k]``
        self.Q_stages = stage_weights(np.eye(nx) if Q is None else Q, "Q", self.N, nx, definite=False)
        self.R_stages = stage_weights(np.eye(nu) if R is None else R, "R", self.N, nu, definite=True)
        # the last stage's weights: those of the terminal LQR (P, K) and of the fallback's gain
        self.Q, self.R = self.Q_stages[-1], self.R_stages[-1]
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
        #: indices of the model's hard path rows (the rows the applied input must meet at stage 0)
        self.hard_index = np.flatnonzero(~np.asarray(model.soft_constraints, bool))
        #: held while a step (or reset, warm) runs: a second thread entering raises instead of corrupting
        #: the plan, the solver's workspace or the native buffers (see :meth:`exclusive`)
        self.busy_lock = threading.Lock()
        self._fault_warned = False
        #: names, bounds, soft flags and terminal set for the reports of this controller's plans (built once:
        #: each plan refers to it, the one native call's through its template)
        self.plan_context = PlanContext.of(self)

    def check(self, x: ArrayLike | None = None, d: ArrayLike | None = None) -> CheckReport:
        """Review this controller's set-up before a loop starts, as MATLAB's ``review()`` does: the
        stabilisability of the model linearised at the operating point (PBH test), the conditioning of the
        terminal weight ``P`` and of the QP Hessian, the scaling of the dynamics and path rows, and, given a
        state ``x (nx,)`` (disturbance ``d (nd,)``, default the operating point's), whether an input within the
        input bounds meets the hard path rows there. Returns a :class:`~ltvmpc.diagnostics.CheckReport` of
        findings, each with a severity and what to change (``str()`` of it reads as a list); see
        :func:`ltvmpc.diagnostics.check`. Changes nothing in the controller."""
        from .diagnostics import check
        return check(self, x, d)

    def exclusive(self, what: str = "step()") -> _Exclusive:
        """A context manager that holds this controller for one call of ``what``; a second thread that enters
        while it is held gets a :class:`~ltvmpc.ConfigurationError` at once (nothing is changed). A controller
        keeps one plan, one solver workspace and one set of native buffers, so two threads stepping it
        would mix their states; give each thread a controller of its own."""
        return _Exclusive(self.busy_lock, type(self).__name__, what)

    def _keep(self, plan: Plan) -> Plan:
        """Make ``plan`` the controller's last plan (shifted at the next step) with read-only arrays of its
        own, its input the applied one and its context this controller's (for :meth:`Plan.report`); returns
        it."""
        for name in ("u", "X", "U"):
            a = getattr(plan, name)
            if a.flags.writeable:  # (the one native call already returns read-only copies)
                a = np.array(a, dtype=float)
                a.flags.writeable = False
                setattr(plan, name, a)
        plan.context = self.plan_context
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

    def __copy__(self) -> ControllerBase:
        """A shallow twin (``copy.copy``): its own last plan, but the same backend, native buffers and lock as
        this controller, so the two never run at once (``to_iosystem`` solves from saved plans this way)."""
        twin = object.__new__(type(self))
        twin.__dict__.update(self.__dict__)
        return twin

    def __deepcopy__(self, memo: dict) -> ControllerBase:
        raise ConfigurationError(f"an {type(self).__name__} cannot be copied (it holds compiled code, native buffers "
                                 "and solver workspaces): build another with the same arguments")

    def __reduce_ex__(self, protocol: Any) -> Any:
        raise ConfigurationError(f"an {type(self).__name__} cannot be pickled (it holds compiled code, native "
                                 "buffers and solver workspaces): pickle the arguments you built it with, and "
                                 "build it again where it is needed")

    def to_iosystem(self, *, x_ref: ArrayLike | None = None, u_ref: ArrayLike | None = None,
                    name: str | None = None, cache: int = 8) -> Any:
        """This controller as a discrete-time ``control.NonlinearIOSystem`` (``dt = model.ts``), for
        ``control.interconnect`` and ``control.input_output_response``: see
        :func:`ltvmpc.models.interop.to_iosystem` (its state is the last plan, its input the measured state,
        its output the input to apply)."""
        from .models.interop import to_iosystem
        return to_iosystem(self, x_ref=x_ref, u_ref=u_ref, name=name, cache=cache)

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
        D = d if type(d) is np.ndarray and d.dtype is F64 else np.asarray(d, float)
        if D.shape == (nd,) or (nd == 1 and D.ndim == 0):
            D = np.tile(D.reshape(1, nd), (N, 1))
        if D.shape != (N, nd):
            raise ShapeError(f"disturbance d must have shape ({nd},) or ({N}, {nd}), got {D.shape}")
        if not all_finite(D):
            raise NonFiniteError(f"disturbance d must be finite, got {D.tolist()}")
        return D

    def rollout(self, x: np.ndarray, U: np.ndarray, D: np.ndarray) -> np.ndarray:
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
        there. ``self.horizon_qp`` is the controller's :class:`~ltvmpc.problem.HorizonQP` (its shapes and slacks)."""
        if x_ref is None and u_ref is None and u_prev is None and self.R_delta is None and self.du_max is None:
            return self.horizon_qp.zero_references  # shared and never modified: no rate term reads u_prev
        refs = self.horizon_qp.references(x_ref, u_ref)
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

    def input_box(self, u_prev: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The hard box of the applied input: the input bounds, within ``du_max`` of ``u_prev``."""
        m = self.model
        if self.du_max is None:
            return m.u_lb, m.u_ub
        return np.maximum(m.u_lb, u_prev - self.du_max), np.minimum(m.u_ub, u_prev + self.du_max)

    def _hard_rows(self, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Hard path rows at stage 0 as ``Gu u <= h`` (exact: the rows are linear in u)."""
        hard = self.hard_index
        g, _, Gu = self.model.constraint_jacobians(x, u, d)
        return Gu[hard], (Gu[hard] @ u - g[hard])

    def checked_input(self, x: np.ndarray, u0: np.ndarray, d: np.ndarray, box: tuple[np.ndarray, np.ndarray],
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
        hard = self.hard_index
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
        box = self.input_box(refs.u_prev)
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
            X = self.rollout(x, U, D)
        except Exception:
            X = np.tile(x, (N + 1, 1))
        if not np.isfinite(X).all():
            X = np.tile(x, (N + 1, 1))
        return Plan(u=u0, X=X, U=U, status=status, fallback=f"{cause} ({status})", iterations=it)
