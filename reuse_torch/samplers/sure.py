"""``sure``: SURE-estimated error of a cross-bilateral filter bank (README, Method M7).

Li, Wu, Chuang, "SURE-based optimization for adaptive sampling and
reconstruction", ACM TOG 31(6), 2012 (their SBF code). Over the stage-1
pixel mean y [3, H, W] with v the variance of that mean:

- filters at spatial scales sigma_s in {0, 1, 2, 4}; sigma_s = 0 is no
  filtering (F = y, W = 1); otherwise a square window of radius
  round(2 sigma_s) (half up) and, for a tap q of pixel p,

      w_pq = exp(-|p - q|^2 / (2 sigma_s^2) - sum_f D_f(p, q) / (2 sigma_f^2))
      D_f  = sum_{c in f} (f_c(p) - f_c(q))^2 / max(var_{f,c}(p) + var_{f,c}(q), 0.01)

  features normal (sigma_f 0.8), albedo (0.25), normalised depth (0.6), no
  colour term; out-of-image taps weigh 0; the centre weighs 1.
  F = sum_q w y_q / W, W = sum_q w;
- SURE per channel (the filter is linear in y with dF_p/dy_p = 1/W):
  SURE = (F - y)^2 + 2 v / W - v, averaged over the channels;
- each scale's SURE map smoothed by the same filter at sigma_s = 4
  (normalised: sum w SURE_q / W);
- s_p = max(SURE_min, 0) / (Y(F_best)^2 + 1e-3), SURE_min the smallest
  smoothed SURE over the scales (first scale on ties) and F_best the filtered
  image of that scale. (SURE is unbiased, so it can be < 0: clamped.)

Torch float64 on zero-padded tensors; the window loop is over offsets (each
a strided view), so memory stays O(P). Cost ~ 2 x 289 taps x 7 feature
channels per pixel (about 2.6 s for 256 x 256 on one thread).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated

import numpy as np
import torch
import torch.nn.functional as nnf

from pydantic import Field, field_validator

from ..color import LUMA
from ..params import Parameters
from .base import Sampler, Stage1, register_sampler


@dataclass
class Guide:
    """Feature channels of the cross-bilateral weights, zero-padded by ``radius``.

    feat, var: [F, H + 2r, W + 2r]; inv_two_sigma2: [F, 1, 1], 1 / (2 sigma_f^2)
    of each channel's feature; valid: [H + 2r, W + 2r], 1 inside the image.
    """

    feat: torch.Tensor
    var: torch.Tensor
    inv_two_sigma2: torch.Tensor
    valid: torch.Tensor
    radius: int

    @staticmethod
    def build(features: list[tuple[torch.Tensor, torch.Tensor, float]], radius: int) -> "Guide":
        """From (feature [C, H, W], variance [C, H, W], sigma_f) triples."""
        feat = torch.cat([f for f, _, _ in features])
        var = torch.cat([v for _, v, _ in features])
        inv = torch.cat([torch.full((f.shape[0],), 1.0 / (2 * s * s), dtype=torch.float64) for f, _, s in features])
        valid = torch.ones(feat.shape[1:], dtype=torch.float64)
        return Guide(_pad(feat, radius), _pad(var, radius), inv.view(-1, 1, 1), _pad(valid[None], radius)[0], radius)

    @property
    def shape(self) -> tuple[int, int]:
        return self.valid.shape[0] - 2 * self.radius, self.valid.shape[1] - 2 * self.radius

    def shifted(self, x: torch.Tensor, dy: int, dx: int) -> torch.Tensor:
        """x[..., y + dy, x + dx] of a padded [..., H + 2r, W + 2r] tensor, as a view [..., H, W]."""
        H, W = self.shape
        r = self.radius
        return x[..., r + dy:r + dy + H, r + dx:r + dx + W]

    def feature_weight(self, dy: int, dx: int) -> torch.Tensor:
        """[H, W]: exp(-sum_f D_f / (2 sigma_f^2)) for the tap q = p + (dy, dx); 0 where q is outside the image."""
        fp, vp = self.shifted(self.feat, 0, 0), self.shifted(self.var, 0, 0)
        fq, vq = self.shifted(self.feat, dy, dx), self.shifted(self.var, dy, dx)
        d = (fp - fq) ** 2 / torch.clamp(vp + vq, min=0.01)
        return torch.exp(-(d * self.inv_two_sigma2).sum(0)) * self.shifted(self.valid, dy, dx)


def window_radius(sigma_s: float) -> int:
    """round(2 sigma_s), halves rounded up."""
    return int(math.floor(2 * sigma_s + 0.5))


def cross_bilateral(x: torch.Tensor, guide: Guide, sigmas: list[float]) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Filter x [C, H, W] at each spatial sigma_s > 0: a list of (F [C, H, W], W [H, W]).

    One pass over the offsets (dy, dx) of the largest window; each tap's
    feature weight is shared by the scales whose window contains it.
    """
    R = max(window_radius(s) for s in sigmas)
    if R > guide.radius:
        raise ValueError(f"cross_bilateral: window radius {R} > guide padding {guide.radius}")
    xp = _pad(x, guide.radius)
    acc = [(torch.zeros_like(x), torch.zeros(x.shape[1:], dtype=x.dtype)) for _ in sigmas]
    for dy in range(-R, R + 1):
        for dx in range(-R, R + 1):
            wf = guide.feature_weight(dy, dx)
            xq = guide.shifted(xp, dy, dx)
            for (F, W), s in zip(acc, sigmas):
                if max(abs(dy), abs(dx)) <= window_radius(s):
                    w = wf * math.exp(-(dy * dy + dx * dx) / (2 * s * s))
                    W += w
                    F += w * xq
    return [(F / W, W) for F, W in acc]


def sure_filter_bank(y: torch.Tensor, v: torch.Tensor, guide: Guide, scales: list[float],
                     smooth_sigma: float) -> tuple[torch.Tensor, torch.Tensor]:
    """(smoothed SURE [S, H, W], filtered images [S, 3, H, W]) of the bank; y, v [3, H, W]."""
    filtered, sure = [], []
    positive = [s for s in scales if s > 0]
    by_sigma = dict(zip(positive, cross_bilateral(y, guide, positive))) if positive else {}
    for s in scales:
        F, W = by_sigma[s] if s > 0 else (y, torch.ones_like(y[0]))
        filtered.append(F)
        sure.append(((F - y) ** 2 + 2 * v / W - v).mean(0))
    (smooth, _), = cross_bilateral(torch.stack(sure), guide, [smooth_sigma])
    return smooth, torch.stack(filtered)


def sure_score(y: torch.Tensor, v: torch.Tensor, guide: Guide, scales: list[float],
               smooth_sigma: float, eps: float) -> torch.Tensor:
    """s [H, W] = max(SURE_min, 0) / (Y(F_best)^2 + eps)."""
    smooth, filtered = sure_filter_bank(y, v, guide, scales, smooth_sigma)
    best = torch.argmin(smooth, dim=0)
    sure_min = torch.gather(smooth, 0, best[None])[0]
    f_best = torch.gather(filtered, 0, best[None, None].expand(1, 3, *best.shape))[0]
    lum = torch.einsum("c,chw->hw", torch.from_numpy(LUMA), f_best)
    return torch.clamp(sure_min, min=0.0) / (lum**2 + eps)


def _pad(x: torch.Tensor, r: int) -> torch.Tensor:
    """Zero-pad the last two dims of [C, H, W] by r."""
    return nnf.pad(x, (r, r, r, r)) if r else x


def _chw(a: np.ndarray, stage1: Stage1) -> torch.Tensor:
    """[P] or [P, C] numpy -> [C, H, W] float64 tensor."""
    img = torch.from_numpy(np.ascontiguousarray(stage1.as_image(a), np.float64))
    return img[None] if img.ndim == 2 else img.permute(2, 0, 1).contiguous()


#: the largest spatial sigma a filter may use (its window is (4 sigma + 1)^2 taps)
MAX_SIGMA = 16.0
_Sigma = Annotated[float, Field(gt=0.0, le=1e6)]


class SureParams(Parameters):
    scales: Annotated[tuple[float, ...], Field(strict=False)] = Field(
        (0.0, 1.0, 2.0, 4.0), description="spatial scales sigma_s of the filter bank (0: unfiltered)")
    smooth_sigma: float = Field(4.0, gt=0.0, le=MAX_SIGMA, description="sigma_s of the filter smoothing each SURE map")
    sigma_normal: _Sigma = Field(0.8, description="sigma_f of the normal feature")
    sigma_albedo: _Sigma = Field(0.25, description="sigma_f of the albedo feature")
    sigma_depth: _Sigma = Field(0.6, description="sigma_f of the normalised depth feature")
    eps: float = Field(1e-3, ge=1e-12, le=1e6, description="eps in SURE_min / (Y(F)^2 + eps)")

    @field_validator("scales", mode="before")
    @classmethod
    def _scales(cls, v):
        ok = isinstance(v, (list, tuple)) and 0 < len(v) <= 16 and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and 0 <= x <= MAX_SIGMA for x in v)
        if not ok:
            raise ValueError(f"'scales' must be a non-empty list of at most 16 sigma_s in [0, {MAX_SIGMA:g}], got {v!r}")
        return tuple(float(x) for x in v)


@register_sampler
class SureSampler(Sampler):
    """s_p = SURE_min / (Y(F_best)^2 + eps) of a normal/albedo/depth cross-bilateral bank (SBF)."""

    name = "sure"
    needs = frozenset({"mean", "var", "normal", "albedo", "depth", "normal_var", "albedo_var", "depth_var"})
    summary = "SURE-estimated error of a cross-bilateral filter bank over the stage-1 mean (Li et al. 2012)"
    Params = SureParams

    def guide(self, stage1: Stage1, radius: int) -> Guide:
        return Guide.build([
            (_chw(stage1.normal, stage1), _chw(stage1.normal_var, stage1), self.sigma_normal),
            (_chw(stage1.albedo, stage1), _chw(stage1.albedo_var, stage1), self.sigma_albedo),
            (_chw(stage1.depth, stage1), _chw(stage1.depth_var, stage1), self.sigma_depth),
        ], radius)

    def score(self, stage1: Stage1) -> np.ndarray:
        radius = max(window_radius(s) for s in (*self.scales, self.smooth_sigma))
        s = sure_score(_chw(stage1.mean, stage1), _chw(stage1.var, stage1), self.guide(stage1, radius),
                       list(self.scales), self.smooth_sigma, self.eps)
        return s.reshape(-1).numpy()
