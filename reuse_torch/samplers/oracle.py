"""``oracle``: the measured variance of the final estimator (README, Method M7, beyond the paper).

    s_p = Var_seeds[I_p]   (``Stage1.oracle_variance``, from a many-seed run)

Not a practical sampler: an upper bound for what any heuristic can reach.
"""

from __future__ import annotations

import numpy as np

from .base import Sampler, Stage1, register_sampler


@register_sampler
class OracleSampler(Sampler):
    """s_p = ``Stage1.oracle_variance`` [P]."""

    name = "oracle"
    summary = "the measured per-pixel variance of the final estimator (an upper bound; needs a many-seed run)"
    needs = frozenset({"oracle_variance"})

    def score(self, stage1: Stage1) -> np.ndarray:
        return stage1.oracle_variance.copy()
