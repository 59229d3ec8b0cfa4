"""Which fast path a controller's steps take, chosen once at construction: the native one-call riccati step
(:mod:`ltvmpc.native_step`), else the condensed DAQP step of a :class:`~ltvmpc.LinearModel`
(:mod:`ltvmpc.condensed_step`), else none (the general Python step)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from .exceptions import ConfigurationError

if TYPE_CHECKING:
    from .condensed_step import CondensedStep
    from .controller import LTVMPC
    from .native_step import NativeStep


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
    call touches (:meth:`working_set`) and a warm-up call before the tick (:meth:`warm`)."""

    _native: Any
    _step_call: Any
    backend: Any
    evaluation: str
    native_step: bool

    if TYPE_CHECKING:  # (ControllerBase's, for the type checker only: at run time the mixin defines nothing more)
        def exclusive(self, what: str = "step()") -> Any: ...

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
