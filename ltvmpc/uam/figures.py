"""The paper's figure of a UAM run (the layout of its Figs. 5-10), one run or several overlaid.

:func:`figure_uam` returns the :class:`matplotlib.figure.Figure` (for inspection, notebooks and tests),
:func:`plot_uam` writes it (PNG or any format matplotlib writes). The conventions are those of
:mod:`ltvmpc.plotting` (units on every axis, limits red dotted, references black dashed).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Mapping

import numpy as np

from ..plotting import bounds_near, limit_line, pyplot, save_figure
from .metrics import SETTLE_BAND_DEG

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from ..result import SimulationResult


def figure_uam(res: "SimulationResult", title: str | None = None,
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
    plt = pyplot()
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
        limit_line(ax[0], float(np.rad2deg(b["x_ub"][0])), "limits (state set; bounds below)")
        limit_line(ax[0], float(np.rad2deg(b["x_lb"][0])))
    for a in ax[2:5]:
        limit_line(a, 0.0)
    notes = {5: "", 6: ""}
    if "u_ub" in b:
        for n, j, unit in ((5, 0, "N"), (6, 1, "N m")):
            data = np.concatenate([r.u[:, j:j + 1 + (n == 6)].ravel() for r in runs.values()])
            notes[n] = bounds_near(ax[n], float(b["u_lb"][j]), float(b["u_ub"][j]), data, unit)
    limit_line(ax[8], 1e3 * res.ts)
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


def plot_uam(res: "SimulationResult", path: str | Path, title: str | None = None,
             others: Mapping[str, "SimulationResult"] | None = None) -> Path:
    """Write :func:`figure_uam` to the PNG ``path``; returns the path."""
    return save_figure(figure_uam(res, title, others), path, 110)
