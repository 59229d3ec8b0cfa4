"""The model interface every controller in ltvmpc works with.

A model is a discrete-time system ``x+ = F(x, u, d)`` with

* ``nx`` states, ``nu`` inputs and ``nd`` measured/previewed disturbances,
* hard input bounds ``u_lb <= u <= u_ub`` and state bounds ``x_lb <= x <= x_ub`` (``+-inf`` = none), each
  soft (relaxed with an exact penalty, the default) or hard (:attr:`Model.soft_state_bounds`),
* ``ng`` path constraints ``g(x, u, d) <= 0``; each row is either *hard* (never relaxed) or *soft*
  (relaxed with an exact L1 penalty by the controller, see :attr:`Model.soft_constraints`).

Subclasses give the continuous dynamics ``f(x, u, d)`` (then ``F`` is the explicit Euler step with sample
time ``ts``) or override :meth:`Model.step` directly. Analytic Jacobians are optional: anything not
overridden falls back to central finite differences, so a user model needs only ``f`` (or ``step``).

All arrays are float64. Single-point methods take ``x (nx,)``, ``u (nu,)``, ``d (nd,)``; the ``*_batch``
methods take stacks ``X (N, nx)``, ``U (N, nu)``, ``D (N, nd)`` and return stacked results.
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import numpy as np
from numpy.typing import ArrayLike

from ..exceptions import ConfigurationError, ModelError, NonFiniteError, ShapeError
from ..validation import positive, positive_int

_FD_STEP = 1e-6


def _central_jacobian(fun: Callable[[np.ndarray], np.ndarray], z: np.ndarray, m: int) -> np.ndarray:
    """Central-difference Jacobian of ``fun: R^n -> R^m`` at ``z``; returns shape (m, n)."""
    n = z.size
    jac = np.empty((m, n))
    for i in range(n):
        h = _FD_STEP * max(1.0, abs(z[i]))
        zp = z.copy()
        zm = z.copy()
        zp[i] += h
        zm[i] -= h
        jac[:, i] = (np.asarray(fun(zp), dtype=float) - np.asarray(fun(zm), dtype=float)) / (2.0 * h)
    return jac


def has_continuous_dynamics(model: Model) -> bool:
    """True when ``model`` defines the continuous dynamics :meth:`Model.f`."""
    return type(model).f is not Model.f


def has_own_step(model: Model) -> bool:
    """True when ``model`` overrides the numeric :meth:`Model.step` (its prediction is not the Euler step)."""
    return type(model).step is not Model.step or "step" in vars(model)


def _sized(value: ArrayLike, n: int, name: str, size_name: str, dtype: type = float) -> np.ndarray:
    """``value`` as a new vector of ``n`` entries (a copy: the caller may reuse its buffer), or a
    :class:`ShapeError` naming ``name`` and the size."""
    a: np.ndarray = np.array(value, dtype=dtype)
    if a.size != n or a.ndim > 1:
        raise ShapeError(f"{name} must have {size_name} = {n} entries, got shape {a.shape}")
    a = a.reshape(n)
    if dtype is float and np.isnan(a).any():
        raise NonFiniteError(f"{name} contains NaN: {a.tolist()}")
    return a


def _names(value: Sequence[str] | None, n: int, name: str, size_name: str, default: str) -> list[str]:
    """``value`` as a list of ``n`` strings (default ``default0, default1, ...``), or an error naming ``name``
    and the expected length (a name list of another length would label the wrong columns of logs and plots)."""
    if value is None:
        return [f"{default}{i}" for i in range(n)]
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__"):
        raise ConfigurationError(f"{name} must be a sequence of {n} strings ({size_name} = {n}), got {value!r}")
    names = list(value)
    if len(names) != n:
        raise ShapeError(f"{name} must have {size_name} = {n} entries, got {len(names)}: {names!r}")
    bad = [v for v in names if not isinstance(v, str)]
    if bad:
        raise ConfigurationError(f"{name} must be strings, got {bad[0]!r} in {names!r}")
    return names


def _bounds(lb: np.ndarray, ub: np.ndarray, names: Sequence[str], what: str, lb_name: str, ub_name: str) -> None:
    """Refuse bounds that no finite value meets: ``lb > ub``, ``lb = +inf`` or ``ub = -inf`` (both bounds
    infinite on the same side), naming the entry and both values."""
    for i in np.flatnonzero((lb > ub) | (lb == np.inf) | (ub == -np.inf)).tolist():
        why = (f"{what} bounds must satisfy {lb_name} <= {ub_name}" if lb[i] > ub[i] else
               f"no finite value lies between them (use {lb_name} = -inf for no lower bound and {ub_name} = +inf "
               f"for no upper bound)")
        raise ConfigurationError(f"{what} {i} ({names[i]!r}) has {lb_name}[{i}] = {float(lb[i]):g} and {ub_name}[{i}] = "
                                 f"{float(ub[i]):g}: {why}")


def state_bound_flags(value: bool | ArrayLike | None, nx: int, name: str = "soft_state_bounds") -> np.ndarray:
    """``(nx,)`` bools from ``None`` (all soft), one bool (all alike) or ``nx`` bools."""
    if value is None:
        return np.ones(nx, bool)
    a = np.asarray(value, dtype=bool)
    if a.ndim == 0:
        return np.full(nx, bool(a))
    if a.shape != (nx,):
        raise ShapeError(f"{name} must be one bool or {nx} bools (one per state), got shape {a.shape}")
    return a.copy()


def check_operating_point(point: Sequence[ArrayLike], nx: int, nu: int,
                          nd: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(x (nx,), u (nu,), d (nd,))`` from ``(x, u)`` or ``(x, u, d)``, finite, or a clear error."""
    if not isinstance(point, (tuple, list)) or len(point) not in (2, 3):
        raise ConfigurationError(f"operating_point must be a tuple (x, u) or (x, u, d), got {point!r}")
    x = np.array(point[0], float).reshape(-1)  # (copies: the caller may reuse its buffers)
    u = np.array(point[1], float).reshape(-1)
    d = np.zeros(nd) if len(point) == 2 else np.array(point[2], float).reshape(-1)
    for name, v, n in (("x", x, nx), ("u", u, nu), ("d", d, nd)):
        if v.shape != (n,):
            raise ShapeError(f"operating_point {name} must have {n} entries, got {v.size}")
        if not np.isfinite(v).all():
            raise NonFiniteError(f"operating_point {name} must be finite, got {v.tolist()}")
    return x, u, d


class Model:
    """Base class of discrete-time models (see the module docstring for the conventions).

    Parameters
    ----------
    nx, nu, nd : int
        Numbers of states, inputs and disturbances: Python or NumPy integers (not bools, floats or strings),
        ``nx >= 1``, ``nu >= 1`` (a model without inputs has nothing to control), ``nd >= 0``.
    ts : float
        Sample time of the discrete model (s), > 0.
    u_lb, u_ub : array (nu,)
        Hard input bounds (finite or +-inf), ``u_lb <= u_ub``. ``-inf`` means no lower bound, ``+inf`` no upper
        bound; ``u_lb = +inf`` or ``u_ub = -inf`` (both bounds infinite on the same side) admits no finite
        input and is refused.
    x_lb, x_ub : array (nx,), optional
        State bounds, checked like the input bounds; default unbounded.
    state_names, input_names, constraint_names : sequence of str, optional
        Labels used in logs, CSV columns and plots: ``nx`` and ``nu`` of them (another length is refused);
        default ``x0, x1, ...`` and ``u0, u1, ...``. ``constraint_names`` also fixes the number of path rows
        ``ng`` that :meth:`constraints` returns.
    soft_constraints : sequence of bool (ng,), optional
        Which path-constraint rows are soft. Default: all hard.
    soft_state_bounds : bool or sequence of bool (nx,), optional
        Which state bounds are soft (exact L1 penalty) rather than hard (never relaxed: a step whose QP
        cannot meet them falls back to a safe input). Default: all soft. A controller may override it.
    operating_point : tuple, optional
        ``(x (nx,), u (nu,))`` or ``(x, u, d (nd,))``: an equilibrium of the model (``F(x, u, d) = x``)
        where controllers solve the DARE for their terminal weight; default the origin.
    ny : int, optional
        Number of outputs ``y = h(x, u, d)`` (:meth:`outputs`, :meth:`outputs_symbolic`), for an output cost
        (``LTVMPC(W=...)``) and the simulation's records; default 0, or the length of ``output_names``.
    output_names : sequence of str (ny,), optional
        Labels of the outputs; default ``y0, y1, ...``.

    Every argument is checked here (a bad one raises :class:`~ltvmpc.exceptions.ConfigurationError` or a
    subclass naming it), and every array is copied: changing a buffer passed in afterwards changes nothing.
    """

    #: factor of each state's bound rows in the horizon QP ``(nx,)``, or None (1): a model in scaled variables
    #: (:mod:`ltvmpc.scaling`) sets its ``x_scale``, so that a soft bound's slack stays in physical units
    state_bound_scale: np.ndarray | None = None

    def __init__(self, nx: int, nu: int, nd: int, ts: float, u_lb: ArrayLike, u_ub: ArrayLike,
                 x_lb: ArrayLike | None = None, x_ub: ArrayLike | None = None,
                 state_names: Sequence[str] | None = None, input_names: Sequence[str] | None = None,
                 constraint_names: Sequence[str] = (), soft_constraints: Sequence[bool] | None = None,
                 soft_state_bounds: bool | ArrayLike | None = None,
                 operating_point: Sequence[ArrayLike] | None = None, ny: int = 0,
                 output_names: Sequence[str] | None = None) -> None:
        # (every array kept is a copy: the caller may reuse the buffers it passed)
        nx, nu, nd = (positive_int(v, name, minimum) for v, name, minimum in (
            (nx, "nx (number of states)", 1), (nu, "nu (number of inputs)", 1),
            (nd, "nd (number of disturbances)", 0)))
        self.nx, self.nu, self.nd = nx, nu, nd
        self.ts = positive(ts, "ts (sample time, s)")
        self.state_names = _names(state_names, nx, "state_names", "nx", "x")
        self.input_names = _names(input_names, nu, "input_names", "nu", "u")
        self.u_lb = _sized(u_lb, nu, "u_lb", "nu")
        self.u_ub = _sized(u_ub, nu, "u_ub", "nu")
        _bounds(self.u_lb, self.u_ub, self.input_names, "input", "u_lb", "u_ub")
        self.x_lb = np.full(nx, -np.inf) if x_lb is None else _sized(x_lb, nx, "x_lb", "nx")
        self.x_ub = np.full(nx, np.inf) if x_ub is None else _sized(x_ub, nx, "x_ub", "nx")
        _bounds(self.x_lb, self.x_ub, self.state_names, "state", "x_lb", "x_ub")
        if isinstance(constraint_names, (str, bytes)):
            raise ConfigurationError(f"constraint_names must be a sequence of strings (one per path row), got "
                                     f"{constraint_names!r}")
        self.constraint_names = list(constraint_names)
        ng = len(self.constraint_names)
        self.soft_constraints = (np.zeros(ng, bool) if soft_constraints is None
                                 else _sized(soft_constraints, ng, "soft_constraints", "ng (one per constraint_names entry)",
                                             dtype=bool))
        self.soft_state_bounds = state_bound_flags(soft_state_bounds, self.nx)
        if output_names is not None or ny:
            if isinstance(output_names, (str, bytes)):
                raise ConfigurationError(f"output_names must be a sequence of strings, got {output_names!r}")
            n_out = (len(list(output_names)) if output_names is not None and not ny
                     else positive_int(ny, "ny (number of outputs)", 0))
            #: labels of the outputs ``y = h(x, u, d)`` (their number is :attr:`ny`)
            self.output_names = _names(output_names, n_out, "output_names", "ny", "y")
        elif not hasattr(self, "output_names"):  # (a subclass may have named its own outputs already)
            self.output_names = []
        #: ``(x, u, d)`` where the DARE of the terminal weight is solved (see :meth:`operating_point_of`)
        self.operating_point = (None if operating_point is None
                                else check_operating_point(operating_point, self.nx, self.nu, self.nd))

    # ----------------------------------------------------------------------------- other tools' models
    @classmethod
    def from_iosys(cls, sys: Any, ts: float | None = None, *, u_lb: ArrayLike, u_ub: ArrayLike,
                   **kwargs: Any) -> Model:
        """A model from a ``control.NonlinearIOSystem`` (its update function and params); see
        :func:`ltvmpc.models.interop.from_iosys` for the arguments."""
        from .interop import from_iosys
        return from_iosys(sys, ts, u_lb=u_lb, u_ub=u_ub, **kwargs)

    @classmethod
    def from_casadi(cls, f: Any, *, nx: int, nu: int, nd: int = 0, ts: float, u_lb: ArrayLike, u_ub: ArrayLike,
                    g: Any = None, h: Any = None, discrete: bool = False, **kwargs: Any) -> Model:
        """A model from ``casadi.Function`` objects for the dynamics ``f``, the path rows ``g`` and the
        outputs ``h``; see :func:`ltvmpc.models.casadi_model.from_casadi` for the arguments."""
        from .casadi_model import from_casadi
        return from_casadi(f, nx=nx, nu=nu, nd=nd, ts=ts, u_lb=u_lb, u_ub=u_ub, g=g, h=h, discrete=discrete,
                           **kwargs)

    # ----------------------------------------------------------------------------- sizes
    @property
    def ng(self) -> int:
        """Number of path-constraint rows ``g(x, u, d) <= 0``."""
        return len(self.constraint_names)

    # ----------------------------------------------------------------------------- dynamics
    def f(self, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Continuous dynamics ``dx/dt`` (nx,). Override this or :meth:`step`."""
        raise NotImplementedError(f"{type(self).__name__} defines neither f() nor step()")

    def step(self, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Discrete prediction model ``x+ = x + ts * f(x, u, d)`` (explicit Euler), shape (nx,)."""
        return np.asarray(x, float) + self.ts * np.asarray(self.f(x, u, d), float)

    def linearize(self, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Affine model of :meth:`step` at ``(x, u, d)``: ``x+ ~= A x + B u + c``.

        Returns ``A (nx, nx)``, ``B (nx, nu)``, ``c (nx,)`` with ``c = F(x, u, d) - A x - B u``.
        Default: central finite differences of :meth:`step`.
        """
        x = np.asarray(x, float)
        u = np.asarray(u, float)
        d = np.asarray(d, float)
        z = np.concatenate([x, u])
        jac = _central_jacobian(lambda zz: self.step(zz[:self.nx], zz[self.nx:], d), z, self.nx)
        A, B = jac[:, :self.nx], jac[:, self.nx:]
        c = self.step(x, u, d) - A @ x - B @ u
        return A, B, c

    def linearize_batch(self, X: np.ndarray, U: np.ndarray, D: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Stacked :meth:`linearize`: returns ``A (N, nx, nx)``, ``B (N, nx, nu)``, ``c (N, nx)``."""
        n = X.shape[0]
        A = np.empty((n, self.nx, self.nx))
        B = np.empty((n, self.nx, self.nu))
        c = np.empty((n, self.nx))
        for j in range(n):
            Aj, Bj, cj = self.linearize(X[j], U[j], D[j])
            A[j], B[j], c[j] = self._checked(Aj, (self.nx, self.nx), "A"), \
                self._checked(Bj, (self.nx, self.nu), "B"), self._checked(cj, (self.nx,), "c")
        return A, B, c

    # ----------------------------------------------------------------------------- constraints
    def constraints(self, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Path constraints ``g(x, u, d)`` (ng,), feasible where every row is ``<= 0``."""
        return np.zeros(0)

    def constraint_jacobians(self, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``g (ng,)``, ``dg/dx (ng, nx)`` and ``dg/du (ng, nu)`` at ``(x, u, d)``; default finite differences."""
        x = np.asarray(x, float)
        u = np.asarray(u, float)
        d = np.asarray(d, float)
        g = np.asarray(self.constraints(x, u, d), float)
        if self.ng == 0:
            return g, np.zeros((0, self.nx)), np.zeros((0, self.nu))
        z = np.concatenate([x, u])
        jac = _central_jacobian(lambda zz: self.constraints(zz[:self.nx], zz[self.nx:], d), z, self.ng)
        return g, jac[:, :self.nx], jac[:, self.nx:]

    def constraint_jacobians_batch(self, X: np.ndarray, U: np.ndarray, D: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Stacked :meth:`constraint_jacobians`: ``g (N, ng)``, ``Gx (N, ng, nx)``, ``Gu (N, ng, nu)``."""
        n, ng = X.shape[0], self.ng
        g = np.empty((n, ng))
        Gx = np.empty((n, ng, self.nx))
        Gu = np.empty((n, ng, self.nu))
        for j in range(n):
            gj, Gxj, Guj = self.constraint_jacobians(X[j], U[j], D[j])
            g[j] = self._checked(gj, (ng,), "g")
            Gx[j] = self._checked(Gxj, (ng, self.nx), "dg/dx")
            Gu[j] = self._checked(Guj, (ng, self.nu), "dg/du")
        return g, Gx, Gu

    def linearize_all(self, X: np.ndarray, U: np.ndarray,
                      D: np.ndarray) -> tuple[np.ndarray, ...]:
        """Everything the LTV controller needs per step in one call:
        ``(A, B, c, g, Gx, Gu)`` of :meth:`linearize_batch` and :meth:`constraint_jacobians_batch`.

        Models may override it to share work between the two (the UAM model does).
        """
        A, B, c = self.linearize_batch(X, U, D)
        g, Gx, Gu = self.constraint_jacobians_batch(X, U, D)
        return A, B, c, g, Gx, Gu

    # ----------------------------------------------------------------------------- symbolic (NMPC)
    def f_symbolic(self, x: Any, u: Any, d: Any, ops: Any) -> list:
        """Continuous dynamics in a symbolic namespace ``ops`` (casadi), for the NMPC reference.

        ``x, u, d`` are indexable symbols; return a list of ``nx`` expressions. Models that want the NMPC
        reference override this (and :meth:`constraints_symbolic` if they have path constraints).
        """
        raise ModelError(f"{type(self).__name__} has no f_symbolic(); the NMPC reference needs it")

    def step_symbolic(self, x: Any, u: Any, d: Any, ops: Any) -> list:
        """The discrete prediction step in a symbolic namespace ``ops`` (casadi): a list of ``nx`` expressions.

        Default: the explicit Euler step of :meth:`f_symbolic`, which is what :meth:`step` computes unless a
        model overrides it. A model with its own numeric :meth:`step` (e.g. RK4) must also override this
        (the same step, symbolically) for the NMPC reference and the compiled evaluation; otherwise both
        refuse it with a :class:`ModelError` (the LTV controller still works with ``evaluation="numpy"``).
        """
        if has_own_step(self):
            raise ModelError(f"{type(self).__name__} has its own step() but no step_symbolic(); the NMPC reference "
                             f"and the compiled evaluation need the same discrete step symbolically (override "
                             f"step_symbolic(x, u, d, ops)), or use LTVMPC(evaluation='numpy')")
        f = self.f_symbolic(x, u, d, ops)
        return [x[i] + self.ts * f[i] for i in range(self.nx)]

    def constraints_symbolic(self, x: Any, u: Any, d: Any, ops: Any) -> list:
        """Path rows ``g <= 0`` in a symbolic namespace (list of ``ng`` expressions); default none."""
        if self.ng:
            raise ModelError(f"{type(self).__name__} has path constraints but no constraints_symbolic()")
        return []

    # ----------------------------------------------------------------------------- outputs
    @property
    def ny(self) -> int:
        """Number of outputs ``y = h(x, u, d)`` (0: none)."""
        return len(self.output_names)

    def outputs(self, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Outputs ``y = h(x, u, d)`` (ny,), e.g. a tool-tip position: what an output cost tracks. Default
        :meth:`outputs_symbolic` evaluated with NumPy (empty when ``ny = 0``); override either."""
        if self.ny == 0:
            return np.zeros(0)
        return np.array(self.outputs_symbolic(x, u, d, np), dtype=float).reshape(self.ny)

    def outputs_symbolic(self, x: Any, u: Any, d: Any, ops: Any) -> list:
        """The outputs in a symbolic namespace ``ops`` (``numpy`` or ``casadi``): a list of ``ny`` expressions.
        Optional: with it the output cost's Jacobians are exact and the NMPC takes the cost (else finite
        differences of :meth:`outputs`)."""
        if self.ny:
            raise ModelError(f"{type(self).__name__} has ny = {self.ny} outputs but neither outputs() nor "
                             f"outputs_symbolic(); override one (outputs_symbolic also serves the NMPC)")
        return []

    def output_jacobians(self, x: np.ndarray, u: np.ndarray,
                         d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``y (ny,)``, ``dy/dx (ny, nx)`` and ``dy/du (ny, nu)`` at ``(x, u, d)``; default finite differences
        of :meth:`outputs` (as :meth:`constraint_jacobians`)."""
        x, u, d = (np.asarray(v, float) for v in (x, u, d))
        y = self._checked(self.outputs(x, u, d), (self.ny,), "outputs y")
        if self.ny == 0:
            return y, np.zeros((0, self.nx)), np.zeros((0, self.nu))
        jac = _central_jacobian(lambda zz: self.outputs(zz[:self.nx], zz[self.nx:], d), np.concatenate([x, u]),
                                self.ny)
        return y, jac[:, :self.nx], jac[:, self.nx:]

    # ----------------------------------------------------------------------------- helpers
    def _checked(self, arr: ArrayLike, shape: tuple[int, ...], what: str) -> np.ndarray:
        arr = np.asarray(arr, dtype=float)
        if arr.shape != tuple(shape):
            raise ModelError(f"{type(self).__name__} returned {what} of shape {arr.shape}, expected {tuple(shape)}")
        return arr

    def equilibrium_input(self, x: np.ndarray, d: np.ndarray, R: np.ndarray | None = None) -> np.ndarray:
        """Smallest-``R``-norm input that makes ``x`` a fixed point of the linearised step (nu,).

        Solves ``min u' R u  s.t.  B u = x - F(x, 0, d)`` restricted to the states the inputs act on.
        Used for steady-state targets; returns zeros when no input acts on the state.
        """
        x = np.asarray(x, float)
        d = np.asarray(d, float)
        u0 = np.zeros(self.nu)
        A, B, c = self.linearize(x, u0, d)
        r = x - self.step(x, u0, d)
        Rinv = np.linalg.inv(R) if R is not None else np.eye(self.nu)
        M = B @ Rinv @ B.T
        lam = np.linalg.lstsq(M, r, rcond=None)[0]
        return Rinv @ B.T @ lam
