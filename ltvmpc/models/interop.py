"""python-control in and out: models from ``control.StateSpace`` and ``control.NonlinearIOSystem``, and a
controller as a discrete-time ``control.NonlinearIOSystem``.

* :func:`from_statespace` (``LinearModel.from_statespace``): a linear system. A continuous one is
  discretised at the sample time ``ts`` by zero-order hold (``control.sample_system``); a discrete one is
  taken at its own ``dt``. The names of the states, inputs and outputs are the system's signal names.
* :func:`from_iosys` (``Model.from_iosys``): a nonlinear system given by its update function and its
  parameters. Discrete (``dt > 0``): the update function is the model's step. Continuous (``dt == 0``):
  the update function is ``f``, the prediction step is its explicit Euler step (as for any
  :class:`~ltvmpc.models.Model` with ``f``) and a :class:`~ltvmpc.Plant` integrates it with RK4. Its
  Jacobians are central finite differences; for exact ones and the compiled evaluation, write the model
  as CasADi functions (:meth:`~ltvmpc.models.Model.from_casadi`).
* :func:`to_iosystem` (``LTVMPC.to_iosystem``): a controller as a discrete-time system with ``dt = ts``,
  to ``control.interconnect`` with a plant and simulate with ``control.input_output_response``.

The system's inputs are the model's inputs followed by its disturbances: ``disturbances=`` names the
inputs of the python-control system that are disturbances (measured or previewed, ``nd`` of them); the
others are the model's inputs, in their order.

``control`` (python-control) is a dependency of ltvmpc; it is imported here, only when these are used.
"""

from __future__ import annotations

import copy
from collections import OrderedDict
from typing import TYPE_CHECKING, Any, Callable, Sequence

import numpy as np
from numpy.typing import ArrayLike

from ..exceptions import ConfigurationError, ModelError, ShapeError
from .base import Model
from .linear import LinearModel

if TYPE_CHECKING:
    from ..controller import Controller


def _timebase(sys: Any, ts: float | None, what: str) -> tuple[float, bool]:
    """``(ts, continuous)`` of a python-control system, or a :class:`ConfigurationError` naming the mismatch."""
    dt = sys.dt
    if dt is None:
        raise ConfigurationError(f"the {what} has no timebase (dt=None); give it dt=0 (continuous) or a "
                                 f"sample time dt > 0")
    if dt is True:  # discrete, sample time unspecified
        if ts is None:
            raise ConfigurationError(f"the {what} is discrete with an unspecified sample time (dt=True); pass ts")
        return float(ts), False
    if dt == 0:
        if ts is None:
            raise ConfigurationError(f"the {what} is continuous (dt=0); pass ts, the sample time (s) to "
                                     f"discretise it at")
        return float(ts), True
    if ts is not None and abs(float(ts) - float(dt)) > 1e-12 * max(1.0, float(dt)):
        raise ConfigurationError(f"the {what} is discrete with dt = {dt}, but ts = {ts} was passed; pass ts=None "
                                 f"(or ts={dt}), or resample the system with control.sample_system")
    return float(dt), False


def _split_inputs(labels: Sequence[str], disturbances: Sequence[str | int] | None) -> tuple[list[int], list[int]]:
    """``(input columns, disturbance columns)`` of a system with input ``labels``; ``disturbances`` are
    labels or indices of the system's inputs."""
    n = len(labels)
    dist: list[int] = []
    for item in disturbances or ():
        if isinstance(item, (int, np.integer)) and not isinstance(item, bool):
            if not 0 <= int(item) < n:
                raise ConfigurationError(f"disturbance index {item} is not an input of the system (it has {n})")
            i = int(item)
        elif isinstance(item, str):
            if item not in labels:
                raise ConfigurationError(f"disturbance {item!r} is not an input of the system; its inputs are "
                                         f"{list(labels)}")
            i = list(labels).index(item)
        else:
            raise ConfigurationError(f"disturbances must be input names or indices, got {item!r}")
        if i in dist:
            raise ConfigurationError(f"disturbance {item!r} is named twice")
        dist.append(i)
    inputs = [i for i in range(n) if i not in dist]
    if not inputs:
        raise ConfigurationError("every input of the system is a disturbance; a controller needs at least one input")
    return inputs, dist


def _check_system(sys: Any, cls_name: str, what: str) -> Any:
    import control
    cls = getattr(control, cls_name)
    if not isinstance(sys, cls):
        raise ConfigurationError(f"{what} needs a control.{cls_name}, got {type(sys).__name__}")
    return control


class StateSpaceModel(LinearModel):
    """A :class:`~ltvmpc.models.LinearModel` made from a ``control.StateSpace`` by :func:`from_statespace`;
    it keeps the system's outputs ``y = C_y x + D_y u + F_y d``.

    Attributes: ``system`` (the discrete ``control.StateSpace`` the model was taken from), ``output_names``
    (the system's output names), ``Cy (ny, nx)``, ``Dy (ny, nu)``, ``Fy (ny, nd)``.
    """

    system: Any
    Cy: np.ndarray
    Dy: np.ndarray
    Fy: np.ndarray
    output_names: list[str]

    @property
    def ny(self) -> int:
        """Number of outputs."""
        return len(self.output_names)

    def outputs(self, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        """The system's outputs ``y (ny,)`` at ``x (nx,)``, ``u (nu,)``, ``d (nd,)``."""
        y = self.Cy @ np.asarray(x, float) + self.Dy @ np.asarray(u, float)
        return y + self.Fy @ np.asarray(d, float) if self.nd else y

    def outputs_symbolic(self, x: Any, u: Any, d: Any, ops: Any) -> list:
        """:meth:`outputs` in a symbolic namespace (casadi): a list of ``ny`` expressions."""
        return [sum(self.Cy[r, j] * x[j] for j in range(self.nx)) + sum(self.Dy[r, j] * u[j] for j in range(self.nu))
                + sum(self.Fy[r, j] * d[j] for j in range(self.nd)) for r in range(self.ny)]


def from_statespace(sys: Any, ts: float | None = None, *, u_lb: ArrayLike, u_ub: ArrayLike,
                    disturbances: Sequence[str | int] | None = None, **kwargs: Any) -> StateSpaceModel:
    """A :class:`StateSpaceModel` (a :class:`~ltvmpc.models.LinearModel`) from a ``control.StateSpace``.

    Parameters
    ----------
    sys : control.StateSpace
        Continuous (``dt = 0``: discretised at ``ts`` by zero-order hold with ``control.sample_system``) or
        discrete (``dt > 0``: taken at its ``dt``; ``ts``, if given, must equal it; ``dt = True``: at ``ts``).
    ts : float, optional
        Sample time (s); required for a continuous system.
    u_lb, u_ub : array (nu,)
        Input bounds.
    disturbances : sequence of str or int, optional
        The system's inputs (names or indices) that are disturbances (the model's ``E`` columns); the others
        are the model's inputs (``B``). Default none.
    **kwargs
        As for :class:`~ltvmpc.models.LinearModel` (``x_lb``, ``x_ub``, path rows ``C, D, h``,
        ``soft_state_bounds``, ``operating_point``, ...). ``state_names`` and ``input_names`` default to the
        system's signal names. Note that ``C, D`` here are path rows, not the system's output matrices,
        which the model keeps as ``Cy``, ``Dy``, ``Fy`` (:meth:`StateSpaceModel.outputs`).

    Raises :class:`~ltvmpc.exceptions.ConfigurationError` for another type of system, a continuous one without
    ``ts``, a discrete one whose ``dt`` differs from ``ts``, or unknown disturbance names.
    """
    control = _check_system(sys, "StateSpace", "LinearModel.from_statespace")
    ts, continuous = _timebase(sys, ts, "StateSpace")
    if continuous:
        sys = control.sample_system(sys, ts, method="zoh")
    iu, idist = _split_inputs(sys.input_labels, disturbances)
    A, Bfull, Cy, Dfull = (np.asarray(M, float) for M in (sys.A, sys.B, sys.C, sys.D))
    labels = list(sys.input_labels)
    kwargs.setdefault("state_names", list(sys.state_labels))
    kwargs.setdefault("input_names", [labels[i] for i in iu])
    model = StateSpaceModel(A, Bfull[:, iu], ts, u_lb, u_ub, E=Bfull[:, idist] if idist else None, **kwargs)
    model.system = sys
    model.Cy, model.Dy, model.Fy = Cy, Dfull[:, iu], Dfull[:, idist]
    model.output_names = list(sys.output_labels)
    #: names of the disturbance inputs (the system's input names)
    model.disturbance_names = [labels[i] for i in idist]  # type: ignore[attr-defined]
    return model


# ------------------------------------------------------------------------------------------ NonlinearIOSystem
class IOSystemModel(Model):
    """A :class:`~ltvmpc.models.Model` around a ``control.NonlinearIOSystem`` (made by :func:`from_iosys`).

    The system's ``dynamics(t, x, [u, d], params)`` is evaluated at ``t = 0`` (a time-invariant system) with
    the given parameters. Attributes: ``system``, ``params`` (dict), ``output_names``; :meth:`outputs`
    evaluates the system's output function.
    """

    def __init__(self, sys: Any, ts: float, inputs: list[int], dist: list[int], params: dict,
                 constraints: Callable[[np.ndarray, np.ndarray, np.ndarray], ArrayLike] | None,
                 **kwargs: Any) -> None:
        self.system = sys
        self.params = dict(params)
        self._iu, self._id = np.array(inputs, int), np.array(dist, int)
        self._g = constraints
        labels = list(sys.input_labels)
        kwargs.setdefault("state_names", list(sys.state_labels))
        kwargs.setdefault("input_names", [labels[i] for i in inputs])
        if constraints is not None and not kwargs.get("constraint_names"):
            raise ConfigurationError("constraints= needs constraint_names (one name per row it returns)")
        if constraints is None and kwargs.get("constraint_names"):
            raise ConfigurationError("constraint_names given without constraints= (the rows g(x, u, d) <= 0)")
        super().__init__(nx=sys.nstates, nu=len(inputs), nd=len(dist), ts=ts, **kwargs)
        self.output_names = list(sys.output_labels)

    def _full_input(self, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        w = np.empty(self._iu.size + self._id.size)
        w[self._iu] = np.asarray(u, float).reshape(-1)
        if self._id.size:
            w[self._id] = np.asarray(d, float).reshape(-1)
        return w

    def _dynamics(self, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        out = np.asarray(self.system.dynamics(0.0, np.asarray(x, float), self._full_input(u, d), self.params),
                         float).reshape(-1)
        if out.shape != (self.nx,):
            raise ModelError(f"the NonlinearIOSystem's update function returned {out.size} values, expected "
                             f"nstates = {self.nx}")
        return out

    @property
    def ny(self) -> int:
        """Number of outputs of the system."""
        return len(self.output_names)

    def outputs(self, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        """The system's outputs ``(ny,)`` at ``(x, u, d)`` (its output function, ``t = 0``)."""
        return np.asarray(self.system.output(0.0, np.asarray(x, float), self._full_input(u, d), self.params),
                          float).reshape(-1)

    def constraints(self, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        if self._g is None:
            return np.zeros(0)
        return np.asarray(self._g(np.asarray(x, float), np.asarray(u, float), np.asarray(d, float)),
                          float).reshape(-1)


class ContinuousIOSystemModel(IOSystemModel):
    """:class:`IOSystemModel` of a continuous system: ``f`` is the system's update function (``dx/dt``)."""

    def f(self, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        return self._dynamics(x, u, d)


class DiscreteIOSystemModel(IOSystemModel):
    """:class:`IOSystemModel` of a discrete system: the step is the system's update function (``x+``)."""

    def step(self, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        return self._dynamics(x, u, d)


def from_iosys(sys: Any, ts: float | None = None, *, u_lb: ArrayLike, u_ub: ArrayLike,
               disturbances: Sequence[str | int] | None = None, params: dict | None = None,
               constraints: Callable[[np.ndarray, np.ndarray, np.ndarray], ArrayLike] | None = None,
               **kwargs: Any) -> IOSystemModel:
    """A :class:`~ltvmpc.models.Model` from a ``control.NonlinearIOSystem`` (its update function and params).

    Parameters
    ----------
    sys : control.NonlinearIOSystem
        Discrete (``dt > 0``, or ``dt = True`` with ``ts``): its update function is the model's step.
        Continuous (``dt = 0``): its update function is ``f = dx/dt``; the prediction step is the explicit
        Euler step ``x + ts f`` and a :class:`~ltvmpc.Plant` integrates ``f`` by RK4.
    ts : float, optional
        Sample time (s): required for a continuous system, else it must equal the system's ``dt``.
    u_lb, u_ub : array (nu,)
        Input bounds.
    disturbances : sequence of str or int, optional
        The system's inputs that are disturbances (names or indices); the others are the model's inputs.
    params : dict, optional
        Parameters passed to the update and output functions, over the system's own ``params``.
    constraints : callable, optional
        ``g(x, u, d) -> (ng,)``, path rows ``g <= 0`` (with ``constraint_names``, and ``soft_constraints``).
    **kwargs
        As for :class:`~ltvmpc.models.Model` (``x_lb``, ``x_ub``, names, ``soft_state_bounds``,
        ``operating_point``); the names default to the system's signal names.

    The Jacobians are central finite differences of the step, and the model has no symbolic form: a
    controller evaluates it with NumPy (``evaluation="numpy"``) and the NMPC reference cannot take it; use
    :meth:`~ltvmpc.models.Model.from_casadi` for both.
    """
    _check_system(sys, "NonlinearIOSystem", "Model.from_iosys")
    if not sys.nstates:
        raise ConfigurationError("Model.from_iosys needs a system with states (nstates >= 1)")
    ts, continuous = _timebase(sys, ts, "NonlinearIOSystem")
    iu, idist = _split_inputs(sys.input_labels, disturbances)
    merged = {**dict(sys.params), **dict(params or {})}
    cls = ContinuousIOSystemModel if continuous else DiscreteIOSystemModel
    return cls(sys, ts, iu, idist, merged, constraints, u_lb=u_lb, u_ub=u_ub, **kwargs)


# ------------------------------------------------------------------------------------------ controller out
def _plan_vector(plan: Any, nx: int, nu: int, N: int) -> np.ndarray:
    """The iosystem's state for a plan: ``[u (nu), X ((N+1) nx) row-major, U (N nu) row-major]``."""
    return np.concatenate([np.asarray(plan.u, float).reshape(nu), np.asarray(plan.X, float).reshape((N + 1) * nx),
                           np.asarray(plan.U, float).reshape(N * nu)])


def to_iosystem(ctrl: Controller, *, x_ref: ArrayLike | None = None, u_ref: ArrayLike | None = None,
                name: str | None = None, cache: int = 8) -> Any:
    """The controller as a discrete-time ``control.NonlinearIOSystem`` with ``dt = ctrl.model.ts``.

    Signals (named after the model's states, inputs and disturbances):

    * **inputs**: the measured state ``x (nx,)``, then, when the model has disturbances, their current
      value ``d (nd,)`` (held over the horizon, as ``simulate(disturbance="hold")``);
    * **outputs**: the input to apply, ``plan.u (nu,)``;
    * **state**: the controller's last plan, ``z = [u (nu), X ((N+1) nx), U (N nu)]`` (the applied input,
      then the predicted states and inputs, each stage after the other, ``N = ctrl.horizon``), length
      ``nu + (N+1) nx + N nu``. Start it at zeros (``initial_state=0``): no plan yet.

    At each sample the output is ``ctrl.step(x, d, x_ref=x_ref, u_ref=u_ref).u`` and the next state is that
    step's plan, so a loop of this system and a plant in ``control.interconnect``, simulated with
    ``control.input_output_response``, applies the inputs :func:`ltvmpc.simulate` applies (the same
    controller, plant and references, no measurement noise).

    How it is a function of its state: python-control evaluates a system's output several times per sample,
    also at provisional inputs while it resolves the interconnection. Each distinct ``(z, input)`` is
    therefore solved once, on a shallow copy of the controller as it was when it produced ``z`` (an
    unknown ``z``, e.g. the initial zeros, means the controller just after ``reset()``), and the results are
    kept for the last ``cache`` pairs. ``ctrl`` itself is reset once here and never stepped. A backend that
    keeps solver state between solves beyond the warm start the controller passes it (OSQP's duals) is
    shared by the copies, so its loop matches ``simulate`` to the solver's tolerance rather than exactly;
    the interior-point backends (clarabel, the default, piqp, riccati) keep none.

    Parameters
    ----------
    ctrl : LTVMPC or NMPC
        The controller (a wrapper such as :class:`~ltvmpc.observer.OffsetFreeController` is refused: its
        copies would share the observer's estimate).
    x_ref, u_ref : array, optional
        References passed to every step (held or per stage, as for :meth:`LTVMPC.step`); default zero.
    name : str, optional
        The system's name (default ``"ltvmpc"``).
    cache : int
        How many ``(z, input)`` results to keep (>= 2).
    """
    import control

    from ..controller import ControllerBase
    from ..validation import positive_int
    if not isinstance(ctrl, ControllerBase):  # (a wrapper's own state, e.g. an observer's, would be shared)
        raise ConfigurationError(f"to_iosystem takes an LTVMPC or NMPC, got {type(ctrl).__name__}")
    m = ctrl.model
    nx, nu, nd, N = m.nx, m.nu, m.nd, ctrl.horizon
    cache = positive_int(cache, "cache", minimum=2)
    nz = nu + (N + 1) * nx + N * nu
    ctrl.reset()
    origin = copy.copy(ctrl)
    #: z (bytes) -> the controller copy that produced it; (z, input) (bytes) -> (plan vector, controller copy)
    owners: OrderedDict[bytes, Any] = OrderedDict()
    solved: OrderedDict[bytes, tuple[np.ndarray, Any]] = OrderedDict()

    def solve(z: np.ndarray, w: np.ndarray) -> np.ndarray:
        z = np.ascontiguousarray(z, float).reshape(-1)
        w = np.ascontiguousarray(w, float).reshape(-1)
        if z.shape != (nz,) or w.shape != (nx + nd,):
            raise ShapeError(f"the controller system has {nz} states and {nx + nd} inputs, got {z.size} and {w.size}")
        key = z.tobytes() + w.tobytes()
        hit = solved.get(key)
        if hit is None:
            fork = copy.copy(owners.get(z.tobytes(), origin))
            plan = fork.step(w[:nx], w[nx:] if nd else None, x_ref=x_ref, u_ref=u_ref)
            hit = (_plan_vector(plan, nx, nu, N), fork)
            solved[key] = hit
            owners[hit[0].tobytes()] = fork
            for d in (solved, owners):
                while len(d) > cache:
                    d.popitem(last=False)
        return hit[0]

    states = ([f"u[{m.input_names[i]}]" for i in range(nu)]
              + [f"X[{j}].{s}" for j in range(N + 1) for s in m.state_names]
              + [f"U[{j}].{s}" for j in range(N) for s in m.input_names])
    dist_names = list(getattr(m, "disturbance_names", None) or [f"d{i}" for i in range(nd)])
    return control.nlsys(lambda t, z, w, params: solve(z, w), lambda t, z, w, params: solve(z, w)[:nu],
                         inputs=list(m.state_names) + dist_names, outputs=list(m.input_names), states=states,
                         dt=m.ts, name=name or "ltvmpc")
