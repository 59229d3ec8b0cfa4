"""Diagnostics by name: what a plan's constraints did (:meth:`Plan.report <ltvmpc.Plan.report>`) and what a
controller's set-up may go wrong on before a loop starts (:meth:`ControllerBase.check
<ltvmpc.controller_base.ControllerBase.check>`, as MATLAB's ``review()`` does).

A plan's report costs nothing in the step: every controller builds one :class:`PlanContext` (names, bounds,
soft flags, terminal set) at construction, and each plan holds a reference to it (the one native call's plans
through its template of attributes). :func:`plan_report` works from that context and the plan's own ``X``
and ``U`` when it is asked for: a state bound's slack is the bound's violation on the plan (the QP's slack of
that stage is the largest of them), a path row's value is the model's nonlinear row on the plan.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from .exceptions import ConfigurationError, ShapeError
from .safety import safe_input
from .solvers.base import ACCEPT_TOL
from .validation import as_vector

if TYPE_CHECKING:
    from .controller_base import ControllerBase
    from .models.base import Model
    from .plan import Plan

#: A row within ``ACTIVE_TOL * (1 + |bound|)`` of its bound is active; beyond it on the wrong side, violated
#: (the controller's acceptance tolerance of hard rows, :data:`~ltvmpc.solvers.base.ACCEPT_TOL`).
ACTIVE_TOL = ACCEPT_TOL
#: Spread (largest over smallest) of the row norms, the column norms or the variables' sizes above which
#: :func:`check` says to rescale the model: beyond it solvers' absolute tolerances mean very different things
#: for different variables (on a reactor in physical units, 1e-1..1e3, OSQP fell back on every step).
SCALING_LIMIT = 1e3
#: Smallest singular value of ``[A - lambda I, B]`` (relative to ``max(1, ||[A, B]||)``) below which the mode
#: ``lambda`` counts as unreachable by the inputs (the PBH test).
PBH_TOL = 1e-8


#: Entries of the scaling check's matrix below this fraction of its largest count as zero: finite-difference
#: Jacobians put about 1e-11 (relative) where a derivative is zero.
NOISE = 1e-8


def _frozen(a: ArrayLike, dtype: type = float) -> np.ndarray:
    out: np.ndarray = np.array(a, dtype=dtype)
    out.flags.writeable = False
    return out


def _context_key(c: PlanContext) -> tuple:
    """What makes two contexts equal: the model's type and every size, name and bound (array bytes)."""
    arrays = (c.x_lb, c.x_ub, c.u_lb, c.u_ub, c.soft_state, c.soft_rows, np.zeros(0) if c.P is None else c.P)
    return (type(c.model), c.horizon, c.state_names, c.input_names, c.constraint_names, c.terminal_rows, c.beta,
            tuple(a.tobytes() for a in arrays))


@dataclass(frozen=True, eq=False)
class PlanContext:
    """What a plan's report needs of its controller, built once per controller (read-only arrays).

    Attributes: ``model``; ``horizon`` N; ``state_names``, ``input_names``, ``constraint_names``; ``x_lb``,
    ``x_ub`` (nx,), ``u_lb``, ``u_ub`` (nu,); ``soft_state`` (nx,) and ``soft_rows`` (ng,) bool;
    ``terminal_rows`` (the path rows also at ``x_N``); ``beta`` and ``P`` (nx, nx) of the terminal ellipse
    ``(x_N - x_ref_N)' P (x_N - x_ref_N) <= beta`` (None without one). Two contexts are equal when their
    models are of one class and all the rest is equal (the same set-up: two controllers' plans then compare
    equal on every attribute but their numbers).
    """

    model: Model
    horizon: int
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    constraint_names: tuple[str, ...]
    x_lb: np.ndarray
    x_ub: np.ndarray
    u_lb: np.ndarray
    u_ub: np.ndarray
    soft_state: np.ndarray
    soft_rows: np.ndarray
    terminal_rows: bool
    beta: float | None
    P: np.ndarray | None

    @classmethod
    def of(cls, ctrl: ControllerBase) -> PlanContext:
        """The context of controller ``ctrl`` (its model, horizon, soft flags and terminal set)."""
        m = ctrl.model
        beta = None if ctrl.beta is None else float(ctrl.beta)
        return cls(m, int(ctrl.N), tuple(m.state_names), tuple(m.input_names), tuple(m.constraint_names),
                   _frozen(m.x_lb), _frozen(m.x_ub), _frozen(m.u_lb), _frozen(m.u_ub),
                   _frozen(ctrl.soft_state_bounds, bool), _frozen(m.soft_constraints, bool),
                   bool(ctrl.terminal_constraints) and m.ng > 0, beta, None if beta is None else _frozen(ctrl.P))

    def __eq__(self, other: object) -> bool:
        return type(other) is PlanContext and _context_key(self) == _context_key(other)

    __hash__ = None  # type: ignore[assignment]  # (equal by value, mutable model: not a dict key)


@dataclass(frozen=True)
class ReportRow:
    """One active or violated constraint of a plan.

    Attributes
    ----------
    kind : str
        ``"input bound"``, ``"state bound"``, ``"path row"`` or ``"terminal set"``.
    name : str
        The input's, state's or row's name (``model.input_names``, ``state_names``, ``constraint_names``);
        ``"ellipse"`` for the terminal set.
    stage : int
        Stage ``k`` of the horizon: ``u_k`` for inputs, ``x_k`` (1..N) for states, ``(x_k, u_k)`` for path
        rows (``N``: the terminal rows, with ``u_{N-1}``), N for the terminal set.
    side : str
        ``"lower"`` or ``"upper"`` for bounds, ``""`` for path rows (``g <= 0``) and the terminal set.
    soft : bool
        Whether the row is relaxed by a slack in the QP (hard rows never are).
    value : float
        The variable's value (bounds), ``g`` (path rows, the model's row on the plan) or
        ``sqrt((x_N - x_ref_N)' P (x_N - x_ref_N))`` (terminal set, the QP's form of it), in the row's units.
    bound : float
        The bound it is held to (0 for path rows, ``sqrt(beta)`` for the terminal set).
    slack : float
        How far the row is beyond its bound (>= 0, row units): for a soft row the slack it takes (the QP's
        slack of that stage is the largest of its rows'); for a hard row, which the QP never relaxes, a
        violation (only in a fallback plan, or within the solver's tolerance).
    status : str
        ``"active"`` (within :data:`ACTIVE_TOL` of the bound) or ``"violated"``.
    """

    kind: str
    name: str
    stage: int
    side: str
    soft: bool
    value: float
    bound: float
    slack: float
    status: str


@dataclass(frozen=True)
class PlanReport:
    """What the constraints of one :class:`~ltvmpc.Plan` did; ``str(report)`` is a table.

    Attributes: ``rows`` (tuple of :class:`ReportRow`, by stage), ``status`` and ``fallback`` (the plan's),
    ``reason`` (for a fallback, why in words; ``""`` when the QP solution was applied), ``notes`` (what could
    not be evaluated, e.g. the model's rows raising)."""

    rows: tuple[ReportRow, ...]
    status: str
    fallback: str
    reason: str
    notes: tuple[str, ...] = ()

    @property
    def ok(self) -> bool:
        """True when the plan's input is the QP solution (no fallback)."""
        return not self.fallback

    @property
    def violated(self) -> tuple[ReportRow, ...]:
        """The rows beyond their bounds (soft rows taking a slack; hard ones only in a fallback)."""
        return tuple(r for r in self.rows if r.status == "violated")

    @property
    def active(self) -> tuple[ReportRow, ...]:
        """The rows at their bounds."""
        return tuple(r for r in self.rows if r.status == "active")

    def find(self, name: str) -> tuple[ReportRow, ...]:
        """The rows of the constraint named ``name`` (a state, input or path row), by stage."""
        return tuple(r for r in self.rows if r.name == name)

    def __str__(self) -> str:
        head = ("plan: QP solution applied (status " + repr(self.status) + ")" if self.ok else
                "plan: FALLBACK -- " + self.reason)
        lines = [head]
        if not self.rows:
            lines.append("no active or violated constraints")
        else:
            cols = ("stage", "constraint", "kind", "side", "soft", "value", "bound", "slack", "status")
            table = [cols] + [(str(r.stage), r.name, r.kind, r.side or "-", "soft" if r.soft else "hard",
                               f"{r.value:.6g}", f"{r.bound:.6g}", f"{r.slack:.3g}" if r.slack else "0", r.status)
                              for r in self.rows]
            widths = [max(len(row[i]) for row in table) for i in range(len(cols))]
            for row in table:
                lines.append("  ".join(c.rjust(w) if i in (0, 5, 6, 7) else c.ljust(w)
                                       for i, (c, w) in enumerate(zip(row, widths))).rstrip())
        lines += [f"note: {n}" for n in self.notes]
        return "\n".join(lines)


def _row(kind: str, name: str, stage: int, side: str, soft: bool, value: float, bound: float) -> ReportRow | None:
    """The report row of ``value <= bound`` (upper side or row) or ``value >= bound`` (lower), None when it is
    neither active nor violated."""
    excess = (bound - value) if side == "lower" else (value - bound)
    tol = ACTIVE_TOL * (1.0 + abs(bound))
    if excess < -tol:
        return None
    status = "violated" if excess > tol else "active"
    return ReportRow(kind, name, stage, side, soft, float(value), float(bound), max(float(excess), 0.0)
                     if status == "violated" else 0.0, status)


def _stack(value: ArrayLike | None, name: str, rows: int, size: int) -> np.ndarray:
    """``value`` as ``(rows, size)``: None zeros, ``(size,)`` held, ``(rows, size)``; finite."""
    if value is None:
        return np.zeros((rows, size))
    a = np.asarray(value, float)
    if a.shape == (size,) or (size == 1 and a.ndim == 0):
        a = np.tile(a.reshape(1, size), (rows, 1))
    if a.shape != (rows, size):
        raise ShapeError(f"{name} must have shape ({size},) or ({rows}, {size}), got {a.shape}")
    return as_vector(a.ravel(), name, rows * size).reshape(rows, size)


def plan_report(plan: Plan, d: ArrayLike | None = None, x_ref: ArrayLike | None = None) -> PlanReport:
    """The :class:`PlanReport` of ``plan`` (see :meth:`ltvmpc.Plan.report`): its active and violated input
    bounds, state bounds, path rows and terminal set by name and stage, from the plan's ``X``, ``U`` and
    its controller's :class:`PlanContext`. ``d`` ``(nd,)`` or ``(N, nd)`` is the disturbance forecast the
    step was given (default zero, as for the step), for the path rows; ``x_ref`` ``(nx,)`` or ``(N+1, nx)``
    the state reference, for the terminal set (default zero)."""
    ctx = plan.context
    if ctx is None:
        raise ConfigurationError("this Plan carries no controller context (it was not made by a controller's "
                                 "step), so it has no names or bounds to report against")
    m, N = ctx.model, ctx.horizon
    X, U = np.asarray(plan.X, float), np.asarray(plan.U, float)
    D = _stack(d, "disturbance d", N, m.nd)
    Xr = _stack(x_ref, "x_ref", N + 1, m.nx)
    rows: list[ReportRow | None] = []
    notes: list[str] = []
    g_of: dict[int, np.ndarray] = {}  # stage -> the model's rows on the plan
    if m.ng:
        try:
            blocks = [(k, X[k], U[k], D[k]) for k in range(N)]
            if ctx.terminal_rows:
                blocks.append((N, X[N], U[N - 1], D[N - 1]))
            g_of = {k: np.asarray(m.constraints(x, u, dk), float).reshape(m.ng) for k, x, u, dk in blocks}
        except Exception as exc:  # (a fallback plan may come from a model that raises: report the rest)
            notes.append(f"path rows not evaluated: the model raised {type(exc).__name__}: {exc}")
    for k in range(N + 1):
        if k < N:
            for i, name in enumerate(ctx.input_names):
                for side, b in (("lower", ctx.u_lb[i]), ("upper", ctx.u_ub[i])):
                    if np.isfinite(b):
                        rows.append(_row("input bound", name, k, side, False, U[k, i], b))
        if k >= 1:
            for i, name in enumerate(ctx.state_names):
                for side, b in (("lower", ctx.x_lb[i]), ("upper", ctx.x_ub[i])):
                    if np.isfinite(b):
                        rows.append(_row("state bound", name, k, side, bool(ctx.soft_state[i]), X[k, i], b))
        g = g_of.get(k)
        if g is not None:
            rows.extend(_row("path row", name, k, "", bool(ctx.soft_rows[r]), g[r], 0.0)
                        for r, name in enumerate(ctx.constraint_names))
    if ctx.beta is not None and ctx.P is not None:  # (the QP's form: ||x_N - x_ref_N||_P <= sqrt(beta) + s)
        e = X[N] - Xr[N]
        rows.append(_row("terminal set", "ellipse", N, "", True, float(np.sqrt(max(e @ ctx.P @ e, 0.0))),
                         float(np.sqrt(ctx.beta))))
    kept = tuple(r for r in rows if r is not None)
    return PlanReport(kept, plan.status, plan.fallback, fallback_reason(plan.status, plan.fallback), tuple(notes))


def _status_in_words(status: str) -> str:
    s = status.lower()
    if s.startswith("time_limit"):
        return f"the solve took longer than the controller's time_limit ({status})"
    if s.startswith("exception in the step"):
        raised = status[len("exception in the step"):].strip(" ()")
        return f"the model (or other code inside the step) raised an exception: {raised}"
    if s in ("optimal", "optimal_inaccurate"):
        return ("the solver solved the QP, but its first input broke the hard constraints at the measured state "
                "(the input box within du_max, or a hard path row) by more than the acceptance tolerance")
    if s == "infeasible_solution":
        return ("the solver's answer violates the QP's rows by more than the acceptance tolerance (an inaccurate "
                "solve: often bad scaling, see ctrl.check())")
    if "infeas" in s:
        return ("the solver found the QP infeasible: the hard constraints (input bounds, hard state bounds, hard "
                f"path rows, rate bounds) cannot all be met along the horizon from this state (status {status!r})")
    if "non convex" in s.replace("-", " ").replace("_", " ") or "nonconvex" in s:
        return (f"the solver judged the QP non-convex (status {status!r}), which on a convex QP means it lost "
                "accuracy: usually bad scaling or conditioning, see ctrl.check()")
    if "iter" in s:
        return f"the solver reached its iteration limit (status {status!r})"
    if s == "nan":
        return "the solver returned non-finite numbers"
    if s == "not solved":
        return "no QP was solved"
    return f"the solver did not return a usable solution (status {status!r})"


def fallback_reason(status: str, fallback: str) -> str:
    """Why a plan is a fallback, in words (``""`` for a plan whose input is the QP solution): what failed
    (from ``status``) and which safe input was applied instead (from ``fallback``)."""
    if not fallback:
        return ""
    what = ("the input of the previous plan, shifted one stage" if fallback.startswith("shifted previous plan") else
            "the LQR law around the reference (there was no previous plan)" if fallback.startswith("LQR law") else
            "a safe input")
    out = f"{_status_in_words(status)}; applied {what}"
    if "the model's rows failed" in fallback:
        out += ", clipped to the input box (the model's path rows raised)"
    if "no input meets the hard rows" in fallback:
        out += (", moved to the least-violating input in the input box: no input there meets the hard path rows "
                "at this state")
    return out + "."


# ------------------------------------------------------------------------------------------------- check


@dataclass(frozen=True)
class Finding:
    """One finding of :func:`check`: ``severity`` (``"info"``, ``"warning"`` or ``"error"``), ``topic``
    (``"stabilisability"``, ``"DARE conditioning"``, ``"Hessian conditioning"``, ``"scaling"``, ``"hard rows
    at x"``), ``message`` (what was found, with the numbers) and ``advice`` (what to change; ``""`` when
    nothing needs changing)."""

    severity: str
    topic: str
    message: str
    advice: str = ""

    def __str__(self) -> str:
        text = f"[{self.severity.upper()}] {self.topic}: {self.message}"
        return text + (f"\n    -> {self.advice}" if self.advice else "")


@dataclass(frozen=True)
class CheckReport:
    """The findings of :meth:`ControllerBase.check <ltvmpc.controller_base.ControllerBase.check>`;
    ``str(report)`` lists them, one per paragraph."""

    findings: tuple[Finding, ...]

    @property
    def warnings(self) -> tuple[Finding, ...]:
        """The findings of severity ``"warning"`` or ``"error"``."""
        return tuple(f for f in self.findings if f.severity != "info")

    @property
    def errors(self) -> tuple[Finding, ...]:
        """The findings of severity ``"error"`` (the controller cannot do its job as set up)."""
        return tuple(f for f in self.findings if f.severity == "error")

    @property
    def ok(self) -> bool:
        """True when there is nothing to change (only ``"info"`` findings)."""
        return not self.warnings

    def topic(self, topic: str) -> tuple[Finding, ...]:
        """The findings on ``topic``."""
        return tuple(f for f in self.findings if f.topic == topic)

    def __str__(self) -> str:
        return "\n".join(map(str, self.findings)) if self.findings else "no findings"


def _names_of(weights: np.ndarray, names: list[str], count: int = 2) -> str:
    order = np.argsort(-np.abs(weights))[:count]
    return ", ".join(names[i] for i in order if abs(weights[i]) > 1e-3 * np.abs(weights).max())


def _stabilisability(A: np.ndarray, B: np.ndarray, names: list[str], where: str) -> list[Finding]:
    """The PBH test on the unstable and marginal modes of ``A``: ``[A - lambda I, B]`` of full row rank."""
    nx = A.shape[0]
    scale = max(1.0, float(np.linalg.norm(np.hstack([A, B]), 2)))
    out = []
    seen: list[complex] = []
    for lam in np.linalg.eigvals(A):
        if abs(lam) < 1.0 - 1e-9 or any(abs(lam - s) <= 1e-6 * max(1.0, abs(lam)) for s in seen):
            continue
        seen.append(lam)
        Um, sv, _ = np.linalg.svd(np.hstack([A - lam * np.eye(nx), B]))
        if sv[-1] > PBH_TOL * scale:
            continue
        w = np.abs(Um[:, -1])  # (the left null vector: the mode's direction that no input moves)
        marginal = abs(lam) <= 1.0 + 1e-9
        lam_s = f"{lam.real:.6g}" if abs(lam.imag) < 1e-12 else f"{lam:.6g}"
        out.append(Finding(
            "warning" if marginal else "error", "stabilisability",
            f"the model linearised at {where} is not stabilisable: its {'marginal' if marginal else 'unstable'} "
            f"mode lambda = {lam_s} (|lambda| = {abs(lam):.6g}, mainly in {_names_of(w, names)}) is not "
            f"reached by any input (PBH test: smallest singular value of [A - lambda I, B] "
            f"{sv[-1]:.1e})",
            "no input can steer this mode: give the model an input that acts on it, linearise at another "
            "operating point (operating_point=(x, u)) where the inputs reach it, or leave the mode out of the "
            "model" + (" (a held mode such as a disturbance state can stay, with no weight in Q)" if marginal
                       else "")))
    if not out:
        out.append(Finding("info", "stabilisability",
                           f"the model linearised at {where} is stabilisable (PBH test on its modes with "
                           f"|lambda| >= 1)"))
    return out


def _dare_conditioning(P: np.ndarray, names: list[str]) -> Finding:
    from .controller_base import COND_LIMIT
    w, V = np.linalg.eigh(P)
    top = max(float(w.max()), 1e-300)
    if float(w.min()) <= 1e-12 * top:
        flat = _names_of(V[:, 0], names)
        return Finding("info", "DARE conditioning",
                       f"the terminal weight P is singular (smallest eigenvalue {w.min():.2e} of {top:.2e}, in "
                       f"{flat}): those states carry no terminal cost (allowed without a terminal ellipse)")
    cond = top / float(w.min())
    if cond > COND_LIMIT:
        return Finding("warning", "DARE conditioning",
                       f"the terminal weight P has condition number {cond:.1e} (> {COND_LIMIT:.0e}); its largest "
                       f"eigenvalue lies in {_names_of(V[:, -1], names)}, its smallest in {_names_of(V[:, 0], names)}",
                       "solvers may fail on feasible QPs: scale the states so that each is of order one, give Q "
                       "more weight on the weakly controllable states, or pass a better-conditioned P")
    return Finding("info", "DARE conditioning", f"the terminal weight P has condition number {cond:.1e} "
                   f"(limit {COND_LIMIT:.0e})")


def _hessian_conditioning(ctrl: ControllerBase) -> Finding:
    """The spread of the QP Hessian's curvatures as they enter the sparse QP: ``2 Q`` (stages 0..N-1),
    ``2 sigma P`` (stage N), the input block ``2 R`` with the rate terms ``R_delta`` coupling the stages,
    and the slacks' ``slack_quadratic`` in the QP's scaled slack variables; exact zeros (states the
    dynamics' equality rows fix, slacks without quadratic weight) left out."""
    from .controller_base import COND_LIMIT
    N, nu = ctrl.N, ctrl.model.nu
    Huu = np.kron(np.eye(N), 2.0 * ctrl.R)
    if ctrl.R_delta is not None:  # sum_k (u_k - u_{k-1})' Rd (u_k - u_{k-1}), u_{-1} a constant
        Dm = np.kron(np.eye(N) - np.eye(N, k=-1), np.eye(nu))
        Huu = Huu + Dm.T @ np.kron(np.eye(N), 2.0 * ctrl.R_delta) @ Dm
    parts = {"2 Q": np.linalg.eigvalsh(2.0 * ctrl.Q), "2 sigma P": np.linalg.eigvalsh(2.0 * ctrl.sigma * ctrl.P),
             "the input block (2 R" + (" with R_delta)" if ctrl.R_delta is not None else ")"):
             np.linalg.eigvalsh(Huu)}
    qp = getattr(ctrl, "qp", None)
    scales = getattr(qp, "slack_scales", None)
    if ctrl.slack_quadratic > 0 and scales is not None and np.size(scales):
        parts["the slacks (slack_quadratic in scaled slacks)"] = ctrl.slack_quadratic * np.asarray(scales) ** 2
    top = max(float(v.max()) for v in parts.values())
    lows = {k: float(v[v > 1e-14 * top].min()) for k, v in parts.items() if (v > 1e-14 * top).any()}
    hi = max(parts, key=lambda k: float(parts[k].max()))
    lo = min(lows, key=lambda k: lows[k])
    cond = top / lows[lo]
    msg = (f"the QP Hessian's curvatures span {cond:.1e} (largest {top:.2e} in {hi}, smallest {lows[lo]:.2e} "
           f"in {lo}; zero curvatures, fixed by the dynamics, left out)")
    if cond > COND_LIMIT:
        return Finding("warning", "Hessian conditioning", msg + f" (> {COND_LIMIT:.0e})",
                       "bring the weights closer together: write Q, R and sigma*P for states and inputs of order "
                       "one (rescale the model), or raise the smallest of them (slack_quadratic for the slacks)")
    return Finding("info", "Hessian conditioning", msg + f" (limit {COND_LIMIT:.0e})")


def _spread(values: np.ndarray, labels: list[str]) -> tuple[float, str, str]:
    """``(largest / smallest nonzero, its label, the smallest's label)``; spread 1 when fewer than two."""
    v = np.abs(values)
    nz = np.flatnonzero(v > 1e-12 * max(float(v.max(initial=0.0)), 1e-300))
    if nz.size < 2:
        return 1.0, "", ""
    i, j = nz[np.argmax(v[nz])], nz[np.argmin(v[nz])]
    return float(v[i] / v[j]), f"{labels[i]} ({v[i]:.2g})", f"{labels[j]} ({v[j]:.2g})"


def _scaling(ctrl: ControllerBase, A: np.ndarray, B: np.ndarray, x: np.ndarray, u: np.ndarray,
             d: np.ndarray) -> Finding:
    """Row and column norms of the linearised dynamics as rates, ``[(A - I) / ts, B / ts]``, stacked on the
    stage-0 path rows ``[dg/dx, dg/du]`` at ``(x, u, d)`` (entries below :data:`NOISE` of the largest taken as
    zero); and the variables' sizes (largest finite |bound| or the operating point's value)."""
    m = ctrl.model
    names = list(m.state_names) + list(m.input_names)
    _, Gx, Gu = m.constraint_jacobians(x, u, d)
    M = np.vstack([np.hstack([(A - np.eye(m.nx)) / m.ts, B / m.ts]),
                   np.hstack([np.reshape(Gx, (m.ng, m.nx)), np.reshape(Gu, (m.ng, m.nu))])])
    M[np.abs(M) <= NOISE * np.abs(M).max(initial=0.0)] = 0.0  # (finite-difference noise of zero derivatives)
    row_labels = [f"dynamics of {s}" for s in m.state_names] + [f"row {r}" for r in m.constraint_names]
    rows = _spread(np.linalg.norm(M, axis=1), row_labels)
    cols = _spread(np.linalg.norm(M, axis=0), names)
    op = ctrl.operating_point
    sizes = []
    for lo, hi, at in ((m.x_lb, m.x_ub, op[0]), (m.u_lb, m.u_ub, op[1])):
        for a, b, c in zip(lo, hi, at):
            finite = [abs(v) for v in (a, b, c) if np.isfinite(v)]
            sizes.append(max(finite, default=0.0))
    var = _spread(np.asarray(sizes), names)
    what = [("the rows' norms", rows), ("the columns' norms (per variable)", cols),
            ("the variables' sizes (bounds, operating point)", var)]
    text = "; ".join(f"{w} span {s[0]:.1e}" + (f" (largest {s[1]}, smallest {s[2]})" if s[1] else "")
                     for w, s in what)
    if max(rows[0], cols[0], var[0]) > SCALING_LIMIT:
        typical = ", ".join(f"{n} ~ {s:.2g}" for n, s in zip(names, sizes) if s > 0)
        return Finding("warning", "scaling",
                       f"the model is badly scaled (spread > {SCALING_LIMIT:.0e}): {text}; the dynamics taken as "
                       f"rates (A - I) / ts, B / ts, with the stage-0 path rows",
                       f"rescale the states and inputs so that each is of order one (write the model in x / "
                       f"x_typical, u / u_typical; here {typical}), and the path rows in units of order one")
    return Finding("info", "scaling", f"the model is well scaled (spreads <= {SCALING_LIMIT:.0e}): {text}")


def _hard_rows_at(ctrl: ControllerBase, x: np.ndarray, d: np.ndarray) -> Finding:
    """Whether an input in the box meets the hard path rows at ``x`` (rows linear in ``u``), by
    :func:`ltvmpc.safety.safe_input`'s projection."""
    m = ctrl.model
    hard = np.flatnonzero(~np.asarray(m.soft_constraints, bool))
    if not hard.size:
        return Finding("info", "hard rows at x", "the model has no hard path rows")
    u0 = np.clip(ctrl.operating_point[1], m.u_lb, m.u_ub)
    g, _, Gu = m.constraint_jacobians(x, u0, d)
    Gu, g = np.reshape(Gu, (m.ng, m.nu))[hard], np.asarray(g, float).reshape(m.ng)[hard]
    h = Gu @ u0 - g
    u, feasible = safe_input(u0, m.u_lb, m.u_ub, Gu, h)
    if feasible:
        return Finding("info", "hard rows at x", "an input within the input bounds meets every hard path row at x")
    worst = Gu @ u - h
    bad = [f"{m.constraint_names[hard[i]]} (+{worst[i]:.3g})" for i in np.flatnonzero(worst > 1e-9)]
    return Finding("error", "hard rows at x",
                   f"no input within the input bounds meets the hard path rows at x = {np.round(x, 6).tolist()}: "
                   f"the least-violating input {np.round(u, 6).tolist()} leaves {', '.join(bad)}: a step from "
                   f"here falls back on that input",
                   "make these rows soft (soft_constraints=), widen the input bounds, or start from a state where "
                   "the rows can be met")


def check(ctrl: ControllerBase, x: ArrayLike | None = None, d: ArrayLike | None = None) -> CheckReport:
    """Review a controller's set-up before a loop starts (see :meth:`ControllerBase.check
    <ltvmpc.controller_base.ControllerBase.check>`): the stabilisability of the model linearised at the
    operating point, the conditioning of the terminal weight ``P`` and of the QP Hessian, the scaling of the
    dynamics and the stage-0 path rows, and, given a state ``x (nx,)`` (with the disturbance ``d (nd,)``,
    default the operating point's), whether an input meets the hard path rows there."""
    m = ctrl.model
    xo, uo, do = ctrl.operating_point
    xv = None if x is None else as_vector(x, "state x", m.nx)
    dv = do if d is None else as_vector(d, "disturbance d", m.nd)
    where = f"the operating point x={np.round(xo, 6).tolist()}, u={np.round(uo, 6).tolist()}"
    A, B, _ = m.linearize(xo, uo, do)
    A, B = np.asarray(A, float).reshape(m.nx, m.nx), np.asarray(B, float).reshape(m.nx, m.nu)
    out = _stabilisability(A, B, list(m.state_names), where)
    out.append(_dare_conditioning(np.asarray(ctrl.P, float), list(m.state_names)))
    out.append(_hessian_conditioning(ctrl))
    out.append(_scaling(ctrl, A, B, xo if xv is None else xv, uo, dv))
    if xv is not None:
        out.append(_hard_rows_at(ctrl, xv, dv))
    return CheckReport(tuple(out))
