"""``entropy``: inner-pixel entropy and inter-pixel coherence (README, Method M7).

Xu et al., hybrid refinement criterion after Rigau, Feixas, Sbert ("Entropy-
based adaptive sampling", Graphics Interface 2003). For n non-negative
values y_i (luminances), q_i = y_i / sum_j y_j and the Tsallis entropy with
entropic index q = 2,

    S = (1 - sum_i q_i^2) / (2 - 1),   S_max = 1 - 1/n   (all q_i = 1/n)
    C = 1 - S / S_max                  (0 if n < 2 or sum_i y_i = 0)

C is 0 for equal values and 1 when one value holds everything. Then

    C_in(p)    = C over the luminances of pixel p's stage-1 samples
    C_inter(p) = C over Y(mean_q) of the in-image 3x3 neighbours q of p (p included)
    s_p = w C_in + (1 - w) C_inter,   w = 0.5

Negative luminances are clamped to 0 (q_i must be a distribution);
neighbours with a non-finite mean are skipped.
"""

from __future__ import annotations

import numpy as np
from pydantic import Field

from ..color import LUMA
from ..film import pixel_sum
from ..params import Parameters
from .base import Sampler, Stage1, register_sampler


def tsallis_coherence(n: np.ndarray, sum_y: np.ndarray, sum_y2: np.ndarray) -> np.ndarray:
    """C = 1 - S/S_max from the count n, sum y and sum y^2 of each set (any shape); 0 if n < 2 or sum y <= 0.

    S = 1 - sum y^2 / (sum y)^2 and S_max = 1 - 1/n, so C = (n sum q^2 - 1) / (n - 1).
    """
    n = np.asarray(n, np.float64)
    ok = (n >= 2) & (sum_y > 0)
    nn = np.where(ok, n, 2.0)
    sq = np.where(ok, sum_y2 / np.where(ok, sum_y, 1.0) ** 2, 0.0)
    c = 1.0 - (1.0 - sq) / (1.0 - 1.0 / nn)
    return np.where(ok, np.clip(c, 0.0, 1.0), 0.0)


def inner_coherence(sample_pixel: np.ndarray, sample_value: np.ndarray, num_pixels: int) -> np.ndarray:
    """C_in [P] over each pixel's sample luminances."""
    y = np.maximum(sample_value @ LUMA, 0.0)
    n = np.bincount(sample_pixel, minlength=num_pixels)
    s1 = pixel_sum(sample_pixel, y, num_pixels)
    s2 = pixel_sum(sample_pixel, y * y, num_pixels)
    return tsallis_coherence(n, s1, s2)


def inter_coherence(lum: np.ndarray) -> np.ndarray:
    """C_inter [H, W] over the in-image 3x3 neighbourhood of a luminance image [H, W]."""
    H, W = lum.shape
    pad = np.pad(np.maximum(lum, 0.0), 1, constant_values=np.nan)
    n, s1, s2 = np.zeros((H, W)), np.zeros((H, W)), np.zeros((H, W))
    for dy in range(3):
        for dx in range(3):
            v = pad[dy:dy + H, dx:dx + W]
            ok = np.isfinite(v)
            v = np.where(ok, v, 0.0)
            n += ok
            s1 += v
            s2 += v * v
    return tsallis_coherence(n, s1, s2)


class EntropyParams(Parameters):
    inner_weight: float = Field(0.5, ge=0.0, le=1.0, description="w, the weight of the inner-pixel term C_in")


@register_sampler
class EntropySampler(Sampler):
    """s_p = w C_in + (1 - w) C_inter (Tsallis q = 2 coherence of samples and of neighbour means)."""

    name = "entropy"
    needs = frozenset({"sample_pixel", "sample_value", "mean"})
    summary = "Tsallis-entropy coherence of a pixel's stage-1 samples and of its 3x3 neighbours' means"
    Params = EntropyParams

    def score(self, stage1: Stage1) -> np.ndarray:
        c_in = inner_coherence(stage1.sample_pixel, stage1.sample_value, stage1.num_pixels)
        c_inter = inter_coherence(stage1.as_image(stage1.mean @ LUMA)).reshape(-1)
        return self.inner_weight * c_in + (1.0 - self.inner_weight) * c_inter
