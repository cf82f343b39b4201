"""Per-vertex shading of Lambertian paths in numba: emission, NEE with MIS, BSDF sampling, roulette.

Scalar functions of one path vertex (pbrt-v4's ``PathIntegrator::Li`` loop
body), inlined into the path tracer's per-path kernel
(:mod:`reuse_torch.integrators.path_kernel`); per-ray scalar code reads like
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
from typing import NamedTuple

import numba
import numpy as np

from .numba_math import cosine_direction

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
    _, e = math.frexp(a)  # a = m 2^e, 0.5 <= m < 1: float32 ULP = 2^(e - 24)
    return p + n * INT_SCALE * math.ldexp(1.0, e - 24)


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


class VertexShading(NamedTuple):
    """The outputs of :func:`shade_vertices` for L vertices, in its argument order (``*shaded`` passes them)."""

    emitted: np.ndarray  # [L, 3] beta Le w_bsdf: emission at the vertex, MIS-weighted
    nee_origin: np.ndarray  # [L, 3] shadow ray origin
    nee_dir: np.ndarray  # [L, 3] shadow ray unit direction
    nee_tmax: np.ndarray  # [L] shadow ray length, > 0 where a shadow ray is needed
    nee_value: np.ndarray  # [L, 3] beta f Le cos_x / p_w w_light, if the shadow ray is unoccluded
    next_origin: np.ndarray  # [L, 3] continuation ray origin
    next_dir: np.ndarray  # [L, 3] continuation ray unit direction
    next_beta: np.ndarray  # [L, 3] continuation throughput
    next_pdf: np.ndarray  # [L] solid-angle pdf of the continuation direction
    alive: np.ndarray  # [L] bool: the path goes on

    @staticmethod
    def empty(num_vertices: int) -> "VertexShading":
        L = num_vertices
        v3 = lambda: np.empty((L, 3))  # noqa: E731
        return VertexShading(v3(), v3(), v3(), np.empty(L), v3(), v3(), v3(), v3(), np.empty(L), np.empty(L, bool))


@numba.njit(cache=True, parallel=True)
def shade_vertices(
    pos, face_n, d_in, prim, t_in, pdf_prev, beta, u,
    albedo, emission, two_sided, pdf_area_face, face_scale,
    em_cdf, em_vertices, em_normal, em_emission, em_two_sided, em_pdf_area, em_scale,
    estimator, do_nee, do_extend, rr,
    emit_out, nee_o, nee_d, nee_tmax, nee_val, next_o, next_d, next_beta, next_pdf, alive,
):
    """The per-vertex functions above over L vertices at once, for wavefront callers (ILFR pass 2).

    Inputs per vertex: pos, face_n (unit face normal), d_in (unit arrival
    direction) [L, 3]; prim [L] int64; t_in [L]; pdf_prev [L] (CAMERA_RAY for
    camera rays); beta [L, 3]; u [L, 6] (NEE: 3, direction: 2, roulette: 1);
    scene tables per face [F, ...] and per emitter [E, ...]. Outputs (written,
    not accumulated; :class:`VertexShading` holds them): emit_out = beta Le
    w_bsdf; the shadow ray (nee_o, nee_d, nee_tmax > 0 where needed) carrying
    nee_val = beta f Le cos_x / p_w w_light; the continuation ray next_o,
    next_d, next_beta, next_pdf and alive.
    """
    for r in numba.prange(pos.shape[0]):
        f = prim[r]
        dn = face_n[r, 0] * d_in[r, 0] + face_n[r, 1] * d_in[r, 1] + face_n[r, 2] * d_in[r, 2]
        sgn = 1.0 if dn < 0.0 else -1.0  # shading normal on the side the path came from
        nx, ny, nz = sgn * face_n[r, 0], sgn * face_n[r, 1], sgn * face_n[r, 2]
        w = emission_weight(dn, two_sided[f], pdf_area_face[f], t_in[r], pdf_prev[r], estimator)
        for c in range(3):
            emit_out[r, c] = beta[r, c] * emission[f, c] * w
            nee_val[r, c] = 0.0
        nee_tmax[r] = 0.0
        if do_nee:
            e, k, ox, oy, oz, sx, sy, sz, slen = sample_light(
                u[r, 0], u[r, 1], u[r, 2], pos[r, 0], pos[r, 1], pos[r, 2], nx, ny, nz, em_cdf, em_vertices,
                em_normal, em_two_sided, em_pdf_area, em_scale, face_scale[f], estimator)
            if k > 0.0:
                for c in range(3):
                    nee_val[r, c] = beta[r, c] * albedo[f, c] * em_emission[e, c] * k
                if slen > 0.0:
                    nee_o[r, 0], nee_o[r, 1], nee_o[r, 2] = ox, oy, oz
                    nee_d[r, 0], nee_d[r, 1], nee_d[r, 2] = sx, sy, sz
                    nee_tmax[r] = slen
        alive[r] = False
        if do_extend:
            wx, wy, wz, cos_theta = cosine_direction(u[r, 3], u[r, 4], nx, ny, nz)
            survive, b0, b1, b2 = roulette(beta[r, 0] * albedo[f, 0], beta[r, 1] * albedo[f, 1],
                                           beta[r, 2] * albedo[f, 2], u[r, 5], rr)
            next_beta[r, 0], next_beta[r, 1], next_beta[r, 2] = b0, b1, b2
            if survive:
                alive[r] = True
                next_d[r, 0], next_d[r, 1], next_d[r, 2] = wx, wy, wz
                next_o[r, 0] = offset_coord(pos[r, 0], nx, face_scale[f])
                next_o[r, 1] = offset_coord(pos[r, 1], ny, face_scale[f])
                next_o[r, 2] = offset_coord(pos[r, 2], nz, face_scale[f])
                next_pdf[r] = max(cos_theta, 0.0) * INV_PI
