"""ILFR pass 2's fused trace kernel: camera ray to reconstruction ray in one numba thread (README, Method M6, steps 1-3).

:func:`trace_reconstruction_rays` does for each reconstruction ray what the
path tracer's kernel (:mod:`.path_kernel`) does for a path's first vertex,
with Embree called on packets of 8 consecutive rays (:mod:`reuse_torch.rtcore`)
and the random numbers computed in place:

1. the camera ray through the jittered pixel (:func:`reuse_torch.camera.ray_direction`)
   and its primary hit x;
2. at x: the emission seen there, one NEE sample (power heuristic) and one
   cosine-weighted direction, the reconstruction ray (:mod:`reuse_torch.shading`);
3. the NEE shadow ray;
4. the reconstruction ray's scene hit, which decides whether it is queried
   against the disks and where its depth band lies (README, Method M6.7;
   :func:`~reuse_torch.reuse.disk_query.band_at`);
5. the BSDF half of the MIS direct-light estimate: the MIS-weighted emission
   of an emitter the reconstruction ray hits (so MIS costs no extra ray).

Random dimensions of ray i of pixel p (stream p N + i): 0-1 pixel jitter,
2-4 NEE at x, 8-9 the reconstruction direction (5-7 are unused), so the
samples are those of the earlier light-only estimator. Every operation is
the one the earlier wavefront code (one numpy batch per step) did, in the
same order, so the images are the same bits. ``steps`` < 5 stops each ray
after that step, for profiling only (``scripts/bench_ilfr.py`` times the
steps by difference); the outputs are then incomplete.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .. import rng, rtcore
from ..camera import ray_direction
from ..numba_math import cosine_direction
from ..shading import CAMERA_RAY, INV_PI, MIS, emission_weight, offset_coord, sample_light
from ..reuse.disk_query import band_at
from ..work_queue import new_counter, take
from .path_kernel import BLOCK, _hit_point

#: the steps of the module docstring, for ``steps``
ALL_STEPS = 5
DIM_JITTER, DIM_NEE, DIM_DIRECTION = 0, 2, 8


@numba.njit(cache=True)
def _trace_rows(r0, r1, scene, pixels, n, key, cam_o, width, height, tan_half, aspect, right, up, fwd,
                vertices, normals, albedo, emission, two_sided, pdf_area_face, face_scale,
                em_cdf, em_vertices, em_normal, em_emission, em_two_sided, em_pdf_area, em_scale,
                reflecting, emissive, scene_query, eps, steps, light, orig, dirs, rho, cast, band):
    """Steps 1-``steps`` for rays r0 .. r1 - 1, one block; returns how many light samples were not finite.

    The parallel loop's body calls this once per block: a first version that
    called a per-ray function from the body took 3x as long for step 1.
    The block goes a group of :data:`~reuse_torch.rtcore.PACKET` consecutive
    rays (of one pixel or a few) at a time, each step for the whole group: the
    group's camera rays are one Embree packet, its NEE shadow rays (from
    nearly one point x) a second and its reconstruction rays a third (README,
    Method M13, "rays in packets"). A packet's hits were the single rays' bit
    for bit on every ray measured, and each ray's arithmetic is the
    one-ray-at-a-time code's, in the same order, so the images are the same bits.
    """
    K = rtcore.PACKET
    cf, cw, c_addr, c_valid, c_valid_addr = rtcore.new_packet()  # the group's camera rays, then reconstruction rays
    sf, sw, s_addr, s_valid, s_valid_addr = rtcore.new_packet()  # the group's shadow rays
    stream = np.empty(K, np.uint64)  # each ray's random stream (rng.stream_base), for its three steps that draw
    cam_d = np.empty((K, 3))  # camera ray directions (float64; the packet holds them rounded)
    x_n = np.empty((K, 6))  # the hit point x and its shading normal, towards the camera
    face = np.empty(K, np.int64)  # the primary hit's face (-1: none, or not shaded)
    nee_e, nee_k = np.empty(K, np.int64), np.empty(K)  # the NEE sample's emitter face and weight
    cos_x = np.empty(K)  # the reconstruction direction's cosine at x
    bad = 0
    for g0 in range(r0, r1, K):
        m = min(K, r1 - g0)
        # 1. the camera rays and their primary hits x
        c_valid[:] = 0
        for i in range(m):
            r = g0 + i
            for c in range(3):
                light[r, c] = orig[r, c] = dirs[r, c] = rho[r, c] = 0.0
            cast[r] = False
            pixel = pixels[r // n]
            base = stream[i] = rng.stream_base(np.uint64(key), pixel * n + r % n)
            dx, dy, dz = ray_direction(pixel, rng.uniform_at(base, DIM_JITTER), rng.uniform_at(base, DIM_JITTER + 1),
                                       width, height, tan_half, aspect, right, up, fwd)
            cam_d[i, 0], cam_d[i, 1], cam_d[i, 2] = dx, dy, dz
            rtcore.set_lane(cf, cw, c_valid, i, cam_o[0], cam_o[1], cam_o[2], dx, dy, dz, rtcore.TFAR_INFINITE)
        rtcore.intersect8(scene, c_addr, c_valid_addr)
        # 2. shading at x: emission seen, the NEE sample (into the shadow packet), the reconstruction direction
        s_valid[:] = 0
        for i in range(m):
            r = g0 + i
            f, t, b1, b2 = rtcore.lane_hit(cf, cw, i)
            face[i] = f if steps >= 2 else -1
            if face[i] < 0:
                continue
            dx, dy, dz = cam_d[i, 0], cam_d[i, 1], cam_d[i, 2]
            px, py, pz = _hit_point(vertices, f, b1, b2, 0), _hit_point(vertices, f, b1, b2, 1), _hit_point(vertices, f, b1, b2, 2)
            dn = normals[f, 0] * dx + normals[f, 1] * dy + normals[f, 2] * dz
            sgn = 1.0 if dn < 0.0 else -1.0  # shading normal on the side the camera ray came from
            nx, ny, nz = sgn * normals[f, 0], sgn * normals[f, 1], sgn * normals[f, 2]
            x_n[i, 0], x_n[i, 1], x_n[i, 2], x_n[i, 3], x_n[i, 4], x_n[i, 5] = px, py, pz, nx, ny, nz
            w = emission_weight(dn, two_sided[f], pdf_area_face[f], t, CAMERA_RAY, MIS)
            for c in range(3):
                light[r, c] = emission[f, c] * w
            base = stream[i]
            e, k, ox, oy, oz, sx, sy, sz, slen = sample_light(
                rng.uniform_at(base, DIM_NEE), rng.uniform_at(base, DIM_NEE + 1), rng.uniform_at(base, DIM_NEE + 2),
                px, py, pz, nx, ny, nz, em_cdf, em_vertices, em_normal, em_two_sided, em_pdf_area, em_scale,
                face_scale[f], MIS)
            if k > 0.0 and slen > 0.0 and steps >= 3:
                rtcore.set_lane(sf, sw, s_valid, i, ox, oy, oz, sx, sy, sz, np.float32(slen))
                nee_e[i], nee_k[i] = e, k
        # 3. the NEE shadow rays
        if s_valid.any():
            rtcore.occluded8(scene, s_addr, s_valid_addr)
        # the NEE sample's light; the reconstruction rays: f cos / pdf = rho, so their throughput is the albedo
        # (no roulette)
        c_valid[:] = 0
        for i in range(m):
            r = g0 + i
            f = face[i]
            if f < 0:
                continue
            if s_valid[i] and not rtcore.lane_occluded(sf, i):
                for c in range(3):
                    light[r, c] += albedo[f, c] * em_emission[nee_e[i], c] * nee_k[i]
            if not reflecting[f]:  # a black surface: no ray, c_{p,i} = 0
                continue
            px, py, pz, nx, ny, nz = x_n[i, 0], x_n[i, 1], x_n[i, 2], x_n[i, 3], x_n[i, 4], x_n[i, 5]
            base = stream[i]
            wx, wy, wz, cos_x[i] = cosine_direction(rng.uniform_at(base, DIM_DIRECTION),
                                                    rng.uniform_at(base, DIM_DIRECTION + 1), nx, ny, nz)
            fs = face_scale[f]
            ox, oy, oz = offset_coord(px, nx, fs), offset_coord(py, ny, fs), offset_coord(pz, nz, fs)
            orig[r, 0], orig[r, 1], orig[r, 2] = ox, oy, oz
            dirs[r, 0], dirs[r, 1], dirs[r, 2] = wx, wy, wz
            for c in range(3):
                rho[r, c] = albedo[f, c]
            if steps >= 4:
                rtcore.set_lane(cf, cw, c_valid, i, ox, oy, oz, wx, wy, wz, rtcore.TFAR_INFINITE)
        # 4. their scene hits; one that leaves the scene is supported with L~ = 0
        if c_valid.any():
            rtcore.intersect8(scene, c_addr, c_valid_addr)
        for i in range(m):
            r = g0 + i
            f = face[i]
            t_hit = np.inf  # the reconstruction ray's scene hit distance where it is cast
            if c_valid[i]:
                g, tg, _, _ = rtcore.lane_hit(cf, cw, i)
                if g >= 0 and (reflecting[g] or not scene_query):
                    cast[r] = True
                    t_hit = tg
                # 5. the BSDF half of MIS: the weighted emission of an emitter it hits
                if g >= 0 and steps >= 5 and emissive[g]:
                    wx, wy, wz = dirs[r, 0], dirs[r, 1], dirs[r, 2]
                    wg = emission_weight(normals[g, 0] * wx + normals[g, 1] * wy + normals[g, 2] * wz, two_sided[g],
                                         pdf_area_face[g], tg, max(cos_x[i], 0.0) * INV_PI, MIS)
                    for c in range(3):
                        light[r, c] += albedo[f, c] * emission[g, c] * wg
            band[r, 0], band[r, 1] = band_at(t_hit, eps, scene_query)
            if not (math.isfinite(light[r, 0]) and math.isfinite(light[r, 1]) and math.isfinite(light[r, 2])):
                light[r, 0] = light[r, 1] = light[r, 2] = 0.0  # a NaN/Inf sample becomes a black one
                bad += 1
    return bad


@numba.njit(cache=True, parallel=True)
def trace_reconstruction_rays(scene, pixels, n, key, cam_o, width, height, tan_half, aspect, right, up, fwd,
                              vertices, normals, albedo, emission, two_sided, pdf_area_face, face_scale,
                              em_cdf, em_vertices, em_normal, em_emission, em_two_sided, em_pdf_area, em_scale,
                              reflecting, emissive, scene_query, eps, steps, light, orig, dirs, rho, cast, band, threads):
    """Steps 1-``steps`` of the module docstring for R = B n rays; returns how many direct-light samples were not finite.

    scene: the RTCScene handle; pixels [B] int64: ray r = j n + i is ray i of
    pixel pixels[j], random stream pixels[j] n + i; camera constants as
    :meth:`reuse_torch.camera.Camera.ray_constants` with the origin cam_o [3];
    scene tables as :func:`reuse_torch.integrators.path._shading_tables`;
    reflecting, emissive [F] bool; ``scene_query``: the query mode "scene"
    (only rays that hit a reflecting face are cast, and their depth bands lie
    about that hit: README, Method M6.7); eps: the scene's epsilon. Outputs
    (written): light [R, 3] the direct-light sample (a non-finite one is zeroed
    and counted); the reconstruction ray orig, dirs [R, 3] and its c_{p,i} =
    rho [R, 3] (zeros: no ray); cast [R] bool: query it against the disks;
    band [R, 2]: the depth band of its disk hits,
    :func:`~reuse_torch.reuse.disk_query.band_at` of its scene hit distance
    where cast, else of inf. The indices and bands are computed here, in
    parallel, not in numpy before and after: those serial steps took about
    12 % of the phase's wall time on 2 threads (README, Method M13).
    ``threads``: work items, numba's thread count (the result does not depend on it).
    """
    R = pixels.shape[0] * n
    bad = 0
    n_blocks, counter = (R + BLOCK - 1) // BLOCK, new_counter()
    for t in numba.prange(threads):  # each thread takes the next block until none is left (reuse_torch.work_queue)
        while True:
            b = take(counter)
            if b >= n_blocks:
                break
            bad += _trace_rows(b * BLOCK, min(R, (b + 1) * BLOCK), scene, pixels, n, key, cam_o, width, height,
                               tan_half, aspect, right, up, fwd, vertices, normals, albedo, emission, two_sided,
                               pdf_area_face, face_scale, em_cdf, em_vertices, em_normal, em_emission,
                               em_two_sided, em_pdf_area, em_scale, reflecting, emissive, scene_query, eps, steps,
                               light, orig, dirs, rho, cast, band)
    return bad
