"""Deprecated: moved to :mod:`ltvmpc.uam.campaign` (the paper's UAM case is its own package, :mod:`ltvmpc.uam`).

Importing this module warns (:class:`DeprecationWarning`) and re-exports the names from their new place.
"""

import warnings

warnings.warn("ltvmpc.campaign moved to ltvmpc.uam.campaign; import from ltvmpc.uam.campaign (the old path "
              "will be removed)",
              DeprecationWarning, stacklevel=2)

from .uam.campaign import CampaignRun, campaign, draw_runs, run_one, save_campaign  # noqa: E402

__all__ = ["CampaignRun", "campaign", "draw_runs", "run_one", "save_campaign"]
