"""Stage weights: parsing and validation of ``Q``, ``R`` (and the output weight ``W``) given per stage.

A weight is given as a diagonal ``(n,)``, a matrix ``(n, n)`` (both held over the horizon) or one matrix per
stage ``(N, n, n)`` (stage ``k = 0..N-1``). :func:`stage_weights` turns any of them into the validated
``(N, n, n)`` stack every formulation reads (:class:`~ltvmpc.problem.HorizonQP`, :mod:`ltvmpc.ocp`). The
terminal weight ``P`` is not a stage weight (one matrix).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .exceptions import ConfigurationError, NonFiniteError, ShapeError
from .validation import as_weight


def stage_weights(value: ArrayLike, name: str, N: int, n: int, *, definite: bool = False) -> np.ndarray:
    """``value`` as a read-only ``(N, n, n)`` stack of symmetric weights (stage ``k`` the ``k``-th matrix).

    ``value`` is ``(n,)`` (a diagonal), ``(n, n)`` or ``(N, n, n)``; the first two are held over the ``N``
    stages. Raises :class:`~ltvmpc.exceptions.ShapeError` for another shape,
    :class:`~ltvmpc.exceptions.NonFiniteError` for a NaN or infinity, and
    :class:`~ltvmpc.exceptions.ConfigurationError` for a stage matrix that is not symmetric positive
    semidefinite (positive definite with ``definite=True``), each naming ``name`` (and the stage)."""
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:  # (a string, a ragged list, ...)
        raise ConfigurationError(f"{name} must be a weight of numbers, shape ({n},), ({n}, {n}) or ({N}, {n}, {n}), "
                                 f"got {value!r}") from exc
    if a.ndim == 3:
        if a.shape != (N, n, n):
            raise ShapeError(f"{name} per stage must have shape ({N}, {n}, {n}) (horizon, {n}, {n}), got {a.shape}")
    elif a.shape not in ((n,), (n, n)):
        raise ShapeError(f"{name} must have shape ({n},), ({n}, {n}) or ({N}, {n}, {n}), got {a.shape}")
    if not np.isfinite(a).all():
        raise NonFiniteError(f"{name} must be finite, got {a.tolist()}")
    if a.ndim < 3:
        out = np.broadcast_to(as_weight(a, name, n, definite=definite), (N, n, n)).copy()
    else:
        out = np.stack([as_weight(a[k], f"{name}[{k}] (stage {k})", n, definite=definite) for k in range(N)])
    out.setflags(write=False)
    return out


def uniform(stack: np.ndarray) -> bool:
    """Whether every stage of ``stack (N, n, n)`` holds the same matrix (bit for bit)."""
    return bool((stack == stack[:1]).all())


class RuntimeWeights:
    """What :class:`~ltvmpc.LTVMPC` does with weights given to :meth:`~ltvmpc.LTVMPC.step`: validate them, write
    their values into the horizon QP (:meth:`~ltvmpc.problem.HorizonQP.set_weights`: the pattern stays), and
    bring the parts that hold cost values up to date: the condensed Hessian's constant part, and the fast path's
    maps (built again for the new values; steps with unchanged weights keep them). The terminal weight ``P``
    and the fallback's gain ``K`` stay those of the construction."""

    N: int
    model: Any
    qp: Any
    Q_stages: np.ndarray
    R_stages: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    output_cost: Any
    condensed: Any
    _native: Any
    _step_call: Any
    native_step: bool
    _native_requested: bool | None
    _time_limit: float | None
    time_limit: float | None

    def _reweight(self, Q: ArrayLike | None, R: ArrayLike | None, y_ref: ArrayLike | None = None,
                  W: ArrayLike | None = None) -> tuple | None:
        """Take the weights given to a step (None: held) and its output reference. Returns what
        :meth:`_restore_weights` needs to undo it (None: nothing to undo). Raises ShapeError / NonFiniteError /
        ConfigurationError naming ``Q``, ``R``, ``W`` or ``y_ref`` before anything changes."""
        m, out = self.model, self.output_cost
        Qs = None if Q is None else stage_weights(Q, "Q", self.N, m.nx, definite=False)
        Rs = None if R is None else stage_weights(R, "R", self.N, m.nu, definite=True)
        if out is None:
            if y_ref is not None or W is not None:
                raise ConfigurationError("y_ref and W need a controller with an output cost (LTVMPC(..., W=...))")
            W_before = None
        else:
            W_before = out.W_stages
            out.set_step(y_ref, W)  # (validates both first)
        previous = (self.Q_stages, self.R_stages)
        if Qs is None and Rs is None or not self.qp.set_weights(Qs, Rs):
            return None if W_before is None else (None, W_before)
        self._weights_changed()
        return previous, W_before

    def _restore_weights(self, previous: tuple | None) -> None:
        """Undo :meth:`_reweight` (a step whose other arguments were refused changes nothing)."""
        if previous is None:
            return
        stages, W_before = previous
        if W_before is not None:
            self.output_cost.W_stages = W_before
        if stages is not None:
            self.qp.set_weights(*stages)
            self._weights_changed()

    def _weights_changed(self) -> None:
        from .fast_path import fast_path
        self.Q_stages, self.R_stages = self.qp.Q_stages, self.qp.R_stages
        if self.condensed is not None:
            self.condensed.refresh_cost()
        if self._native is not None:  # its maps hold the cost's values: built again for the new ones
            self._native = fast_path(self, self._native_requested)  # type: ignore[arg-type]
            self._step_call = getattr(self._native, "call", None)
            self.native_step = self._native is not None
            self.time_limit = self._time_limit  # (written through to the new call)
