"""Sampling routines in torch (pbrt-v4 chapter A.5), vectorised over rays.

The torch dialect; the numba kernels use :mod:`reuse_torch.numba_math`
(the same basis and the same mapping, per ray). These serve the ILFR passes.
Inputs and outputs are float64 torch tensors; ``u`` are uniform numbers in [0, 1).
"""

from __future__ import annotations

import math

import torch


def orthonormal_basis(n: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Tangents (t, b) with (t, b, n) right-handed orthonormal.

    Duff et al., "Building an orthonormal basis, revisited", JCGT 6(1), 2017.
    n: [R, 3] unit normals.
    """
    sign = torch.where(n[:, 2] >= 0, 1.0, -1.0).to(n.dtype)
    a = -1.0 / (sign + n[:, 2])
    b = n[:, 0] * n[:, 1] * a
    t = torch.stack([1.0 + sign * n[:, 0] ** 2 * a, sign * b, -sign * n[:, 0]], dim=1)
    bt = torch.stack([b, sign + n[:, 1] ** 2 * a, -n[:, 1]], dim=1)
    return t, bt


def to_world(local: torch.Tensor, n: torch.Tensor) -> torch.Tensor:
    """Rotate local directions [R, 3] (z up) into the frame of normals n [R, 3]."""
    t, b = orthonormal_basis(n)
    return local[:, :1] * t + local[:, 1:2] * b + local[:, 2:3] * n


def cosine_hemisphere(u: torch.Tensor, n: torch.Tensor) -> torch.Tensor:
    """Cosine-weighted directions about n (Malley's method): [R, 3] unit, pdf = cos(theta) / pi.

    u: [R, 2]; n: [R, 3] unit normals.
    """
    r = torch.sqrt(u[:, 0])
    phi = 2.0 * math.pi * u[:, 1]
    z = torch.sqrt((1.0 - u[:, 0]).clamp_min(0.0))
    local = torch.stack([r * torch.cos(phi), r * torch.sin(phi), z], dim=1)
    return to_world(local, n)


