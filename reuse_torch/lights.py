"""Area lights: emission lookup and next-event estimation (NEE) with MIS.

Emitted radiance is one-sided along the face normal unless the material is
two-sided. Light sampling picks an emissive triangle by power and a uniform
point on it (:class:`reuse_torch.scene.Emitters`); its solid-angle pdf is
p_w = p_A |x - y|^2 / |cos theta_y| (pbrt-v4 eq. 4.12).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from .sampling import cosine_hemisphere_pdf, dot, power_heuristic, sample_discrete, uniform_triangle
from .scene.scene import Scene
from .tracer import Hits, Tracer

NEE_DIMS = 3  # random numbers one NEE sample consumes: emitter choice + 2 for the point


def emitted(scene: Scene, hits: Hits, directions: torch.Tensor) -> torch.Tensor:
    """[R, 3] radiance emitted at the hits toward the ray origins (0 for misses and back sides)."""
    le = scene.emission()[hits.prim.clamp_min(0)]
    facing = (dot(hits.normal, directions) < 0) | scene.two_sided()[hits.prim.clamp_min(0)]
    return torch.where((hits.mask & facing)[:, None], le, torch.zeros_like(le))


def light_pdf_solid_angle(scene: Scene, hits: Hits, directions: torch.Tensor) -> torch.Tensor:
    """[R] solid-angle pdf with which NEE would have sampled the hit points (0 off the lights)."""
    pdf_a = scene.emitters().pdf_area_per_face[hits.prim.clamp_min(0)]
    cos_y = dot(hits.normal, directions).abs()
    pdf = pdf_a * hits.t**2 / cos_y.clamp_min(1e-300)
    return torch.where(hits.mask & (cos_y > 0), pdf, torch.zeros_like(pdf))


@dataclass
class NEESample:
    """One light sample per shading point: its MIS-weighted contribution and its geometry."""

    radiance: torch.Tensor  # [R, 3] Le * cos_x / p_w * w_light (times f = rho/pi by the caller)
    pdf_light: torch.Tensor  # [R] solid angle


def next_event(
    scene: Scene,
    tracer: Tracer,
    x: torch.Tensor,
    n: torch.Tensor,
    u: torch.Tensor,
    mis: bool = True,
) -> NEESample:
    """Light-sampled estimate of the cosine-weighted incident radiance at x.

    x: [R, 3] shading points; n: [R, 3] unit normals on the side of the
    viewer; u: [R, 3] uniform numbers. Returns Le(y) cos_x / p_w(y) times the
    power-heuristic weight against cosine BSDF sampling (Veach 1997, eq. 9.13)
    when ``mis``; the caller multiplies by the BSDF value rho / pi.
    """
    em = scene.emitters()
    e = sample_discrete(em.cdf, u[:, 0])
    tri = em.vertices.index_select(0, e)
    b = uniform_triangle(u[:, 1:3])
    y = (1.0 - b[:, :1] - b[:, 1:]) * tri[:, 0] + b[:, :1] * tri[:, 1] + b[:, 1:] * tri[:, 2]
    ny = em.normal.index_select(0, e)
    to_light = y - x
    dist2 = dot(to_light, to_light)
    wi = to_light * torch.rsqrt(dist2.clamp_min(1e-300))[:, None]
    cos_x = dot(n, wi)
    cos_y_signed = -dot(ny, wi)
    cos_y = torch.where(em.two_sided.index_select(0, e), cos_y_signed.abs(), cos_y_signed)
    ok = (cos_x > 0) & (cos_y > 0) & (dist2 > 0)
    pdf_light = torch.where(ok, em.pdf_area.index_select(0, e) * dist2 / cos_y.clamp_min(1e-300), 0.0)
    radiance = torch.zeros_like(x)
    idx = torch.nonzero(ok).flatten()
    if len(idx):
        take = lambda t: t.index_select(0, idx)  # noqa: E731
        o = tracer.offset_origin(take(x), take(n))
        # the light point is offset too, so the shadow ray never reaches the light's own plane
        ny_i = take(ny)
        yo = tracer.offset_origin(take(y), torch.where((take(cos_y_signed) > 0)[:, None], ny_i, -ny_i))
        seg = yo - o
        seg_len = torch.linalg.vector_norm(seg, dim=1)
        visible = ~tracer.occluded(o, seg / seg_len[:, None], seg_len)
        idx = idx[visible]
        pl, cx = pdf_light.index_select(0, idx), cos_x.index_select(0, idx)
        w = power_heuristic(pl, cosine_hemisphere_pdf(cx)) if mis else 1.0
        radiance.index_copy_(0, idx, em.emission.index_select(0, e.index_select(0, idx)) * (cx / pl * w)[:, None])
    return NEESample(radiance, pdf_light)


def lambert_brdf(albedo: torch.Tensor) -> torch.Tensor:
    """f = rho / pi for Lambertian surfaces."""
    return albedo / math.pi
