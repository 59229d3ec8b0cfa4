"""A cost on the model's outputs, ``sum_k (y_k - y_ref_k)' W_k (y_k - y_ref_k)`` (``k = 0..N-1``,
``y_k = h(x_k, u_k, d_k)``, :meth:`~ltvmpc.models.Model.outputs`), folded into the horizon QP by
Gauss-Newton.

Along the trajectory ``(Xbar, Ubar)`` the dynamics are linearised at, the outputs are linearised too:
``y_k ~ ybar_k + Cy_k (x_k - xbar_k) + Dy_k (u_k - ubar_k)``, so with ``J_k = [Cy_k Dy_k]`` (ny, nx + nu),
``z_k = [x_k; u_k]`` and ``e_k = ybar_k - J_k zbar_k - y_ref_k`` the term is the quadratic
``(J_k z_k + e_k)' W_k (J_k z_k + e_k)``: Hessian ``2 J_k' W_k J_k`` (state block ``Q_k``, cross block
``S_k = Cy' W Dy``, input block ``R_k``) and gradient ``2 J_k' W_k e_k``, added to stage ``k``'s blocks of the
QP's ``P`` and ``q``. At a converged iteration (``iterations > 1``) the plan is the nonlinear problem's (the
Gauss-Newton Hessian changes the steps, not the fixed point), which the NMPC takes exactly
(:func:`ltvmpc.ocp.output_cost`, the same statement).

The Jacobians come from one compiled CasADi function of :meth:`~ltvmpc.models.Model.outputs_symbolic` when the
model has it, else from finite differences (:meth:`~ltvmpc.models.Model.output_jacobians`). Each step's
Hessian is new: a backend that keeps a factorisation sets up again (riccati rewrites its stage Hessians in
place).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike

from .exceptions import ConfigurationError, ModelError
from .ocp import NUMPY, output_cost
from .stages import References
from .weights import stage_weights

if TYPE_CHECKING:
    from .models.base import Model
    from .problem import HorizonQP
    from .qp import ConicQP


def symbolic_outputs(model: Model) -> Any:
    """A CasADi function ``(x, u, d) -> (y, dy/dx, dy/du)`` of the model's ``outputs_symbolic``, or None when the
    model has no symbolic outputs (its Jacobians then come from finite differences)."""
    try:
        import casadi as ca
        x, u, d = ca.SX.sym("x", model.nx), ca.SX.sym("u", model.nu), ca.SX.sym("d", model.nd)
        y = ca.vertcat(*model.outputs_symbolic(x, u, d, ca))
    except (ModelError, NotImplementedError, TypeError, AttributeError, ImportError):
        return None
    if y.shape[0] != model.ny:
        raise ModelError(f"{type(model).__name__}.outputs_symbolic returned {y.shape[0]} outputs, expected ny = "
                         f"{model.ny}")
    return ca.Function("outputs", [x, u, d], [y, ca.jacobian(y, x), ca.jacobian(y, u)])


class OutputCost:
    """The output cost of one controller (see the module docstring).

    Parameters
    ----------
    model : Model
        With ``ny >= 1`` outputs.
    layout : HorizonQP
        The controller's horizon QP, built with ``cross_terms=True`` (its pattern holds each stage's
        ``x_k``-``u_k`` block; the condensed form takes :meth:`terms` in
        :meth:`~ltvmpc.condensed.Condensed.build`).
    W : array (ny,), (ny, ny) or (N, ny, ny)
        Output weight (symmetric positive semidefinite), held or per stage.
    """

    def __init__(self, model: Model, layout: HorizonQP, W: ArrayLike) -> None:
        if model.ny == 0:
            raise ConfigurationError(f"an output cost (W) needs a model with outputs (ny >= 1); {type(model).__name__} "
                                     f"has ny = 0 (give Model(..., ny=, output_names=) and outputs())")
        self.model, self.layout = model, layout
        self.N, self.ny = layout.N, model.ny
        #: output weights per stage ``(N, ny, ny)``
        self.W_stages = stage_weights(W, "W", self.N, self.ny, definite=False)
        #: this step's output reference ``(N, ny)`` (set by :meth:`set_step`; zero until then)
        self.y_ref = np.zeros((self.N, self.ny))
        self._fn = symbolic_outputs(model)
        self._mapped = None if self._fn is None else self._fn.map(self.N)
        #: ``(N, nx + nu)`` indices of each stage's ``[x_k; u_k]`` in the QP's ``z``
        self.stage_index = np.concatenate([layout.ix[:self.N], layout.iu], axis=1)
        nz = self.stage_index.shape[1]
        rows = np.repeat(self.stage_index, nz, axis=1).ravel()  # (a, b) of every stage block, row-major
        cols = np.tile(self.stage_index, (1, nz)).ravel()
        self._pos = layout.hessian_positions(rows, cols)

    def set_step(self, y_ref: ArrayLike | None = None, W: ArrayLike | None = None) -> None:
        """This step's reference ``y_ref`` ((ny,) held or (N, ny) per stage; None: zero) and, when given, new
        weights ``W`` (held from then on); both validated (ShapeError / NonFiniteError / ConfigurationError
        naming them) before either changes."""
        Y = References.stack(y_ref, "y_ref", self.N, self.model.ny)
        Ws = None if W is None else stage_weights(W, "W", self.N, self.ny, definite=False)
        self.y_ref = np.zeros((self.N, self.ny)) if Y is None else np.array(Y)
        if Ws is not None:
            self.W_stages = Ws

    def linearize(self, X: np.ndarray, U: np.ndarray, D: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``Y (N, ny)``, ``Cy (N, ny, nx)``, ``Dy (N, ny, nu)`` at the stages ``X[:N]``, ``U``, ``D``."""
        m, N = self.model, self.N
        if self._mapped is not None:
            y, cx, cu = (np.asarray(a, float) for a in self._mapped(X[:N].T, U.T, D.T))
            return (y.T, cx.reshape(self.ny, N, m.nx).transpose(1, 0, 2),
                    cu.reshape(self.ny, N, m.nu).transpose(1, 0, 2))
        out = [m.output_jacobians(X[k], U[k], D[k]) for k in range(N)]
        return (np.array([o[0] for o in out]).reshape(N, self.ny), np.array([o[1] for o in out]).reshape(N, self.ny, m.nx),
                np.array([o[2] for o in out]).reshape(N, self.ny, m.nu))

    def terms(self, X: np.ndarray, U: np.ndarray, D: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The cost's Gauss-Newton terms along ``X (N+1, nx)``, ``U (N, nu)``, ``D (N, nd)``: ``H (N, nz, nz)``,
        ``g (N, nz)`` with the stage cost ``1/2 z_k' H_k z_k + g_k' z_k`` (plus a constant), ``z_k = [x_k; u_k]``."""
        Y, Cy, Dy = self.linearize(X, U, D)
        J = np.concatenate([Cy, Dy], axis=2)  # (N, ny, nz)
        WJ = np.einsum("kab,kbi->kai", self.W_stages, J)
        Zbar = np.concatenate([X[:self.N], U], axis=1)
        e = Y - np.einsum("kai,ki->ka", J, Zbar) - self.y_ref
        #: the last terms (for :meth:`quadratic_value`)
        self.last_terms = (2.0 * np.einsum("kai,kaj->kij", J, WJ), 2.0 * np.einsum("kai,ka->ki", WJ, e))
        return self.last_terms

    def quadratic_value(self, z: np.ndarray) -> float:
        """``sum_k 1/2 z_k' H_k z_k + g_k' z_k`` of the last :meth:`terms` at the sparse QP's ``z (n,)``: what
        they add to the QP's objective (so a condensed solve reports the objective a sparse one does)."""
        H, g = self.last_terms
        Z = z[self.stage_index]
        return float(0.5 * np.einsum("ki,kij,kj->", Z, H, Z) + np.einsum("ki,ki->", g, Z))

    def fold(self, qp: ConicQP, X: np.ndarray, U: np.ndarray, D: np.ndarray) -> ConicQP:
        """Add :meth:`terms` to ``qp`` (the layout's sparse QP of this iteration): a new ``P`` of the same
        pattern, ``q`` updated in place."""
        H, g = self.terms(X, U, D)
        P = self.layout.P
        data = P.data.copy()
        data[self._pos] += H.reshape(-1)
        qp.P = sp.csc_matrix((data, P.indices, P.indptr), shape=P.shape)
        qp.q[self.stage_index] += g
        return qp

    def outputs(self, X: np.ndarray, U: np.ndarray, D: np.ndarray) -> np.ndarray:
        """The outputs ``(N, ny)`` at the stages of a plan."""
        if self._mapped is not None:
            return np.asarray(self._mapped(X[:self.N].T, U.T, D.T)[0], float).T
        return np.array([self.model.outputs(X[k], U[k], D[k]) for k in range(self.N)]).reshape(self.N, self.ny)

    def value(self, X: np.ndarray, U: np.ndarray, D: np.ndarray) -> float:
        """The cost itself (not linearised) at a plan, for the sequential QP's merit function."""
        return float(output_cost(self.W_stages, NUMPY, self.outputs(X, U, D), self.y_ref))
