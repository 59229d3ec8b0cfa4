"""Which fast path a controller's steps take, chosen once at construction: the native one-call riccati step
(:mod:`ltvmpc.native_step`), else the condensed DAQP step of a :class:`~ltvmpc.LinearModel`
(:mod:`ltvmpc.condensed_step`), else none (the general Python step)."""

from __future__ import annotations

from typing import TYPE_CHECKING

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
