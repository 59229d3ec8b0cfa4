"""Generic backend: any QP solver that qpsolvers finds installed, called through ``qpsolvers.solve_problem``.

Second-order cones are replaced by their inscribed polytope (:func:`ltvmpc.qp.inner_polytope_rows`).
Each solver gets tight default tolerances so that different solvers agree on the same QP; pass keyword
settings to override them.

The settings' names are checked at construction (:func:`known_settings`): a name the solver does not take is a
:class:`~ltvmpc.ConfigurationError` naming the setting, the solver and the closest valid names (qpsolvers
would pass it on, and the solver would raise, or, for PIQP, ignore it, at every step). The names are read
from the installed solver's own API; for a solver whose keywords cannot be listed that way the settings are
passed on unchecked (see :func:`known_settings`). Values are not checked here (the native backends do).
"""

from __future__ import annotations

import inspect
import re
import warnings
from typing import Any, Callable

import numpy as np
import qpsolvers

from ..qp import ConicQP
from .base import Backend, QPSolution, with_time_limit
from .options import check_names, public_settings

#: Tight defaults per qpsolvers solver name (override with backend settings).
DEFAULT_SETTINGS: dict[str, dict] = {
    "osqp": {"eps_abs": 1e-6, "eps_rel": 1e-6, "polishing": True, "max_iter": 20000},
    "clarabel": {"tol_gap_abs": 1e-9, "tol_gap_rel": 1e-9, "tol_feas": 1e-9},
    # PIQP also stops on its duality gap (default 1e-8 absolute): on the case-1 first-step QP that left its
    # inputs 1e-5 from ProxQP, Clarabel and riccati; with the gap at 1e-10 too they agree to 1e-7
    "piqp": {"eps_abs": 1e-10, "eps_rel": 1e-10, "eps_duality_gap_abs": 1e-10, "eps_duality_gap_rel": 1e-10},
    # ProxQP's infeasibility test gives false positives on the slack structure of the soft rows; with
    # primal_infeasibility_solving it keeps iterating, and Backend.solve checks every returned solution.
    # eps_rel: an absolute 1e-9 alone is out of reach when the duals are large (TwoModes with b = 1e-3,
    # cond(P) = 3.6e6, tests/test_conditioning.py: 27 of 30 closed-loop steps ran out of iterations; none
    # with eps_rel = 1e-10). At 1e-9 its objective on the case-1 first-step QP was 1.2e-6 below DAQP's
    # (slightly infeasible); at 1e-10 they agree to 1e-11 (tests/test_riccati.py)
    "proxqp": {"eps_abs": 1e-9, "eps_rel": 1e-10, "primal_infeasibility_solving": True},
    "scs": {"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iters": 200000},
    "highs": {},
    "daqp": {},
    "quadprog": {},
}

#: Settings tried in turn when a solve does not converge (recorded as ``info["retries"]``). On cold first
#: steps of this QP family OSQP's adaptive rho can drift to ~0.8 and freeze the primal residual (no progress
#: in 200k iterations); a fixed small rho converges there but fails elsewhere. No single setting converged
#: on every first-step QP of the paper's scenarios (tests/test_solvers.py); this chain did.
RETRY_SETTINGS: dict[str, list[dict]] = {
    "osqp": [{"adaptive_rho": False, "rho": 0.01}, {"adaptive_rho": False, "rho": 0.03}, {"scaling": 0},
             {"rho": 10.0}],
}

#: The keyword of each solver's own wall-time limit (s), where it has one: the time budget is passed through it.
TIME_LIMIT_KEY = {"osqp": "time_limit", "clarabel": "time_limit", "highs": "time_limit", "daqp": "time_limit",
                  "scs": "time_limit_secs"}

#: Solvers that need dense matrices through qpsolvers.
_DENSE_ONLY = {"quadprog", "daqp"}


def _keywords(func: Any, data: set[str]) -> set[str] | None:
    """The keyword parameter names of ``func`` other than ``data`` (the arguments qpsolvers itself fills): from
    :func:`inspect.signature`, or, for a nanobind function (ProxSuite's), from the signature line that opens
    its docstring; None when neither can be read."""
    try:
        names = set(inspect.signature(func).parameters)
    except (TypeError, ValueError):
        first = (getattr(func, "__doc__", None) or "").strip().splitlines()[:1]
        m = re.match(r"\w+\((.*)\)\s*->", first[0]) if first else None
        if m is None:
            return None
        names = set(re.findall(r"(?:^|,)\s*(\w+)\s*:", m.group(1)))
        if not names:
            return None
    return names - data


def _osqp() -> set[str] | None:
    from .osqp_backend import known_settings as osqp_names
    return {*osqp_names(), "raise_error"}  # (raise_error: qpsolvers passes it to OSQP's solve)


def _clarabel() -> set[str] | None:
    import clarabel
    return set(public_settings(clarabel.DefaultSettings()))


def _piqp() -> set[str] | None:
    import piqp  # (qpsolvers sets each keyword on the dense or sparse solver's settings, ignoring unknown ones)
    return {*public_settings(piqp.SparseSolver().settings), *public_settings(piqp.DenseSolver().settings), "backend"}


def _proxqp() -> set[str] | None:
    from proxsuite import proxqp  # (qpsolvers passes the keywords to proxqp.dense.solve or proxqp.sparse.solve)
    data = {"H", "g", "A", "b", "C", "l", "u", "l_box", "u_box", "x"}  # (x: qpsolvers' initvals)
    dense, sparse = _keywords(proxqp.dense.solve, data), _keywords(proxqp.sparse.solve, data)
    return None if dense is None or sparse is None else {*dense, *sparse, "backend"}


def _daqp() -> set[str] | None:
    import daqp  # (qpsolvers passes the keywords to daqp.solve)
    return _keywords(daqp.solve, {"H", "f", "A", "bupper", "blower", "sense", "primal_start"})


def _quadprog() -> set[str] | None:
    import quadprog  # (qpsolvers passes the keywords to quadprog.solve_qp)
    return _keywords(quadprog.solve_qp, {"G", "a", "C", "b", "meq"})


#: How the setting names of each qpsolvers solver are read from the installed solver. Solvers not listed
#: (scs, ecos, cvxopt, highs, gurobi, mosek, qpoases, ...) have keywords that are read as a dict, forwarded to
#: a C API, or sorted by type inside qpsolvers, and cannot be listed reliably from their Python API: their
#: settings are passed on unchecked.
_INTROSPECT: dict[str, Callable[[], set[str] | None]] = {
    "osqp": _osqp, "clarabel": _clarabel, "piqp": _piqp, "proxqp": _proxqp, "daqp": _daqp, "quadprog": _quadprog}


def known_settings(solver: str) -> list[str] | None:
    """The sorted keyword setting names that qpsolvers solver ``solver`` takes through
    ``qpsolvers.solve_problem``, read from the installed solver: OSQP's settings fields (:mod:`.osqp_backend`),
    the attributes of ``clarabel.DefaultSettings()`` and of PIQP's dense and sparse settings objects (plus
    qpsolvers' ``backend``), the keyword parameters of ``proxsuite.proxqp.dense.solve``/``sparse.solve`` (plus
    ``backend``), of ``daqp.solve`` and of ``quadprog.solve_qp`` (less the problem data that qpsolvers fills
    itself). None where they cannot be listed (a solver not in that list, or whose API could not be read):
    settings are then not checked."""
    read = _INTROSPECT.get(solver)
    if read is None:
        return None
    try:
        names = read()
    except Exception:  # (the solver's package is missing or changed: do not guess)
        return None
    return sorted(names) if names else None


class QpsolversBackend(Backend):
    """Solve through qpsolvers with solver ``solver`` (a name in ``qpsolvers.available_solvers``)."""

    path = "qpsolvers"

    def __init__(self, solver: str, polygon_facets: int = 16, **settings: Any) -> None:
        """``settings`` are passed to the solver through qpsolvers (over :data:`DEFAULT_SETTINGS`); their names
        are checked against :func:`known_settings` where the solver's can be listed (a
        :class:`~ltvmpc.ConfigurationError` with a did-you-mean suggestion)."""
        super().__init__(polygon_facets=polygon_facets, **settings)
        known = known_settings(solver) if settings else None
        if known is not None:
            check_names(f"qpsolvers:{solver}", settings, known)
        self.solver = solver
        self.name = f"qpsolvers:{solver}"
        self.description = f"{solver} via qpsolvers (cones as inscribed {self.polygon_facets}-gons)"
        self.warm_start = solver in {"osqp", "proxqp", "piqp", "scs", "highs"}
        opts = dict(DEFAULT_SETTINGS.get(solver, {}))
        opts.update(settings)
        self.options = opts

    def _timed(self, options: dict) -> dict:
        """``options`` with the solver's own time limit set to the remaining budget (unless given)."""
        return with_time_limit(options, TIME_LIMIT_KEY.get(self.solver), self.remaining())

    def _solve(self, qp: ConicQP, initvals: np.ndarray | None) -> QPSolution:
        problem = qp.to_qpsolvers(self.polygon_facets, dense=qp.dense or self.solver in _DENSE_ONLY)
        with warnings.catch_warnings():  # a non-converged solve is reported through the status instead
            warnings.simplefilter("ignore")
            sol = qpsolvers.solve_problem(problem, solver=self.solver, initvals=initvals, **self._timed(self.options))
            retries = 0
            for extra in (RETRY_SETTINGS.get(self.solver, []) if not sol.found else []):
                if self.remaining() <= 0:  # the budget is spent: the chain stops here
                    return QPSolution(None, f"failed (budget of {self.time_budget:g} s spent after {retries + 1} "
                                            "attempt(s))", 0.0, info={"retries": retries})
                retries += 1
                sol = qpsolvers.solve_problem(problem, solver=self.solver, initvals=initvals,
                                              **self._timed({**self.options, **extra}))
                if sol.found:
                    break
        status = "optimal" if sol.found else "failed"
        if not sol.found and self.solver == "proxqp" and sol.x is not None:
            # With primal_infeasibility_solving, ProxQP labels some feasible QPs "closest primal feasible";
            # its point is accepted only if Backend.solve's feasibility check passes.
            if "CLOSEST_PRIMAL_FEASIBLE" in str(getattr(sol.extras.get("info"), "status", "")):
                status = "optimal_inaccurate"
        if status == "failed" or sol.x is None:
            return QPSolution(None, "failed", 0.0, info={"retries": retries})
        info: dict[str, Any] = {"retries": retries}
        if self.compute_residuals:
            def residuals(sol: Any = sol) -> tuple[float, float, float]:
                try:
                    return float(sol.primal_residual()), float(sol.dual_residual()), float(sol.duality_gap())
                except Exception:  # residuals need duals that some solvers do not return
                    return float("nan"), float("nan"), float("nan")
            info["residuals"] = residuals
        return QPSolution(np.asarray(sol.x, float), status, 0.0, info=info)
