"""Paper-style figures of closed-loop results (matplotlib, Agg backend, PNG)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _save(plt, fig, path, dpi: int) -> Path:
    """Lay out ``fig``, write it to ``path`` (creating its folder) and close it."""
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def plot_result(res, path, title: str | None = None, others: dict | None = None) -> Path:
    """Eight panels like the paper's Figs. 5-10: theta, theta_dot (deg), the four margins, inputs, wind, time.

    ``others`` maps a label to further results drawn on the same axes (e.g. an NMPC reference).
    """
    plt = _plt()
    runs = {res.metadata.get("solver") or "ltvmpc": res}
    runs.update(others or {})
    fig, axs = plt.subplots(4, 2, figsize=(12, 12), sharex=True)
    ax = axs.ravel()
    for label, r in runs.items():
        tt = r.t_states
        ax[0].plot(tt, np.rad2deg(r.x[:, 0]), label=label)
        ax[1].plot(tt, np.rad2deg(r.x[:, 1]), label=label)
        if r.margins.shape[1] >= 4:
            ax[2].plot(r.t, r.margins[:, 0], label=f"g1 = F_n ({label})")
            ax[2].plot(r.t, r.margins[:, 1], label=f"g2 = |F_t| - tan(γs) F_n ({label})")
            ax[3].plot(r.t, r.margins[:, 2], label=f"g3 (wheel 2) ({label})")
            ax[3].plot(r.t, r.margins[:, 3], "--", label=f"g4 (wheel 3) ({label})")
        ax[4].plot(r.t, r.u[:, 0], label=label)
        ax[5].plot(r.t, r.u[:, 1], label=f"τ2 ({label})")
        ax[5].plot(r.t, r.u[:, 2], "--", label=f"τ3 ({label})")
        ax[6].plot(r.t, r.d[:, 0], label=label)
        ax[7].semilogy(r.t, 1e3 * np.maximum(r.times["total"], 1e-9), ".", ms=2, label=f"step ({label})")
    if len(runs) == 1:
        ts = res.ts
        ax[7].axhline(1e3 * ts, color="r", lw=1, label=f"Ts = {1e3 * ts:g} ms")
    ax[2].axhline(0.0, color="k", lw=0.6)
    ax[3].axhline(0.0, color="k", lw=0.6)
    labels = ["(a) θ (deg)", "(b) θ̇ (deg/s)", "(c) support margins g1 (>0), g2 (≤0) (N)",
              "(d) no-slip margins g3, g4 (≤0) (N m)", "(e) thrust F_T (N)", "(f) wheel torques (N m)",
              "(g) wind force F_D (N)", "(h) controller step time (ms)"]
    for a, lab in zip(ax, labels):
        a.set_title(lab, fontsize=10, loc="left")
        a.grid(True, alpha=0.3)
        a.legend(fontsize=7, loc="best")
    for a in axs[-1]:
        a.set_xlabel("t (s)")
    md = res.metadata
    fig.suptitle(title or (f"UAM on pipe - case {md.get('case')}, solver {md.get('solver')}, N = {md.get('horizon')}, "
                           f"Ts = {md.get('ts')} s, θ0 = {md.get('theta0_deg')} deg"), fontsize=12)
    return _save(plt, fig, path, 110)


def plot_tracking(res, path, title: str | None = None, states=None, units: dict | None = None) -> Path:
    """Closed loop of any model: one panel per state (true state, its reference dashed, bounds dotted) and
    one per input (applied input, reference, bounds), to a PNG at ``path``.

    ``states`` selects state indices (default all); ``units`` maps a state or input name to its unit for
    the y-axis label (e.g. ``{"p": "m"}``). Returns the path.
    """
    plt = _plt()
    units = units or {}
    sel = list(range(res.x.shape[1])) if states is None else list(states)
    nu = res.u.shape[1]
    rows = len(sel) + nu
    fig, axs = plt.subplots(rows, 1, figsize=(8, 1.9 * rows + 0.8), sharex=True, squeeze=False)
    ax = axs[:, 0]
    b = res.bounds or {}

    def label(name):
        return f"{name} ({units[name]})" if name in units else name

    def bounds(a, lo, hi):
        for v, lab in ((lo, "bound"), (hi, None)):
            if np.isfinite(v):
                a.axhline(v, color="r", ls=":", lw=1, label=lab)

    for a, i in zip(ax, sel):
        a.plot(res.t_states, res.x[:, i], label="state")
        if res.x_ref is not None and np.isfinite(res.x_ref[:, i]).any():
            a.plot(res.t, res.x_ref[:, i], "k--", lw=1, label="reference")
        if "x_lb" in b:
            bounds(a, b["x_lb"][i], b["x_ub"][i])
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
    return _save(plt, fig, path, 100)
