"""What a controller step returns (:class:`Plan`) and what :func:`~ltvmpc.simulate` needs of a controller
(:class:`Controller`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

import numpy as np
from numpy.typing import ArrayLike

if TYPE_CHECKING:
    from .diagnostics import PlanContext, PlanReport
    from .models.base import Model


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
    context : PlanContext or None
        The controller's names, bounds and soft flags (one object per controller, shared by its plans; see
        :class:`~ltvmpc.diagnostics.PlanContext`), which :meth:`report` reads; None for a plan not made by a
        controller.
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
    context: PlanContext | None = field(default=None, repr=False, compare=False)

    @property
    def ok(self) -> bool:
        """True when the applied input is the QP solution."""
        return not self.fallback

    def report(self, d: ArrayLike | None = None, x_ref: ArrayLike | None = None) -> PlanReport:
        """The active and violated constraints of this plan by name and stage (input bounds, state bounds,
        path rows, the terminal set), each with its value, bound and slack, and for a fallback the reason in
        words: a :class:`~ltvmpc.diagnostics.PlanReport` (``str()`` of it is a table). Computed now, from the
        plan's ``X`` and ``U``; the step costs nothing for it. ``d`` ``(nd,)`` or ``(N, nd)`` is the
        disturbance forecast the step was given, for the path rows, and ``x_ref`` ``(nx,)`` or ``(N+1, nx)``
        its state reference, for the terminal set (both default zero, as for the step). See
        :func:`ltvmpc.diagnostics.plan_report`."""
        from .diagnostics import plan_report
        return plan_report(self, d, x_ref)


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
