"""Paper-style figures of closed-loop results (matplotlib, Agg backend, PNG)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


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
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
