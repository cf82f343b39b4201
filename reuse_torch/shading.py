"""Per-vertex shading of Lambertian paths in numba: emission, NEE with MIS, BSDF sampling, roulette.

Scalar functions of one path vertex (pbrt-v4's ``PathIntegrator::Li`` loop
body), inlined into the path tracer's per-path kernel
(:mod:`reuse_torch.integrators.path_kernel`) and ILFR pass 2's
(:mod:`reuse_torch.integrators.pass2_kernel`); per-ray scalar code reads like
the textbook formulas:

- emitted radiance, one-sided along the face normal unless two-sided;
- next-event estimation: an emitter triangle chosen by power, a uniform point
  on it, solid-angle pdf p_w = p_A |x - y|^2 / |cos theta_y| (pbrt-v4 eq. 4.12);
- Veach's power heuristic (Veach 1997, eq. 9.13) between NEE and cosine BSDF
  sampling, pdf cos theta / pi (:func:`reuse_torch.numba_math.cosine_direction`);
- Russian roulette with survival probability max(beta) (pbrt-v4 section 13.1.1);
- ray origins offset off the surface by Waechter and Binder's method
  ("A fast and robust method for avoiding self-intersection", Ray Tracing
  Gems ch. 6): int_scale ULPs (of float32, Embree's precision) along the
  normal, or float_scale times the hit triangle's own magnitude (its largest
  |vertex coordinate|) near the origin. The bound is per hit, never the
  scene's: a huge or far-away object changes no other object's offsets, and
  scaling a scene by s scales every offset by s (README, Method M0).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .numba_math import cosine_direction, float32_ulp

INT_SCALE = 256.0
ORIGIN = 1.0 / 32.0
FLOAT_SCALE = 1.0 / 65536.0
INV_PI = 1.0 / math.pi

# estimator codes
MIS, LIGHT_ONLY, BSDF_ONLY = 0, 1, 2
CAMERA_RAY = -1.0  # pdf_prev of a camera ray: its emission is always counted, unweighted


@numba.njit(cache=True, inline="always")
def offset_coord(p: float, n: float, scale: float) -> float:
    """Waechter-Binder offset of one coordinate along n (in float64, then rounded by the caller).

    Moving by INT_SCALE * n float32 ULPs of p equals the integer-reinterpret
    trick of the paper; within ORIGIN * scale of 0, where ULPs vanish, move by
    FLOAT_SCALE * scale * n instead. ``scale`` is the magnitude of the hit
    triangle (:meth:`reuse_torch.scene.scene.Scene.face_scale`): Embree's
    float32 test works on the vertices relative to the ray origin, so its
    rounding error near the origin is a fraction of that magnitude.
    """
    a = abs(p)
    if a < ORIGIN * scale:
        return p + FLOAT_SCALE * scale * n
    return p + n * INT_SCALE * float32_ulp(a)  # a = m 2^e, 0.5 <= m < 1: float32 ULP = 2^(e - 24)


@numba.njit(cache=True, parallel=True)
def offset_points(p, n, scale, out):
    """out[r] = p[r] offset along n[r] (see :func:`offset_coord`); p, n, out: [R, 3] float64; scale: [R]."""
    for r in numba.prange(p.shape[0]):
        for c in range(3):
            out[r, c] = offset_coord(p[r, c], n[r, c], scale[r])


@numba.njit(cache=True, inline="always")
def power_heuristic(pa: float, pb: float) -> float:
    a2, b2 = pa * pa, pb * pb
    return a2 / (a2 + b2) if a2 > 0.0 else 0.0


@numba.njit(cache=True, inline="always")
def _search_cdf(cdf, u: float) -> int:
    """Smallest i with u < cdf[i] (inverse-cdf sampling of a discrete distribution)."""
    lo, hi = 0, cdf.shape[0] - 1
    while lo < hi:
        mid = (lo + hi) // 2
        if u < cdf[mid]:
            hi = mid
        else:
            lo = mid + 1
    return lo


@numba.njit(cache=True, inline="always")
def emission_weight(dn: float, two_sided: bool, pdf_area: float, t_in: float, pdf_prev: float, estimator: int) -> float:
    """MIS weight of the emission seen at a vertex (README, Method M10.4); 0 on a face's non-emitting side.

    dn: cosine between the face normal and the arriving direction (< 0: the
    front side); pdf_area: the face's light-sampling pdf in area measure (0
    for non-emitters); t_in: distance travelled; pdf_prev: solid-angle pdf of
    the BSDF sample that made the ray (CAMERA_RAY for camera rays).
    """
    w = 0.0
    if dn < 0.0 or two_sided:
        if pdf_prev == CAMERA_RAY or estimator == BSDF_ONLY:
            w = 1.0
        elif estimator == MIS and pdf_area > 0.0:
            p_light = pdf_area * t_in * t_in / max(abs(dn), 1e-300)
            w = power_heuristic(pdf_prev, p_light)
        elif estimator == MIS:
            w = 1.0
    return w


@numba.njit(cache=True, inline="always")
def sample_light(u0, u1, u2, px, py, pz, nx, ny, nz, em_cdf, em_vertices, em_normal, em_two_sided, em_pdf_area,
                 em_scale, scale, estimator):
    """Next-event estimation at the point p with shading normal n (README, Method M10.1-M10.3).

    Picks an emitter triangle by power (u0), a uniform point y on it (u1, u2).
    Returns (e, k, ox, oy, oz, sx, sy, sz, slen): the emitter, the factor k =
    cos_x / p_w w_light / pi (the contribution is beta albedo Le_e k if the
    shadow segment is free), and the shadow segment between the two offset
    points (origin o, unit direction s, length slen); slen = 0: no contribution.
    """
    e = _search_cdf(em_cdf, u0)
    su = math.sqrt(u1)
    b1, b2 = u2 * su, 1.0 - su
    b0 = 1.0 - b1 - b2
    yx = b0 * em_vertices[e, 0, 0] + b1 * em_vertices[e, 1, 0] + b2 * em_vertices[e, 2, 0]
    yy = b0 * em_vertices[e, 0, 1] + b1 * em_vertices[e, 1, 1] + b2 * em_vertices[e, 2, 1]
    yz = b0 * em_vertices[e, 0, 2] + b1 * em_vertices[e, 1, 2] + b2 * em_vertices[e, 2, 2]
    lx, ly, lz = yx - px, yy - py, yz - pz
    dist2 = lx * lx + ly * ly + lz * lz
    if not dist2 > 0.0:
        return e, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    inv = 1.0 / math.sqrt(dist2)
    lx, ly, lz = lx * inv, ly * inv, lz * inv
    cos_x = nx * lx + ny * ly + nz * lz
    cos_y_s = -(em_normal[e, 0] * lx + em_normal[e, 1] * ly + em_normal[e, 2] * lz)
    cos_y = abs(cos_y_s) if em_two_sided[e] else cos_y_s
    if not (cos_x > 0.0 and cos_y > 0.0):
        return e, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    p_light = em_pdf_area[e] * dist2 / cos_y
    wl = power_heuristic(p_light, cos_x * INV_PI) if estimator == MIS else 1.0
    k = cos_x / p_light * wl * INV_PI
    # shadow segment between the two offset points
    ls = 1.0 if cos_y_s > 0.0 else -1.0
    ox, oy, oz = offset_coord(px, nx, scale), offset_coord(py, ny, scale), offset_coord(pz, nz, scale)
    ex = offset_coord(yx, ls * em_normal[e, 0], em_scale[e])
    ey = offset_coord(yy, ls * em_normal[e, 1], em_scale[e])
    ez = offset_coord(yz, ls * em_normal[e, 2], em_scale[e])
    sx, sy, sz = ex - ox, ey - oy, ez - oz
    slen = math.sqrt(sx * sx + sy * sy + sz * sz)
    if not slen > 0.0:
        return e, k, ox, oy, oz, 0.0, 0.0, 0.0, 0.0
    return e, k, ox, oy, oz, sx / slen, sy / slen, sz / slen, slen


@numba.njit(cache=True, inline="always")
def roulette(b0: float, b1: float, b2: float, u: float, rr: bool):
    """Russian roulette on the throughput b after scattering (README, Method M10.5): (survive, b0, b1, b2).

    Survival probability q = min(1, max_c b_c) from vertex rr_depth on (rr),
    the survivors' throughput divided by q; a zero throughput always ends the path.
    """
    q = max(max(max(0.0, b0), b1), b2)
    survive = q > 0.0
    if rr and survive:
        q = min(q, 1.0)
        survive = u < q
        b0, b1, b2 = b0 / q, b1 / q, b2 / q
    return survive, b0, b1, b2
