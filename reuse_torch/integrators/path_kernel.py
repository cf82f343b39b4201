"""The path tracer's fused kernel: one numba thread traces whole paths, Embree called per ray (README, Method M10).

:func:`trace_paths` runs every path of a batch from its first hit to its end
inside one parallel numba kernel: closest hits and shadow rays go straight to
Embree (:mod:`reuse_torch.rtcore`), the per-vertex shading is
:mod:`reuse_torch.shading`, and the random numbers are computed in place
(:func:`reuse_torch.rng.uniform_at`). No Python, torch or numpy runs between
bounces, so there is no per-bounce fixed cost (kernel launches, gathers,
compaction, float32 copies), which dominated at low spp and in the long tail
of bounces where few paths are alive (``scripts/bench_path.py``).

Every operation is the one the earlier wavefront loop did, in the same order
(camera rays, per-vertex arithmetic, float32 rounding of the rays handed to
Embree, and the order in which each path's contributions are summed), so the
images are bit-identical to it for every seed.
"""

from __future__ import annotations

import numba
import numpy as np

from .. import rng, rtcore
from ..numba_math import cosine_direction
from ..shading import BSDF_ONLY, CAMERA_RAY, INV_PI, LIGHT_ONLY, emission_weight, offset_coord, roulette, sample_light
from ..work_queue import new_counter, take

DIMS_PER_BOUNCE = 6  # NEE: 3, BSDF direction: 2, Russian roulette: 1
MAX_BOUNCES = 1024  # safety cap for max_depth = -1 (RR ends paths long before)
#: paths per block, the unit of work the threads take from a shared counter (:mod:`reuse_torch.work_queue`):
#: as a prange's items, numba's OpenMP layer would give one thread a chunk's upper rows and the other its lower
#: rows, and the cheaper half (an emitter, the background) would leave a thread idle
BLOCK = 64


@numba.njit(cache=True, inline="always")
def _hit_point(vertices, f, b1, b2, c):
    """Coordinate c of the point with barycentrics (1 - b1 - b2, b1, b2) on triangle f (as the tracer computes it)."""
    b0 = 1.0 - b1 - b2
    return b0 * vertices[f, 0, c] + b1 * vertices[f, 1, c] + b2 * vertices[f, 2, c]


@numba.njit(cache=True)
def _trace_path(r, scene, f32, w32, addr, o, d, base, dim0, first_prim, first_pos, first_t, use_first,
                vertices, normals, albedo, emission, two_sided, pdf_area_face, face_scale,
                em_cdf, em_vertices, em_normal, em_emission, em_two_sided, em_pdf_area, em_scale,
                estimator, segments, rr_depth, out):
    """Trace path r from its camera (or given) ray; adds its emitted / direct / indirect radiance to out[:, r]."""
    if use_first:
        f, t = first_prim[r], first_t[r]
        if f < 0:
            return
        px, py, pz = first_pos[r, 0], first_pos[r, 1], first_pos[r, 2]
    else:
        f, t, b1, b2 = rtcore.intersect1(scene, f32, w32, addr, o[r, 0], o[r, 1], o[r, 2], d[r, 0], d[r, 1], d[r, 2])
        if f < 0:
            return
        px, py, pz = _hit_point(vertices, f, b1, b2, 0), _hit_point(vertices, f, b1, b2, 1), _hit_point(vertices, f, b1, b2, 2)
    dx, dy, dz = d[r, 0], d[r, 1], d[r, 2]
    pdf_prev = CAMERA_RAY
    beta0 = beta1 = beta2 = 1.0
    for depth in range(MAX_BOUNCES):  # ``depth``: index of the vertex being shaded, 0 = first hit
        if depth + 1 > segments:
            break
        dim = dim0 + DIMS_PER_BOUNCE * depth
        do_more = depth + 2 <= segments
        # light-only: the next vertex adds only NEE, which needs one more segment
        do_extend = do_more if estimator != LIGHT_ONLY else depth + 3 <= segments
        fnx, fny, fnz = normals[f, 0], normals[f, 1], normals[f, 2]
        dn = fnx * dx + fny * dy + fnz * dz
        sgn = 1.0 if dn < 0.0 else -1.0  # shading normal on the side the path came from
        nx, ny, nz = sgn * fnx, sgn * fny, sgn * fnz

        # 1. emission at this vertex: vertex 0's is seen directly, vertex k >= 1's closes a path scattered k times
        w = emission_weight(dn, two_sided[f], pdf_area_face[f], t, pdf_prev, estimator)
        k = min(depth, 2)
        out[k, r, 0] += beta0 * emission[f, 0] * w
        out[k, r, 1] += beta1 * emission[f, 1] * w
        out[k, r, 2] += beta2 * emission[f, 2] * w

        # 2. next-event estimation with a shadow ray
        if do_more and estimator != BSDF_ONLY:
            e, kl, ox, oy, oz, sx, sy, sz, slen = sample_light(
                rng.uniform_at(base, dim), rng.uniform_at(base, dim + 1), rng.uniform_at(base, dim + 2),
                px, py, pz, nx, ny, nz, em_cdf, em_vertices, em_normal, em_two_sided, em_pdf_area, em_scale,
                face_scale[f], estimator)
            if slen > 0.0 and not rtcore.occluded1(scene, f32, w32, addr, ox, oy, oz, sx, sy, sz, slen):
                k = 1 if depth == 0 else 2
                out[k, r, 0] += beta0 * albedo[f, 0] * em_emission[e, 0] * kl
                out[k, r, 1] += beta1 * albedo[f, 1] * em_emission[e, 1] * kl
                out[k, r, 2] += beta2 * albedo[f, 2] * em_emission[e, 2] * kl

        # 3. cosine BSDF sampling (Malley's method) and Russian roulette; f cos / pdf = rho
        if not do_extend:
            break
        wx, wy, wz, cos_theta = cosine_direction(rng.uniform_at(base, dim + 3), rng.uniform_at(base, dim + 4), nx, ny, nz)
        survive, beta0, beta1, beta2 = roulette(beta0 * albedo[f, 0], beta1 * albedo[f, 1], beta2 * albedo[f, 2],
                                                rng.uniform_at(base, dim + 5), depth + 1 >= rr_depth)
        if not survive:
            break
        fs = face_scale[f]
        ox, oy, oz = offset_coord(px, nx, fs), offset_coord(py, ny, fs), offset_coord(pz, nz, fs)
        f, t, b1, b2 = rtcore.intersect1(scene, f32, w32, addr, ox, oy, oz, wx, wy, wz)
        if f < 0:
            break
        px, py, pz = _hit_point(vertices, f, b1, b2, 0), _hit_point(vertices, f, b1, b2, 1), _hit_point(vertices, f, b1, b2, 2)
        dx, dy, dz = wx, wy, wz
        pdf_prev = max(cos_theta, 0.0) * INV_PI


@numba.njit(cache=True, parallel=True)
def trace_paths(scene, o, d, key, sample, dim0, first_prim, first_pos, first_t, use_first,
                vertices, normals, albedo, emission, two_sided, pdf_area_face, face_scale,
                em_cdf, em_vertices, em_normal, em_emission, em_two_sided, em_pdf_area, em_scale,
                estimator, segments, rr_depth, out, threads):
    """Radiance of R paths into out [3, R, 3] float64 (emitted, direct, indirect; zeroed here).

    scene: the RTCScene handle (:class:`reuse_torch.rtcore.RtcScene`); o, d:
    [R, 3] float64 first rays (unit d); sample: [R] int64 random stream of
    each path (dimensions dim0, dim0 + 1, ..., ``DIMS_PER_BOUNCE`` per
    vertex); with ``use_first`` the first hits are given (first_prim [R]
    int64, -1: miss; first_pos [R, 3]; first_t [R]) instead of traced.
    Scene tables as :func:`reuse_torch.integrators.path._shading_tables`;
    normals [F, 3] unit face normals. ``segments``: the longest path in
    segments counting the first ray; ``rr_depth``: first vertex with roulette;
    ``threads``: work items, numba's thread count (the result does not depend on it).
    """
    R = o.shape[0]
    n_blocks, counter = (R + BLOCK - 1) // BLOCK, new_counter()
    for t in numba.prange(threads):  # each thread takes the next block until none is left (see BLOCK)
        f32, w32, addr = rtcore.new_rayhit()
        while True:
            b = take(counter)
            if b >= n_blocks:
                break
            for r in range(b * BLOCK, min(R, (b + 1) * BLOCK)):
                for k in range(3):
                    for c in range(3):
                        out[k, r, c] = 0.0
                _trace_path(r, scene, f32, w32, addr, o, d, rng.stream_base(np.uint64(key), sample[r]), dim0,
                            first_prim, first_pos, first_t, use_first, vertices, normals, albedo, emission,
                            two_sided, pdf_area_face, face_scale, em_cdf, em_vertices, em_normal, em_emission,
                            em_two_sided, em_pdf_area, em_scale, estimator, segments, rr_depth, out)
