"""Sampling routines (pbrt-v4 chapter A.5 and section 12.6), vectorised over rays.

All inputs and outputs are float64 torch tensors; ``u`` are uniform numbers in [0, 1).
"""

from __future__ import annotations

import math

import torch


def dot(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """[R] row-wise dot product of [R, 3] tensors."""
    return torch.einsum("ij,ij->i", a, b)


def normalize(v: torch.Tensor) -> torch.Tensor:
    return v / torch.linalg.norm(v, dim=-1, keepdim=True).clamp_min(1e-300)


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


def cosine_hemisphere_pdf(cos_theta: torch.Tensor) -> torch.Tensor:
    return cos_theta.clamp_min(0.0) / math.pi


def uniform_triangle(u: torch.Tensor) -> torch.Tensor:
    """Uniform barycentrics (b1, b2) on a triangle: [R, 2] (pbrt-v4 eq. A.12, sqrt mapping)."""
    su = torch.sqrt(u[:, 0])
    return torch.stack([u[:, 1] * su, 1.0 - su], dim=1)


def sample_discrete(cdf: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """Index i with probability cdf[i] - cdf[i-1]: [R] int64 (inverse cdf by binary search)."""
    return torch.searchsorted(cdf, u.contiguous(), right=True).clamp_max(len(cdf) - 1)


def power_heuristic(pdf_a: torch.Tensor, pdf_b: torch.Tensor) -> torch.Tensor:
    """Veach's power heuristic (beta = 2) weight of strategy a: f_a^2 / (f_a^2 + f_b^2)."""
    a2, b2 = pdf_a * pdf_a, pdf_b * pdf_b
    return torch.where(a2 > 0, a2 / (a2 + b2).clamp_min(1e-300), torch.zeros_like(a2))
