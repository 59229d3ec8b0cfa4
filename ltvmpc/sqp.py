"""The sequential QP of ``LTVMPC(iterations > 1)``: the optimal control problem's exact-penalty merit
function on the nonlinear model (:func:`merit_of`) and the backtracking line search along a QP's input step
(:func:`backtrack`), which keeps the iterates dynamically feasible (the model simulated along the inputs)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .ocp import NUMPY, objective, path_row_slack, state_bound_slack

if TYPE_CHECKING:
    from .controller import LTVMPC
    from .stages import References

#: smallest line-search step of the sequential QP (iterations > 1)
MIN_STEP = 1.0 / 64


def merit_of(ctrl: LTVMPC, X: np.ndarray, U: np.ndarray, D: np.ndarray, refs: References) -> tuple[float, float]:
    """``(merit, violation)`` of a trajectory ``X (N+1, nx)``, ``U (N, nu)`` on the nonlinear model (see
    :func:`numpy_merit`): by the controller's compiled merit (:mod:`ltvmpc.sqp_compiled`) when it has one,
    else in NumPy."""
    cm = ctrl.compiled_merit
    if cm is not None:
        return cm.merit(X, U, D, refs)
    return numpy_merit(ctrl, X, U, D, refs)


def rollout_merit(ctrl: LTVMPC, x: np.ndarray, U: np.ndarray, D: np.ndarray,
                  refs: References) -> tuple[np.ndarray, float]:
    """``(X (N+1, nx), merit)``: the model simulated from ``x`` along ``U (N, nu)`` and its merit, compiled
    when the controller has a compiled merit, else :meth:`~ltvmpc.LTVMPC.rollout` and :func:`numpy_merit`."""
    cm = ctrl.compiled_merit
    if cm is not None:
        return cm.rollout_merit(x, U, D, refs)
    X = ctrl.rollout(x, U, D)
    return X, numpy_merit(ctrl, X, U, D, refs)[0]


def numpy_merit(ctrl: LTVMPC, X: np.ndarray, U: np.ndarray, D: np.ndarray,
                refs: References) -> tuple[float, float]:
    """``(merit, violation)`` of a trajectory ``X (N+1, nx)``, ``U (N, nu)`` on the nonlinear model, in NumPy
    (the reference the compiled merit is tested against).

    ``merit`` is the exact-penalty function of the optimal control problem: its objective
    (:func:`ltvmpc.ocp.objective`, the NMPC's, with each stage's optimal slack by the rule of
    :func:`~ltvmpc.ocp.path_row_slack` / :func:`~ltvmpc.ocp.state_bound_slack`, and the terminal ellipse's),
    and ``slack_weight`` times the L1 norm of the dynamics
    defect and of the hard rows' and hard bounds' violations. ``violation`` is the largest of those
    defects and violations (their own units)."""
    m, N, L = ctrl.model, ctrl.N, ctrl.qp
    eN = X[N] - refs.x[N]
    soft = np.asarray(m.soft_constraints, bool)
    stage_s = np.zeros(N)
    hard_v: list[np.ndarray] = []
    defect = 0.0
    worst = 0.0
    for j in range(N):
        dyn = np.abs(X[j + 1] - m.step(X[j], U[j], D[j]))
        defect += float(dyn.sum())
        worst = max(worst, float(dyn.max(initial=0.0)))
        if m.ng:
            g = np.asarray(m.constraints(X[j], U[j], D[j]), float)
            k = path_row_slack(j, N)
            stage_s[k] = max(stage_s[k], float(g[soft].max(initial=0.0)))
            hard_v.append(np.maximum(g[~soft], 0.0))
    if L.terminal_rows:
        g = np.asarray(m.constraints(X[N], U[N - 1], D[N - 1]), float)
        k = path_row_slack(N, N)
        stage_s[k] = max(stage_s[k], float(g[soft].max(initial=0.0)))
        hard_v.append(np.maximum(g[~soft], 0.0))
    for jj, i, sign, bound, is_soft in L.state_rows:
        v = max(0.0, sign * X[jj, i] - bound)
        if is_soft:
            k = state_bound_slack(jj)
            stage_s[k] = max(stage_s[k], v)
        else:
            hard_v.append(np.array([v]))
    slacks: list[float] = stage_s.tolist() if L.i_sstage.size else []
    if ctrl.beta is not None:
        # (in sqrt(P) units, as the QP's unpack: ||L' e|| = ell ||L_terminal_t e||)
        slacks.append(max(0.0, L.terminal_norm * float(np.linalg.norm(L.L_terminal_t @ eN))
                          - float(np.sqrt(ctrl.beta))))
    s = np.asarray(slacks, float)
    hv = np.concatenate(hard_v) if hard_v else np.zeros(0)
    worst = max(worst, float(hv.max(initial=0.0)))
    cost = objective(ctrl, NUMPY, X, U, refs.x, refs.u, refs.u_prev, s)  # (the NMPC's objective, ltvmpc.ocp)
    if ctrl.output_cost is not None:  # (ltvmpc.ocp.output_cost, on the nonlinear outputs)
        cost += ctrl.output_cost.value(X, U, D)
    merit = cost + ctrl.slack_weight * (defect + float(hv.sum()))
    return merit, worst


def backtrack(ctrl: LTVMPC, x: np.ndarray, D: np.ndarray, refs: References, Ubar: np.ndarray, U: np.ndarray,
              merit: float) -> tuple[np.ndarray, np.ndarray, float] | None:
    """``(X, U, merit)`` of the first step ``alpha = 1, 1/2, ..., MIN_STEP`` along the input step ``U - Ubar``
    (``(N, nu)``) from the current iterate whose merit does not exceed ``merit``, with ``X (N+1, nx)`` the model
    simulated from ``x``; None when no such step decreases the merit."""
    alpha = 1.0
    while alpha >= MIN_STEP:
        Ua = Ubar + alpha * (U - Ubar)
        Xa, trial = rollout_merit(ctrl, x, Ua, D, refs)
        if trial <= merit:
            return Xa, Ua, trial
        alpha *= 0.5
    return None
