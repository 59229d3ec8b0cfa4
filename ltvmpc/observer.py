"""Offset-free MPC: a disturbance-estimating EKF and a steady-state target.

:class:`DisturbanceEKF` estimates the state and a *lumped* disturbance ``d`` (in the model's disturbance
units) from noisy full-state measurements, with the augmented model ``x+ = F(x, u, d)``, ``d+ = d`` (random
walk). Everything the prediction model gets wrong at steady state - an unknown load, a mass error - is
absorbed by ``d``.

:class:`OffsetFreeController` wraps an LTV controller: each step it updates the EKF with the measurement
and the previously applied input, forecasts ``d`` held over the horizon, and sets the input target to
the smallest-``R``-norm input that holds the state target against ``d`` (the "target calculation" of
offset-free MPC), so the cost no longer pulls the input towards 0 while the disturbance needs a holding
input.
"""

from __future__ import annotations

import time

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from .exceptions import ConfigurationError, ShapeError
from .stages import first_stage
from .validation import as_vector

if TYPE_CHECKING:
    from .controller import ControllerBase, Plan
    from .models.base import Model


def _per_entry(value: float | ArrayLike, n: int, name: str, size_name: str) -> np.ndarray:
    """``value`` (one number or ``n``) as ``n`` finite numbers >= 0, or a clear error naming ``name``."""
    a = np.asarray(value, float)
    if a.ndim > 1 or a.size not in (1, n):
        raise ShapeError(f"{name} must be one number or {size_name} = {n} numbers, got shape {a.shape}")
    a = np.broadcast_to(a.reshape(-1), (n,)).copy()
    if not np.isfinite(a).all() or (a < 0).any():
        raise ConfigurationError(f"{name} must be finite and >= 0, got {a.tolist()}")
    return a


def default_process_std(model: Model, driven: float = 1e-4, other: float = 1e-6) -> np.ndarray:
    """The default process noise std of :class:`DisturbanceEKF` for ``model``, ``(nx,)``: ``driven`` on each
    state that an input or a disturbance drives directly (a row of ``[B, dF/dd]`` of the step linearised at
    the model's operating point that is not zero, relative to the largest), ``other`` on the rest."""
    from .terminal import operating_point_of
    x, u, d = operating_point_of(model, None)
    _, B, _ = model.linearize(x, u, d)
    cols = [np.asarray(B, float)]
    for i in range(model.nd):  # dF/dd by central differences (the model may give no Jacobian in d)
        h = 1e-4 * max(1.0, abs(d[i]))
        dp, dm = d.copy(), d.copy()
        dp[i] += h
        dm[i] -= h
        cols.append(((np.asarray(model.step(x, u, dp), float) - np.asarray(model.step(x, u, dm), float))
                     / (2 * h)).reshape(-1, 1))
    row = np.abs(np.hstack(cols)).max(axis=1)
    return np.where(row > 1e-9 * max(float(row.max(initial=0.0)), 1e-300), driven, other)


class DisturbanceEKF:
    """Extended Kalman filter on ``[x, d]`` for a :class:`~ltvmpc.models.Model` with ``nd >= 1``.

    Parameters
    ----------
    model : Model
        Prediction model (its ``step`` and ``linearize``).
    meas_std : float or array (nx,)
        Measurement noise std (state units); floored at 1e-6.
    process_std : float or array (nx,), optional
        Process noise std of the state per step (model error not explained by ``d``), state units. Default
        (sized by the model, :func:`default_process_std`): ``1e-4`` on the states an input or a disturbance
        drives directly (the rows of ``[B, dF/dd]`` of the step linearised at the operating point that are
        not zero, e.g. rates), ``1e-6`` on the others (e.g. angles and positions that integrate them).
    disturbance_std : float or array (nd,)
        Random-walk std of ``d`` per step (how fast the estimate may move), disturbance units.
    d0 : array (nd,), optional
        Initial disturbance estimate (default 0) with std ``d0_std``.
    """

    def __init__(self, model: Model, meas_std: float | ArrayLike = 1e-4,
                 process_std: float | ArrayLike | None = None, disturbance_std: float | ArrayLike = 0.05,
                 d0: ArrayLike | None = None,
                 d0_std: float = 5.0) -> None:
        self.model = model
        nx, nd = model.nx, model.nd
        self.Rv = np.diag(np.maximum(_per_entry(meas_std, nx, "meas_std", "nx"), 1e-6) ** 2)
        ps = default_process_std(model) if process_std is None else _per_entry(process_std, nx, "process_std", "nx")
        self.Qw = np.diag(np.concatenate([ps, _per_entry(disturbance_std, nd, "disturbance_std", "nd")]) ** 2)
        self.d0 = np.zeros(nd) if d0 is None else as_vector(d0, "d0", nd)
        self.d0_std = float(d0_std)
        self.reset()

    def reset(self, x0: ArrayLike | None = None) -> None:
        """Forget the estimate; the first :meth:`update` initialises the state from its measurement."""
        nx, nd = self.model.nx, self.model.nd
        self.z = None if x0 is None else np.concatenate([as_vector(x0, "x0", nx), self.d0])
        self.Pz = np.diag(np.concatenate([np.diag(self.Rv), np.full(nd, self.d0_std ** 2)]))

    def _jacobian(self, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        m = self.model
        A, B, _ = m.linearize(x, u, d)
        Bd = np.empty((m.nx, m.nd))
        for i in range(m.nd):
            h = 1e-4 * max(1.0, abs(d[i]))
            dp, dm = d.copy(), d.copy()
            dp[i] += h
            dm[i] -= h
            Bd[:, i] = (m.step(x, u, dp) - m.step(x, u, dm)) / (2 * h)
        nx, nd = m.nx, m.nd
        F = np.eye(nx + nd)
        F[:nx, :nx] = A
        F[:nx, nx:] = Bd
        return F

    def update(self, y: ArrayLike, u_prev: ArrayLike | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Fuse measurement ``y (nx,)`` after input ``u_prev (nu,)`` was applied; returns ``(x_hat, d_hat)``."""
        m = self.model
        nx = m.nx
        y = as_vector(y, "measurement y", nx)
        if self.z is None:
            self.z = np.concatenate([y, self.d0])
            return self.z[:nx].copy(), self.z[nx:].copy()
        x, d = self.z[:nx], self.z[nx:]
        if u_prev is not None:
            u = np.asarray(u_prev, float)
            F = self._jacobian(x, u, d)
            self.z = np.concatenate([m.step(x, u, d), d])
            self.Pz = F @ self.Pz @ F.T + self.Qw
        S = self.Pz[:nx, :nx] + self.Rv
        K = np.linalg.solve(S, self.Pz[:nx, :]).T  # (nx+nd, nx)
        self.z = self.z + K @ (y - self.z[:nx])
        self.Pz = self.Pz - K @ self.Pz[:nx, :]
        self.Pz = 0.5 * (self.Pz + self.Pz.T)
        return self.z[:nx].copy(), self.z[nx:].copy()


class OffsetFreeController:
    """LTV controller + :class:`DisturbanceEKF` + steady-state input target (see the module docstring).

    ``step(y, d=None)`` ignores any disturbance forecast ``d``: the disturbance is estimated. The plan's
    ``u`` is the wrapped controller's (safe) input; ``plan.times["observer"]`` holds the EKF time.
    """

    def __init__(self, controller: ControllerBase, ekf: DisturbanceEKF | None = None) -> None:
        self.controller = controller
        self.model = controller.model
        self.ekf = ekf if ekf is not None else DisturbanceEKF(controller.model)
        self.x_target = np.zeros(self.model.nx)  # the wrapped controller's state target
        self._u_prev: np.ndarray | None = None
        self.d_hat = np.zeros(self.model.nd)

    @property
    def horizon(self) -> int:
        return self.controller.horizon

    @property
    def solver_name(self) -> str:
        return getattr(self.controller, "solver_name", "")

    def reset(self) -> None:
        self.controller.reset()
        self.ekf.reset()
        self._u_prev = None

    def step(self, y: ArrayLike, d: ArrayLike | None = None, *, x_ref: ArrayLike | None = None,
             u_ref: ArrayLike | None = None, u_prev: ArrayLike | None = None) -> Plan:
        """One step from measurement ``y``; ``x_ref`` (the wrapped controller's state reference) also moves
        the steady-state input target, which is used unless ``u_ref`` is given."""
        t0 = time.perf_counter()
        x_hat, d_hat = self.ekf.update(y, self._u_prev)
        self.d_hat = d_hat
        target = self.x_target if x_ref is None else first_stage(x_ref, self.model.nx)
        assert target is not None
        u_s = self.model.equilibrium_input(target, d_hat, self.controller.R) if u_ref is None else u_ref
        t1 = time.perf_counter()
        plan = self.controller.step(x_hat, d_hat, x_ref=x_ref, u_ref=u_s, u_prev=u_prev)
        plan.times["observer"] = t1 - t0
        plan.times["total"] += t1 - t0
        self._u_prev = plan.u
        return plan
