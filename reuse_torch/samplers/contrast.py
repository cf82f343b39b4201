"""``contrast``: Mitchell's contrast refinement test (README, Method M7).

Mitchell, "Generating antialiased images at low sampling densities",
SIGGRAPH 1987. Per channel c, over the stage-1 sample values of pixel p and
its 3x3 neighbours N(p) (in-image pixels only; pixels with no sample add nothing),

    I_max,c = max_{q in N(p)} x_{q,c}     I_min,c = min_{q in N(p)} x_{q,c}
    C_c = (I_max,c - I_min,c) / (I_max,c + I_min,c)   (0 when I_max,c + I_min,c <= 1e-12)
    s_p = max_c C_c / T_c,   T = (0.4, 0.3, 0.6)   (R, G, B)

where x_q is, with ``over: means`` (the default), pixel q's stage-1 mean
indirect radiance, and with ``over: samples`` each of q's stage-1 samples
(max / min over all of them). Mitchell measured contrast on pixel radiance
samples; a single *indirect* sample is 0 whenever its path found no light,
so on a scene like ``boxes_room`` nearly every 3x3 window holds a 0 and the
per-sample contrast saturates at 1 everywhere (score 1/0.3 in every pixel:
uniform sampling in disguise). The pixel means of M_1 samples have the
spread the test needs; ``samples`` is kept for comparison.
"""

from __future__ import annotations

import math
from typing import Annotated

import numpy as np
import torch
from typing import Literal

from pydantic import Field, field_validator

from ..params import Parameters
from .base import Sampler, Stage1, register_sampler


def pixel_extrema(sample_pixel: np.ndarray, sample_value: np.ndarray, num_pixels: int
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel (max [P, 3], min [P, 3]) of the samples; -inf / +inf where a pixel has none."""
    hi = np.full((num_pixels, 3), -np.inf)
    lo = np.full((num_pixels, 3), np.inf)
    np.maximum.at(hi, sample_pixel, sample_value)
    np.minimum.at(lo, sample_pixel, sample_value)
    return hi, lo


def neighbourhood_max(img: np.ndarray, radius: int = 1) -> np.ndarray:
    """Max over the (2r+1)^2 window of [H, W, C]; out-of-image taps are ignored.

    A grey-scale dilation with a flat square structuring element
    (``kornia.morphology.dilation``, geodesic border: taps outside the image do
    not count), exact in float64; -inf marks pixels without samples.
    """
    import kornia

    t = torch.from_numpy(np.ascontiguousarray(img, np.float64)).permute(2, 0, 1)[None]
    se = torch.ones(2 * radius + 1, 2 * radius + 1, dtype=torch.float64)
    return kornia.morphology.dilation(t, se, border_type="geodesic", engine="unfold")[0].permute(1, 2, 0).numpy()


def michelson_contrast(hi: np.ndarray, lo: np.ndarray, eps: float = 1e-12) -> np.ndarray:
    """(hi - lo) / (hi + lo), 0 where hi + lo <= eps or either is infinite (no sample)."""
    with np.errstate(invalid="ignore"):  # -inf + inf where a neighbourhood has no sample
        den = hi + lo
    ok = np.isfinite(hi) & np.isfinite(lo) & (den > eps)
    return np.divide(hi - lo, den, out=np.zeros_like(den), where=ok)


class ContrastParams(Parameters):
    thresholds: Annotated[tuple[float, float, float], Field(strict=False)] = Field(
        (0.4, 0.3, 0.6), description="T_c, the contrast per channel (R, G, B) that scores 1 (Mitchell: 0.4, 0.3, 0.6)")

    over: Literal["means", "samples"] = Field(
        "means", description="contrast over the 3x3 pixels' stage-1 means, or over all their samples (saturates on indirect light)")

    @field_validator("thresholds", mode="before")
    @classmethod
    def _three_positive(cls, v):
        ok = isinstance(v, (list, tuple)) and len(v) == 3 and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and 1e-6 <= x <= 1e6 for x in v)
        if not ok:
            raise ValueError(f"'thresholds' must be 3 positive numbers (R, G, B) in [1e-6, 1e6], got {v!r}")
        return tuple(float(x) for x in v)


@register_sampler
class ContrastSampler(Sampler):
    """s_p = max_c C_c / T_c, Michelson contrast over the 3x3 neighbourhood's stage-1 samples."""

    name = "contrast"
    needs = frozenset({"sample_pixel", "sample_value", "mean"})
    summary = "Mitchell's contrast over the 3x3 neighbourhood's stage-1 samples, per channel over a threshold"
    Params = ContrastParams

    def __init__(self, **params):
        super().__init__(**params)
        if self.over == "samples":  # the pixel means are not read
            self.needs = type(self).needs - {"mean"}

    def score(self, stage1: Stage1) -> np.ndarray:
        if self.over == "means":
            has = np.bincount(stage1.sample_pixel, minlength=stage1.num_pixels) > 0
            hi = np.where(has[:, None], stage1.mean, -np.inf)
            lo = np.where(has[:, None], stage1.mean, np.inf)
        else:
            hi, lo = pixel_extrema(stage1.sample_pixel, stage1.sample_value, stage1.num_pixels)
        hi = neighbourhood_max(stage1.as_image(hi)).reshape(-1, 3)
        lo = -neighbourhood_max(stage1.as_image(-lo)).reshape(-1, 3)
        return (michelson_contrast(hi, lo) / np.asarray(self.thresholds)).max(axis=1)
