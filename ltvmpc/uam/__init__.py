"""The paper's case: a wheeled aerial manipulator (UAM) balancing on a pipe under wind.

The generic core of ltvmpc never imports this package; it is an application built on the public API.

* :mod:`ltvmpc.uam.model` - :class:`UAMParams`, :class:`UAMPipeModel` (the system, its contact margins);
* :mod:`ltvmpc.uam.wind` - :class:`Wind`, :class:`WindParams` (the paper's natural-wind model);
* :mod:`ltvmpc.uam.presets` - the two cases' weights and plant errors, :func:`uam_controller`, :func:`uam_nmpc`;
* :mod:`ltvmpc.uam.scenario` - :class:`UAMScenario`, :func:`uam_scenario`, :func:`run_uam`;
* :mod:`ltvmpc.uam.metrics` - the tilt metrics and :func:`uam_summary` (the CLI's JSON);
* :mod:`ltvmpc.uam.result` - :class:`UAMResult` (what :func:`run_uam` returns: the paper's summary and figure);
* :mod:`ltvmpc.uam.figures` - :func:`figure_uam`, :func:`plot_uam` (the paper's Figs. 5-10);
* :mod:`ltvmpc.uam.campaign` - Monte Carlo campaigns (``ltvmpc campaign``):
  ``from ltvmpc.uam.campaign import campaign``;
* :mod:`ltvmpc.uam.compare` - LTV-MPC against the NMPC reference (``ltvmpc compare``):
  ``from ltvmpc.uam.compare import compare``.

The figures are loaded on first access of their names; the campaign and the comparison are imported from
their modules (their functions share the modules' names).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from ..lazy import lazy_attribute

from .metrics import SETTLE_BAND_DEG, final_tilt_deg, settling_time, tilt_exit, uam_summary
from .model import UAMParams, UAMPipeModel
from .presets import CASE_PLANT, CASE_WEIGHTS, THETA0_LIMIT_DEG, uam_controller, uam_nmpc
from .result import UAMResult
from .scenario import UAMScenario, run_uam, uam_scenario
from .wind import Wind, WindParams

#: public name -> submodule that defines it, imported on first access
_LAZY = {"figure_uam": "figures", "plot_uam": "figures"}

if TYPE_CHECKING:
    from .figures import figure_uam, plot_uam


def __getattr__(name: str) -> Any:
    return lazy_attribute(globals(), __name__, _LAZY, name)


__all__ = ["CASE_PLANT", "CASE_WEIGHTS", "SETTLE_BAND_DEG", "THETA0_LIMIT_DEG", "UAMParams", "UAMPipeModel",
           "UAMResult", "UAMScenario", "Wind", "WindParams", "figure_uam", "final_tilt_deg", "plot_uam", "run_uam",
           "settling_time", "tilt_exit", "uam_controller", "uam_nmpc", "uam_scenario", "uam_summary"]
