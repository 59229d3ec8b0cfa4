"""Figures of closed-loop results (matplotlib, Agg backend, PNG).

Each figure has a builder that returns the :class:`matplotlib.figure.Figure` (``figure_result``,
``figure_tracking``; for inspection, notebooks and tests) and a ``plot_*`` function that builds it and writes
a PNG. Conventions: every axis has a y-label with its unit; bounds and constraint limits are drawn in red
dotted lines; references in black dashes; a legend is drawn only where more than one run (or line that the
axis label does not already name) is on an axis.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping, Sequence

import numpy as np

from .result import SETTLE_BAND_DEG

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from .result import SimulationResult

#: style of the limit lines (bounds, constraint limits)
LIMIT: dict[str, Any] = {"color": "tab:red", "ls": ":", "lw": 1.2}
#: style of a soft bound (the controller may exceed it at a penalty; a hard one it never plans to)
SOFT_LIMIT: dict[str, Any] = {"color": "tab:orange", "ls": "-.", "lw": 1.2}


def _plt() -> Any:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def save_figure(fig: "Figure", path: str | Path, dpi: int = 110) -> Path:
    """Lay out ``fig``, write it to ``path`` (creating its folder), close it; returns the path.

    The format follows the extension (PNG by default). The file is written to a temporary file and renamed
    into place (:func:`ltvmpc.atomic.save_figure`), so an interrupted write never leaves a truncated file."""
    from .atomic import save_figure as atomic_save_figure
    plt = _plt()
    try:
        fig.tight_layout()
        return atomic_save_figure(fig, path, dpi=dpi)
    finally:
        plt.close(fig)


def _limit(a: "Axes", value: float, label: str | None = None, soft: bool = False) -> None:
    if np.isfinite(value):
        a.axhline(value, label=label, **(SOFT_LIMIT if soft else LIMIT))


def _bounds_near(a: "Axes", lo: float, hi: float, data: np.ndarray, unit: str) -> str:
    """Draw the bounds ``lo``, ``hi`` on ``a`` when they lie within 3x the data's range (else they would
    squash the data to a line); returns a note naming bounds left off, for the panel title."""
    span = float(np.nanmax(np.abs(data))) if np.size(data) else 0.0
    off = [v for v in (lo, hi) if np.isfinite(v) and abs(v) > 3.0 * max(span, 1e-12)]
    for v in (lo, hi):
        if v not in off:
            _limit(a, v)
    return f" (bounds {', '.join(f'{v:g}' for v in off)} {unit} off scale)" if off else ""


def figure_result(res: "SimulationResult", title: str | None = None,
                  others: Mapping[str, "SimulationResult"] | None = None) -> "Figure":
    """The UAM figure (the layout of the paper's Figs. 5-10), one run or several overlaid.

    Panels: (a) tilt theta (deg) with the reference 0, the +-0.3 deg settling band and the state-set limits
    +-30 deg; (b) theta_dot (deg/s); (c) g1 = F_n (N, must stay > 0); (d) ``g2 = |F_t| - tan(gamma_s) F_n`` (N,
    <= 0); (e) no-slip margins g3 (solid), g4 (dashed) (N m, <= 0); (f) thrust F_T (N) and (g) wheel torques
    tau_2 (solid), tau_3 (dashed) (N m), with their bounds; (h) wind force F_D (N); (i) controller step time
    (ms) against Ts; (j) the largest soft-constraint slack per step. With ``others`` (label -> result, e.g.
    the NMPC reference) every run is drawn on the same axes, one colour per run, and a last row shows the
    difference of the first run minus each other: (k) theta (deg), (l) inputs (N, N m).
    """
    plt = _plt()
    runs = {res.metadata.get("solver") or "ltvmpc": res}
    runs.update(others or {})
    many = len(runs) > 1
    rows = 6 if many else 5
    fig, axs = plt.subplots(rows, 2, figsize=(12, 2.3 * rows + 0.8), sharex=True)
    ax = axs.ravel()
    for n, (label, r) in enumerate(runs.items()):
        c = f"C{n}"
        tt = r.t_states
        ax[0].plot(tt, np.rad2deg(r.x[:, 0]), color=c, label=label)
        ax[1].plot(tt, np.rad2deg(r.x[:, 1]), color=c, label=label)
        if r.margins.shape[1] >= 4:
            ax[2].plot(r.t, r.margins[:, 0], color=c, label=label)
            ax[3].plot(r.t, r.margins[:, 1], color=c, label=label)
            ax[4].plot(r.t, r.margins[:, 2], color=c, label=label)
            ax[4].plot(r.t, r.margins[:, 3], "--", color=c)
        ax[5].step(r.t, r.u[:, 0], where="post", color=c, label=label)
        ax[6].step(r.t, r.u[:, 1], where="post", color=c, label=label)
        ax[6].step(r.t, r.u[:, 2], "--", where="post", color=c)
        ax[7].plot(r.t, r.d[:, 0], color=c, label=label)
        ax[8].semilogy(r.t, 1e3 * np.maximum(r.times["total"], 1e-9), ".", ms=2, color=c, label=label)
        ax[9].plot(r.t, r.slack, color=c, label=label)
    ax[0].axhline(0.0, color="k", ls="--", lw=1, label="reference")
    ax[0].axhspan(-SETTLE_BAND_DEG, SETTLE_BAND_DEG, color="tab:green", alpha=0.25,
                  label=f"settling band ±{SETTLE_BAND_DEG:g}°")
    b = res.bounds or {}
    if "x_ub" in b:
        _limit(ax[0], float(np.rad2deg(b["x_ub"][0])), "limits (state set; bounds below)")
        _limit(ax[0], float(np.rad2deg(b["x_lb"][0])))
    for a in ax[2:5]:
        _limit(a, 0.0)
    notes = {5: "", 6: ""}
    if "u_ub" in b:
        for n, j, unit in ((5, 0, "N"), (6, 1, "N m")):
            data = np.concatenate([r.u[:, j:j + 1 + (n == 6)].ravel() for r in runs.values()])
            notes[n] = _bounds_near(ax[n], float(b["u_lb"][j]), float(b["u_ub"][j]), data, unit)
    _limit(ax[8], 1e3 * res.ts)
    ylabels = ["θ (deg)", "θ̇ (deg/s)", "g1 = F_n (N), > 0", "g2 = |F_t| − tan γs·F_n (N), ≤ 0",
               "g3 —, g4 - - (N m), ≤ 0", "thrust F_T (N)", "τ2 —, τ3 - - (N m)", "wind force F_D (N)",
               "step time (ms)", "largest slack"]
    titles = ["(a) tilt", "(b) tilt rate", "(c) support: normal force", "(d) support cone",
              "(e) wheel no-slip", "(f) thrust" + notes[5], "(g) wheel torques" + notes[6], "(h) wind",
              f"(i) controller step time (dotted: Ts = {1e3 * res.ts:g} ms)",
              "(j) soft-constraint slack"]
    if many:
        first = res
        for n, (label, r) in enumerate(list(runs.items())[1:], start=1):
            k = min(first.t.size, r.t.size)
            ax[10].plot(first.t_states[:k + 1], np.rad2deg(first.x[:k + 1, 0] - r.x[:k + 1, 0]), color=f"C{n}",
                        label=f"θ: first − {label}")
            du = first.u[:k] - r.u[:k]
            ax[11].plot(first.t[:k], du[:, 0], color=f"C{n}", label=f"F_T (N): first − {label}")
            ax[11].plot(first.t[:k], du[:, 1:], "--", color=f"C{n}", lw=0.8)
        ylabels += ["Δθ (deg)", "ΔF_T — (N), Δτ - - (N m)"]
        names = list(runs)
        other = names[1] if len(names) == 2 else "each other run"
        titles += [f"(k) tilt difference: {names[0]} − {other}", f"(l) input difference: {names[0]} − {other}"]
    for a, yl, t in zip(ax, ylabels, titles):
        a.set_title(t, fontsize=10, loc="left")
        a.set_ylabel(yl, fontsize=9)
        a.grid(True, alpha=0.3)
    ax[0].legend(fontsize=7, loc="upper right")  # reference, band and state set are not named by the label
    if many:  # one legend naming the runs, on the panels where they can be told apart
        for a in (ax[1], ax[8]):
            a.legend(fontsize=7, loc="best")
    for a in axs[-1]:
        a.set_xlabel("t (s)")
    md = res.metadata
    fig.suptitle(title or (f"UAM on pipe - case {md.get('case')}, solver {md.get('solver')}, N = {md.get('horizon')}, "
                           f"Ts = {md.get('ts')} s, θ0 = {md.get('theta0_deg')} deg"), fontsize=12)
    return fig


def plot_result(res: "SimulationResult", path: str | Path, title: str | None = None,
                others: Mapping[str, "SimulationResult"] | None = None) -> Path:
    """Write :func:`figure_result` to the PNG ``path``; returns the path."""
    return save_figure(figure_result(res, title, others), path, 110)


def figure_tracking(res: "SimulationResult", title: str | None = None, states: Sequence[int] | None = None,
                    units: Mapping[str, str] | None = None) -> "Figure":
    """Closed loop of any model: one panel per state (true state, its reference dashed, hard bounds red
    dotted, soft bounds orange dash-dotted, each labelled) and one per input (applied input, reference,
    bounds, always hard).

    ``states`` selects state indices (default all); ``units`` maps a state or input name to its unit for
    the y-axis label (e.g. ``{"p": "m"}``).
    """
    plt = _plt()
    units = units or {}
    sel = list(range(res.x.shape[1])) if states is None else list(states)
    nu = res.u.shape[1]
    rows = len(sel) + nu
    fig, axs = plt.subplots(rows, 1, figsize=(8, 1.9 * rows + 0.8), sharex=True, squeeze=False)
    ax = axs[:, 0]
    b = res.bounds or {}

    def label(name: str) -> str:
        return f"{name} ({units[name]})" if name in units else name

    def bounds(a: "Axes", lo: float, hi: float, soft: bool = False) -> None:
        name = "soft bound" if soft else "hard bound"
        _limit(a, lo, name, soft)
        _limit(a, hi, None if np.isfinite(lo) else name, soft)

    for a, i in zip(ax, sel):
        a.plot(res.t_states, res.x[:, i], label="state")
        if res.x_ref is not None and np.isfinite(res.x_ref[:, i]).any():
            a.plot(res.t, res.x_ref[:, i], "k--", lw=1, label="reference")
        if "x_lb" in b:
            bounds(a, b["x_lb"][i], b["x_ub"][i], bool(b["x_soft"][i]) if "x_soft" in b else False)
        a.set_ylabel(label(res.state_names[i]))
    for j in range(nu):
        a = ax[len(sel) + j]
        a.step(res.t, res.u[:, j], where="post", label="input")
        if res.u_ref is not None and np.isfinite(res.u_ref[:, j]).any():
            a.plot(res.t, res.u_ref[:, j], "k--", lw=1, label="reference")
        if "u_lb" in b:
            bounds(a, b["u_lb"][j], b["u_ub"][j])
        a.set_ylabel(label(res.input_names[j]))
    for a in ax:
        a.grid(True, alpha=0.3)
        if len(a.get_legend_handles_labels()[0]) > 1:  # a legend only where more than one line is drawn
            a.legend(fontsize=7, loc="best")
    ax[-1].set_xlabel("t (s)")
    fails = sum(1 for f in res.fallback if f)
    fig.suptitle(title or f"{res.metadata.get('model', 'closed loop')} - solver {res.metadata.get('solver')}, "
                          f"{res.t.size} steps, {fails} fallback steps", fontsize=11)
    return fig


def plot_tracking(res: "SimulationResult", path: str | Path, title: str | None = None,
                  states: Sequence[int] | None = None, units: Mapping[str, str] | None = None) -> Path:
    """Write :func:`figure_tracking` to the PNG ``path``; returns the path."""
    return save_figure(figure_tracking(res, title, states, units), path, 100)
