"""``riccati``: ltvmpc's own Riccati-structured interior-point QP solver for the sparse horizon QP.

The sparse QP of :class:`~ltvmpc.problem.HorizonQP` is an optimal-control problem in disguise: stage ``k``
holds ``z_k = [x_k; u_k; s_k]`` (state, inputs, stage slack), the dynamics link only neighbouring stages,
and every row touches one stage (or one stage and the next state, which the dynamics substitute). General
sparse solvers (OSQP, PIQP, Clarabel) factorise the whole KKT matrix with a sparse LDL' and cannot exploit
that. This backend rewrites the QP stage-wise (:class:`StageMap`) and solves it with a Mehrotra
predictor-corrector interior-point method whose Newton systems are solved by one backward Riccati
recursion and one forward pass (``riccati_ipm.c``; the method of HPIPM, in plain C for the small blocks of
this problem). The cost per iteration is linear in the horizon ``N`` with small dense blocks, so it is the
fastest backend for long horizons.

* With a C compiler (``$CC``, else ``gcc``/``cc``: :func:`~ltvmpc.native.c_compiler`) the C source shipped with
  ltvmpc is compiled for the controller's stage sizes when it is built (never in a step) and cached (see
  :mod:`ltvmpc.native`). Without one (a ``$CC`` naming no program counts as none) it uses the generic library
  built at install, and raises :class:`~ltvmpc.exceptions.ConfigurationError` when it is created only if the
  installation has none or ``specialize=True`` was asked for.
* Takes the sparse formulation only (``formulation="sparse"``), the terminal ellipse as its inscribed
  polygon (``polygon_facets``), like the other QP-only backends. Its stage map and buffers are built once
  per QP structure; every solve starts from ``z = 0``: no warm start from the shifted previous solution
  shortened the solves on every benchmark problem without lengthening the slowest ones
  (``solvers_bench.floor.warm_start_study``, run by ``python -m solvers_bench speed`` and ``peers``; the
  numbers are on the docs' solver page).
* Settings: ``tol`` (1e-9, absolute on the primal and dual residuals), ``tol_gap`` (1e-9, on the
  complementarity gap ``t'lam``, which bounds the objective's distance from the optimum), ``max_iter`` (50 per
  start), ``reg`` (1e-12, added to each reduced input Hessian),
  ``mu0`` (100) and ``t_min`` (0.1) for the starting point ``t = max(d - D z, t_min)``, ``lam = mu0 / t``; a
  start that does not converge is retried from :data:`RETRY_STARTS` (counted in ``info["retries"]``).
* ``polish`` (1): once the complementarity has fallen 100x from the start, guess the active rows, solve the
  equality-constrained QP they give with the same Riccati recursion and stop there if that point passes the
  convergence test (strictly inside the active rows, so the controller's check of stage 0's hard rows holds);
  otherwise the interior point goes on. ``QPSolution.iterations`` counts its factorisations too. On the recorded
  QPs of ``python examples/riccati_checks.py`` it takes 3.3 iterations on average instead of 4.8 (at most 10
  instead of 12); ``polish=0`` is the interior point alone.
* Once barrier weights exceed 1e8, each Newton direction gets up to ``refine`` (3) steps of iterative
  refinement with the same factors (``riccati_ipm.c``): with ``refine=0``, rounding keeps the dual residual
  at 1e-4 on two cart-pole steps until the factorisation fails (``examples/riccati_checks.py``).
"""

from __future__ import annotations

from types import MappingProxyType
from typing import Any

import numpy as np

from ..qp import ConicQP
from ..exceptions import ConfigurationError
from .base import Backend, QPSolution
from .riccati_lib import (DEFAULTS as _DEFAULTS, DIVERGED, INACCURATE_TOL, RETRY_STARTS, STATUS as _STATUS,
                          checked_options as _checked_options, installed_library_path,
                          library as _library, opt_values as _opt_values, riccati_solve, stage_sizes,
                          workspace)
from .riccati_stages import StageMap

__all__ = ["RiccatiBackend", "StageMap", "riccati_solve", "DIVERGED", "INACCURATE_TOL", "RETRY_STARTS",
           "installed_library_path", "stage_sizes", "workspace"]


def _inaccurate_ok(info: list, M: int, qp: ConicQP, z: np.ndarray) -> bool:
    """Whether a solve that stopped short (``info`` as :func:`riccati_solve` returns it, ``M`` rows, ``z`` the
    QP's variables) meets the reduced tolerances :data:`INACCURATE_TOL`. The gap is judged against the
    objective: with a soft terminal ellipse on a badly conditioned terminal weight the slack's gradient is
    1e6 and its multiplier with it, and the factorisation breaks down at a total gap above an absolute 1e-6
    but far below the objective's scale (random problem 115; the docs' robustness page shows the command
    that prints its figures)."""
    if not (info[2] <= INACCURATE_TOL and info[3] <= INACCURATE_TOL * info[6]):
        return False
    objective = qp.objective(z)
    return bool(np.isfinite(objective) and info[1] * M <= INACCURATE_TOL * max(1.0, abs(objective)))


class RiccatiBackend(Backend):
    """ltvmpc's Riccati-structured interior-point solver (C, compiled on first use) for the sparse QP."""

    name = "riccati"
    path = "native"
    persistent = True
    warm_start = False
    formulations = ("sparse",)
    stage_coupling = False
    description = ("ltvmpc's own Riccati-structured interior point (C, built at install; specialised to the stage "
                   "sizes when the controller is built if a C compiler is at hand; sparse formulation, ellipse as "
                   "polygon)")

    def __init__(self, polygon_facets: int = 16, specialize: bool | None = None, **settings: Any) -> None:
        super().__init__(polygon_facets=polygon_facets, **settings)
        unknown = sorted(set(settings) - set(_DEFAULTS))
        if unknown:
            raise ConfigurationError(f"unknown setting(s) {unknown} for solver 'riccati'; valid: "
                                     f"{sorted([*_DEFAULTS, 'specialize'])}")
        # read-only: the solver's opts arrays are built from them once per QP structure (see _solve)
        self.options = MappingProxyType(_checked_options({**_DEFAULTS, **settings}))
        from ..native import c_compiler, compiler_problem
        if specialize not in (None, True, False, "native"):
            raise ConfigurationError(f"solver 'riccati': specialize must be None, True, False or 'native', got "
                                     f"{specialize!r}")
        if specialize and not c_compiler():
            raise ConfigurationError(f"solver 'riccati': specialize={specialize!r} needs a C compiler: "
                                     f"{compiler_problem()}; specialize=False uses the library built at install")
        #: the specialised library built for the host CPU (``specialize="native"``: faster, but its rounding
        #: depends on the CPU), else for the architecture
        self.host_tuned = specialize == "native"
        if specialize is None:
            specialize = c_compiler() is not None
        if not specialize and installed_library_path() is None:
            raise ConfigurationError("solver 'riccati': this installation has no compiled solver and no C compiler "
                                     "is at hand (reinstall ltvmpc with a C compiler, or choose another solver, "
                                     "e.g. piqp)")
        #: True: a library compiled for the stage sizes (when the controller is built); False: the generic
        #: library built at install
        self.specialize = bool(specialize)
        self._lib: Any = None
        self._map: StageMap | None = None
        self._structure = None

    @property
    def library(self) -> str:
        """Which solver library this backend uses: ``"specialised"``, ``"specialised (host CPU)"`` or
        ``"installed"``."""
        return ("specialised (host CPU)" if self.host_tuned else "specialised") if self.specialize else "installed"

    def prepare(self, layout: Any) -> None:
        """Load the solver for the stage sizes of ``layout`` (``nx`` states, ``nu`` inputs plus the stage
        slack): compiled now (or loaded from the cache) when :attr:`specialize`, else the installed one; and
        build the :class:`StageMap` of its structure with its buffers (milliseconds, which would otherwise be
        spent in the first step: ``tests/test_riccati.py::test_no_step_builds_the_stage_map``). Raises
        :class:`ConfigurationError`, with the compiler's message when it fails, or when the layout does not fit
        the stage-wise form."""
        self._lib = _library(*stage_sizes(layout), self.specialize, self.host_tuned)
        if hasattr(layout, "zero_stage_data"):
            self.stage_map(layout.assemble(layout.zero_stage_data()))

    def reset(self) -> None:
        """Nothing to forget: every solve starts cold, and the stage map belongs to the QP structure (it is
        rebuilt when the structure changes), not to the steps."""

    def stage_map(self, qp: ConicQP) -> StageMap:
        """The :class:`StageMap` of ``qp``'s structure (built on the first QP of a structure, then kept), with
        the solver's opts arrays for the default start and the retry starts (:attr:`start_addresses`)."""
        if self._map is None or qp.structure is not self._structure:
            if qp.structure is None or getattr(qp, "dense", False):
                raise ConfigurationError("solver 'riccati' takes the sparse formulation (formulation='sparse')")
            L = qp.structure
            lib = self._lib or _library(*stage_sizes(L), self.specialize, self.host_tuned)
            self._map = StageMap(qp, self.polygon_facets, lib)
            self._structure = qp.structure
            # the default start, then the retry starts (self.options is read-only)
            self._starts = [{**self.options, "mu0": mu0, "t_min": t_min}
                            for mu0, t_min in ((self.options["mu0"], self.options["t_min"]),) + RETRY_STARTS]
            self._start_ptrs = [self._map.opts_address(o) for o in self._starts]
        if qp.P is not self._map.cost_source:  # the same structure with other cost values (stage weights)
            self._map.refresh_cost(qp.P)
        return self._map

    @property
    def start_addresses(self) -> list:
        """Addresses of the solver's opts arrays, the default start first, then :data:`RETRY_STARTS` (after
        :meth:`stage_map`)."""
        return list(self._start_ptrs)

    @property
    def start_options(self) -> list[tuple]:
        """The solver's opts arrays (see ``riccati_ipm.c``: tol, tol_mu, max_iter, reg, mu0, t_min, refine,
        polish) of the starts a solve tries in turn, the default start first, then :data:`RETRY_STARTS`, for the
        QP structure of the last :meth:`stage_map` (read-only copies; for :mod:`ltvmpc.export`)."""
        if self._map is None:
            raise ConfigurationError("solver 'riccati': start_options needs a stage map (call prepare first)")
        return [_opt_values(o, self._map.M) for o in self._starts]

    def _solve(self, qp: ConicQP, initvals: np.ndarray | None) -> QPSolution:
        sm = self.stage_map(qp)
        # cold start (z = 0): on the recorded QPs of cases 1 and 2 the shifted previous solution as primal start
        # took 3.2 iterations on average (at most 9) against 3.3 (at most 10) from z = 0
        # (examples/riccati_checks.py; the speed benchmark's warm_start_study measures more starts)
        z = np.empty(sm.n)
        # a solve that stopped short (e.g. the barrier weights grew too large for the factorisation just before
        # the last digits of the dual residual) is returned as "optimal_inaccurate" when it meets reduced
        # tolerances, like other solvers' inaccurate answers (Backend.solve still checks its rows); otherwise
        # the other starting points are tried
        it = retries = 0
        st = -1
        for start, ptr in zip(self._starts, self._start_ptrs):
            code = sm.solve_from_stages(qp, z, ptr)
            if code is None:
                code = sm.solve_into(qp, z, ptr)
            if code is None:  # no C map for this structure: gather in NumPy, then the solver alone
                Z, code, _ = sm.solve(qp, start)
                z = sm.full(Z, qp)
            st = int(code)
            info = sm.info.tolist()
            it += int(info[0])
            if st == 0 or (int(info[4]) in (1, -1) and _inaccurate_ok(info, sm.M, qp, z)):
                break
            if st == DIVERGED:  # infeasible: another start would diverge too
                return QPSolution(None, f"primal_infeasible ({_STATUS[st]}; primal residual {info[2]:.1e})", 0.0,
                                  iterations=it, info={"retries": retries})
            retries += 1
            if self.remaining() <= 0:  # the step's budget is spent: no further start
                return QPSolution(None, f"failed ({_STATUS.get(st, st)}; budget of {self.time_budget:g} s spent after "
                                        f"{retries} start(s))", 0.0, iterations=it, info={"retries": retries - 1})
        else:
            return QPSolution(None, f"failed ({_STATUS.get(st, st)}; primal residual {info[2]:.1e}, "
                                    f"dual residual {info[3]:.1e}, mu {info[1]:.1e})", 0.0, iterations=it,
                              info={"retries": retries - 1})
        # info[5]: the largest violation of the stage-wise rows and dynamics, an exact rewriting of the QP's
        # rows (x_0 and w are substituted exactly), so Backend.solve takes it instead of re-checking
        out = {"mu": info[1], "primal_residual": info[2], "dual_residual": info[3], "violation": info[5],
               "retries": retries}
        if sm.fill is not None:  # ltvmpc_riccati_qp also returned the QP's objective
            out["objective"] = info[7]
        return QPSolution(z, "optimal" if st == 0 else "optimal_inaccurate", 0.0, iterations=it, info=out)
