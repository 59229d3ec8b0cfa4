"""Variable scaling: the change of variables ``x = Sx x~``, ``u = Su u~`` (``Sx = diag(x_scale)``,
``Su = diag(u_scale)``) under which a controller's QP is solved, invisible to the user's units.

A model whose states and inputs span several orders of magnitude in physical units (a reactor with
concentrations of 0.1 mol/l, temperatures of 130 degC and a cooling power of -8500 kW) gives QPs whose
Hessian and constraint matrices span as many: ADMM (OSQP) and interior-point solvers then stall or call
feasible problems infeasible. With ``x_scale`` and ``u_scale`` the typical magnitudes of the states and
inputs (in their own units), the scaled variables are of order one. :class:`~ltvmpc.LTVMPC` takes them
(``LTVMPC(model, ..., x_scale=, u_scale=)``) and converts at its boundary: weights, bounds, references and
plans stay physical; every backend and evaluation path sees the scaled problem built here:

* the model (:func:`scaled_model`): ``F~(x~, u~, d) = Sx^-1 F(Sx x~, Su u~, d)`` and the rows
  ``g~(x~, u~, d) = g(Sx x~, Su u~, d)`` (rows keep their own units), so ``A~ = Sx^-1 A Sx``,
  ``B~ = Sx^-1 B Su``, ``c~ = Sx^-1 c``, ``dg~/dx~ = dg/dx Sx``, ``dg~/du~ = dg/du Su``; bounds divided by the
  scales; a :class:`~ltvmpc.LinearModel` stays a LinearModel (its constant stage data and fast paths keep
  working), any other model is wrapped in a :class:`ScaledModel` (numeric, batch and symbolic methods);
* weights (:func:`scale_weight`): ``Q~ = Sx Q Sx``, ``R~ = Su R Su``, ``P~ = Sx P Sx``,
  ``R_delta~ = Su R_delta Su`` (the cost's value is unchanged), gains ``K~ = Su^-1 K Sx`` (:func:`scale_gain`);
* vectors (:meth:`Scaling.x_in` / :meth:`Scaling.x_out` and the input ones): references, rate limits, the
  operating point.

One stage slack is shared by a stage's soft rows (see :mod:`ltvmpc.problem`); the scaled model's
``state_bound_scale`` (its ``x_scale``) multiplies the horizon QP's state-bound rows back into physical units,
so a soft bound's violation enters the slack, and the penalty, as in the unscaled QP.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
from numpy.typing import ArrayLike

from .exceptions import ConfigurationError, NonFiniteError, ShapeError
from .models.base import Model, has_continuous_dynamics
from .models.linear import LinearModel

__all__ = ["Scaling", "ScaledModel", "scaling_of", "scaled_model", "scale_weight", "unscale_weight", "scale_gain",
           "unscale_gain", "bound_magnitudes"]


def bound_magnitudes(lb: np.ndarray, ub: np.ndarray) -> np.ndarray:
    """``x_scale="auto"``: per entry the larger of the finite ``|lb|``, ``|ub|``, or 1 where neither bound is
    finite or both are 0 (a variable without a magnitude to read stays unscaled)."""
    mag = np.maximum(np.where(np.isfinite(lb), np.abs(lb), 0.0), np.where(np.isfinite(ub), np.abs(ub), 0.0))
    return np.where(mag > 0.0, mag, 1.0)


#: the range of a scale: its square (which multiplies the weights, ``Q~ = Sx Q Sx``) and the square of its
#: inverse (which divides them) stay finite normal doubles, so no scaled weight, bound or matrix overflows
#: to inf or underflows to 0 through the scale alone
SCALE_MIN, SCALE_MAX = 1e-150, 1e150


def _scale_vector(value: Any, n: int, name: str, size_name: str, lb: np.ndarray, ub: np.ndarray) -> np.ndarray:
    """``value`` (None: ones, ``"auto"``: :func:`bound_magnitudes`) as a read-only ``(n,)`` vector of positive
    finite scales within ``[SCALE_MIN, SCALE_MAX]``, or a :class:`ShapeError` / :class:`NonFiniteError` /
    :class:`ConfigurationError` naming ``name``."""
    if value is None:
        s = np.ones(n)
    elif isinstance(value, str):
        if value != "auto":
            raise ConfigurationError(f"{name} must be None, 'auto' or {n} positive numbers, got {value!r}")
        s = bound_magnitudes(lb, ub)
        _in_range(s, f"{name}='auto' (read from the bounds)")
    else:
        try:
            raw = np.asarray(value)
            if raw.dtype.kind == "c":
                raise TypeError("complex scales")
            s = raw.astype(float)  # (a copy: the caller's array is never frozen or changed)
        except (TypeError, ValueError) as exc:
            raise ConfigurationError(f"{name} must be {n} positive numbers, got {value!r}") from exc
        if raw.dtype == bool:  # (True would read as 1, no scaling: a flag is not a magnitude)
            raise ConfigurationError(f"{name} must be {n} positive numbers (typical magnitudes, in the "
                                     f"variables' units) or 'auto', got the bool(s) {value!r}")
        if s.ndim == 0:
            s = np.full(n, float(s))
        if s.shape != (n,):
            raise ShapeError(f"{name} must have {size_name} = {n} entries (or be one number), got shape {s.shape}")
        if not np.isfinite(s).all():
            raise NonFiniteError(f"{name} must be finite, got {s.tolist()}")
        if not (s > 0.0).all():
            raise ConfigurationError(f"{name} must be > 0 (a typical magnitude of each variable, in its units), "
                                     f"got {s.tolist()}")
        _in_range(s, name)
    s.setflags(write=False)
    return s


def _in_range(s: np.ndarray, name: str) -> None:
    """Raise :class:`ConfigurationError` naming ``name`` when a scale of ``s`` lies outside
    ``[SCALE_MIN, SCALE_MAX]`` (its square would overflow or underflow the scaled weights)."""
    bad = (s < SCALE_MIN) | (s > SCALE_MAX)
    if bad.any():
        raise ConfigurationError(f"{name} must lie within [{SCALE_MIN:g}, {SCALE_MAX:g}] (the weights are scaled by "
                                 f"its square, which would overflow or underflow), got {s[bad].tolist()} at "
                                 f"entries {np.flatnonzero(bad).tolist()}")


@dataclass(frozen=True)
class Scaling:
    """The scales of one controller: ``x (nx,)`` and ``u (nu,)``, positive and finite, in the states' and
    inputs' own units (``x_physical = x * x_scaled``). Build it with :func:`scaling_of`."""

    x: np.ndarray
    u: np.ndarray

    def x_in(self, a: np.ndarray) -> np.ndarray:
        """Physical states ``(..., nx)`` -> scaled (a new array)."""
        return a / self.x

    def x_out(self, a: np.ndarray) -> np.ndarray:
        """Scaled states ``(..., nx)`` -> physical (a new array)."""
        return a * self.x

    def u_in(self, a: np.ndarray) -> np.ndarray:
        """Physical inputs ``(..., nu)`` -> scaled (a new array)."""
        return a / self.u

    def u_out(self, a: np.ndarray) -> np.ndarray:
        """Scaled inputs ``(..., nu)`` -> physical (a new array)."""
        return a * self.u

    def point_in(self, point: tuple[np.ndarray, np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """An operating point ``(x, u, d)`` -> scaled (``d`` is not scaled)."""
        return self.x_in(point[0]), self.u_in(point[1]), np.array(point[2], float)

    def point_out(self, point: tuple[np.ndarray, np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A scaled operating point ``(x~, u~, d)`` -> physical."""
        return self.x_out(point[0]), self.u_out(point[1]), np.array(point[2], float)


def scaling_of(model: Model, x_scale: Any = None, u_scale: Any = None) -> Scaling | None:
    """The validated :class:`Scaling` of ``model`` for ``x_scale`` ``(nx,)`` and ``u_scale`` ``(nu,)`` (each
    None: 1, no scaling; one number: that for every entry; ``"auto"``: :func:`bound_magnitudes` of the
    model's bounds), or None when both are None. Raises :class:`ShapeError` (wrong length),
    :class:`NonFiniteError` (NaN, inf) or :class:`ConfigurationError` (zero, negative, another string)
    naming ``x_scale`` / ``u_scale``."""
    if x_scale is None and u_scale is None:
        return None
    return Scaling(_scale_vector(x_scale, model.nx, "x_scale", "nx", model.x_lb, model.x_ub),
                   _scale_vector(u_scale, model.nu, "u_scale", "nu", model.u_lb, model.u_ub))


def scale_weight(W: ArrayLike, s: np.ndarray) -> np.ndarray:
    """``S W S`` (``S = diag(s)``): the weight on the scaled variable of the weight ``W`` on the physical one,
    for ``W (n,)`` (a diagonal, returned as ``W s^2``) or ``W (..., n, n)`` (stacked per-stage weights too)."""
    W = np.asarray(W, float)
    if W.ndim == 1:
        return W * s * s
    return W * s[:, None] * s[None, :]


def unscale_weight(W: ArrayLike, s: np.ndarray) -> np.ndarray:
    """The inverse of :func:`scale_weight`: ``S^-1 W S^-1``."""
    W = np.asarray(W, float)
    if W.ndim == 1:
        return W / (s * s)
    return W / (s[:, None] * s[None, :])


def scale_gain(K: ArrayLike, su: np.ndarray, sx: np.ndarray) -> np.ndarray:
    """``Su^-1 K Sx``: a gain ``u = -K x`` ``(..., nu, nx)`` in scaled variables."""
    return np.asarray(K, float) * sx[None, :] / su[:, None]


def unscale_gain(K: ArrayLike, su: np.ndarray, sx: np.ndarray) -> np.ndarray:
    """``Su K~ Sx^-1``: a scaled gain ``(..., nu, nx)`` in physical variables."""
    return np.asarray(K, float) * su[:, None] / sx[None, :]


def _symbolic_scaled(v: Any, s: np.ndarray, ops: Any) -> Any:
    """``diag(s) v`` for a symbolic vector ``v`` (entries ``v[i]``) as one vector of the namespace ``ops``."""
    return ops.vertcat(*[v[i] * float(s[i]) for i in range(s.size)])


class ScaledModel(Model):
    """The user's ``model`` in scaled variables ``x~ = x / x_scale``, ``u~ = u / u_scale`` (see the module
    docstring): a :class:`~ltvmpc.models.Model` whose every method is ``model``'s composed with the scaling,
    so finite differences, analytic Jacobians, batch methods and the symbolic step (compiled and jit
    evaluation, the native step) all work on it as on ``model``. Disturbances and path rows keep their units.
    ``model`` and ``scaling`` are kept as attributes. Build it with :func:`scaled_model`."""

    def __init__(self, model: Model, scaling: Scaling) -> None:
        sx, su = scaling.x, scaling.u
        op = getattr(model, "operating_point", None)
        super().__init__(model.nx, model.nu, model.nd, model.ts, model.u_lb / su, model.u_ub / su,
                         x_lb=model.x_lb / sx, x_ub=model.x_ub / sx, state_names=model.state_names,
                         input_names=model.input_names, constraint_names=model.constraint_names,
                         soft_constraints=list(model.soft_constraints), soft_state_bounds=model.soft_state_bounds,
                         operating_point=None if op is None else scaling.point_in(op),
                         output_names=list(model.output_names) if model.ny else None)
        #: the user's model, in physical units
        self.model = model
        #: the factor of each state-bound row of the horizon QP (:attr:`~ltvmpc.problem.HorizonQP.state_rows`):
        #: the rows in physical units, so a soft bound's slack and penalty are the unscaled controller's
        self.state_bound_scale = scaling.x
        self.scaling = scaling
        names = getattr(model, "disturbance_names", None)
        if names is not None:
            self.disturbance_names = names
        sx_col = sx[:, None]
        self._rA = sx[None, :] / sx_col  # A~ = A * rA  (Sx^-1 A Sx)
        self._rB = su[None, :] / sx_col  # B~ = B * rB  (Sx^-1 B Su)

    def _phys(self, x: ArrayLike, u: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        return np.asarray(x, float) * self.scaling.x, np.asarray(u, float) * self.scaling.u

    def step(self, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        """``Sx^-1 F(Sx x~, Su u~, d)`` (nx,)."""
        return np.asarray(self.model.step(*self._phys(x, u), d), float) / self.scaling.x

    def linearize(self, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The user model's :meth:`~ltvmpc.models.Model.linearize` at the physical point, scaled."""
        A, B, c = self.model.linearize(*self._phys(x, u), d)
        return self._dynamics(A, B, c)

    def linearize_batch(self, X: np.ndarray, U: np.ndarray, D: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The user model's batch linearisation along the physical trajectory, scaled (stacked)."""
        A, B, c = self.model.linearize_batch(*self._phys(X, U), D)
        return self._dynamics(A, B, c)

    def _dynamics(self, A: ArrayLike, B: ArrayLike, c: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return (np.asarray(A, float) * self._rA, np.asarray(B, float) * self._rB,
                np.asarray(c, float) / self.scaling.x)

    def _rows(self, g: ArrayLike, Gx: ArrayLike, Gu: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return (np.asarray(g, float), np.asarray(Gx, float) * self.scaling.x,
                np.asarray(Gu, float) * self.scaling.u)

    def constraints(self, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        """``g(Sx x~, Su u~, d)`` (ng,), in the rows' own units."""
        return np.asarray(self.model.constraints(*self._phys(x, u), d), float)

    def constraint_jacobians(self, x: np.ndarray, u: np.ndarray,
                             d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``g``, ``dg/dx Sx``, ``dg/du Su`` from the user model's Jacobians at the physical point."""
        return self._rows(*self.model.constraint_jacobians(*self._phys(x, u), d))

    def constraint_jacobians_batch(self, X: np.ndarray, U: np.ndarray,
                                   D: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Stacked :meth:`constraint_jacobians`, from the user model's batch method."""
        return self._rows(*self.model.constraint_jacobians_batch(*self._phys(X, U), D))

    def linearize_all(self, X: np.ndarray, U: np.ndarray, D: np.ndarray) -> tuple[np.ndarray, ...]:
        """The user model's :meth:`~ltvmpc.models.Model.linearize_all` (its shared work kept), scaled."""
        A, B, c, g, Gx, Gu = self.model.linearize_all(*self._phys(X, U), D)
        return (*self._dynamics(A, B, c), *self._rows(g, Gx, Gu))

    def _symbolic(self, method: Callable[..., list], x: Any, u: Any, d: Any, ops: Any) -> list:
        return method(_symbolic_scaled(x, self.scaling.x, ops), _symbolic_scaled(u, self.scaling.u, ops), d, ops)

    def step_symbolic(self, x: Any, u: Any, d: Any, ops: Any) -> list:
        """``Sx^-1 F(Sx x~, Su u~, d)`` in the namespace ``ops``, from the user model's ``step_symbolic``."""
        F = self._symbolic(self.model.step_symbolic, x, u, d, ops)
        return [F[i] / float(self.scaling.x[i]) for i in range(self.nx)]

    def constraints_symbolic(self, x: Any, u: Any, d: Any, ops: Any) -> list:
        """``g(Sx x~, Su u~, d)`` in the namespace ``ops``, from the user model's ``constraints_symbolic``."""
        return list(self._symbolic(self.model.constraints_symbolic, x, u, d, ops))


    def outputs(self, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        """``h(Sx x~, Su u~, d)`` (ny,): the outputs keep their units (``W`` and ``y_ref`` stay physical)."""
        return np.asarray(self.model.outputs(*self._phys(x, u), d), float)

    def output_jacobians(self, x: np.ndarray, u: np.ndarray,
                         d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``y``, ``dy/dx Sx``, ``dy/du Su`` from the user model's output Jacobians at the physical point."""
        return self._rows(*self.model.output_jacobians(*self._phys(x, u), d))

    def outputs_symbolic(self, x: Any, u: Any, d: Any, ops: Any) -> list:
        """``h(Sx x~, Su u~, d)`` in the namespace ``ops``, from the user model's ``outputs_symbolic``."""
        return list(self._symbolic(self.model.outputs_symbolic, x, u, d, ops))


class ContinuousScaledModel(ScaledModel):
    """A :class:`ScaledModel` of a model with continuous dynamics ``f``: also ``f~ = Sx^-1 f(Sx x~, Su u~, d)``
    (numeric and symbolic), for the code that integrates or checks ``f``."""

    def f(self, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        """``Sx^-1 f(Sx x~, Su u~, d)`` (nx,)."""
        return np.asarray(self.model.f(*self._phys(x, u), d), float) / self.scaling.x

    def f_symbolic(self, x: Any, u: Any, d: Any, ops: Any) -> list:
        """``Sx^-1 f(Sx x~, Su u~, d)`` in the namespace ``ops``."""
        f = self._symbolic(self.model.f_symbolic, x, u, d, ops)
        return [f[i] / float(self.scaling.x[i]) for i in range(self.nx)]


def _scaled_linear(model: LinearModel, scaling: Scaling) -> LinearModel:
    """A :class:`~ltvmpc.LinearModel` in scaled variables: the same kind of model, so its constant stage data
    and fast paths apply (per-stage matrices included)."""
    sx, su = scaling.x, scaling.u
    op = model.operating_point
    kwargs: dict[str, Any] = dict(
        c=model.c / sx, x_lb=model.x_lb / sx, x_ub=model.x_ub / sx, state_names=model.state_names,
        input_names=model.input_names, soft_constraints=model.soft_constraints if model.ng else None,
        soft_state_bounds=model.soft_state_bounds, operating_point=None if op is None else scaling.point_in(op))
    if model.nd:
        kwargs["E"] = model.E / sx[:, None]
    if model.ng:
        kwargs.update(C=model.C * sx, D=model.D * su, h=model.h, constraint_names=model.constraint_names)
        if model.nd:
            kwargs["F"] = model.F
    scaled = LinearModel(model.A * (sx[None, :] / sx[:, None]), model.B * (su[None, :] / sx[:, None]), model.ts,
                         model.u_lb / su, model.u_ub / su, **kwargs)
    scaled.state_bound_scale = sx  # (as ScaledModel's: the state-bound rows in physical units)
    return scaled


def scaled_model(model: Model, scaling: Scaling) -> Model:
    """``model`` in the scaled variables of ``scaling``: a :class:`~ltvmpc.LinearModel` for a LinearModel (or a
    subclass, e.g. one from ``from_statespace``: its matrices are what a controller predicts with), else a
    :class:`ScaledModel` (with ``f`` when ``model`` has continuous dynamics)."""
    if isinstance(model, LinearModel) and not model.ny:  # (a LinearModel's outputs go through the wrapper)
        return _scaled_linear(model, scaling)
    if has_continuous_dynamics(model):
        return ContinuousScaledModel(model, scaling)
    return ScaledModel(model, scaling)
