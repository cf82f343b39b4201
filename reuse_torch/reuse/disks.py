"""The ILFR disks: pass-1 samples with their radii and the BVH over them (README, Method M6).

Sample k becomes a disk of centre h_k, normal n_k (facing its origin o_k)
and radius R_k (:func:`reuse_torch.reuse.radii.radii_and_bvh`); the BVH
(:mod:`reuse_torch.reuse.bvh`) is what the disk query traverses.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .bvh import DiskBVH
from .radii import radii_and_bvh
from .samples import IndirectSamples


@dataclass
class Disks:
    """Pass-1 samples with their radii [M] and the BVH over them (None when M = 0)."""

    samples: IndirectSamples
    radii: np.ndarray
    bvh: DiskBVH | None = field(repr=False, default=None)

    @staticmethod
    def build(samples: IndirectSamples, eps: float, r_max: float | None = None) -> "Disks":
        """Radii (KNN, optional clamp at ``r_max``, shrink, floor ``eps``) and the BVH of ``samples``."""
        s = samples
        if not s.num_samples:
            return Disks(s, np.zeros(0), None)
        radii, bvh = radii_and_bvh(s.centre, s.normal, s.origin, eps, r_max=r_max)
        return Disks(s, radii, bvh)
