"""Reproduce the README's measurements of the ``riccati`` backend (section *Solvers*).

    python examples/riccati_checks.py            # ~15 s
    python examples/riccati_checks.py --jit      # also the jit stage function at N = 7, 100 and 400
    python examples/riccati_checks.py --random   # also the polish on seeded random problems

Prints:

* iterations on the QPs of closed loops of cases 1 and 2 at N = 7, 25 and 100 (every third step of 3 s
  runs, 1.5 s at N = 100), from the default start with and without the polish, from each retry start
  alone, from ``lam = 1, t >= 1``, and with the shifted previous solution as primal start; and the first
  input's distance to a tight solve with and without the polish;
* factorisations per step on a case-2 closed loop (N = 7, 2 s) with and without the polish;
* with ``--random``: the polish against ``polish=0`` on the QPs of 60 seeded random problems' closed loops
  (iterations, failures from the default start alone, the first input against a tight solve);
* the cart-pole example (``examples/cartpole.py``) with ``refine=0`` and with the default refinement, both with
  ``polish=0`` (the interior point alone), then with the defaults: failed steps, and the dual residual on the
  steps that failed without refinement;
* the time of one call of the compiled solver at N = 7 and 100 (median over repeats, including the
  ctypes call) with and without refinement;
* the generic feasibility check (``Backend.violation``) against stacking the polygon rows under the QP's
  rows on every step, on fresh QPs at N = 7 and 100;
* the time to compile the solver into an empty cache, and the case-1 first-step QP solved by ProxQP,
  Clarabel, PIQP and riccati;
* with ``--jit``: the construction time of a controller with the jit stage function at N = 7, 100 and 400
  (into an empty cache), and the function's call time against CasADi's virtual machine.
"""

from __future__ import annotations

import argparse
import sys
import time
import timeit
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from ltvmpc import get_backend  # noqa: E402
from ltvmpc.plant import Plant  # noqa: E402
from ltvmpc.simulation import simulate  # noqa: E402
from ltvmpc.uam import run_uam, uam_controller, uam_scenario  # noqa: E402
from ltvmpc.solvers.riccati import RETRY_STARTS, riccati_solve  # noqa: E402


#: a tight solve of the interior point alone, the reference for the first inputs
TIGHT = {"tol": 1e-12, "tol_gap": 1e-15, "polish": 0}


def _first_input(args, z):
    """Stage 0's inputs ``u_0`` of a stage solution ``z`` of the stage problem ``args`` (x0, A, B, ...)."""
    nx, nu = args[1].shape[1], args[2].shape[2]
    return z.reshape(-1)[nx:nx + nu]


def _recorded(case, N):
    """The substituted stage problems (and warm starts as stage vectors) of one riccati closed loop."""
    # (the Python step: the native step solves without the backend's Python entry point that records here)
    c = uam_controller(case, solver="riccati", horizon=N, native_step=False)
    be, out, orig = c.backend, [], c.backend._solve
    be.warm_start = True  # so that the controller passes the shifted plan it would give a warm-starting solver

    def spy(qp, iv):
        sol = orig(qp, iv)
        out.append((be._map.substituted(qp), None if iv is None else be._map.stages(iv)))
        return sol
    be._solve = spy
    run_uam(c, uam_scenario(case, duration=3.0 if N < 100 else 1.5))
    return out[::3]


def iterations():
    print("iterations on recorded QPs (mean / max, failures)")
    data = {(case, N): _recorded(case, N) for case in (1, 2) for N in (7, 25, 100)}
    runs = ([("default start", {}, False), ("default start, polish=0", {"polish": 0}, False)]
            + [(f"start mu0={m:g}, t_min={t:g}", {"mu0": m, "t_min": t}, False) for m, t in RETRY_STARTS]
            + [("start lam=1, t_min=1", {"mu0": 0.0, "t_min": 1.0}, False), ("default start, warm primal", {}, True)])
    n = sum(len(v) for v in data.values())
    for label, opts, warm in runs:
        its, fails = [], 0
        for lst in data.values():
            for args, z0 in lst:
                _, st, info = riccati_solve(*args, opts, z0 if warm else None)
                its.append(info[0])
                fails += st != 0
        print(f"  {label:<32} {np.mean(its):5.2f} / {max(its):3.0f}   failures {fails} of {n}")
    recorded = [args for lst in data.values() for args, _ in lst]
    tight = [riccati_solve(*args, TIGHT) for args in recorded]
    for label, opts in (("default", {}), ("polish=0", {"polish": 0})):
        err = 0.0
        for args, (zt, st_t, _) in zip(recorded, tight):
            z, st, _ = riccati_solve(*args, opts)
            if st == 0 and st_t == 0:
                err = max(err, float(np.abs(_first_input(args, z) - _first_input(args, zt)).max()))
        print(f"  first input against a tight solve (tol 1e-12, polish=0), {label:<8}: max |du| {err:.1e}")
    return data


def closed_loop():
    """Factorisations per step on a case-2 closed loop (N = 7, 2 s), with the polish and without."""
    print("case-2 closed loop, N = 7, 2 s: factorisations per step (mean / median / max)")
    for polish in (1, 0):
        ctrl = uam_controller(2, solver="riccati", solver_options={"polish": polish})
        its = []
        step = ctrl.step

        def counted(*args, step=step, its=its, **kw):
            plan = step(*args, **kw)
            its.append(plan.solver_iterations)
            return plan
        ctrl.step = counted
        run_uam(ctrl, uam_scenario(2, duration=2.0))
        print(f"  polish={polish}: {np.mean(its):.2f} / {np.median(its):.0f} / {max(its)}")


def random_problems(seeds: int = 60, steps: int = 20):
    """The polish on the QPs of seeded random problems (solvers_bench.random_problems, ``steps``
    closed-loop steps each): iterations, failures (from the default start alone, no retries) and the first
    input's distance to a tight solve, relative to the input's size."""
    import warnings

    from ltvmpc.exceptions import LTVMPCError
    from solvers_bench.random_problems import controller, draw
    qps = []
    for seed in range(seeds):
        p = draw(seed)
        try:
            c = controller(p, "riccati")
        except LTVMPCError:
            continue
        be, orig = c.backend, c.backend._solve

        def spy(qp, iv, be=be, orig=orig):
            sol = orig(qp, iv)
            qps.append(be._map.substituted(qp))
            return sol
        be._solve = spy
        x = p.x0.copy()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for _ in range(steps):
                x = p.model.step(x, c.step(x).u, np.zeros(0))
                if not np.isfinite(x).all() or np.abs(x).max() > 1e6:
                    break
    tight = [riccati_solve(*a, TIGHT) for a in qps]
    print(f"random problems ({seeds} seeds x {steps} steps, {len(qps)} QPs): iterations mean / max, failures, "
          "max relative |du| against a tight solve")
    ok = {}
    for polish in (1, 0):
        its, err, ok[polish] = [], 0.0, []
        for a, (zt, st_t, _) in zip(qps, tight):
            z, st, info = riccati_solve(*a, {"polish": polish})
            its.append(info[0])
            ok[polish].append(st == 0)
            if st == 0 and st_t == 0:
                u, ut = _first_input(a, z), _first_input(a, zt)
                err = max(err, float(np.abs(u - ut).max() / (1.0 + np.abs(ut).max())))
        print(f"  polish={polish}: {np.mean(its):5.2f} / {max(its):3.0f}   failures {len(qps) - sum(ok[polish])}   "
              f"|du| {err:.1e}")
    lost = sum(b and not a for a, b in zip(ok[1], ok[0]))
    print(f"  QPs that converge with polish=0 and fail with the polish: {lost}")


def cartpole():
    import cartpole as cp
    print("cart-pole example (N = 20, 4-D terminal box)")
    hard = []
    # the refinement serves the interior point's last iterations, which the polish (default) mostly skips: it is
    # compared with polish=0, then the defaults run
    for refine, polish in ((0, 0), (3, 0), (3, 1)):
        ctrl = cp.make_controller(get_backend("riccati", refine=refine, polish=polish))
        be, orig, bad = ctrl.backend, ctrl.backend.solve, []

        def spy(qp, iv=None, be=be, orig=orig, bad=bad):
            sol = orig(qp, iv)
            if not sol.ok:
                bad.append(qp)
            return sol
        be.solve = spy
        res = simulate(ctrl, Plant(cp.CartPole(), substeps=10), [0.0, 0.0, 0.4, 0.0], 250)
        fails = sum(bool(f) for f in res.fallback)
        label = f"refine={refine}" if not polish else f"defaults (refine={refine}, polish=1)"
        print(f"  {label}: failed steps {fails} of {len(res.fallback)}, final |phi| {abs(res.x[-1, 2]):.2e} rad")
        if refine == 0:
            hard = bad
    for qp in hard:
        line = []
        for refine in (0, 3):
            b = get_backend("riccati", refine=refine, polish=0)
            sol = b.solve(qp)
            line.append(f"refine={refine}: {sol.status.split(';')[0]}"
                        + (f", dual residual {sol.info['dual_residual']:.1e}" if sol.ok else ""))
        others = ", ".join(f"{n}: {get_backend(n).solve(qp).status}" for n in ("qpsolvers:proxqp", "qpsolvers:clarabel"))
        print("  a step that failed without refinement -", "; ".join(line), "|", others)


def solve_times(data):
    print("one call of the compiled solver (median, us)")
    for N in (7, 100):
        args = data[(2, N)][len(data[(2, N)]) // 2][0]
        row = []
        for refine in (0, 3):
            t = timeit.repeat(lambda: riccati_solve(*args, {"refine": refine}), number=20, repeat=15)
            row.append(f"refine={refine}: {1e6 * np.median(t) / 20:7.1f}")
        print(f"  N = {N:3d}  " + "   ".join(row))


def violation_check():
    print("feasibility check of a returned solution (median, us per QP, fresh QPs)")
    for N in (7, 100):
        c = uam_controller(2, solver="piqp", horizon=N)
        be = c.backend
        x = run_uam(c, uam_scenario(2, duration=0.3)).x[-1]
        fresh = lambda: c.next_qp(x, np.full((N, 1), 2.0))  # a new QP object each time (no cached rows)
        z = get_backend("piqp").solve(fresh()).z

        def stacked(q):
            G, h, _ = q.linear_part(be.polygon_facets)
            return q.linear_violation(z, G, h)
        row = []
        for label, f in (("stacked rows", stacked), ("Backend.violation", lambda q: be.violation(q, z))):
            ts = []
            for _ in range(200):
                q = fresh()
                t0 = time.perf_counter()
                f(q)
                ts.append(time.perf_counter() - t0)
            row.append(f"{label}: {1e6 * np.median(ts):6.1f}")
        print(f"  N = {N:3d}  " + "   ".join(row))


def jit_builds():
    import os
    import tempfile
    print("jit stage function (the one-stage function mapped over the horizon, -O3): construction time of a "
          "controller into an empty cache (s) and call time (us, median), against CasADi's virtual machine on "
          "the written-out graph (evaluation='compiled')")
    old_cache = os.environ.get("LTVMPC_CACHE")
    for N in (7, 100, 400):
        with tempfile.TemporaryDirectory() as cache:
            os.environ["LTVMPC_CACHE"] = cache
            try:
                t0 = time.perf_counter()
                c = uam_controller(2, solver="piqp", horizon=N, evaluation="jit")
                build = time.perf_counter() - t0
            finally:
                _restore_cache(old_cache)
        vm = uam_controller(2, solver="piqp", horizon=N, evaluation="compiled")
        f_jit, f_vm = c.compiled.stage_fn, vm.compiled.stage_fn
        call = lambda f: 1e6 * np.median(timeit.repeat(f.eval, number=200, repeat=9)) / 200
        print(f"  N = {N:3d}: construction {build:5.2f} s, call {call(f_jit):6.1f} us "
              f"(CasADi VM {call(f_vm):6.1f} us)")


def first_step_qp():
    """The case-1 first-step QP of the tests (ellipse out of reach, slacks active): each solver against ProxQP."""
    from ltvmpc import LTVMPC
    from ltvmpc.uam import UAMPipeModel
    from ltvmpc.stages import linearize_stages
    print("case-1 first-step QP, N = 7: max |z - z_ProxQP|, objective")
    ctrl = LTVMPC(UAMPipeModel(), 7, Q=np.diag([0.5, 0.04]), R=np.diag([0.1, 0.2, 0.2]), sigma=0.15, beta=1.1, solver="piqp")
    x, D = np.array([np.deg2rad(25), 0.0]), np.full((7, 1), 2.86)
    refs = ctrl.references()
    Xb, Ub, _ = ctrl.trajectory(x, refs)
    qp = ctrl.qp.assemble(linearize_stages(ctrl.model, x, Xb, Ub, D), refs)
    ref = get_backend("qpsolvers:proxqp").solve(qp).z
    for name in ("qpsolvers:proxqp", "qpsolvers:clarabel", "qpsolvers:piqp", "riccati"):
        z = get_backend(name).solve(qp).z
        print(f"  {name:<20} {np.abs(z - ref).max():.1e}   {qp.objective(z):.10f}")


def _restore_cache(value):
    import os
    if value is None:
        os.environ.pop("LTVMPC_CACHE", None)
    else:
        os.environ["LTVMPC_CACHE"] = value


def compile_time():
    import os
    import tempfile
    from ltvmpc.solvers import riccati_lib
    old_cache = os.environ.get("LTVMPC_CACHE")
    with tempfile.TemporaryDirectory() as cache:
        os.environ["LTVMPC_CACHE"] = cache
        saved, riccati_lib.LIBRARIES = riccati_lib.LIBRARIES, {}
        try:
            t0 = time.perf_counter()
            riccati_lib.library(2, 4)
            print(f"compiling the solver into an empty cache: {time.perf_counter() - t0:.1f} s")
        finally:
            riccati_lib.LIBRARIES = saved
            _restore_cache(old_cache)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jit", action="store_true", help="also time the jit builds at N = 100 and 400")
    ap.add_argument("--random", action="store_true", help="also the polish on 60 seeded random problems")
    a = ap.parse_args(argv)
    compile_time()
    first_step_qp()
    data = iterations()
    closed_loop()
    if a.random:
        random_problems()
    cartpole()
    solve_times(data)
    violation_check()
    if a.jit:
        jit_builds()


if __name__ == "__main__":
    main()
