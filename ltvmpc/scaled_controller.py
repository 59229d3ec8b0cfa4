"""The controller of ``LTVMPC(model, ..., x_scale=, u_scale=)``: an :class:`~ltvmpc.LTVMPC` in physical units
around one that solves the scaled problem (:mod:`ltvmpc.scaling`).

:class:`ScaledLTVMPC` is what ``LTVMPC(...)`` returns when ``x_scale`` or ``u_scale`` is given. It holds
:attr:`ScaledLTVMPC.inner`, a plain :class:`~ltvmpc.LTVMPC` built on the scaled model with the scaled
weights, operating point and rate limits, so every backend, evaluation path and fast path (the native riccati
call, the compiled or jit stage function, a LinearModel's constant stage data) works on the scaled problem
with no code of its own. The outer controller converts at its boundary, and only there: the measured state,
the references, the previous input and the first guess of :meth:`~ScaledLTVMPC.reset` go in divided by the
scales; the plan's ``u``, ``X`` and ``U`` come out multiplied by them (``u`` clipped onto the physical input
box, which rounding of the scale could leave by an ulp). Its ``model``, ``Q``, ``R``, ``P``, ``K``,
``operating_point``, ``R_delta``, ``du_max`` and the plans' reports (:attr:`plan_context`) are the user's,
in physical units.
"""

from __future__ import annotations

import copy
import dataclasses
import inspect
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .controller import LTVMPC
from .controller_base import ControllerBase
from .diagnostics import CheckReport, Finding, PlanContext
from .exceptions import ConfigurationError, ShapeError
from .models.checks import check_model
from .plan import Plan
from .qp import ConicQP
from .scaling import Scaling, scale_weight, scaled_model, scaling_of, unscale_gain, unscale_weight
from .stages import References, StageData
from .terminal import operating_point_of
from .validation import as_vector, as_weight, positive_int
from .weights import stage_weights

__all__ = ["ScaledLTVMPC"]

#: attributes without units, the same on the outer controller as on the inner one
_SHARED = ("N", "sigma", "beta", "slack_weight", "slack_quadratic", "soft_state_bounds", "terminal_constraints",
           "iterations", "tol", "globalization", "on_model_error", "backend", "qp", "horizon_qp", "formulation",
           "evaluation", "native_step", "busy_lock", "hard_index")


def _weight(value: ArrayLike | None, name: str, s: np.ndarray, definite: bool) -> tuple[np.ndarray, np.ndarray]:
    """``(physical weight, scaled weight)`` of ``value`` (None: the identity in physical units, as for an
    unscaled controller); a ``(n,)`` or ``(n, n)`` weight is validated here, naming ``name``."""
    n = s.size
    try:
        W = np.eye(n) if value is None else np.asarray(value, float)
    except (TypeError, ValueError) as exc:
        raise ConfigurationError(f"{name} must be a weight of numbers ({n},) or ({n}, {n}), got {value!r}") from exc
    if W.ndim <= 2:
        W = as_weight(W, name, n, definite=definite)
    elif W.shape[-2:] != (n, n):  # (stacked weights: the inner controller validates the rest, naming name)
        raise ShapeError(f"{name} must have shape ({n}, {n}) (or stacked (..., {n}, {n})), got shape {W.shape}")
    return W, scale_weight(W, s)


def _stage_weight(value: ArrayLike | None, name: str, s: np.ndarray, N: int,
                  definite: bool) -> tuple[np.ndarray, np.ndarray]:
    """``(physical weight of the last stage (n, n), scaled stack (N, n, n))`` of a stage weight ``value``
    (``(n,)``, ``(n, n)`` or ``(N, n, n)``; None: the identity), validated in physical units naming ``name``."""
    stack = stage_weights(np.eye(s.size) if value is None else value, name, N, s.size, definite=definite)
    return stack[-1], scale_weight(stack, s)


class ScaledLTVMPC(LTVMPC):
    """:class:`~ltvmpc.LTVMPC` with variable scaling (``x_scale``, ``u_scale``): see the module docstring.
    Built by ``LTVMPC(model, ..., x_scale=, u_scale=)``; takes the same arguments, all in physical units.

    What is not in physical units, because it is the solver's problem: :meth:`next_qp` and :meth:`stage_data`
    (the scaled QP and stage data, as the backend sees them), :meth:`check` (the findings of the scaled
    problem; pass ``x`` physical), ``plan.objective`` (the QP's: the cost is the same), ``plan.step_norm``,
    ``plan.violation`` and
    ``tol`` (scaled states and inputs), :attr:`compiled_merit` (a function of scaled trajectories). It has no
    C export (:meth:`export_c` raises
    :class:`~ltvmpc.ConfigurationError` naming ``x_scale/u_scale`` before anything is written).
    """

    #: the scales (see :class:`~ltvmpc.scaling.Scaling`)
    scaling: Scaling
    #: the controller of the scaled problem (its model a :class:`~ltvmpc.scaling.ScaledModel` or a scaled
    #: :class:`~ltvmpc.LinearModel`)
    inner: LTVMPC

    def __init__(self, model: Any, *args: Any, **kwargs: Any) -> None:
        from .compiled import warn_auto_evaluation
        bound = inspect.signature(LTVMPC.__init__).bind(self, model, *args, **kwargs)
        bound.apply_defaults()
        a = dict(bound.arguments)
        del a["self"], a["model"]
        scaling = scaling_of(model, a.pop("x_scale"), a.pop("u_scale"))  # (validated before anything else)
        assert scaling is not None  # (LTVMPC.__new__ builds this class only with a scale)
        sx, su = scaling.x, scaling.u
        N = positive_int(a["horizon"], "horizon")
        Q, a["Q"] = _stage_weight(a["Q"], "Q", sx, N, definite=False)
        R, a["R"] = _stage_weight(a["R"], "R", su, N, definite=True)
        P_given = a["P"] is not None
        if P_given:
            a["P"] = _weight(a["P"], "P", sx, definite=False)[1]
        R_delta = None
        if a["R_delta"] is not None:
            R_delta, a["R_delta"] = _weight(a["R_delta"], "R_delta", su, definite=False)
        du_max = a["du_max"]
        if du_max is not None:
            du_max = as_vector(np.broadcast_to(np.asarray(du_max, float), (model.nu,)) if np.ndim(du_max) == 0
                               else du_max, "du_max", model.nu, allow_inf=True)
            if np.any(du_max <= 0):
                raise ConfigurationError(f"du_max (largest input change per step) must be > 0 (inf: no bound), "
                                         f"got {du_max.tolist()}")
            a["du_max"] = scaling.u_in(du_max)
        op = operating_point_of(model, a["operating_point"])
        a["operating_point"] = scaling.point_in(op)
        check_model(model, op)  # (the user's model, named in its own errors, before the scaled one is checked)
        self.scaling = scaling
        self.inner = LTVMPC(scaled_model(model, scaling), **a)
        warn_auto_evaluation(model, a["evaluation"], self.inner.evaluation)  # (the user's model's Jacobians)
        for name in _SHARED:
            setattr(self, name, getattr(self.inner, name))
        inner = self.inner
        self.model = model
        self.Q, self.R, self.R_delta, self.du_max = Q, R, R_delta, du_max
        #: the terminal weight in physical units (``Sx^-1 P~ Sx^-1``: the given P, or the DARE's)
        self.P = unscale_weight(inner.P, sx)
        #: the LQR gain of the fallback, physical (``u = u_ref - K (x - x_ref)``)
        self.K = unscale_gain(inner.K, su, sx)
        self.operating_point = op
        #: the inner controller's compiled merit (:mod:`ltvmpc.sqp_compiled`; None without one): a function of
        #: scaled trajectories (``X / x_scale``, ``U / u_scale``), as the sequential QP uses it
        self.compiled_merit = inner.compiled_merit
        self._plan: Plan | None = None
        self._u_applied: np.ndarray | None = None
        self._fault_warned = False
        self.plan_context = PlanContext.of(self)

    # ------------------------------------------------------------------------------------ the boundary
    def _refs(self, x_ref: ArrayLike | None, u_ref: ArrayLike | None,
              u_prev: ArrayLike | None) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None]:
        """The references ``(X (N+1, nx), U (N, nu), u_prev (nu,))`` validated in physical units (errors name
        them); None stays None."""
        N, m = self.N, self.model
        return (References.stack(x_ref, "x_ref", N + 1, m.nx), References.stack(u_ref, "u_ref", N, m.nu),
                None if u_prev is None else as_vector(u_prev, "u_prev", m.nu))

    def _scaled(self, x: ArrayLike, X: np.ndarray | None, U: np.ndarray | None,
                up: np.ndarray | None) -> dict[str, Any]:
        """The scaled state and references of one step, as the inner controller's arguments."""
        s = self.scaling
        return {"x": s.x_in(as_vector(x, "state x", self.model.nx)), "x_ref": None if X is None else s.x_in(X),
                "u_ref": None if U is None else s.u_in(U), "u_prev": None if up is None else s.u_in(up)}

    def step(self, x: ArrayLike, d: ArrayLike | None = None, *, x_ref: ArrayLike | None = None,
             u_ref: ArrayLike | None = None, u_prev: ArrayLike | None = None, Q: ArrayLike | None = None,
             R: ArrayLike | None = None, y_ref: ArrayLike | None = None, W: ArrayLike | None = None) -> Plan:
        """:meth:`LTVMPC.step` in physical units: ``x (nx,)``, ``x_ref``, ``u_ref``, ``u_prev`` and the run-time
        weights ``Q``, ``R`` as there (scaled here), ``y_ref`` and ``W`` as there (the outputs keep their units),
        and a plan whose ``u``, ``X``, ``U`` are physical (``u`` within the physical input box of the step)."""
        X, U, up = self._refs(x_ref, u_ref, u_prev)
        args = self._scaled(x, X, U, up)
        if Q is not None:  # ((n,), (n, n) or (N, n, n), checked in physical units, naming Q)
            args["Q"] = _stage_weight(Q, "Q", self.scaling.x, self.N, definite=False)[1]
        if R is not None:
            args["R"] = _stage_weight(R, "R", self.scaling.u, self.N, definite=True)[1]
        plan = self.inner.step(args.pop("x"), d, y_ref=y_ref, W=W, **args)
        s = self.scaling
        lo, hi = self.input_box(self._previous_input(up, U))  # (this controller's: physical)
        u = np.minimum(np.maximum(s.u_out(plan.u), lo), hi)
        out = dataclasses.replace(plan, u=u, X=s.x_out(plan.X), U=s.u_out(plan.U), times=dict(plan.times),
                                  iteration_status=list(plan.iteration_status))
        return self._keep(out)  # (read-only arrays, this controller's context; its last plan and input)

    def reset(self, X: ArrayLike | None = None, U: ArrayLike | None = None) -> None:
        """:meth:`LTVMPC.reset`, with the guess ``X (N+1, nx)``, ``U (N, nu)`` or ``(nu,)`` in physical units."""
        N, m, s = self.N, self.model, self.scaling
        Xg, Ug = References.stack(X, "reset X", N + 1, m.nx), References.stack(U, "reset U", N, m.nu)
        self.inner.reset(None if Xg is None else s.x_in(Xg), None if Ug is None else s.u_in(Ug))
        ControllerBase.reset(self)

    def next_qp(self, x: ArrayLike, d: ArrayLike | None = None, *, x_ref: ArrayLike | None = None,
                u_ref: ArrayLike | None = None, u_prev: ArrayLike | None = None) -> ConicQP:
        """The QP the next :meth:`step` solves first, in the scaled variables the backend sees (its ``z`` holds
        ``x / x_scale`` and ``u / u_scale``); arguments physical, as for :meth:`step`."""
        args = self._scaled(x, *self._refs(x_ref, u_ref, u_prev))
        return self.inner.next_qp(args.pop("x"), d, **args)

    def stage_data(self, x: np.ndarray, Xbar: np.ndarray, Ubar: np.ndarray, D: np.ndarray) -> StageData:
        """The scaled problem's :class:`~ltvmpc.stages.StageData` along the physical ``Xbar (N+1, nx)``,
        ``Ubar (N, nu)`` from the physical ``x (nx,)``."""
        s = self.scaling
        return self.inner.stage_data(s.x_in(np.asarray(x, float)), s.x_in(np.asarray(Xbar, float)),
                                     s.u_in(np.asarray(Ubar, float)), D)

    def check(self, x: ArrayLike | None = None, d: ArrayLike | None = None) -> CheckReport:
        """:meth:`~ltvmpc.controller_base.ControllerBase.check` of the scaled problem (the one the solver sees),
        from the physical state ``x (nx,)``."""
        xs = None if x is None else self.scaling.x_in(as_vector(x, "state x", self.model.nx))
        report = self.inner.check(xs, d)
        note = Finding("info", "scaled units",
                       f"these findings are of the scaled problem the solver sees: states x / x_scale "
                       f"(x_scale={self.scaling.x.tolist()}), inputs u / u_scale (u_scale={self.scaling.u.tolist()}); "
                       f"operating points, bounds and sizes below are in those units, not yours")
        return CheckReport((note, *report.findings))

    # ------------------------------------------------------------------------------------ delegated
    @property
    def Q_stages(self) -> np.ndarray:
        """The stage weights in use ``(N, nx, nx)``, physical (the inner controller's, unscaled)."""
        return unscale_weight(self.inner.Q_stages, self.scaling.x)

    @Q_stages.setter
    def Q_stages(self, value: Any) -> None:
        raise ConfigurationError("Q_stages of a scaled controller: give new weights with step(..., Q=)")

    @property
    def R_stages(self) -> np.ndarray:
        """The stage input weights in use ``(N, nu, nu)``, physical."""
        return unscale_weight(self.inner.R_stages, self.scaling.u)

    @R_stages.setter
    def R_stages(self, value: Any) -> None:
        raise ConfigurationError("R_stages of a scaled controller: give new weights with step(..., R=)")

    @property
    def output_cost(self) -> Any:
        """The inner controller's output cost (:class:`~ltvmpc.outputs.OutputCost`, in the outputs' own units),
        or None."""
        return self.inner.output_cost

    @property
    def time_limit(self) -> float | None:
        """The inner controller's per-step solver time limit (s), or None (see :class:`~ltvmpc.LTVMPC`)."""
        return self.inner.time_limit

    @time_limit.setter
    def time_limit(self, value: float | None) -> None:
        self.inner.time_limit = value

    @property
    def can_warm(self) -> bool:
        """Whether :meth:`warm` is available (the inner controller's step is one native call)."""
        return self.inner.can_warm

    def warm(self) -> None:
        """The inner controller's :meth:`~ltvmpc.LTVMPC.warm`."""
        self.inner.warm()

    def working_set(self) -> list[np.ndarray]:
        """The inner controller's :meth:`~ltvmpc.LTVMPC.working_set`."""
        return self.inner.working_set()

    def __setattr__(self, name: str, value: Any) -> None:
        """A unitless setting (``_SHARED``: ``iterations``, ``tol``, ``on_model_error``, ...) set after construction
        is set on the inner controller too, which is the one that steps (else it would be ignored silently)."""
        super().__setattr__(name, value)
        inner = self.__dict__.get("inner")
        if inner is not None and name in _SHARED:
            setattr(inner, name, value)

    def __copy__(self) -> ScaledLTVMPC:
        """A shallow twin with a shallow twin of the inner controller (its own last plans; see
        :meth:`ControllerBase.__copy__`)."""
        twin = object.__new__(type(self))
        twin.__dict__.update(self.__dict__)
        twin.inner = copy.copy(self.inner)
        return twin
