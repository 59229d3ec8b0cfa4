"""Which fast path a controller's steps take, chosen once at construction: the native one-call riccati step
(:mod:`ltvmpc.native_step`), else the condensed DAQP step of a :class:`~ltvmpc.LinearModel`
(:mod:`ltvmpc.condensed_step`), else none (the general Python step)."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from .exceptions import ConfigurationError
from .plan import Plan
from .validation import as_vector

if TYPE_CHECKING:
    from .condensed_step import CondensedStep
    from .controller import LTVMPC
    from .native_step import NativeStep
    from .stages import References


def fast_path(ctrl: LTVMPC, native_step: bool | None) -> NativeStep | CondensedStep | None:
    """The fast path for ``ctrl`` (built now), or None. ``native_step``: None takes one where possible, True
    requires one (:class:`~ltvmpc.ConfigurationError` naming why neither applies), False never takes one."""
    from .condensed_step import CondensedStep, condensed_step_unavailable
    from .native_step import NativeStep, native_step_unavailable
    if native_step not in (None, True, False):
        raise ConfigurationError(f"native_step must be None, True or False, got {native_step!r}")
    reason = native_step_unavailable(ctrl)
    fast: type[NativeStep] | type[CondensedStep] = NativeStep
    if reason is not None:
        reason_c = condensed_step_unavailable(ctrl)
        if reason_c is None:
            reason, fast = None, CondensedStep
        else:
            reason = f"{reason} for the native step, and {reason_c} for the condensed step"
    if native_step and reason is not None:
        raise ConfigurationError(f"native_step=True: {reason}")
    return fast(ctrl) if native_step is not False and reason is None else None


class FastPathMixin:
    """What :class:`~ltvmpc.LTVMPC` offers a real-time loop around its fast path: the arrays its one native
    call touches (:meth:`working_set`) and a warm-up call before the tick (:meth:`warm`); and the step taken by
    the fast path (:meth:`_native_plan`, :meth:`_native_accepted`)."""

    _native: Any
    _step_call: Any
    backend: Any
    evaluation: str
    native_step: bool

    if TYPE_CHECKING:  # (ControllerBase's, for the type checker only: at run time the mixin defines nothing more)
        model: Any
        time_limit: float | None
        _plan: Plan | None
        def exclusive(self, what: str = "step()") -> Any: ...
        def references(self, x_ref: Any = None, u_ref: Any = None, u_prev: Any = None) -> References: ...
        def disturbance_stack(self, d: Any) -> np.ndarray: ...
        def _fallback(self, x: np.ndarray, D: np.ndarray, status: str, it: int, refs: References) -> Plan: ...
        def _keep(self, plan: Plan) -> Plan: ...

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
                f"LinearModel or with evaluation='jit'; this controller has solver={self.backend.name!r}, "
                f"evaluation={self.evaluation!r}, native_step={self.native_step}")
        with self.exclusive("warm()"):
            self._native.warm()  # (a NativeStep: only it has the one call)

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
            ns.follow(self._plan)  # (a NativeStep: the condensed step never shifts)
        elif not ns.constant:  # CasADi's virtual machine linearises along the shifted plan first
            ns.linearize(x, D, refs)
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
