"""The cached indirect light samples of pass 1 (README, Methods M1 and M6).

Pass 1 (:func:`reuse_torch.integrators.ilfr.sample_indirect`) traces, per
pixel, camera rays and one cosine-weighted secondary ray each; every
secondary hit h_k becomes a sample: where it lies, which way it faces, the
radiance psi_k it sends back toward its origin o_k, and what its pixel needs
to fall back on it. All arrays are numpy (the disk radii, the BVH and the
reuse matrices read them without conversion).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class IndirectSamples:
    """The cached indirect light samples of pass 1 (the disks, before radii).

    centre [M, 3] (h), normal [M, 3] (n_h, facing the origin), origin [M, 3]
    (o), psi [M, 3] (radiance leaving h toward o, emission excluded),
    psi_direct [M, 3] (its once-scattered part), rho_h [M, 3] (albedo at h),
    rho_o [M, 3] (albedo at o), normal_o [M, 3] (normal at o, facing the
    camera), cam_dist [M] (|o - camera|), pixel [M] int64 (source pixel), psi_var
    [M, 3] or None (Var[psi_k] estimated from two independent sub-paths).
    ``rays`` [P] int64 counts the pass-1 camera rays spawned per pixel (M_p,
    escaped ones included); ``escaped`` the secondary rays that hit nothing
    (or a black surface: no sample either, see
    :func:`reuse_torch.integrators.ilfr.sample_indirect`).
    """

    centre: np.ndarray
    normal: np.ndarray
    origin: np.ndarray
    psi: np.ndarray
    psi_direct: np.ndarray
    rho_h: np.ndarray
    rho_o: np.ndarray
    normal_o: np.ndarray
    cam_dist: np.ndarray
    pixel: np.ndarray
    psi_var: np.ndarray | None
    rays: np.ndarray
    escaped: int = 0
    primary_missed: int = 0
    nonfinite: int = 0  # samples whose psi was NaN/Inf, zeroed

    @property
    def num_samples(self) -> int:
        return len(self.pixel)

    def pooled(self, other: "IndirectSamples") -> "IndirectSamples":
        """Both sample sets as one (stage-1 and stage-2 samples pooled)."""
        def cat(a, b):
            return None if a is None or b is None else np.concatenate([a, b])
        return IndirectSamples(**{k: cat(getattr(self, k), getattr(other, k)) for k in SAMPLE_FIELDS},
                               rays=self.rays + other.rays, escaped=self.escaped + other.escaped,
                               primary_missed=self.primary_missed + other.primary_missed,
                               nonfinite=self.nonfinite + other.nonfinite)


SAMPLE_FIELDS = ("centre", "normal", "origin", "psi", "psi_direct", "rho_h", "rho_o", "normal_o", "cam_dist", "pixel", "psi_var")
