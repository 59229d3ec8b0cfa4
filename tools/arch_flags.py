"""One-off study: the riccati solver built with the portable flags (the default, ``ltvmpc.native.arch_flags``)
against the host-tuned ones (``solver_options={"specialize": "native"}``, ``ltvmpc.native.host_flags``), side
by side in one process on the same states of the UAM case 2, so that the machine's speed drifts alike for
both. Prints the median solve times, their ratio and the largest input difference.

    python tools/arch_flags.py [--horizon N] [--steps K]
"""

from __future__ import annotations

import argparse

import numpy as np

from ltvmpc.uam import uam_controller
from ltvmpc.solvers import get_backend


def compare(N: int, steps: int) -> dict:
    """Median solve times (us) of both builds over ``steps`` states, their ratio, and max |du|."""
    portable = uam_controller(2, solver=get_backend("riccati"), horizon=N, evaluation="jit")
    tuned = uam_controller(2, solver=get_backend("riccati", specialize="native"), horizon=N, evaluation="jit")
    rng = np.random.default_rng(0)
    D = np.full((N, 1), 2.0)
    tp, tt, du = [], [], 0.0
    for _ in range(steps):
        x = np.array([np.deg2rad(rng.uniform(-5, 5)), rng.uniform(-0.2, 0.2)])
        a, b = portable.step(x, D), tuned.step(x, D)
        tp.append(a.times["solve"])
        tt.append(b.times["solve"])
        du = max(du, float(np.abs(a.u - b.u).max()))
    skip = min(100, steps // 10)
    p, t = 1e6 * np.median(tp[skip:]), 1e6 * np.median(tt[skip:])
    return {"N": N, "portable_us": p, "host_tuned_us": t, "ratio": p / t, "max_du": du}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizon", type=int, nargs="+", default=[7, 100])
    ap.add_argument("--steps", type=int, default=1500)
    a = ap.parse_args()
    for N in a.horizon:
        r = compare(N, a.steps)
        print(f"N = {N}: portable {r['portable_us']:.1f} us, host-tuned {r['host_tuned_us']:.1f} us, ratio "
              f"{r['ratio']:.2f}, max |du| {r['max_du']:.1e}")


if __name__ == "__main__":
    main()
