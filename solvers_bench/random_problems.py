"""Seeded random MPC problems: every backend's first step against an exact reference on the same QP, and
closed loops on the simulated plant.

``python -m solvers_bench random --json docs/_data/random.json`` runs the documented set (300 problems, 30
closed loops per backend); ``tests/test_random_problems.py`` runs a fast subset by default and the larger
set under ``-m slow``.

A problem (:func:`draw`, fully determined by its seed) is a linear model ``x+ = A x + B u`` with ``nx`` in
1..8 states, ``nu`` in 1..4 inputs and a horizon ``N`` in 3..60; input bounds always, state bounds on some
states (hard or soft), 0-3 random path rows ``c'x + d'u <= h`` (hard or soft), random diagonal weights. Two
families of dynamics:

* ``"random"``: ``A`` has spectral radius in [0.5, 1.3] (unstable ones included); in about one problem of six
  one state is weakly controllable (its row of ``B`` scaled by 1e-6 to 1e-2);
* ``"weak-unstable"`` (about one problem in five with ``nx >= 2``): one *unstable* mode (eigenvalue 1.02 to
  1.15) that the inputs reach only through a gain of 1e-5 to 1e-2, the other modes stable, in random
  coordinates, starting where the bounded inputs can still hold the mode. Its DARE terminal weight has a
  condition number from about 1e4 up to 1e12, so these are the feasible, badly conditioned problems.

Every weak-unstable problem and about one other in six has a soft terminal ellipse (``beta``). The
reference is Clarabel with tight tolerances on the QP each backend solves: the QP itself for a backend that
takes cones, and the QP with the ellipse replaced by its inscribed polygon (:func:`polygon_qp`) for the
others. Per backend the suite records: exceptions that escaped, inputs applied outside the box, hard-row
violations on the plant at states where a feasible input exists, fallbacks on feasible QPs (split by whether
the terminal weight's condition number is below 1e8), and the first input's distance to the reference.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from ltvmpc import LTVMPC, ConditioningWarning, ConfigurationError, Model
from ltvmpc.qp import ConicQP
from ltvmpc.solvers import Backend, QPSolution, get_backend

BACKENDS = ("riccati", "piqp", "clarabel", "daqp", "osqp", "proxsuite")
#: backends that must not fall back on a feasible, well-conditioned problem
STRICT = ("riccati", "piqp", "clarabel", "daqp")
#: ``(backend, seed)`` of the documented set where a strict backend still fails the first step of a feasible,
#: well-conditioned problem (shown on the docs' robustness page; the slow test fails when this list is not
#: exactly what the run finds): none
KNOWN_FAILURES: tuple[tuple[str, int], ...] = ()
COND_LIMIT = 1e8
REFERENCE = {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10, "max_iter": 500}


class RandomLinearModel(Model):
    """``x+ = A x + B u`` with input bounds, state bounds and path rows ``C x + D u <= h``."""

    def __init__(self, A: np.ndarray, B: np.ndarray, u_b: np.ndarray, x_b: np.ndarray, soft_x: np.ndarray,
                 C: np.ndarray, D: np.ndarray, h: np.ndarray, soft_rows: np.ndarray) -> None:
        self.A, self.B, self.C, self.D, self.h = A, B, C, D, h
        nx, nu = B.shape
        super().__init__(nx=nx, nu=nu, nd=0, ts=0.1, u_lb=-u_b, u_ub=u_b, x_lb=-x_b, x_ub=x_b,
                         soft_state_bounds=soft_x, constraint_names=[f"row{i}" for i in range(h.size)],
                         soft_constraints=soft_rows)

    def step(self, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        return self.A @ np.asarray(x, float) + self.B @ np.asarray(u, float)

    def step_symbolic(self, x: Any, u: Any, d: Any, ops: Any) -> list:
        return [sum(self.A[i, j] * x[j] for j in range(self.nx)) + sum(self.B[i, j] * u[j] for j in range(self.nu))
                for i in range(self.nx)]

    def constraints(self, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        return self.C @ np.asarray(x, float) + self.D @ np.asarray(u, float) - self.h

    def constraints_symbolic(self, x: Any, u: Any, d: Any, ops: Any) -> list:
        return [sum(self.C[r, j] * x[j] for j in range(self.nx)) + sum(self.D[r, j] * u[j] for j in range(self.nu))
                - self.h[r] for r in range(self.h.size)]


@dataclass
class RandomProblem:
    """One drawn problem: the model, the controller settings and the initial state."""

    seed: int
    model: RandomLinearModel
    horizon: int
    Q: np.ndarray
    R: np.ndarray
    x0: np.ndarray
    weak: bool
    #: terminal ellipse level (None: no ellipse)
    beta: float | None = None
    family: str = "random"


def draw(seed: int, max_nx: int = 8, max_nu: int = 4, max_N: int = 60) -> RandomProblem:
    """The problem of ``seed`` (sizes capped by ``max_*`` for the fast subset)."""
    rng = np.random.default_rng(seed)
    nx, nu = int(rng.integers(1, max_nx + 1)), int(rng.integers(1, max_nu + 1))
    N = int(rng.integers(3, max_N + 1))
    A = rng.standard_normal((nx, nx))
    rho = max(abs(np.linalg.eigvals(A)).max(), 1e-9)
    A *= rng.uniform(0.5, 1.3) / rho
    B = rng.standard_normal((nx, nu))
    weak = bool(rng.random() < 1 / 6)
    if weak:  # one state nearly uncontrollable: its row of B scaled by 1e-6..1e-2
        B[rng.integers(nx)] *= 10.0 ** rng.uniform(-6.0, -2.0)
    u_b = rng.uniform(0.5, 5.0, nu)
    x_b = np.where(rng.random(nx) < 0.5, rng.uniform(1.0, 10.0, nx), np.inf)
    soft_x = rng.random(nx) < 0.5
    ng = int(rng.integers(0, 4))
    C, D = rng.standard_normal((ng, nx)), rng.standard_normal((ng, nu))
    h = rng.uniform(0.5, 3.0, ng)
    soft_rows = rng.random(ng) < 0.5
    model = RandomLinearModel(A, B, u_b, x_b, soft_x, C, D, h, soft_rows)
    x0 = np.clip(rng.standard_normal(nx) * 2.0, -0.8 * x_b, 0.8 * x_b)
    Q, R = np.diag(rng.uniform(0.1, 10.0, nx)), np.diag(rng.uniform(0.01, 1.0, nu))
    # (a second stream for the family and the ellipse, so that the "random" problems keep their draws)
    rng2 = np.random.default_rng([seed, 2])
    family, beta = "random", None
    if nx >= 2 and rng2.random() < 0.2:
        family, weak = "weak-unstable", True
        A, B, x0 = _weak_unstable(rng2, nx, nu, u_b, x_b)
        model = RandomLinearModel(A, B, u_b, x_b, soft_x, C, D, h, soft_rows)
    if family == "weak-unstable" or rng2.random() < 1 / 6:
        beta = float(rng2.uniform(0.5, 5.0))
    return RandomProblem(seed, model, N, Q, R, x0, weak, beta, family)


def _weak_unstable(rng: np.random.Generator, nx: int, nu: int, u_b: np.ndarray,
                   x_b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(A, B, x0)``: stable modes plus one unstable mode ``lam`` reached through a gain of 1e-5..1e-2, in
    random coordinates ``x = T xi``; the mode starts at a quarter of what the bounded inputs can hold
    (``(lam - 1) |xi_w| <= |b_w| u_b``) so that the problem is feasible."""
    As = rng.standard_normal((nx - 1, nx - 1))
    As *= rng.uniform(0.3, 0.95) / max(abs(np.linalg.eigvals(As)).max(), 1e-9)
    lam = rng.uniform(1.02, 1.15)
    Am = np.zeros((nx, nx))
    Am[:-1, :-1], Am[-1, -1] = As, lam
    Bm = rng.standard_normal((nx, nu))
    Bm[-1] *= 10.0 ** rng.uniform(-5.0, -2.0)
    T = np.linalg.qr(rng.standard_normal((nx, nx)))[0] @ np.diag(rng.uniform(0.5, 2.0, nx))
    Ti = np.linalg.inv(T)
    xi = rng.standard_normal(nx)
    hold = float(np.abs(Bm[-1]) @ u_b) / (lam - 1.0)
    xi[-1] = 0.25 * hold * rng.uniform(-1.0, 1.0)
    x0 = np.clip(T @ xi, -0.8 * x_b, 0.8 * x_b)
    return T @ Am @ Ti, T @ Bm, x0


class Recorder(Backend):
    """Forwards to a real backend and keeps the last QP, so that a failed step can be checked against the
    reference on the very QP it failed on."""

    def __init__(self, inner: Backend) -> None:
        self.inner = inner
        for attr in ("name", "native_cones", "path", "warm_start", "formulations", "polygon_facets",
                     "stage_coupling"):
            if hasattr(inner, attr):
                setattr(self, attr, getattr(inner, attr))
        self.last: ConicQP | None = None

    def set_time_budget(self, seconds: float | None) -> None:
        self.inner.set_time_budget(seconds)

    def prepare(self, layout: Any) -> None:
        self.inner.prepare(layout)

    def reset(self) -> None:
        self.inner.reset()

    def solve(self, qp: ConicQP, initvals: np.ndarray | None = None) -> QPSolution:
        self.last = qp
        return self.inner.solve(qp, initvals)


def reference(qp: ConicQP) -> QPSolution:
    """The exact reference on ``qp``: Clarabel with tight tolerances."""
    return get_backend("clarabel", **REFERENCE).solve(qp)


def controller(p: RandomProblem, solver: str | Backend) -> LTVMPC:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConditioningWarning)  # (recorded through cond(P) instead)
        return LTVMPC(p.model, horizon=p.horizon, Q=p.Q, R=p.R, beta=p.beta, solver=solver, evaluation="numpy")


def polygon_qp(qp: ConicQP, facets: int) -> ConicQP:
    """``qp`` with every cone replaced by its inscribed polygon of ``facets`` facets: the QP a backend
    without cones solves (its exact reference)."""
    G, h, _ = qp.linear_part(facets)
    return ConicQP(qp.P, qp.q, qp.A, qp.b, G, h, qp.lb, qp.ub, [], None)


def first_step(p: RandomProblem, backends: tuple[str, ...] = BACKENDS) -> dict:
    """Every backend's first step against the reference on the same QP: ``{backend: {ok, du, escaped}}``
    plus ``feasible`` and ``cond_P``."""
    out: dict[str, Any] = {}
    ref_ctrl = controller(p, "clarabel")
    out["cond_P"] = float(np.linalg.cond(ref_ctrl.P))
    qp = ref_ctrl.next_qp(p.x0)
    exact = reference(qp)
    out["feasible"] = exact.ok
    polygons: dict[int, QPSolution] = {}
    for name in backends:
        rec: dict[str, Any] = {"escaped": None}
        try:
            ctrl = controller(p, name)
            sol = ctrl.backend.solve(qp)
            rec["ok"] = sol.ok
            ref, facets = exact, ctrl.backend.polygon_facets
            if qp.cones and not ctrl.backend.native_cones:
                if facets not in polygons:
                    polygons[facets] = reference(polygon_qp(qp, facets))
                ref = polygons[facets]
            if sol.ok and ref.ok and sol.z is not None and ref.z is not None:
                u, u_ref = ctrl.qp.unpack(sol.z)[1][0], ctrl.qp.unpack(ref.z)[1][0]
                rec["du"] = float(np.abs(u - u_ref).max() / (1.0 + np.abs(u_ref).max()))
        except ConfigurationError as exc:  # a clear refusal at construction, not an escape
            rec["refused"] = str(exc)
        except Exception as exc:  # noqa: BLE001 - recorded: the suite's first claim is that none escapes
            rec["escaped"] = f"{type(exc).__name__}: {exc}"
        out[name] = rec
    return out


def closed_loop(p: RandomProblem, name: str, steps: int = 50) -> dict:
    """``steps`` closed-loop steps of ``name`` on the plant ``x+ = A x + B u``: fallbacks (on QPs the
    reference solves, and in total), inputs outside the box, hard violations where a feasible input
    existed, and whether an exception escaped."""
    out: dict[str, Any] = {"escaped": None, "fallbacks_feasible": 0, "fallbacks": 0, "outside_box": 0,
                           "hard_violation_feasible": 0.0, "causes": []}
    try:
        rec = Recorder(get_backend(name))
        ctrl = controller(p, rec)
        model = p.model
        x = p.x0.copy()
        for _ in range(steps):
            plan = ctrl.step(x)
            u = plan.u
            if np.any(u < model.u_lb - 1e-9) or np.any(u > model.u_ub + 1e-9) or not np.isfinite(u).all():
                out["outside_box"] += 1
            feasible = None
            if plan.fallback:
                out["fallbacks"] += 1
                feasible = rec.last is not None and reference(rec.last).ok
                if feasible:
                    out["fallbacks_feasible"] += 1
                    out["causes"].append(plan.fallback[:160])
            g = model.constraints(x, u, np.zeros(0))
            hard = ~np.asarray(model.soft_constraints, bool)
            v = float(np.max(g[hard], initial=0.0))
            if v > 1e-6 and "no input meets the hard rows" not in plan.fallback:
                out["hard_violation_feasible"] = max(out["hard_violation_feasible"], v)
            x = model.step(x, u, np.zeros(0))
            if not np.isfinite(x).all() or np.abs(x).max() > 1e6:
                break  # (an unstable plant that left every bound: the rest says nothing more)
    except ConfigurationError as exc:
        out["refused"] = str(exc)
    except Exception as exc:  # noqa: BLE001
        out["escaped"] = f"{type(exc).__name__}: {exc}"
    return out


def run(n_problems: int = 300, n_loops: int = 30, steps: int = 50, backends: tuple[str, ...] = BACKENDS,
        fast: bool = False, progress: bool = False) -> dict:
    """The suite: ``n_problems`` first steps and ``n_loops`` closed loops per backend. Returns the summary
    ``{backends: {name: counts}, problems, loops, ...}`` that the docs' page shows."""
    caps = dict(max_nx=4, max_nu=2, max_N=15) if fast else {}
    counts = {b: {"escaped": 0, "refused": 0, "first_step_failures_feasible": 0,
                  "first_step_failures_feasible_well_conditioned": 0, "max_du": 0.0, "max_du_ill_conditioned": 0.0,
                  "first_step_failed_seeds_well_conditioned": [],
                  "loop_fallbacks_feasible": 0, "loop_fallbacks_feasible_well_conditioned": 0,
                  "loop_fallbacks": 0, "outside_box": 0, "max_hard_violation_feasible": 0.0, "causes": []}
              for b in backends}
    feasible_problems = well = ellipse = weak_unstable = 0
    t0 = time.perf_counter()
    it = range(n_problems)
    if progress:
        from tqdm import tqdm
        it = tqdm(it, desc="random problems", unit="problem")
    for seed in it:
        p = draw(seed, **caps)
        fs = first_step(p, backends)
        good = fs["cond_P"] < COND_LIMIT
        feasible_problems += bool(fs["feasible"])
        well += bool(fs["feasible"] and good)
        ellipse += p.beta is not None
        weak_unstable += p.family == "weak-unstable"
        for b in backends:
            r, c = fs[b], counts[b]
            c["escaped"] += r["escaped"] is not None
            c["refused"] += "refused" in r
            if fs["feasible"] and not r.get("ok", True):
                c["first_step_failures_feasible"] += 1
                c["first_step_failures_feasible_well_conditioned"] += good
                if good:
                    c["first_step_failed_seeds_well_conditioned"].append(seed)
            key = "max_du" if good else "max_du_ill_conditioned"
            c[key] = max(c[key], r.get("du", 0.0))
            if seed < n_loops:
                loop = closed_loop(p, b, steps)
                c["escaped"] += loop["escaped"] is not None
                c["loop_fallbacks_feasible"] += loop["fallbacks_feasible"]
                c["loop_fallbacks_feasible_well_conditioned"] += loop["fallbacks_feasible"] if good else 0
                c["loop_fallbacks"] += loop["fallbacks"]
                c["outside_box"] += loop["outside_box"]
                c["max_hard_violation_feasible"] = max(c["max_hard_violation_feasible"],
                                                       loop["hard_violation_feasible"])
                c["causes"] += [f"seed {seed}: {x}" for x in loop["causes"]][:3]
    return {"problems": n_problems, "feasible_problems": feasible_problems, "feasible_well_conditioned": well,
            "feasible_ill_conditioned": feasible_problems - well, "with_terminal_ellipse": ellipse,
            "weak_unstable": weak_unstable,
            "loops_per_backend": min(n_loops, n_problems), "steps_per_loop": steps, "fast": fast,
            "seconds": time.perf_counter() - t0, "backends": counts}
