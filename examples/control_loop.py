"""A 50 Hz control loop in real time: the step's latency, with and without warm() before each tick.
=================================================================================================

A pendulum (angle ``phi`` in rad, rate ``omega`` in rad/s, torque ``tau`` in N m, a constant disturbance
torque of 0.3 N m) swings up to 0.8 rad and holds there, with the controller stepping at the ticks of a
real 20 ms clock: the loop sleeps until each tick, steps, applies the input to the plant (here the model
itself) and sleeps again, as a control loop does. The loop runs twice, the same way: once plainly, once
calling ``ctrl.warm()`` a fraction of a millisecond before each tick (:meth:`ltvmpc.LTVMPC.warm`).

While the loop sleeps, the CPU's caches serve other work, so a plain step reloads the controller's code
and data from memory; on a shared or virtual machine that makes it several times slower than back to
back. ``warm()`` runs the step once more on the last step's data just before the tick and changes nothing
the next step reads: both runs apply exactly the same inputs, and only the time from the tick to the
input differs. The figure shows the angle of both runs and the time of every step; the printed summary
gives the medians and 99th percentiles. The numbers are this machine's, as it was while the script ran.

Run:  python examples/control_loop.py [--duration 4] [--lead-ms 0.3] [--json loop.json] [--plot loop.png]
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from ltvmpc import LTVMPC, ConfigurationError, Model

X_REF = np.array([0.8, 0.0])  # rad, rad/s
D = np.array([0.3])  # N m


class Pendulum(Model):
    """``x = [phi, omega]`` (rad, rad/s), ``u = [tau]`` (N m), ``d = [disturbance torque]`` (N m); phi = 0
    hangs down. ``f_symbolic`` lets ``evaluation="jit"`` compile its stage function to C."""

    def __init__(self):
        super().__init__(nx=2, nu=1, nd=1, ts=0.02, u_lb=[-4.0], u_ub=[4.0], x_lb=[-np.inf, -3.0],
                         x_ub=[np.inf, 3.0], state_names=["phi", "omega"], input_names=["tau"])

    def f(self, x, u, d):
        return np.array(self.f_symbolic(x, u, d, np), dtype=float)

    def f_symbolic(self, x, u, d, ops):  # J phi_dd = -m g l sin(phi) - b omega + tau + d
        return [x[1], (-1.0 * 9.81 * 0.5 * ops.sin(x[0]) - 0.1 * x[1] + u[0] + d[0]) / 0.5]


def make_controller() -> LTVMPC:
    """The fastest step: ``riccati`` with the stage function compiled to C (one native call per step)."""
    return LTVMPC(Pendulum(), horizon=20, Q=[20.0, 0.5], R=[0.05], solver="riccati", evaluation="jit",
                  native_step=True)


def loop(ctrl: LTVMPC, ticks: int, lead: float | None) -> dict:
    """``ticks`` steps at the ticks of a real ``ctrl.model.ts`` clock from rest, the plant being the model;
    with ``lead`` (s), ``ctrl.warm()`` that long before each tick. Returns ``{t, phi, u, step_us, late_us,
    warm_us}``: per tick the time (s), the angle before the step (rad), the applied torque (N m), the step's
    time (``plan.times["total"]``, us), how late the step started after its tick (us, the sleep's wake-up)
    and the warm call's time (us; empty without ``lead``)."""
    model, ts = ctrl.model, ctrl.model.ts
    ctrl.reset()
    x = np.zeros(2)
    out: dict = {k: [] for k in ("t", "phi", "u", "step_us", "late_us", "warm_us")}
    tick = time.perf_counter()
    for k in range(ticks):
        tick += ts
        if lead is not None:
            time.sleep(max(0.0, tick - lead - time.perf_counter()))
            w0 = time.perf_counter()
            ctrl.warm()
            out["warm_us"].append(1e6 * (time.perf_counter() - w0))
        time.sleep(max(0.0, tick - time.perf_counter()))
        out["late_us"].append(1e6 * (time.perf_counter() - tick))
        plan = ctrl.step(x, D, x_ref=X_REF)
        out["t"].append(k * ts)
        out["phi"].append(float(x[0]))
        out["u"].append(plan.u.copy())
        out["step_us"].append(1e6 * plan.times["total"])
        x = model.step(x, plan.u, D)
    return {k: np.array(v) for k, v in out.items()}


def run(duration: float = 4.0, lead_ms: float = 0.3) -> dict:
    """Both loops, plain then warmed, ``duration`` s each. Returns ``{"plain": loop, "warmed": loop,
    "lead_ms", "same_inputs"}``."""
    ctrl = make_controller()
    if not 0.0 <= lead_ms < 1e3 * ctrl.model.ts:
        raise ConfigurationError(f"lead_ms must be at least 0 and below the sample time "
                                 f"({1e3 * ctrl.model.ts:g} ms), got {lead_ms!r}")
    ticks = max(1, int(round(duration / ctrl.model.ts)))
    plain = loop(ctrl, ticks, None)
    warmed = loop(ctrl, ticks, 1e-3 * lead_ms)
    return {"plain": plain, "warmed": warmed, "lead_ms": lead_ms,
            "same_inputs": bool(np.array_equal(plain["u"], warmed["u"]))}


def summary(res: dict, skip: int = 5) -> dict:
    """Medians and 99th percentiles (us) of the step and of the warm call, the first ``skip`` ticks left out
    (the first steps' caches are cold for reasons of their own: code not yet run)."""
    s = {"lead_ms": res["lead_ms"], "same_inputs": res["same_inputs"]}
    for name in ("plain", "warmed"):
        r = res[name]
        s[name] = {"step_median_us": float(np.median(r["step_us"][skip:])),
                   "step_p99_us": float(np.percentile(r["step_us"][skip:], 99)),
                   "late_median_us": float(np.median(r["late_us"][skip:]))}
        if len(r["warm_us"]):
            s[name]["warm_median_us"] = float(np.median(r["warm_us"][skip:]))
    return s


def plot(res: dict, path: str) -> None:
    """Angle against its reference for both loops (top) and every step's time on a log scale (bottom)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    s = summary(res)
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for name, style in (("plain", "-"), ("warmed", "--")):
        r = res[name]
        ax1.plot(r["t"], r["phi"], style, label=f"{name} loop")
        ax2.semilogy(r["t"], r["step_us"], ".", ms=3,
                     label=f"{name}: median {s[name]['step_median_us']:.0f} us, p99 {s[name]['step_p99_us']:.0f} us")
    ax1.axhline(X_REF[0], color="k", lw=0.8, ls=":", label="reference")
    ax1.set_ylabel("phi (rad)")
    ax1.set_title(f"The same inputs in both loops: {res['same_inputs']}")
    ax1.legend(loc="lower right")
    ax2.set_ylabel("step time (us)")
    ax2.set_xlabel("time (s)")
    ax2.set_title(f"Step time at each 20 ms tick, warm() {res['lead_ms']:g} ms before the tick or not")
    ax2.legend(loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=(__doc__ or "").strip().split("\n")[0] or None)
    ap.add_argument("--duration", type=float, default=4.0, help="real time of each loop (s)")
    ap.add_argument("--lead-ms", type=float, default=0.3, help="warm() this long before each tick (ms)")
    ap.add_argument("--json", default=None, help="write the summary as JSON to this path")
    ap.add_argument("--plot", default=None, help="write a PNG of the angle and the step times")
    a = ap.parse_args(argv)
    if not a.duration > 0.0:
        ap.error(f"--duration must be a positive number of seconds, got {a.duration:g}")
    try:
        res = run(a.duration, a.lead_ms)
    except ConfigurationError as exc:
        ap.error(f"--lead-ms: {exc}")
    s = summary(res)
    for name in ("plain", "warmed"):
        v = s[name]
        extra = f", warm() itself {v['warm_median_us']:.0f} us" if "warm_median_us" in v else ""
        print(f"{name:>6} loop: step median {v['step_median_us']:.1f} us, p99 {v['step_p99_us']:.1f} us, woke "
              f"{v['late_median_us']:.0f} us after the tick (median){extra}")
    print(f"same inputs in both loops: {s['same_inputs']}")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(s, fh, indent=2)
        print(f"wrote {a.json}")
    if a.plot:
        plot(res, a.plot)
        print(f"wrote {a.plot}")
    return s


if __name__ == "__main__":
    main(sys.argv[1:])
