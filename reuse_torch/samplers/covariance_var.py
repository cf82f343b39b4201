"""``covariance_var``: the covariance term with per-sample variances (README, Method M7, beyond the paper).

The seed paper's stated future work: keep Var[psi_k] = s_k^2 in the
covariance term of eq. 7 instead of assuming it constant (README, Method M3),

    C_{p,c} = sum_k (A_{p,k,c}^2 - B_{p,k,c}) s_{k,c}^2          (per channel, terms clamped at 0)
    s_p     = sum_c Y_c C_{p,c},   (Y_R, Y_G, Y_B) = (0.2126, 0.7152, 0.0722)

with s_k^2 = ``Stage1.psi_var`` estimated per cached sample.
"""

from __future__ import annotations

import numpy as np

from ..color import LUMA
from .base import Sampler, Stage1, register_sampler


@register_sampler
class CovarianceVarSampler(Sampler):
    """s_p = Y(C_p), C_p = :meth:`ReuseMatrices.pixel_terms` (psi = 0, s2 = psi_var).C [P, 3]."""

    name = "covariance_var"
    summary = "the covariance term with per-sample variances, sum_k (A_pk^2 - B_pk) s_k^2 (the paper's future work)"
    needs = frozenset({"matrices", "psi_var"})

    def score(self, stage1: Stage1) -> np.ndarray:
        mat = stage1.matrices
        terms = mat.pixel_terms(np.zeros((mat.num_samples, 3)), stage1.psi_var)
        return terms.C @ LUMA
