""":class:`UAMResult`: the log of a UAM run, whose summary and figure are the paper's.

:func:`~ltvmpc.uam.run_uam` returns one. It is a :class:`~ltvmpc.result.SimulationResult` (the same arrays,
CSV and JSON writers) whose :meth:`~UAMResult.summary` is the tilt summary of :mod:`ltvmpc.uam.metrics` and
whose :meth:`~UAMResult.plot` draws the paper's figure (:func:`ltvmpc.uam.figures.figure_uam`).
"""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path
from typing import Mapping

from ..result import SimulationResult
from . import metrics


class UAMResult(SimulationResult):
    """A :class:`~ltvmpc.result.SimulationResult` of the UAM, with the tilt metrics as methods."""

    @classmethod
    def from_result(cls, res: SimulationResult) -> "UAMResult":
        """The same log (the arrays are shared, not copied) as a :class:`UAMResult`."""
        return cls(**{f.name: getattr(res, f.name) for f in fields(res)})

    def final_tilt_deg(self, window: float = 1.0) -> float:
        """max ``|theta|`` (deg) over the last ``window`` seconds (:func:`ltvmpc.uam.metrics.final_tilt_deg`)."""
        return metrics.final_tilt_deg(self, window)

    def settling_time(self, band_deg: float = metrics.SETTLE_BAND_DEG) -> float | None:
        """First time (s) after which ``|theta| < band_deg`` for good; None if never
        (:func:`ltvmpc.uam.metrics.settling_time`)."""
        return metrics.settling_time(self, band_deg)

    def tilt_exit(self) -> tuple[float, float] | None:
        """``(t, |theta|)`` (s, deg) where the tilt first left the state set, else None
        (:func:`ltvmpc.uam.metrics.tilt_exit`)."""
        return metrics.tilt_exit(self)

    def summary(self) -> dict:
        """The UAM summary (:func:`ltvmpc.uam.metrics.uam_summary`; :meth:`save_json` writes it)."""
        return metrics.uam_summary(self)

    def plot(self, path: str | Path, title: str | None = None,
             others: Mapping[str, SimulationResult] | None = None) -> Path:
        """Draw the paper's figure (:func:`ltvmpc.uam.figures.plot_uam`; ``others`` overlaid) to ``path`` (a
        folder or a format matplotlib does not write: :class:`~ltvmpc.ConfigurationError`, nothing drawn)."""
        from ..cli import check_outputs
        from .figures import plot_uam
        check_outputs(figures=(path,))
        return plot_uam(self, path, title=title, others=others)
