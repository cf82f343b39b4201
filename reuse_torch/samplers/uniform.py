"""``uniform``: every pixel scores the same (README, Method M7; the original ILFR / AAF).

    s_p = 1
"""

from __future__ import annotations

import numpy as np

from .base import Sampler, Stage1, register_sampler


@register_sampler
class UniformSampler(Sampler):
    """s_p = 1: the budget is spread evenly (over ``Stage1.mask``)."""

    name = "uniform"
    summary = "the same score everywhere: the budget spread evenly (plain ILFR / AAF)"
    needs = frozenset()

    def score(self, stage1: Stage1) -> np.ndarray:
        return np.ones(stage1.num_pixels)
