"""The ILFR disks: pass-1 samples with their radii and the BVH over them (README, Method M6).

Sample k becomes a disk of centre h_k, normal n_k (facing its origin o_k)
and radius R_k (:func:`reuse_torch.reuse.radii.compute_radii`); the BVH
(:mod:`reuse_torch.reuse.bvh`) is what the disk query traverses.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .bvh import DiskBVH, build_disk_bvh
from .radii import compute_radii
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
        radii = compute_radii(s.centre, s.normal, s.origin, eps, r_max=r_max) if s.num_samples else np.zeros(0)
        bvh = build_disk_bvh(s.centre, s.normal, radii) if s.num_samples else None
        return Disks(s, radii, bvh)
