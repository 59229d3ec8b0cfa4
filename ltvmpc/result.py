"""Closed-loop log of a simulation on any model: arrays per step, a JSON summary, CSV export and a figure.

The summary (:meth:`SimulationResult.summary`) and the figure (:meth:`SimulationResult.plot`) are generic:
tracking error against the references, constraint violations on the simulated plant, inputs, step times
and fallbacks. (The paper's UAM adds its tilt summary and figure in :mod:`ltvmpc.uam`.)

Values are stored in the model's units; the CSV adds a degree column for states whose name starts with
``theta`` (angles in rad). Times are stored in seconds and reported in milliseconds.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

if TYPE_CHECKING:
    from .controller import Plan
    from .models.base import Model

TIMING_KEYS = ("linearize", "assemble", "solve", "total")
#: A constraint counts as violated at a step when it is exceeded by more than this (its own units): below it
#: the excess is rounding of the plant integration, not a violation.
VIOLATION_TOL = 1e-9


def stats_ms(seconds: np.ndarray) -> dict:
    """``{"median", "p99", "max"}`` of ``seconds`` (any shape), in milliseconds (each None when empty)."""
    ms = 1e3 * np.asarray(seconds, float)
    if ms.size == 0:
        return {"median": None, "p99": None, "max": None}
    return {"median": float(np.median(ms)), "p99": float(np.percentile(ms, 99)), "max": float(ms.max())}


def _nan_to_none(v: float) -> float | None:
    return None if not np.isfinite(v) else float(v)


def bound_excess(values: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """How far each entry of ``values (K, n)`` lies outside ``[lo, hi] (n,)``, ``(K, n)`` (0 inside; infinite
    bounds are never exceeded)."""
    v = np.asarray(values, float)
    with np.errstate(invalid="ignore"):
        return np.maximum(np.maximum(np.asarray(lo, float) - v, v - np.asarray(hi, float)), 0.0)


@dataclass
class SimulationResult:
    """Per-step log of one closed-loop run (``K`` steps).

    Arrays: ``t (K,)`` s; ``x (K+1, nx)`` true states (last = final); ``y (K, nx)`` measurements;
    ``u (K, nu)`` applied inputs; ``d (K, nd)`` true disturbance; ``margins (K, nm)`` on the true plant;
    ``violation (K,)`` largest margin violation (<= 0 = satisfied); ``slack (K,)`` largest soft slack;
    ``times[key] (K,)`` s for ``linearize, assemble, solve, total``; ``status``/``fallback`` lists of str.
    """

    state_names: list
    input_names: list
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    u: np.ndarray
    d: np.ndarray
    margins: np.ndarray
    violation: np.ndarray
    slack: np.ndarray
    times: dict
    status: list
    fallback: list
    metadata: dict = field(default_factory=dict)
    u_shadow: np.ndarray | None = None
    shadow_times: np.ndarray | None = None
    #: stage-0 state and input references per step ``(K, nx)``, ``(K, nu)`` (NaN where none was given)
    x_ref: np.ndarray = field(default_factory=lambda: np.empty((0, 0)))
    u_ref: np.ndarray = field(default_factory=lambda: np.empty((0, 0)))
    #: largest violation of the hard constraints on the true plant per step ``(K,)`` (0 = met)
    hard_violation: np.ndarray = field(default_factory=lambda: np.zeros(0))
    #: the model's bounds, for plots: ``x_lb, x_ub (nx,)``, ``u_lb, u_ub (nu,)``
    bounds: dict = field(default_factory=dict)
    #: the model's outputs on the true plant ``(K, ny)`` and their stage-0 references ``(K, ny)`` (NaN where
    #: none was given); empty for a model without outputs
    outputs: np.ndarray = field(default_factory=lambda: np.empty((0, 0)))
    y_ref: np.ndarray = field(default_factory=lambda: np.empty((0, 0)))
    #: the model's output names ``(ny,)`` (empty without outputs), for the plots and the summary
    output_names: list = field(default_factory=list)

    @classmethod
    def allocate(cls, model: Model, steps: int, metadata: dict) -> "SimulationResult":
        """Empty log for ``steps`` steps of ``model``; ``metadata`` gets the sample time ``ts`` (s) unless it has
        one (a run of one step has no second time to read it from)."""
        nan = np.nan
        metadata = {"ts": float(model.ts), **metadata}
        return cls(state_names=list(model.state_names), input_names=list(model.input_names),
                   t=np.full(steps, nan), x=np.full((steps + 1, model.nx), nan), y=np.full((steps, model.nx), nan),
                   u=np.full((steps, model.nu), nan), d=np.full((steps, model.nd), nan),
                   margins=np.full((steps, 0), nan), violation=np.full(steps, nan), slack=np.zeros(steps),
                   times={k: np.zeros(steps) for k in TIMING_KEYS}, status=[""] * steps, fallback=[""] * steps,
                   metadata=dict(metadata), x_ref=np.full((steps, model.nx), nan),
                   output_names=list(getattr(model, "output_names", [])),
                   u_ref=np.full((steps, model.nu), nan), hard_violation=np.zeros(steps),
                   bounds={"x_lb": np.asarray(model.x_lb, float), "x_ub": np.asarray(model.x_ub, float),
                           "u_lb": np.asarray(model.u_lb, float), "u_ub": np.asarray(model.u_ub, float)})

    def record_outputs(self, k: int, y: np.ndarray, y_ref: np.ndarray | None) -> None:
        """Store step ``k``'s outputs ``(ny,)`` and stage-0 output reference (None: not given)."""
        if self.outputs.shape[0] != self.t.size:
            self.outputs = np.full((self.t.size, np.size(y)), np.nan)
            self.y_ref = np.full_like(self.outputs, np.nan)
        self.outputs[k] = y
        if y_ref is not None:
            self.y_ref[k] = y_ref

    def record_reference(self, k: int, x_ref: np.ndarray | None, u_ref: np.ndarray | None) -> None:
        """Store step ``k``'s stage-0 references (None: not given)."""
        if x_ref is not None:
            self.x_ref[k] = x_ref
        if u_ref is not None:
            self.u_ref[k] = u_ref

    def record(self, k: int, t: float, x: np.ndarray, y: np.ndarray, plan: Plan, d: np.ndarray,
               margins: np.ndarray | None) -> None:
        """Store step ``k``."""
        self.t[k], self.x[k], self.y[k], self.u[k], self.d[k] = t, x, y, plan.u, d
        if margins is not None:
            if self.margins.shape[1] == 0:
                self.margins = np.full((self.t.size, np.size(margins)), np.nan)
            self.margins[k] = margins
        self.slack[k] = plan.slack_max
        for key in TIMING_KEYS:
            self.times[key][k] = plan.times.get(key, 0.0)
        self.status[k] = plan.status
        self.fallback[k] = plan.fallback

    def finish(self, x_final: np.ndarray,
               margin_violation: Callable[[np.ndarray], np.ndarray] | None = None) -> None:
        """Store the final state and compute the per-step violation."""
        self.x[-1] = x_final
        if margin_violation is not None and self.margins.shape[1]:
            self.violation = np.asarray(margin_violation(self.margins), float)

    # ------------------------------------------------------------------ derived
    @property
    def ts(self) -> float:
        """Sample time (s)."""
        return float(self.t[1] - self.t[0]) if self.t.size > 1 else float(self.metadata.get("ts", 0.0))

    @property
    def t_states(self) -> np.ndarray:
        """Times of ``x`` (K+1,), s."""
        return np.append(self.t, self.t[-1] + self.ts if self.t.size else 0.0)

    def cost(self, Q: np.ndarray, R: np.ndarray) -> float:
        """Closed-loop cost ``sum x_k' Q x_k + u_k' R u_k`` (true states, applied inputs)."""
        X = self.x[:-1]
        return float(np.einsum("ki,ij,kj->", X, Q, X) + np.einsum("ki,ij,kj->", self.u, R, self.u))

    def tracking_rms(self) -> float:
        """RMS over steps of ``||x_k - x_ref_k||`` (true states, states with a reference; NaN without one)."""
        e = self.x[:-1] - self.x_ref
        sel = np.isfinite(e)
        if not sel.any():
            return float("nan")
        return float(np.sqrt(np.mean(np.sum(np.where(sel, e, 0.0) ** 2, axis=1))))

    def final_error(self) -> float:
        """``||x_k - x_ref_k||`` at the last control step (true state against that step's reference; NaN
        without one, or without a step)."""
        if self.t.size == 0:
            return float("nan")
        e = self.x[-2] - self.x_ref[-1]
        sel = np.isfinite(e)
        return float(np.linalg.norm(e[sel])) if sel.any() else float("nan")

    def tracking_summary(self) -> dict:
        """The summary of a run on any model: ``tracking_rms``, ``final_error``, ``max_hard_violation``,
        ``solver_failures``, ``step_time_ms`` (median/p99/max), ``max_slack``, ``steps``."""
        return {"solver": self.metadata.get("solver"), "steps": int(self.t.size),
                "tracking_rms": self.tracking_rms(), "final_error": self.final_error(),
                "max_hard_violation": float(np.max(self.hard_violation, initial=0.0)),
                "solver_failures": sum(1 for f in self.fallback if f),
                "max_slack": float(self.slack.max(initial=0.0)),
                "step_time_ms": stats_ms(self.times["total"]),
                "failure_causes": sorted({f for f in self.fallback if f}),
                **({"output_tracking_rms": self.output_tracking_rms()} if self.outputs.size else {})}

    def output_tracking_rms(self) -> dict:
        """Output name -> RMS over steps of ``y_k - y_ref_k`` on the true plant (None for an output with no
        reference); empty for a model without outputs."""
        if not self.outputs.size:
            return {}
        e = self.outputs - self.y_ref
        names = self.output_names or [f"y{i}" for i in range(e.shape[1])]
        out: dict = {}
        for i, n in enumerate(names):
            sel = np.isfinite(e[:, i])
            out[n] = float(np.sqrt(np.mean(e[sel, i] ** 2))) if sel.any() else None
        return out

    def tracking_rms_per_state(self) -> dict:
        """State name -> RMS over steps of ``x_k - x_ref_k`` (true states; None for a state with no
        reference)."""
        e = self.x[:-1] - self.x_ref
        out: dict = {}
        for i, n in enumerate(self.state_names):
            sel = np.isfinite(e[:, i])
            out[n] = float(np.sqrt(np.mean(e[sel, i] ** 2))) if sel.any() else None
        return out

    def violations(self) -> dict:
        """Constraint violations on the simulated plant (true states, applied inputs), each in its own units.

        ``hard``: the controller's hard constraints (input box, hard state bounds, hard path rows), ``max``
        and ``steps`` (steps exceeding :data:`VIOLATION_TOL`); ``state_bounds``: state name -> ``max``,
        ``steps`` and ``soft`` (whether the controller keeps it soft) for each state with a finite bound;
        ``input_bounds``: the same for each input with a finite bound; ``margins``: the largest violation of
        the margins given to :func:`~ltvmpc.simulate` (``<= 0`` when met; None without them)."""
        out: dict = {"hard": {"max": float(np.max(self.hard_violation, initial=0.0)),
                              "steps": int(np.sum(self.hard_violation > VIOLATION_TOL))}}
        b = self.bounds
        soft = np.asarray(b.get("x_soft", np.zeros(len(self.state_names), bool)), bool)
        for key, values, names, lo, hi in (("state_bounds", self.x, self.state_names, "x_lb", "x_ub"),
                                           ("input_bounds", self.u, self.input_names, "u_lb", "u_ub")):
            out[key] = {}
            if lo not in b:
                continue
            ex = bound_excess(values, b[lo], b[hi])
            for i, n in enumerate(names):
                if np.isfinite(b[lo][i]) or np.isfinite(b[hi][i]):
                    entry = {"max": float(np.nanmax(ex[:, i], initial=0.0)),
                             "steps": int(np.sum(ex[:, i] > VIOLATION_TOL))}
                    if key == "state_bounds":
                        entry["soft"] = bool(soft[i]) if soft.size > i else False
                    out[key][n] = entry
        ok = self.violation.size and np.isfinite(self.violation).all()
        out["margins"] = float(np.max(self.violation)) if ok else None
        return out

    def summary(self) -> dict:
        """The JSON summary of a run on any model (what :meth:`save_json` writes).

        Keys: ``model``, ``solver``, ``steps``, ``ts`` (s); the tracking error against the references,
        ``tracking_rms``, ``final_error`` (None without a reference, see :meth:`tracking_rms`,
        :meth:`final_error`) and ``tracking_rms_per_state``; ``max_hard_violation`` and ``violations``
        (:meth:`violations`: hard constraints, state and input bounds, margins, on the simulated plant);
        ``max_slack`` (the largest soft slack the controller used); ``solver_failures`` (fallback steps)
        and ``failure_causes``; the ``step_time_ms``, ``solve_time_ms``, ``linearize_time_ms``,
        ``assemble_time_ms`` (median, p99, max); for a model with outputs, ``output_tracking_rms``
        (:meth:`output_tracking_rms`); ``settings`` (the rest of the metadata)."""
        md = self.metadata
        v = self.violations()
        out = {"model": md.get("model"), "solver": md.get("solver"), "steps": int(self.t.size), "ts": self.ts,
               "tracking_rms": _nan_to_none(self.tracking_rms()), "final_error": _nan_to_none(self.final_error()),
               "tracking_rms_per_state": self.tracking_rms_per_state(),
               "max_hard_violation": v["hard"]["max"], "violations": v,
               "max_slack": float(self.slack.max(initial=0.0)),
               "solver_failures": sum(1 for f in self.fallback if f),
               "failure_causes": sorted({f for f in self.fallback if f}),
               "step_time_ms": stats_ms(self.times["total"]), "solve_time_ms": stats_ms(self.times["solve"]),
               "linearize_time_ms": stats_ms(self.times["linearize"]),
               "assemble_time_ms": stats_ms(self.times["assemble"])}
        if self.outputs.size:  # (a model with outputs: each one's tracking error, see output_tracking_rms)
            out["output_tracking_rms"] = self.output_tracking_rms()
        out["settings"] = {k: val for k, val in md.items() if k not in out}
        return out

    # ------------------------------------------------------------------ output
    def columns(self) -> dict:
        """Column name -> array (K,) for the CSV."""
        cols = {"t": self.t}
        for i, n in enumerate(self.state_names):
            cols[n] = self.x[:-1, i]
            if n.startswith("theta"):
                cols[n + "_deg"] = np.rad2deg(self.x[:-1, i])
        for i, n in enumerate(self.state_names):
            cols[n + "_meas"] = self.y[:, i]
        for i, n in enumerate(self.input_names):
            cols[n] = self.u[:, i]
        for i in range(self.d.shape[1]):
            cols[f"d{i}"] = self.d[:, i]
        for i in range(self.margins.shape[1]):
            cols[f"g{i + 1}"] = self.margins[:, i]
        cols["violation"] = self.violation
        cols["slack_max"] = self.slack
        for key in TIMING_KEYS:
            cols[f"t_{key}_ms"] = 1e3 * self.times[key]
        return cols

    def save_csv(self, path: str | Path) -> Path:
        """Write one row per step (columns from :meth:`columns`, plus ``status`` and ``fallback``), to a
        temporary file renamed into place (an interrupted write leaves any previous file as it was)."""
        from .atomic import atomic_write
        from .cli import check_outputs
        path = Path(path)
        check_outputs(path)  # (a folder or an unwritable place: ConfigurationError naming it)
        cols = self.columns()
        names = list(cols) + ["status", "fallback"]
        with atomic_write(path, "w", newline="") as fh:  # (a temporary file renamed into place)
            w = csv.writer(fh)
            w.writerow(names)
            for k in range(self.t.size):
                w.writerow([f"{cols[n][k]:.10g}" for n in cols] + [self.status[k], self.fallback[k]])
        return path

    def save_json(self, path: str | Path) -> Path:
        """Write :meth:`summary` as JSON (to a temporary file renamed into place)."""
        from .atomic import write_text
        from .cli import check_outputs
        check_outputs(path)  # (a folder or an unwritable place: ConfigurationError naming it, nothing written)
        return write_text(path, json.dumps(self.summary(), indent=2, default=json_default) + "\n")

    def plot(self, path: str | Path, title: str | None = None) -> Path:
        """Draw the closed-loop figure of any model (states against their references, inputs, constraint
        violations, step times and fallbacks: :func:`ltvmpc.plotting.figure_result`) to ``path``. A folder, an
        unwritable place or a format matplotlib does not write raises :class:`~ltvmpc.ConfigurationError`
        naming ``path`` before anything is drawn."""
        from .cli import check_outputs
        from .plotting import plot_result
        check_outputs(figures=(path,))
        return plot_result(self, path, title=title)


def json_default(o: Any) -> Any:
    """``json.dumps`` ``default=`` for the summaries: NumPy scalars and arrays as Python values, the rest
    as ``str``."""
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def __getattr__(name: str) -> Any:
    if name == "SETTLE_BAND_DEG":  # (moved with the tilt metrics; resolved here with a DeprecationWarning)
        from .deprecation import moved
        return moved(__name__, name, "ltvmpc.uam")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
