"""The DARRMS team policy and its fixed-radius twins, in one room per step of Algorithm 1.

- :mod:`.params`: :class:`DarrmsParams`; :mod:`.perception`: world-frame neighbours;
  :mod:`.tracks`: predictors and predictions; :mod:`.interaction`: components and
  who replans; :mod:`.plans`: the live plans; :mod:`.safety`: the every-step check;
  :mod:`.radius_strategy`: the radius mode as a strategy; :mod:`.policy`: the
  orchestration of Algorithm 1.
"""

from policies.darrms.params import DarrmsParams
from policies.darrms.policy import DarrmsPolicy, FixedRadiusPolicy, FullAttentionPolicy
from policies.darrms.radius_strategy import RADIUS_STRATEGIES, radius_mode_names

RADIUS_MODES = radius_mode_names()

__all__ = [
    "RADIUS_MODES",
    "RADIUS_STRATEGIES",
    "DarrmsParams",
    "DarrmsPolicy",
    "FixedRadiusPolicy",
    "FullAttentionPolicy",
    "radius_mode_names",
]
