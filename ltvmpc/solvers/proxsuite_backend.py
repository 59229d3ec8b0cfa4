"""Persistent native ProxSuite (ProxQP, sparse) backend: ``init`` once, ``update`` and warm start each step.

ProxQP's form: ``A z = b``, ``l <= C z <= u`` with ``C = [G; polygon; I_finite]``. As on the qpsolvers path,
``primal_infeasibility_solving`` is on (ProxQP's infeasibility test gives false positives on the soft
slacks) and a "closest primal feasible" answer is kept only if :meth:`Backend.solve`'s feasibility check
passes.

Recovery: when the persistent solver reports primal or dual infeasibility, or ends at the solver's own
iteration limit, a fresh solver (``init`` with this QP, cold) is asked once, within what is left of the time
budget (ProxQP's carried penalty parameters, preconditioner and iterates made it report those on feasible
QPs that a fresh solver solves); ``info["retried_afresh"]`` names the first answer.

Rescaled retry: when the solve (and any retry afresh) still fails with one of :attr:`ProxSuiteBackend.RETRY_ON`
and budget is left, a fresh solver is asked once more on the QP with its cost divided by ``s = max|q|``
(``P/s``, ``q/s``: the same minimiser; the duals are ``s`` times the scaled ones), the sparse solver with up to
three splits of its iteration limits (:meth:`ProxSuiteBackend._splits`: inner-heavy, the first-solve probe's,
outer-heavy) and then, for ``n <= DENSE_MAX_N``, the dense one; a PROXQP_SOLVED answer is kept, else a "closest primal feasible" one
(accepted, as on the unscaled path, only if it passes the feasibility check; ``info["rescaled"] = s``). Why:
on feasible random QPs whose soft terminal ellipse carries an exact-penalty weight of 4e5-2e6
(``solvers_bench.random_problems`` seeds 86, 92, 115, 126) the multipliers are of that size, and ProxQP's
proximal steps (``mu_in`` down to ``mu_min_in`` = 1e-8) move them by ``residual / mu``: its primal residual
stalls near 1e-5 and it runs to 10000 outer iterations (86, 126) or needs 260-460 of them (92, 115) where the
first-solve probe allows 57. No setting of tolerances, ``default_rho``/``mu``, preconditioner, initial guess or
``primal_infeasibility_solving`` solved all four; with the cost scaled to ``max|q| = 1`` the sparse solver
solves 86, 92 and 115 in 31-150 inner iterations, and the dense one 126 (64), both well within the probe.
The first solve after an init tries this right after its probe, before it spends the rest of the budget on the
unscaled QP. Seeds 169, 189 and 271 need other limits than the probe's: their rescaled solves take 240-900 inner
iterations in 11-12 outer ones (169, 271) or 264 outer iterations of one inner each (189), and a limit below what
a solve needs does not just stop it early (a cut inner solve changes the iterates: it ends "primal infeasible"),
hence the splits. Its dual tolerance is then ``eps_abs`` in the scaled units (``s`` times looser in the original
ones; the primal tolerance is unchanged), which is why it is a retry and not the default.

Time budget: ProxQP has no time limit, so both of its iteration limits are sized from the measured seconds per
inner iteration (:meth:`ProxSuiteBackend._caps`). Documented overrun: a solve on a new structure (and a retry
afresh) pays ProxQP's ``init``; before a rate is measured (the first two solves: the first one after an init
is no measure of the later ones) a solve runs up to :attr:`ProxSuiteBackend.PROBE_ITERATIONS` inner
iterations; the rescaled retry, which starts each of its up to four solvers (three sparse splits, one dense) only while
budget is left, pays their ``init`` and each runs up to about as many inner iterations as the budget has left
when it starts, at the measured rate (the probe's, then the previous rescaled solver's own; the second split at most
the probe's 400 on a first solve); a solve whose budget is already spent still runs up to ``FLOOR**2`` (25) inner iterations;
otherwise a solve overruns only by how much its iterations cost beyond the median rate of the last five
solves (docs/robustness.md, "Bounded solve time").
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import proxsuite
import scipy.sparse as sp

from ..qp import ConicQP
from .base import QPSolution
from .options import apply_settings, check_names, public_settings
from .persistent import IterationBudget, PersistentBackend, StackedMatrix, sorted_csc, box_rows, deferred_lu_residuals
from .qpsolvers_backend import DEFAULT_SETTINGS

_OUT = proxsuite.proxqp.QPSolverOutput


def check_settings(settings: dict) -> None:
    """Refuse, with a :class:`~ltvmpc.ConfigurationError`, a name that is not an attribute of ProxQP's
    settings object (with a did-you-mean suggestion), a value its setter rejects, and iteration limits below 1
    (ProxQP validates nothing more when it is set up)."""
    if not settings:  # (the backend's own defaults are the solver's names and values)
        return
    target = proxsuite.proxqp.sparse.QP(1, 0, 0).settings
    check_names("proxsuite", settings, public_settings(target))
    apply_settings("proxsuite", target, settings)
    for key in ("max_iter", "max_iter_in"):  # (the backend sizes its iteration caps from them)
        if key in settings:
            from ..validation import positive_int
            positive_int(settings[key], f"solver 'proxsuite': setting {key}")


class ProxSuiteBackend(PersistentBackend):
    """ProxSuite ProxQP native sparse API, persistent, warm-started from the shifted plan."""

    name = "proxsuite"
    warm_start = True
    description = "ProxSuite ProxQP native sparse API, persistent, warm-started (ellipse as inscribed polygon)"

    def __init__(self, polygon_facets: int = 16, **settings: Any) -> None:
        super().__init__(polygon_facets=polygon_facets, **settings)
        check_settings(settings)
        self.options = {**DEFAULT_SETTINGS["proxqp"], **settings}
        # ProxSuite has no time limit. Its limits are on outer iterations (max_iter, default 10000) and on inner
        # iterations per outer one (max_iter_in, 1500), so a solve may run 15 million inner iterations (on a
        # random infeasible QP, tests/test_budget.py: 116556 of them, 23 s). Both limits are sized together from the
        # measured seconds per inner iteration so that their product fits the remaining budget (see _caps).
        s = proxsuite.proxqp.sparse.QP(1, 0, 0).settings
        self._max_out = int(self.options.get("max_iter", s.max_iter))
        self._max_in = int(self.options.get("max_iter_in", s.max_iter_in))
        self._iters = IterationBudget(self._max_out * self._max_in)
        #: True until the first solve after a ProxQP init: that solve's rate (its first factorisations; on a
        #: random problem 19 ms per inner iteration against 1.5 ms on the next, warm step) is not a measure of
        #: the steps after it, so the budget's limits are not sized from it
        self._cold = True
        self._capped = False  # whether the last attempt ran with limits below the solver's own
        self._last_rate: float | None = None  # seconds per inner iteration of the last attempt
        self._rescale_tried = False  # whether this solve has tried the rescaled retry

    def _lu(self, qp: ConicQP) -> tuple[np.ndarray, np.ndarray]:
        ninf = np.full(qp.m_in + self._h_poly.size, -np.inf)
        return (np.concatenate([ninf, qp.lb[self._fin]]),
                np.concatenate([qp.h, self._h_poly, qp.ub[self._fin]]))

    def _init(self, qp: ConicQP) -> None:
        """A new ProxQP solver of ``qp``'s structure, initialised with its values."""
        G_poly, self._h_poly, _ = qp.cone_polytopes(self.polygon_facets)
        box, self._fin = box_rows(qp)
        self._Aeq = sorted_csc(qp.A)
        self._stack = StackedMatrix([sorted_csc(qp.G)] + ([G_poly] if G_poly is not None else []) + [box])
        self.solver = proxsuite.proxqp.sparse.QP(qp.n, qp.m_eq, self._stack.shape[0])
        self.solver.settings.verbose = False
        for k, v in self.options.items():
            setattr(self.solver.settings, k, v)
        l, u = self._lu(qp)
        self.solver.init(sp.csc_matrix(qp.P), qp.q, self._Aeq, qp.b, self._stack.matrix(), l, u)
        self._A_last = self._Aeq

    def _update(self, qp: ConicQP) -> None:
        self._stack.set_block(0, qp.G_data)
        A = sp.csc_matrix((qp.A_data, self._Aeq.indices, self._Aeq.indptr), shape=self._Aeq.shape)
        l, u = self._lu(qp)
        self.solver.update(g=qp.q, A=A, b=qp.b, C=self._stack.matrix(), l=l, u=u)
        self._A_last = A

    #: inner iterations of the probe solve before any rate is measured (the paper's QPs take at most 29 inner and
    #: 11 outer iterations)
    PROBE_ITERATIONS = 400
    #: the least outer and inner iteration limits: a solve whose budget is spent still runs up to FLOOR**2
    #: inner iterations (the bound on its overrun, with ProxQP's init on a new structure)
    FLOOR = 5

    def _caps(self, total: float) -> tuple[int, int]:
        """``(max_iter, max_iter_in)`` whose product is about ``total`` inner iterations (at most the solver's
        own limits; at least FLOOR of each): the inner limit about the cube root of ``total`` and the outer one
        the rest, so that neither can run away alone (ProxQP's iterations on these QPs are mostly outer ones,
        about one inner iteration each: on the random problems up to 420 outer iterations and 460 inner)."""
        if not np.isfinite(total):
            return self._max_out, self._max_in
        total = max(float(total), 0.0)  # (a spent budget: the floor)
        inner = int(min(self._max_in, max(self.FLOOR, np.cbrt(total))))
        return int(min(self._max_out, max(self.FLOOR, total // inner))), inner

    def _attempt(self, initvals: np.ndarray | None, total: float) -> Any:
        s = self.solver.settings
        out, inner = self._caps(total)
        if (s.max_iter, s.max_iter_in) != (out, inner):
            s.max_iter, s.max_iter_in = out, inner
        t0 = time.perf_counter()
        if initvals is not None:
            self.solver.solve(initvals, None, None)
        else:
            self.solver.solve()
        r = self.solver.results
        seconds, iterations = time.perf_counter() - t0, int(r.info.iter)
        self._iters.record(seconds, iterations, cold=self._cold)
        self._cold = False
        self._last_rate = seconds / iterations if iterations > 0 and seconds > 0 else None
        self._capped = (out, inner) != (self._max_out, self._max_in)
        return r

    def _setup(self, qp: ConicQP) -> None:
        self._init(qp)
        self._cold = True

    def _budgeted(self, initvals: np.ndarray | None, qp: ConicQP | None = None) -> Any:
        """One solve within the remaining budget: sized from the measured seconds per inner iteration (the median
        of the last five solves, each solver's first solve after its init left out), or, before any, a probe
        of PROBE_ITERATIONS, then (with ``qp``, on a solver just initialised with it: a carried state is first
        solved afresh) the rescaled retry (:meth:`_rescaled`) and then the rest of the budget at the probe's
        rate; a spent budget: the floor. Returns ProxQP's results, or a rescaled answer."""
        left = self.remaining()
        per = self._iters.warm_seconds_per_iteration()
        if not np.isfinite(left):
            return self._attempt(initvals, float("inf"))
        if left <= 0:  # (spent, e.g. by the init: the floor)
            return self._attempt(initvals, 0.0)
        if per is None:  # not measured yet: a short probe first, then the rest of the budget at its rate
            fresh = self._cold  # (the probe of a solver just initialised with this QP: no carried state)
            r = self._attempt(initvals, self.PROBE_ITERATIONS)
            per, left = self._last_rate, self.remaining()
            if r.info.status == _OUT.PROXQP_MAX_ITER_REACHED and left > 0 and per:
                if qp is not None and fresh:
                    alt = self._rescaled(qp, per, float(self.PROBE_ITERATIONS))
                    if alt is not None:
                        return alt
                    left = self.remaining()
                if left > 0:
                    r = self._attempt(initvals, left / per)
            return r
        return self._attempt(initvals, left / per)

    #: the largest number of variables for which the rescaled retry also tries ProxQP's dense solver (its
    #: iterations factorise an n x n matrix: at n = 100 a 400-iteration probe is about 0.1 s)
    DENSE_MAX_N = 100

    #: the outer iteration limit of the rescaled retry's inner-heavy split (:meth:`_splits`): the random problems
    #: whose rescaled solve needs many inner iterations per outer one (seeds 169, 271) take 11-12 outer ones
    INNER_HEAVY_OUTER = 16

    def _splits(self, total: float, first: float) -> list[tuple[int, int]]:
        """The rescaled retry's ``(max_iter, max_iter_in)`` splits of ``total`` inner iterations, in the order tried
(``total`` infinite: the solver's own limits, thrice). ProxQP's iterations on the rescaled QPs follow one of
        three patterns, and a limit below what a pattern needs does not just stop the solve early: a cut inner
        solve changes the iterates, and the solve ends "primal infeasible" or at the limit. So each pattern has its
        split, and each is tried while budget is left:

        1. inner-heavy, ``INNER_HEAVY_OUTER`` outer iterations of up to ``total / INNER_HEAVY_OUTER`` inner ones
           (seeds 169, 271: 240-900 inner iterations in 11-12 outer ones; a solve of another pattern stops after
           about 16 iterations, cheaply);
        2. the first split, :meth:`_caps` of ``min(total, first)`` (seeds 86-184: 31-150 inner iterations in
           16-35 outer ones, within the first-solve probe's limits);
        3. outer-heavy, ``total / 4`` outer iterations of up to 2 inner ones (seed 189: 264 outer iterations of
           one inner each): an outer iteration costs about two inner ones (on random seed 1's infeasible first
           step, 0.50 ms per iteration of this split against 0.25 ms of the second), so ``total / 2`` overran
           the budget by 70 %.
        """
        if not np.isfinite(total):
            return [(self._max_out, self._max_in)] * 3
        total = max(float(total), 0.0)
        heavy = int(min(self._max_out, self.INNER_HEAVY_OUTER))
        return [(heavy, int(min(self._max_in, max(self.FLOOR, total // heavy)))), self._caps(min(total, first)),
                (int(min(self._max_out, max(self.FLOOR, total // 4))), int(min(self._max_in, 2)))]

    def _rescaled(self, qp: ConicQP, per: float | None, first: float) -> Any:
        """The rescaled retry (module docstring): fresh solvers on ``qp`` with its cost divided by ``s = max|q|``,
        only while budget is left: the sparse one with each of :meth:`_splits` in turn, each split of about as many
        inner iterations as the budget has left at ``per`` seconds per inner iteration for the first split and
        at the previous split's own rate (its init included) for the later ones (``per`` None: no budget, the
        solver's own limits; ``first`` bounds the second split, see :meth:`_splits`), then, for
        ``n <= DENSE_MAX_N``, the dense one with the first-split limits (:meth:`_caps`). Returns the first
        PROXQP_SOLVED answer as a :class:`_Rescaled` (duals in the original units), else the first "closest
        primal feasible" one (which, as on the unscaled path, :meth:`Backend.solve` accepts only if its rows
        pass the feasibility check; it also ends the sparse splits), or None (also when ``s <= 1``: nothing to
        rescale)."""
        self._rescale_tried = True
        s = float(np.max(np.abs(qp.q), initial=0.0))
        if not np.isfinite(s) or s <= 1.0:
            return None
        l, u = self._lu(qp)
        P, q, C = sp.csc_matrix(qp.P) / s, qp.q / s, self._stack.matrix()
        A = sp.csc_matrix((qp.A_data, self._Aeq.indices, self._Aeq.indptr), shape=self._Aeq.shape)

        rate = per  # (then each split's own seconds per inner iteration, its init included, for the next one)

        def total() -> float:  # inner iterations that the budget has left at the rate `rate`
            left = self.remaining()
            return left / rate if rate and np.isfinite(left) else float("inf")
        closest = None  # (a "closest primal feasible" answer: kept if no solver solves, as on the unscaled path)
        for d in [False] + ([True] if qp.n <= self.DENSE_MAX_N else []):
            tried: list[tuple[int, int]] = []
            for k in ([1] if d else range(3)):  # (the dense solver: the first split only)
                if self.remaining() <= 0:
                    break
                split = self._splits(total(), first)[k]
                if split in tried:  # (a budget near the floor: splits that coincide run once)
                    continue
                tried.append(split)
                t0 = time.perf_counter()
                r = self._fresh_scaled(qp, d, P, q, A, C, l, u, split)
                if per and int(r.info.iter) > 0:
                    rate = (time.perf_counter() - t0) / int(r.info.iter)
                if r.info.status == _OUT.PROXQP_SOLVED:
                    return _Rescaled(r, s, "dense" if d else "sparse", A)
                if r.info.status == _OUT.PROXQP_SOLVED_CLOSEST_PRIMAL_FEASIBLE:
                    closest = closest or _Rescaled(r, s, "dense" if d else "sparse", A)
                    break  # (the next solver, if any)
        return closest

    def _fresh_scaled(self, qp: ConicQP, dense: bool, P: sp.csc_matrix, q: np.ndarray, A: sp.csc_matrix,
                      C: sp.csc_matrix, l: np.ndarray, u: np.ndarray, split: tuple[int, int]) -> Any:
        """A fresh ProxQP solver (dense or sparse) with the backend's settings and ``split`` as its
        ``(max_iter, max_iter_in)``, initialised with the rescaled ``P``, ``q`` and ``qp``'s rows, solved cold;
        returns its results."""
        mod = proxsuite.proxqp.dense if dense else proxsuite.proxqp.sparse
        solver = mod.QP(qp.n, qp.m_eq, C.shape[0])
        solver.settings.verbose = False
        for key, v in self.options.items():
            setattr(solver.settings, key, v)
        solver.settings.max_iter, solver.settings.max_iter_in = split
        if dense:
            solver.init(P.toarray(), q, A.toarray(), qp.b, C.toarray(), l, u)
        else:
            solver.init(P, q, A, qp.b, C, l, u)
        solver.solve()
        return solver.results

    #: ProxQP's answers after which a fresh solver is asked once, within what is left of the budget (the
    #: persistent solver's carried state, its penalty parameters, preconditioner, settings and iterates, gave
    #: them on feasible QPs that a fresh one solves)
    RETRY_ON = (_OUT.PROXQP_PRIMAL_INFEASIBLE, _OUT.PROXQP_DUAL_INFEASIBLE, _OUT.PROXQP_MAX_ITER_REACHED)

    def _run(self, qp: ConicQP, initvals: np.ndarray | None) -> QPSolution:
        capped = np.isfinite(self.remaining())
        self._rescale_tried = False
        r = self._budgeted(initvals, qp)
        retried = None
        # (an iteration limit that the budget set is the budget's answer, not the carried state's; without a
        # budget, the solver's own limit reached is not run a second time)
        cut = r.info.status == _OUT.PROXQP_MAX_ITER_REACHED and (self._capped or not capped)
        if r.info.status in self.RETRY_ON and not cut and self.remaining() > 0:
            # afresh: a new solver of the same structure (init with this QP), cold, within the rest of the budget
            retried = str(r.info.status)
            self._setup(qp)
            r = self._budgeted(None, None if self._rescale_tried else qp)
        if r.info.status in self.RETRY_ON and not self._rescale_tried and self.remaining() > 0:
            alt = self._rescaled(qp, self._last_rate if capped else None, float("inf"))
            if alt is not None:
                retried, r = retried or str(r.info.status), alt
        rescaled = isinstance(r, _Rescaled)
        if rescaled:
            retried = retried or "PROXQP_MAX_ITER_REACHED (first-solve probe)"
        st = r.info.status
        status = ("optimal" if st == _OUT.PROXQP_SOLVED else
                  "optimal_inaccurate" if st == _OUT.PROXQP_SOLVED_CLOSEST_PRIMAL_FEASIBLE else f"failed ({st})")
        z = np.array(r.x) if status != f"failed ({st})" else None
        if z is None and st == _OUT.PROXQP_MAX_ITER_REACHED and capped:
            status = f"failed ({st}; iteration limits sized to the {self.time_budget:g} s budget)"
        info: dict[str, Any] = {"retried_afresh": retried} if retried else {}
        if rescaled:
            info["rescaled"] = r.scale
            info["rescaled_solver"] = r.kind
        if retried and z is None:
            status = f"{status[:-1]}; also afresh after {retried})"
        if z is not None and self.compute_residuals:
            l, u = self._lu(qp)
            A, C = (r.A if rescaled else self._A_last).copy(), self._stack.matrix()
            y = np.concatenate([np.array(r.y), np.array(r.z)])
            info["residuals"] = deferred_lu_residuals(qp.P, qp.q, lambda: sp.vstack([A, C], format="csc"),
                                                      np.concatenate([qp.b, l]), np.concatenate([qp.b, u]), z, y)
        return QPSolution(z, status, 0.0, iterations=int(r.info.iter), info=info)


class _Rescaled:
    """A rescaled retry's answer in the original units: ``x``, ``y``, ``z`` (duals times ``scale``) and ``info``
    (ProxQP's), the ``scale`` the cost was divided by, which solver (``kind``: "sparse" or "dense") and the
    equality matrix ``A`` it was given."""

    def __init__(self, results: Any, scale: float, kind: str, A: sp.csc_matrix) -> None:
        self.x = np.array(results.x)
        self.y, self.z = np.array(results.y) * scale, np.array(results.z) * scale
        self.info, self.scale, self.kind, self.A = results.info, scale, kind, A
