"""Tolerance profiles mapped to each solver's own settings.

* ``default`` - ltvmpc's shipped settings (tighter than most solvers' own defaults, so that solvers agree
  on the same QP; this differs from qpbenchmark, whose ``default`` is each solver's own default);
* ``high`` - qpbenchmark's high accuracy: absolute tolerance 1e-9, relative 0;
* ``low`` - qpbenchmark's low accuracy: absolute tolerance 1e-3, relative 0.
"""

from __future__ import annotations

PROFILES = ("default", "high", "low")


def _tol(eps: float) -> dict[str, dict]:
    return {
        "osqp": {"eps_abs": eps, "eps_rel": 0.0},
        "piqp": {"eps_abs": eps, "eps_rel": 0.0},
        "proxqp": {"eps_abs": eps, "eps_rel": 0.0},
        "proxsuite": {"eps_abs": eps, "eps_rel": 0.0},
        "clarabel": {"tol_gap_abs": eps, "tol_gap_rel": 0.0, "tol_feas": eps},
        "scs": {"eps_abs": eps, "eps_rel": 0.0},
        "highs": {"primal_feasibility_tolerance": eps, "dual_feasibility_tolerance": eps},
        "daqp": {"primal_tol": eps},
    }


def settings(solver: str, profile: str) -> dict:
    """Solver options for ``solver`` (backend name) under ``profile``."""
    if profile not in PROFILES:
        raise ValueError(f"unknown profile {profile!r}; valid: {', '.join(PROFILES)}")
    if profile == "default":
        return {}
    base = solver.split(":", 1)[-1]
    return dict(_tol(1e-9 if profile == "high" else 1e-3).get(base, {}))
