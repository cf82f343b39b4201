"""``geometric``: the AAF per-pixel sample count (README, Methods M7 and M8).

Mehta, Wang, Ramamoorthi, Durand, "Axis-aligned filtering for interactive
physically-based diffuse indirect lighting", ACM TOG 32(4), 2013:

    s_p = n_p = c O^2 (1 + mu z_max / z_min)^2 (mu O d / z_min + 1)^2

with z_min, z_max the stage-1 second-hit distances, d the pixel footprint
2 t tan(fov_y / 2) / H and the constants c, mu, O (parameters; Mehta's
Cornell-box values by default, c = 0.2 for larger scenes). Unclamped (no
[1, 100 mu] clamp, no rounding to squares).
Pixels with z_min <= 0 or a non-finite input score 0.
"""

from __future__ import annotations

import numpy as np
from pydantic import Field

from ..params import Parameters
from .base import Sampler, Stage1, register_sampler


def aaf_sample_count(z_min: np.ndarray, z_max: np.ndarray, d: np.ndarray,
                     c: float = 0.4, mu: float = 1.0, O: float = 2.8) -> np.ndarray:
    """n_p [P] = c O^2 (1 + mu z_max/z_min)^2 (mu O d/z_min + 1)^2; 0 where z_min <= 0 or anything non-finite."""
    ok = np.isfinite(z_min) & np.isfinite(z_max) & np.isfinite(d) & (z_min > 0)
    zmin = np.where(ok, z_min, 1.0)
    with np.errstate(over="ignore", invalid="ignore"):
        n = c * O**2 * (1 + mu * z_max / zmin) ** 2 * (mu * O * d / zmin + 1) ** 2
    return np.where(ok & np.isfinite(n), n, 0.0)


class GeometricParams(Parameters):
    c: float = Field(0.4, gt=0.0, le=100.0, description="c, Mehta's scale of the sample count (0.4 Cornell box, "
                                                         "0.2 larger scenes)")
    mu: float = Field(1.0, ge=0.1, le=1.0, description="mu in [0.7, 1], the bandlimit scale (1 for the Cornell box)")
    O: float = Field(2.8, gt=0.0, le=100.0, description="Omega_max, the diffuse BRDF bandlimit")


@register_sampler
class GeometricSampler(Sampler):
    """s_p = n_p of Mehta's AAF sample count from ``z_min``, ``z_max``, ``footprint``."""

    name = "geometric"
    summary = "Mehta et al.'s AAF sample count from the stage-1 second-hit distances (unclamped)"
    needs = frozenset({"z_min", "z_max", "footprint"})
    Params = GeometricParams

    def score(self, stage1: Stage1) -> np.ndarray:
        return aaf_sample_count(stage1.z_min, stage1.z_max, stage1.footprint, self.c, self.mu, self.O)
