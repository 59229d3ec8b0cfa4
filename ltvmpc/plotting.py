"""Figures of closed-loop results of any model (matplotlib, Agg backend, PNG).

Each figure has a builder that returns the :class:`matplotlib.figure.Figure` (``figure_result``,
``figure_tracking``; for inspection, notebooks and tests) and a ``plot_*`` function that builds it and writes
a PNG. The figures are made of panels, one function each (``panel_state``, ``panel_input``,
``panel_violation``, ``panel_step_time``: each draws one quantity of a result on one axis), so a figure with
another panel is one more call. Conventions: every axis has a y-label (with its unit where known); hard
bounds and constraint limits are drawn in red dotted lines, soft bounds in orange dash-dotted ones;
references in black dashes; a legend is drawn only where more than one line is on an axis.

(The paper's UAM figure is :func:`ltvmpc.uam.figures.figure_uam`.)
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping, Sequence

import numpy as np

from .result import bound_excess

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from .result import SimulationResult

#: style of the limit lines (bounds, constraint limits)
LIMIT: dict[str, Any] = {"color": "tab:red", "ls": ":", "lw": 1.2}
#: style of a soft bound (the controller may exceed it at a penalty; a hard one it never plans to)
SOFT_LIMIT: dict[str, Any] = {"color": "tab:orange", "ls": "-.", "lw": 1.2}


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the Agg backend (files only, no window), imported on first use."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def save_figure(fig: "Figure", path: str | Path, dpi: int = 110) -> Path:
    """Lay out ``fig``, write it to ``path`` (creating its folder), close it; returns the path.

    The format follows the extension (PNG by default). The file is written to a temporary file and renamed
    into place (:func:`ltvmpc.atomic.save_figure`), so an interrupted write never leaves a truncated file."""
    from .atomic import save_figure as atomic_save_figure
    plt = pyplot()
    try:
        fig.tight_layout()
        return atomic_save_figure(fig, path, dpi=dpi)
    finally:
        plt.close(fig)


def limit_line(a: "Axes", value: float, label: str | None = None, soft: bool = False) -> None:
    """A horizontal limit at ``value`` on ``a`` (hard: :data:`LIMIT`, soft: :data:`SOFT_LIMIT`), labelled
    ``label``; nothing for an infinite value."""
    if np.isfinite(value):
        a.axhline(value, label=label, **(SOFT_LIMIT if soft else LIMIT))


def bounds_near(a: "Axes", lo: float, hi: float, data: np.ndarray, unit: str) -> str:
    """Draw the bounds ``lo``, ``hi`` on ``a`` when they lie within 3x the data's range (else they would
    squash the data to a line); returns a note naming bounds left off, for the panel title."""
    span = float(np.nanmax(np.abs(data))) if np.size(data) else 0.0
    off = [v for v in (lo, hi) if np.isfinite(v) and abs(v) > 3.0 * max(span, 1e-12)]
    for v in (lo, hi):
        if v not in off:
            limit_line(a, v)
    return f" (bounds {', '.join(f'{v:g}' for v in off)} {unit} off scale)" if off else ""


def _axis_label(name: str, units: Mapping[str, str]) -> str:
    return f"{name} ({units[name]})" if name in units else name


def _bounds(a: "Axes", lo: float, hi: float, soft: bool = False) -> None:
    """The two bounds of one variable, the first finite one labelled ``hard bound`` / ``soft bound``."""
    name = "soft bound" if soft else "hard bound"
    limit_line(a, lo, name, soft)
    limit_line(a, hi, None if np.isfinite(lo) else name, soft)


def panel_state(a: "Axes", res: "SimulationResult", i: int, units: Mapping[str, str] | None = None) -> None:
    """State ``i``: the true state, its reference (dashed, where one was given) and its bounds (hard red
    dotted, soft orange dash-dotted), y-label the state's name (and unit)."""
    b = res.bounds or {}
    a.plot(res.t_states, res.x[:, i], label="state")
    if res.x_ref is not None and np.isfinite(res.x_ref[:, i]).any():
        a.plot(res.t, res.x_ref[:, i], "k--", lw=1, label="reference")
    if "x_lb" in b:
        _bounds(a, b["x_lb"][i], b["x_ub"][i], bool(b["x_soft"][i]) if "x_soft" in b else False)
    a.set_ylabel(_axis_label(res.state_names[i], units or {}))


def panel_output(a: "Axes", res: "SimulationResult", i: int, units: Mapping[str, str] | None = None) -> None:
    """Output ``i`` (``y = h(x, u, d)`` on the simulated plant, what an output cost ``W`` tracks) and its
    reference (dashed, where one was given), y-label the output's name (and unit)."""
    a.plot(res.t, res.outputs[:, i], color="tab:green", label="output")
    if res.y_ref.size and np.isfinite(res.y_ref[:, i]).any():
        a.plot(res.t, res.y_ref[:, i], "k--", lw=1, label="output reference")
    names = res.output_names or [f"y{k}" for k in range(res.outputs.shape[1])]
    a.set_ylabel(_axis_label(names[i], units or {}))


def panel_input(a: "Axes", res: "SimulationResult", j: int, units: Mapping[str, str] | None = None) -> None:
    """Input ``j``: the applied input (held over each step), its reference and its bounds (always hard)."""
    b = res.bounds or {}
    a.step(res.t, res.u[:, j], where="post", label="input")
    if res.u_ref is not None and np.isfinite(res.u_ref[:, j]).any():
        a.plot(res.t, res.u_ref[:, j], "k--", lw=1, label="reference")
    if "u_lb" in b:
        _bounds(a, b["u_lb"][j], b["u_ub"][j])
    a.set_ylabel(_axis_label(res.input_names[j], units or {}))


def panel_violation(a: "Axes", res: "SimulationResult") -> None:
    """Constraint violations on the simulated plant per step (each in its own units, 0 = met): the hard
    constraints (input box, hard state bounds, hard path rows), the soft state bounds, and the margins'
    violation when the run recorded them (``<= 0`` met)."""
    b = res.bounds or {}
    a.plot(res.t, res.hard_violation, color="tab:red", label="hard constraints")
    soft = np.asarray(b.get("x_soft", []), bool)
    if soft.any() and "x_lb" in b:
        ex = bound_excess(res.x[:-1], b["x_lb"], b["x_ub"])[:, soft]
        a.plot(res.t, ex.max(axis=1), color="tab:orange", ls="-.", label="soft state bounds")
    if res.violation.size and np.isfinite(res.violation).any():
        a.plot(res.t, res.violation, color="tab:purple", lw=0.8, label="margins (≤ 0 met)")
    a.axhline(0.0, color="k", lw=0.6)
    a.set_ylabel("violation")


def panel_step_time(a: "Axes", res: "SimulationResult") -> None:
    """The controller's step time per step (ms, log scale) against the sample time (dotted), with the
    fallback steps (the solver failed and the shifted plan was applied) marked by red crosses."""
    ms = 1e3 * np.maximum(res.times["total"], 1e-9)
    a.semilogy(res.t, ms, ".", ms=2, label="step time")
    limit_line(a, 1e3 * res.ts, "Ts")
    fb = np.array([bool(f) for f in res.fallback], bool)
    if fb.any():
        a.semilogy(res.t[fb], ms[fb], "x", color="tab:red", ms=5, label=f"fallback ({int(fb.sum())} steps)")
    a.set_ylabel("step time (ms)")


def _finish(fig: "Figure", ax: Sequence["Axes"], res: "SimulationResult", title: str | None) -> "Figure":
    for a in ax:
        a.grid(True, alpha=0.3)
        if len(a.get_legend_handles_labels()[0]) > 1:  # a legend only where more than one line is drawn
            a.legend(fontsize=7, loc="best")
    ax[-1].set_xlabel("t (s)")
    fails = sum(1 for f in res.fallback if f)
    fig.suptitle(title or f"{res.metadata.get('model', 'closed loop')} - solver {res.metadata.get('solver')}, "
                          f"{res.t.size} steps, {fails} fallback steps", fontsize=11)
    return fig


def _n_outputs(res: "SimulationResult") -> int:
    """The outputs the run recorded (0 for a model without outputs)."""
    return int(res.outputs.shape[1]) if res.outputs.size else 0


def _state_output_input_panels(ax: Sequence["Axes"], res: "SimulationResult", sel: Sequence[int], ny: int,
                               nu: int, units: Mapping[str, str] | None) -> None:
    """The first panels of the figures: the states ``sel``, then every output, then every input."""
    for a, i in zip(ax, sel):
        panel_state(a, res, i, units)
    for i in range(ny):
        panel_output(ax[len(sel) + i], res, i, units)
    for j in range(nu):
        panel_input(ax[len(sel) + ny + j], res, j, units)


def figure_result(res: "SimulationResult", title: str | None = None, states: Sequence[int] | None = None,
                  units: Mapping[str, str] | None = None) -> "Figure":
    """The closed-loop figure of any model (what :meth:`SimulationResult.plot` draws): one panel per state
    (:func:`panel_state`), per output with its reference (:func:`panel_output`, for a model with outputs) and
    per input (:func:`panel_input`), then the constraint violations on the plant
    (:func:`panel_violation`) and the step times with the fallbacks (:func:`panel_step_time`).

    ``states`` selects state indices (default all); ``units`` maps a state or input name to its unit for
    the y-axis label (e.g. ``{"p": "m"}``).
    """
    sel = list(range(res.x.shape[1])) if states is None else list(states)
    nu, ny = res.u.shape[1], _n_outputs(res)
    rows = len(sel) + ny + nu + 2
    fig, axs = pyplot().subplots(rows, 1, figsize=(8, 1.7 * rows + 0.8), sharex=True, squeeze=False)
    ax = list(axs[:, 0])
    _state_output_input_panels(ax, res, sel, ny, nu, units)
    panel_violation(ax[-2], res)
    panel_step_time(ax[-1], res)
    return _finish(fig, ax, res, title)


def plot_result(res: "SimulationResult", path: str | Path, title: str | None = None,
                states: Sequence[int] | None = None, units: Mapping[str, str] | None = None) -> Path:
    """Write :func:`figure_result` to ``path`` (PNG, or any format matplotlib writes); returns the path."""
    return save_figure(figure_result(res, title, states, units), path, 100)


def figure_tracking(res: "SimulationResult", title: str | None = None, states: Sequence[int] | None = None,
                    units: Mapping[str, str] | None = None) -> "Figure":
    """Closed loop of any model, states, outputs and inputs only: one panel per state (:func:`panel_state`: true
    state, its reference dashed, hard bounds red dotted, soft bounds orange dash-dotted, each labelled), one
    per output (:func:`panel_output`: on the plant, its reference dashed) and one per input (:func:`panel_input`: applied input, reference, bounds, always hard).

    ``states`` selects state indices (default all); ``units`` maps a state or input name to its unit for
    the y-axis label (e.g. ``{"p": "m"}``).
    """
    sel = list(range(res.x.shape[1])) if states is None else list(states)
    nu, ny = res.u.shape[1], _n_outputs(res)
    rows = len(sel) + ny + nu
    fig, axs = pyplot().subplots(rows, 1, figsize=(8, 1.9 * rows + 0.8), sharex=True, squeeze=False)
    ax = list(axs[:, 0])
    _state_output_input_panels(ax, res, sel, ny, nu, units)
    return _finish(fig, ax, res, title)


def plot_tracking(res: "SimulationResult", path: str | Path, title: str | None = None,
                  states: Sequence[int] | None = None, units: Mapping[str, str] | None = None) -> Path:
    """Write :func:`figure_tracking` to the PNG ``path``; returns the path."""
    return save_figure(figure_tracking(res, title, states, units), path, 100)
