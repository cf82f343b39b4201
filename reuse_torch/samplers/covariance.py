"""``covariance``: the covariance heuristic of the seed paper (README, Methods M4, M5 and M7).

"Variance analysis and adaptive sampling for indirect light path reuse"
(JCST 2016), eqs. 8-9: with w_{p,i,k} the luminance weight of cached sample k
in reconstruction ray i of pixel p,

    s_p = H_p = sum_k (A_{p,k}^2 - B_{p,k}),   A = sum_i w,  B = sum_i w^2

computed from the stage-1 reuse matrices (:meth:`ReuseMatrices.heuristic`,
which clamps each term at 0) or taken from ``Stage1.heuristic`` if given
(e.g. the AAF window heuristic H_Omega, README, Method M8).
"""

from __future__ import annotations

import numpy as np

from .base import Sampler, Stage1, register_sampler


@register_sampler
class CovarianceSampler(Sampler):
    """s_p = H_p; reads ``Stage1.heuristic`` if present, else ``Stage1.matrices.heuristic()``.

    ``needs`` names ``heuristic``: the pipeline's stage-1 reconstruction folds
    H_p per pixel without keeping the matrices (bit-identical to
    ``matrices.heuristic()``, tests/test_pixel_fold.py), which saves the
    unfused query and aggregation of the heuristic pass. A Stage1 with only
    ``matrices`` passes :meth:`check_inputs` too.
    """

    name = "covariance"
    summary = "the seed paper's covariance heuristic H_p = sum_k (A_pk^2 - B_pk) of the stage-1 reuse matrices"
    needs = frozenset({"heuristic"})

    def check_inputs(self, stage1: Stage1) -> None:
        if stage1.heuristic is None and stage1.matrices is None:
            raise ValueError(f"sampler '{self.name}' needs Stage1 field 'matrices' (or 'heuristic'), both are None")

    def score(self, stage1: Stage1) -> np.ndarray:
        if stage1.heuristic is not None:
            return stage1.heuristic
        return stage1.matrices.heuristic()
