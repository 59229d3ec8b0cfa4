"""Backend interface: a backend turns a :class:`~ltvmpc.qp.ConicQP` into a :class:`QPSolution`.

A backend never raises for a failed solve: it returns a solution whose ``status`` says what went wrong
("infeasible", "failed", "nan", "error: ..."), so a simulation can fall back to a safe input.
"""

from __future__ import annotations

import time
from typing import Any
from dataclasses import dataclass, field

import numpy as np

from ..qp import ConicQP
from ..validation import all_finite

OK_STATUSES = ("optimal", "optimal_inaccurate")


#: The one acceptance tolerance of a solution (row units): a backend's answer whose rows are violated by more
#: is a failed solve, and the controller accepts the first input of an answer within it on each hard row and
#: bound, scaled by ``1 + |right-hand side|`` (so an answer the backend accepted is never rejected there),
#: then projects that input exactly onto the hard constraints.
ACCEPT_TOL = 1e-5

#: Without a ``time_limit``, a controller gives each step's solve (with its retries) this many sample times:
#: enough for any solve of a well-posed step, and a bound on a solver or retry chain that runs away. Read when
#: a controller is built; None gives controllers built after that no default budget (the test suite does
#: so, in ``tests/conftest.py``, so that no count of fallbacks depends on the machine's speed or load).
DEFAULT_BUDGET_SAMPLES: float | None = 10


def with_time_limit(options: dict, key: str | None, seconds: float | None) -> dict:
    """``options`` with a solver's own wall-time limit setting ``key`` set to ``seconds`` (at least 1 us),
    unless the solver has no such setting (``key`` None), there is no finite limit, or the user gave one."""
    if key is None or seconds is None or not np.isfinite(seconds) or key in options:
        return options
    return {**options, key: max(float(seconds), 1e-6)}


@dataclass
class QPSolution:
    """Result of one backend call.

    Attributes
    ----------
    z : array (n,) or None
        Primal solution (None if the solver returned nothing usable).
    status : str
        ``"optimal"`` (or ``"optimal_inaccurate"``: reduced tolerances met) on success, otherwise the cause.
    solve_time : float
        Wall time of the solver call (s), including the backend's data conversion.
    iterations : int or None
        Solver iterations, where the solver reports them.
    info : dict
        Backend-specific extras (residuals, polygon approximation error, ...).
    """

    z: np.ndarray | None
    status: str
    solve_time: float
    iterations: int | None = None
    info: dict = field(default_factory=dict)
    #: The ``z`` that :meth:`Backend.solve` found finite (so that :attr:`ok` need not check it again); set by
    #: :meth:`Backend.solve` only.
    finite_z: np.ndarray | None = field(default=None, repr=False, compare=False)

    @property
    def ok(self) -> bool:
        """True when the solve succeeded and ``z`` is finite."""
        if self.status not in OK_STATUSES or self.z is None:
            return False
        return self.z is self.finite_z or all_finite(self.z)


class Backend:
    """Base class of the solver backends.

    Class attributes describe the backend for ``ltvmpc solvers``: ``native_cones`` (takes second-order
    cones itself rather than an inscribed polytope), ``warm_start`` (uses an initial guess: the controller
    passes the shifted previous plan only when it is True; a wrapper must declare what it wraps),
    ``persistent`` (keeps its factorisation structure between steps), ``path`` (``"native"`` API or
    ``"qpsolvers"``).

    Parameters
    ----------
    polygon_facets : int
        Facets of the inscribed polygon replacing each 2-D cone for QP-only backends (>= 3).
    **settings
        Solver options passed to the solver unchanged (they override the backend's tight defaults).
    """

    name: str = ""
    native_cones: bool = False
    warm_start: bool = False
    persistent: bool = False
    path: str = "qpsolvers"
    description: str = ""
    #: False for a backend that takes no cost or row coupling neighbouring stages' inputs (the input-rate
    #: terms ``R_delta``/``du_max`` of :class:`~ltvmpc.LTVMPC`); the controller refuses them at construction.
    stage_coupling = True
    #: The QP formulations (``LTVMPC(formulation=...)``) this backend takes.
    formulations: tuple = ("sparse", "condensed")

    #: Largest violation of the QP's rows (equality, inequality, bounds, cones; row units) that a returned
    #: solution may have before the step is reported ``"infeasible_solution"`` instead of optimal
    #: (:data:`ACCEPT_TOL`, which the controller's check of the applied input shares).
    feasibility_tol: float = ACCEPT_TOL
    #: Put ``info["residuals"]``, a callable returning ``(primal_residual, dual_residual, duality_gap)``
    #: (qpsolvers' definitions), into every successful solution. Only the needed arrays are captured during
    #: the timed solve; the products run when the callable is called. Off by default (benchmarks use it).
    compute_residuals: bool = False

    #: Seconds one call of :meth:`solve` (with any retries) may take; None: unbounded. A controller sets it
    #: (:meth:`set_time_budget`) to its ``time_limit``, else :data:`DEFAULT_BUDGET_SAMPLES` sample times. Each
    #: backend keeps within it by its solver's own time limit, an iteration limit sized from the measured
    #: time per iteration, or by stopping its retries (see :meth:`remaining`).
    time_budget: float | None = None
    _deadline: float | None = None

    def __init__(self, polygon_facets: int = 16, **settings: Any) -> None:
        from ..validation import positive_int
        self.polygon_facets = positive_int(polygon_facets, "polygon_facets", minimum=3)
        self.settings = settings

    def set_time_budget(self, seconds: float | None) -> None:
        """Bound every later :meth:`solve` call to ``seconds`` (> 0), or None for no bound."""
        if seconds is not None:
            from ..validation import positive
            seconds = positive(seconds, "time budget (s)")
        self.time_budget = seconds

    def remaining(self) -> float:
        """Seconds left of the current solve's budget (``inf`` without one); a retry starts only when > 0."""
        return float("inf") if self._deadline is None else self._deadline - time.perf_counter()

    def solve(self, qp: ConicQP, initvals: np.ndarray | None = None) -> QPSolution:
        """Solve ``qp``; never raises for a solver failure (see the module docstring)."""
        t0 = time.perf_counter()
        self._deadline = None if self.time_budget is None else t0 + self.time_budget
        try:
            sol = self._solve(qp, initvals)
        except Exception as exc:  # a backend error must not crash a simulation
            return QPSolution(None, f"error: {type(exc).__name__}: {exc}", time.perf_counter() - t0)
        sol.solve_time = time.perf_counter() - t0
        if sol.status in OK_STATUSES and (sol.z is None or not all_finite(sol.z)):
            sol.status = "nan"
        elif sol.status in OK_STATUSES:
            z = sol.finite_z = sol.z
            assert z is not None  # (checked above)
            # a backend whose solver reports the unscaled primal residual may fill info["violation"]
            viol = sol.info["violation"] if "violation" in sol.info else self.violation(qp, z)
            sol.info["violation"] = viol
            if viol > self.feasibility_tol:
                sol.status = "infeasible_solution"
        return sol

    def violation(self, qp: ConicQP, z: np.ndarray) -> float:
        """Constraint violation of ``z`` on the problem this backend actually solved."""
        if self.native_cones:
            return qp.violation(z)
        cached = qp.cached_linear_part(self.polygon_facets)
        if cached is not None or not qp.cones:
            G, h = (cached[0], cached[1]) if cached is not None else (qp.G, qp.h)
            return qp.linear_violation(z, G, h)
        # the QP's rows and the (constant, cached per cone) polytope rows apart: stacking them costs more
        # than the check itself on long horizons
        G_poly, h_poly, _ = qp.cone_polytopes(self.polygon_facets)
        return max(qp.linear_violation(z, qp.G, qp.h), float(np.max(G_poly @ z - h_poly, initial=0.0)))

    def _solve(self, qp: ConicQP, initvals: np.ndarray | None) -> QPSolution:
        raise NotImplementedError

    def prepare(self, layout: Any) -> None:
        """Build what this backend needs for the QPs of ``layout`` (a :class:`~ltvmpc.problem.HorizonQP`)
        before the first step, raising :class:`~ltvmpc.ConfigurationError` if it cannot (e.g. a native
        library that does not compile). The controller calls it when it is built, so that no control step
        ever compiles anything. Default: nothing to build."""

    def reset(self) -> None:
        """Forget any state kept between steps (persistent backends override)."""
