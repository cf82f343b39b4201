"""``relvar``: production-style relative-variance allocation (README, Method M7, beyond the paper).

    std_p = sqrt(sum_c Y_c var_{p,c})          (luminance-weighted variance of the stage-1 pixel mean)
    s_p   = std_p / sqrt(Y(m_p)^2 + eps),      eps = 1e-2, m_p = stage-1 pixel mean

Y_c = (0.2126, 0.7152, 0.0722). Note sum_c Y_c var_c (the brief's choice) is
not Var[Y(m)] = sum_c Y_c^2 var_c + covariances; it weights the channels by
their luminance contribution and is a common proxy.
"""

from __future__ import annotations

import numpy as np
from pydantic import Field

from ..color import LUMA
from ..params import Parameters
from .base import Sampler, Stage1, register_sampler


class RelVarParams(Parameters):
    eps: float = Field(1e-2, ge=1e-12, le=1e6, description="eps in std / sqrt(Y(m)^2 + eps)")


@register_sampler
class RelVarSampler(Sampler):
    """s_p = sqrt(Y(var_p)) / sqrt(Y(mean_p)^2 + eps)."""

    name = "relvar"
    needs = frozenset({"mean", "var"})
    summary = "relative standard deviation of the stage-1 pixel mean (production-style)"
    Params = RelVarParams

    def score(self, stage1: Stage1) -> np.ndarray:
        std = np.sqrt(np.maximum(stage1.var @ LUMA, 0.0))
        return std / np.sqrt((stage1.mean @ LUMA) ** 2 + self.eps)
