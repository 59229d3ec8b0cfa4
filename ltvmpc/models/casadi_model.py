"""Models given as CasADi functions, as acados and do-mpc users hold them (:func:`from_casadi`,
``Model.from_casadi``).

``f``, ``g`` and ``h`` are ``casadi.Function`` objects of ``(x, u)`` (a model without disturbances) or
``(x, u, d)``, with ``x (nx,)``, ``u (nu,)``, ``d (nd,)`` column vectors, and one output each:

* ``f``: the continuous dynamics ``dx/dt (nx,)`` (the prediction step is then the explicit Euler step
  ``x + ts f``, as for any :class:`~ltvmpc.models.Model` with ``f``, and a :class:`~ltvmpc.Plant`
  integrates ``f`` by RK4), or with ``discrete=True`` the discrete step ``x+ (nx,)`` itself (e.g. a
  CasADi RK4 or collocation integrator you built);
* ``g`` (optional): the path rows ``g(x, u, d) <= 0`` (``ng,``), named by ``constraint_names`` and soft
  or hard by ``soft_constraints`` as for any model;
* ``h`` (optional): outputs ``y (ny,)``, kept on the model (:meth:`CasadiModel.outputs`,
  :meth:`CasadiModel.outputs_symbolic`, ``output_names``) for logging and later output costs; the
  controllers do not use them yet.

The symbolic path uses the functions directly: the compiled and jit evaluation of
:class:`~ltvmpc.LTVMPC` and the :class:`~ltvmpc.NMPC` reference call them on their symbols, and the
NumPy path evaluates them and their exact Jacobians (CasADi's algorithmic differentiation), built once.
A function that cannot be called on ``casadi.SX`` symbols (one containing an ``integrator``) still works
with ``evaluation="numpy"``, through ``MX``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ..exceptions import ConfigurationError, ModelError
from .base import Model


def _check_function(ca: Any, fun: Any, name: str, nx: int, nu: int, nd: int, n_out: int | None) -> int:
    """Validate ``fun``'s inputs ``(x, u[, d])`` and its first output; returns the output's size."""
    if not isinstance(fun, ca.Function):
        raise ConfigurationError(f"{name} must be a casadi.Function, got {type(fun).__name__}")
    n_in = fun.n_in()
    if n_in not in (2, 3) or (nd and n_in != 3):
        want = "(x, u, d)" if nd else "(x, u) or (x, u, d)"
        raise ConfigurationError(f"{name} must take the inputs {want}, got a function of {n_in} inputs "
                                 f"({fun.name_in()})")
    for i, (what, n) in enumerate((("x", nx), ("u", nu), ("d", nd))[:n_in]):
        if fun.numel_in(i) != n or (n and fun.size2_in(i) != 1):
            raise ConfigurationError(f"{name}'s input {i} ({what}) must be a column of {n} entries, got shape "
                                     f"{fun.size_in(i)}")
    if fun.n_out() < 1:
        raise ConfigurationError(f"{name} has no output")
    size = int(fun.numel_out(0))
    if n_out is not None and size != n_out:
        raise ConfigurationError(f"{name}'s output must have {n_out} entries, got shape {fun.size_out(0)}")
    if size and fun.size2_out(0) != 1:
        raise ConfigurationError(f"{name}'s output must be a column, got shape {fun.size_out(0)}")
    return size


class CasadiModel(Model):
    """A :class:`~ltvmpc.models.Model` whose dynamics, path rows and outputs are CasADi functions (see the
    module docstring; made by :func:`from_casadi`).

    Attributes: ``dynamics`` (``f``), ``rows`` (``g`` or None), ``output_function`` (``h`` or None),
    ``output_names``, ``discrete``.
    """

    discrete: bool = False

    def __init__(self, f: Any, g: Any, h: Any, nx: int, nu: int, nd: int, ts: float,
                 output_names: list[str] | None, **kwargs: Any) -> None:
        import casadi as ca
        self._ca = ca
        nx, nu, nd = int(nx), int(nu), int(nd)
        if min(nx, nu) < 1 or nd < 0:
            raise ConfigurationError(f"from_casadi needs nx >= 1, nu >= 1 and nd >= 0, got nx={nx}, nu={nu}, nd={nd}")
        _check_function(ca, f, "f", nx, nu, nd, nx)
        ng = 0 if g is None else _check_function(ca, g, "g", nx, nu, nd, None)
        ny = 0 if h is None else _check_function(ca, h, "h", nx, nu, nd, None)
        names = kwargs.pop("constraint_names", None)
        if g is None and names:
            raise ConfigurationError("constraint_names given without g (the path rows)")
        names = list(names) if names else [f"g{i}" for i in range(ng)]
        if len(names) != ng:
            raise ConfigurationError(f"constraint_names must have {ng} entries (g has {ng} rows), got {len(names)}")
        self.dynamics, self.rows, self.output_function = f, g, h
        if output_names is not None and len(list(output_names)) != ny:
            raise ConfigurationError(f"output_names must have {ny} entries (h has {ny} outputs), got "
                                     f"{len(list(output_names))}")
        #: names of the outputs of ``h`` (``y0, y1, ...`` by default)
        self.output_names = list(output_names) if output_names is not None else [f"y{i}" for i in range(ny)]
        super().__init__(nx=nx, nu=nu, nd=nd, ts=ts, constraint_names=names, **kwargs)
        self._build_numeric()

    # ------------------------------------------------------------------ CasADi calls
    def _call(self, fun: Any, x: Any, u: Any, d: Any) -> Any:
        """``fun(x, u[, d])``; a model without disturbances passes an empty ``d`` to a 3-input function."""
        if fun.n_in() == 2:
            return fun(x, u)
        return fun(x, u, d if self.nd else self._ca.DM(0, 1))

    def _step_expr(self, x: Any, u: Any, d: Any) -> Any:
        F = self._call(self.dynamics, x, u, d)
        return F if self.discrete else x + self.ts * F

    def _build_numeric(self) -> None:
        """The step, the rows and their Jacobians as CasADi functions, evaluated by the NumPy path (SX when
        the user's functions allow it, else MX)."""
        ca = self._ca
        for sym in (ca.SX, ca.MX):
            try:
                x, u, d = sym.sym("x", self.nx), sym.sym("u", self.nu), sym.sym("d", self.nd)
                F = self._step_expr(x, u, d)
                g = self._call(self.rows, x, u, d) if self.rows is not None else sym(0, 1)
                lin = ca.Function("lin", [x, u, d], [F, ca.jacobian(F, x), ca.jacobian(F, u)])
                rows = ca.Function("rows", [x, u, d], [g, ca.jacobian(g, x), ca.jacobian(g, u)])
            except RuntimeError:
                if sym is ca.MX:
                    raise
                continue
            break
        self._lin, self._rows_fn = lin, rows
        self._maps: dict[int, tuple[Any, Any]] = {}

    def _args(self, x: ArrayLike, u: ArrayLike, d: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return (np.asarray(x, float).reshape(self.nx), np.asarray(u, float).reshape(self.nu),
                np.asarray(d, float).reshape(self.nd))

    # ------------------------------------------------------------------ numeric
    def step(self, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        """The discrete step ``x+ (nx,)``: ``f`` itself (``discrete=True``) or its Euler step."""
        return np.asarray(self._lin(*self._args(x, u, d))[0], float).reshape(self.nx)

    def linearize(self, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact ``A, B, c`` of the step at ``(x, u, d)`` (CasADi's derivatives)."""
        x, u, d = self._args(x, u, d)
        F, A, B = (np.asarray(v, float) for v in self._lin(x, u, d))
        A, B = A.reshape(self.nx, self.nx), B.reshape(self.nx, self.nu)
        return A, B, F.reshape(self.nx) - A @ x - B @ u

    def _mapped(self, n: int) -> tuple[Any, Any]:
        if n not in self._maps:
            self._maps[n] = (self._lin.map(n), self._rows_fn.map(n))
        return self._maps[n]

    def linearize_batch(self, X: np.ndarray, U: np.ndarray, D: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Stacked :meth:`linearize` in one mapped CasADi call."""
        n, nx, nu = X.shape[0], self.nx, self.nu
        X, U = np.asarray(X, float), np.asarray(U, float)
        F, A, B = (np.asarray(v, float) for v in self._mapped(n)[0](X.T, U.T, np.asarray(D, float).reshape(n, -1).T))
        # a mapped (r, c) output is (r, c n), stage j in columns j c .. (j + 1) c
        A = A.reshape(nx, n, nx).transpose(1, 0, 2)
        B = B.reshape(nx, n, nu).transpose(1, 0, 2)
        c = F.T - np.einsum("kij,kj->ki", A, X) - np.einsum("kij,kj->ki", B, U)
        return A, B, c

    def constraints(self, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        if self.rows is None:
            return np.zeros(0)
        return np.asarray(self._rows_fn(*self._args(x, u, d))[0], float).reshape(self.ng)

    def constraint_jacobians(self, x: np.ndarray, u: np.ndarray,
                             d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact ``g``, ``dg/dx``, ``dg/du`` (CasADi's derivatives)."""
        ng = self.ng
        g, Gx, Gu = (np.asarray(v, float) for v in self._rows_fn(*self._args(x, u, d)))
        return g.reshape(ng), Gx.reshape(ng, self.nx), Gu.reshape(ng, self.nu)

    def constraint_jacobians_batch(self, X: np.ndarray, U: np.ndarray,
                                   D: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n, ng, nx, nu = X.shape[0], self.ng, self.nx, self.nu
        if ng == 0:
            return np.zeros((n, 0)), np.zeros((n, 0, nx)), np.zeros((n, 0, nu))
        g, Gx, Gu = (np.asarray(v, float) for v in self._mapped(n)[1](np.asarray(X, float).T, np.asarray(U, float).T,
                                                                      np.asarray(D, float).reshape(n, -1).T))
        return g.T, Gx.reshape(ng, n, nx).transpose(1, 0, 2), Gu.reshape(ng, n, nu).transpose(1, 0, 2)

    @property
    def ny(self) -> int:
        """Number of outputs of ``h`` (0 without it)."""
        return len(self.output_names)

    def outputs(self, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        """The outputs ``h(x, u, d) (ny,)``; empty without ``h``."""
        if self.output_function is None:
            return np.zeros(0)
        return np.asarray(self._call(self.output_function, *self._args(x, u, d)), float).reshape(self.ny)

    # ------------------------------------------------------------------ symbolic
    def _symbolic(self, fun: Any, x: Any, u: Any, d: Any, what: str) -> list:
        try:
            out = self._call(fun, x, u, d)
        except RuntimeError as exc:
            raise ModelError(f"the CasADi function {what} cannot be called on these symbols ({exc}); it may contain "
                             f"a node without SX evaluation (an integrator): use LTVMPC(evaluation='numpy')") from exc
        return [out[i] for i in range(out.shape[0])]

    def step_symbolic(self, x: Any, u: Any, d: Any, ops: Any) -> list:
        if self.discrete:
            return self._symbolic(self.dynamics, x, u, d, "f (the discrete step)")
        f = self._symbolic(self.dynamics, x, u, d, "f")
        return [x[i] + self.ts * f[i] for i in range(self.nx)]

    def constraints_symbolic(self, x: Any, u: Any, d: Any, ops: Any) -> list:
        return [] if self.rows is None else self._symbolic(self.rows, x, u, d, "g")

    def outputs_symbolic(self, x: Any, u: Any, d: Any, ops: Any) -> list:
        """The outputs ``h`` on symbols: a list of ``ny`` expressions (empty without ``h``)."""
        return [] if self.output_function is None else self._symbolic(self.output_function, x, u, d, "h")


class ContinuousCasadiModel(CasadiModel):
    """:class:`CasadiModel` whose ``f`` is ``dx/dt`` (the Euler step predicts; a Plant integrates ``f``)."""

    def f(self, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        return np.asarray(self._call(self.dynamics, *self._args(x, u, d)), float).reshape(self.nx)

    def f_symbolic(self, x: Any, u: Any, d: Any, ops: Any) -> list:
        return self._symbolic(self.dynamics, x, u, d, "f")


class DiscreteCasadiModel(CasadiModel):
    """:class:`CasadiModel` whose ``f`` is the discrete step ``x+`` (``discrete=True``)."""

    discrete = True


def from_casadi(f: Any, *, nx: int, nu: int, nd: int = 0, ts: float, u_lb: ArrayLike, u_ub: ArrayLike,
                g: Any = None, h: Any = None, discrete: bool = False, output_names: list[str] | None = None,
                **kwargs: Any) -> CasadiModel:
    """A :class:`CasadiModel` from ``casadi.Function`` objects (see the module docstring).

    Parameters
    ----------
    f : casadi.Function
        ``(x, u[, d]) -> dx/dt (nx,)``, or with ``discrete=True`` ``-> x+ (nx,)``.
    nx, nu, nd : int
        Numbers of states, inputs and disturbances (checked against the functions' inputs); with
        ``nd > 0`` the functions take ``d``.
    ts : float
        Sample time (s).
    u_lb, u_ub : array (nu,)
        Input bounds.
    g : casadi.Function, optional
        Path rows ``(x, u[, d]) -> (ng,)``, feasible where ``<= 0``.
    h : casadi.Function, optional
        Outputs ``(x, u[, d]) -> (ny,)``, named by ``output_names``.
    discrete : bool
        Whether ``f`` is the discrete step rather than the continuous dynamics.
    **kwargs
        As for :class:`~ltvmpc.models.Model`: ``x_lb``, ``x_ub``, ``state_names``, ``input_names``,
        ``constraint_names`` (one per row of ``g``; default ``g0, g1, ...``), ``soft_constraints``,
        ``soft_state_bounds``, ``operating_point``.

    Raises :class:`~ltvmpc.exceptions.ConfigurationError` for a function whose inputs or output do not have
    the declared sizes.
    """
    cls = DiscreteCasadiModel if discrete else ContinuousCasadiModel
    return cls(f, g, h, nx, nu, nd, ts, output_names, u_lb=u_lb, u_ub=u_ub, **kwargs)
