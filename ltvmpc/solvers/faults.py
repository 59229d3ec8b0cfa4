"""Fault injection around a real backend, for robustness tests and campaigns.

:class:`FaultInjectingBackend` forwards every solve to a real backend and, on a seeded random subset of
calls, replaces the answer by a fault: ``fail`` (failed status), ``nan`` (NaN solution marked optimal),
``raise`` (the backend raises), ``corrupt`` (the real solution scaled 10x, marked optimal), ``timeout``
(the real answer, but only after sleeping ``delay`` seconds, for the controller's time limit). It is not a
solver: without faults it returns exactly what the real one does. ``bypass_checks=True`` also disables the
backend's feasibility check of returned solutions, modelling a solver whose status lies; then only the
controller's own hard-row check of the applied input stands between a corrupt answer and the plant.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..qp import ConicQP
from ..exceptions import ConfigurationError
from .base import Backend, QPSolution

FAULT_MODES = ("fail", "nan", "raise", "corrupt", "timeout")


class FaultInjectingBackend(Backend):
    """Wrap ``backend`` and inject ``mode`` faults on a fraction ``rate`` of calls (seeded by ``seed``)."""

    def __init__(self, backend: Backend, mode: str = "fail", rate: float = 0.2, seed: int = 0,
                 bypass_checks: bool = False, delay: float = 0.05):
        if mode not in FAULT_MODES:
            raise ConfigurationError(f"unknown fault mode {mode!r}; valid modes are {', '.join(FAULT_MODES)}")
        if not 0.0 <= float(rate) <= 1.0:
            raise ConfigurationError(f"fault rate must lie in [0, 1], got {rate!r}")
        self.inner = backend
        self.mode, self.rate = mode, float(rate)
        self.rng = np.random.default_rng(seed)
        self.name = f"faulty({backend.name})"
        self.native_cones, self.path = backend.native_cones, backend.path
        self.warm_start, self.formulations = backend.warm_start, backend.formulations
        self.polygon_facets = backend.polygon_facets
        self.bypass_checks = bool(bypass_checks)
        self.delay = float(delay)
        self.injected = 0

    def _solve(self, qp: ConicQP, initvals: np.ndarray | None) -> QPSolution:
        sol = self.inner.solve(qp, initvals)
        if self.rng.random() >= self.rate:
            return sol
        self.injected += 1
        if self.mode == "fail":
            return QPSolution(None, "failed (injected)", 0.0)
        if self.mode == "nan":
            return QPSolution(np.full(qp.n, np.nan), "optimal", 0.0)
        if self.mode == "raise":
            raise RuntimeError("injected solver crash")
        if self.mode == "timeout":
            import time
            time.sleep(self.delay)
            return sol
        z = np.full(qp.n, 0.0) if sol.z is None else sol.z.copy()
        z *= 10.0
        return QPSolution(z, "optimal", 0.0)

    def set_time_budget(self, seconds: float | None) -> None:
        """The wrapped backend's budget (the wrapper adds none of its own, except an injected timeout)."""
        self.inner.set_time_budget(seconds)

    def prepare(self, layout: Any) -> None:
        self.inner.prepare(layout)

    def violation(self, qp: ConicQP, z: np.ndarray) -> float:
        return 0.0 if self.bypass_checks else self.inner.violation(qp, z)

    def reset(self) -> None:
        self.inner.reset()
