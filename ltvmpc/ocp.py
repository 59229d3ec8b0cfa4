"""The optimal control problem's cost and softening rule, stated once for every formulation that evaluates
them on the nonlinear model: the NMPC's NLP (:mod:`ltvmpc.nmpc`, in CasADi) and the sequential QP's merit
function (:mod:`ltvmpc.sqp`, in NumPy). The horizon QP (:mod:`ltvmpc.problem`) takes its slack pattern from
the same rule.

The cost, with ``N`` stages, references ``x_ref (N+1, nx)``, ``u_ref (N, nu)`` and the input applied before
the step ``u_prev (nu,)``::

    sum_k (x_k - x_ref_k)' Q_k (x_k - x_ref_k) + (u_k - u_ref_k)' R_k (u_k - u_ref_k) + du_k' R_delta du_k
    + sigma (x_N - x_ref_N)' P (x_N - x_ref_N) + slack_weight * sum(s) + slack_quadratic * sum(s^2) / 2
    [+ sum_k (y_k - y_ref_k)' W_k (y_k - y_ref_k), the output cost, y_k = h(x_k, u_k, d_k)],

with ``Q_k``, ``R_k`` stage ``k``'s weights (``Q_stages[k]``, ``R_stages[k]``), ``du_k = u_k - u_{k-1}``,
``u_{-1} = u_prev`` (the rate term only where ``R_delta`` is given) and ``s``
the slacks: one per stage (:func:`path_row_slack`, :func:`state_bound_slack`) and one for the terminal
ellipse. The functions are generic over ``ops``: :data:`NUMPY` or the ``casadi`` module, whose ``bilin``,
``sum1`` and ``sumsqr`` they call, and take the stages as sequences of vectors (a NumPy row ``X[k]`` or a
CasADi column ``X[:, k]``), so the same lines build the NLP's expression and the merit's number.
"""

from __future__ import annotations

from typing import Any, Protocol, Sequence, Union

import numpy as np


class Weights(Protocol):
    """What the cost reads of a controller (its public attributes)."""

    Q_stages: Any  # (N, nx, nx): stage k's state weight Q_stages[k] (an array, or CasADi symbols per stage)
    R_stages: Any  # (N, nu, nu)
    R_delta: np.ndarray | None
    sigma: float
    P: np.ndarray
    slack_weight: float
    slack_quadratic: float


class _NumpyOps:
    """The three CasADi functions the cost calls, for NumPy arrays (floats out)."""

    @staticmethod
    def bilin(W: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
        return float(a @ W @ b)

    @staticmethod
    def sum1(a: np.ndarray) -> float:
        return float(np.sum(a))

    @staticmethod
    def sumsqr(a: np.ndarray) -> float:
        return float(np.dot(a, a))


#: ``ops`` for NumPy arguments (the ``casadi`` module is the other one)
NUMPY = _NumpyOps()

#: stages as a sequence of vectors: a NumPy array ``(K, n)`` (its rows) or a list of CasADi columns
Stages = Union[Sequence[Any], np.ndarray]


def path_row_slack(block: int, N: int) -> int:
    """The stage slack of the soft path rows of row block ``block`` (``0..N-1`` at the stages, ``N`` the
    terminal rows at ``x_N`` with ``u_{N-1}`` held): the stage's own, and the last stage's for the terminal
    rows."""
    return min(block, N - 1)


def state_bound_slack(stage: int) -> int:
    """The stage slack of a soft bound on ``x_stage`` (``stage`` = 1..N): that of the stage leading to it."""
    return stage - 1


def stage_cost(w: Weights, ops: Any, xs: Stages, us: Stages, x_ref: Stages, u_ref: Stages, u_prev: Any) -> Any:
    """The tracking and rate terms over the ``N = len(us)`` stages: ``xs`` the states ``x_0..x_{N-1}`` (or
    more, the extra ones unused), ``us`` the inputs, ``x_ref``/``u_ref`` their references, ``u_prev`` the
    input before the first stage."""
    cost: Any = 0.0
    for k, u in enumerate(us):
        ex, eu = xs[k] - x_ref[k], u - u_ref[k]
        cost = cost + ops.bilin(w.Q_stages[k], ex, ex) + ops.bilin(w.R_stages[k], eu, eu)
        if w.R_delta is not None:
            du = u - (u_prev if k == 0 else us[k - 1])
            cost = cost + ops.bilin(w.R_delta, du, du)
    return cost


def terminal_cost(w: Weights, ops: Any, x_N: Any, x_ref_N: Any) -> Any:
    """``sigma (x_N - x_ref_N)' P (x_N - x_ref_N)``."""
    e = x_N - x_ref_N
    return w.sigma * ops.bilin(w.P, e, e)


def slack_cost(w: Weights, ops: Any, s: Any) -> Any:
    """``slack_weight * sum(s) + slack_quadratic * sum(s^2) / 2`` of the slacks ``s`` (a vector, >= 0): an
    exact L1 penalty with a quadratic part whose slope at zero is zero."""
    return w.slack_weight * ops.sum1(s) + 0.5 * w.slack_quadratic * ops.sumsqr(s)


def output_cost(W_stages: Any, ops: Any, ys: Stages, y_ref: Stages) -> Any:
    """``sum_k (y_k - y_ref_k)' W_k (y_k - y_ref_k)`` over the stages ``k = 0..len(ys)-1``: ``ys`` the outputs
    ``h(x_k, u_k, d_k)``, ``y_ref`` their references, ``W_stages[k]`` stage ``k``'s weight (ny, ny)."""
    cost: Any = 0.0
    for k, y in enumerate(ys):
        e = y - y_ref[k]
        cost = cost + ops.bilin(W_stages[k], e, e)
    return cost


def objective(w: Weights, ops: Any, xs: Stages, us: Stages, x_ref: Stages, u_ref: Stages, u_prev: Any,
              s: Any, ys: Stages | None = None, y_ref: Stages | None = None) -> Any:
    """The whole cost (see the module docstring): ``xs`` the ``N + 1`` states, ``x_ref`` their ``N + 1``
    references, ``s`` all slacks (stage slacks, then the terminal one); with an output cost, ``ys`` the ``N``
    stage outputs and ``y_ref`` their references, weighted by ``w.W_stages`` (:func:`output_cost`)."""
    N = len(us)
    cost = (stage_cost(w, ops, xs, us, x_ref, u_ref, u_prev) + terminal_cost(w, ops, xs[N], x_ref[N])
            + slack_cost(w, ops, s))
    if ys is not None:
        assert y_ref is not None, "the output cost needs y_ref with ys"
        cost = cost + output_cost(w.W_stages, ops, ys, y_ref)  # type: ignore[attr-defined]
    return cost
