"""The pass-2 disk query fused with the fold into per-pixel terms: one parallel pass per block of pixels.

README, Method M6 (pass 2, query steps 1-6) and Methods M2-M4 (the per-pixel
terms). For a block of pixels with N reconstruction rays each, one numba
kernel, parallel over pixels, runs per pixel:

1. the exact disk query of each of its rays (the very functions of
   :mod:`reuse_torch.reuse.disk_query`: :func:`~.bvh.collect_hits`, its
   ``_sorted_hits`` and ``_select_surface``; a ray with more hits than the
   buffer holds is re-run with a buffer sized from its count, as there);
2. the weights w_{p,i,k} = c_{p,i} u_{p,i,k} of its rays, grouped by disk
   (stable sort by disk index: the order :func:`~.matrices.aggregate_pixels`
   sums in) into A_{p,k}, B_{p,k} and the luminance B^Y_{p,k};
3. the reductions of :meth:`~.matrices.ReuseMatrices.pixel_terms` over those
   entries: indirect = sum_k A psi / N_s, H_p, and with s_k^2 also V_p, C_p;
   a pixel with no supported ray uses its pass-1 fallback row (README,
   Method M6, step 6).

The per-ray CSR rows and the pixel matrices are never materialised, so
memory stays at the size of one block's rays. The additions happen in the
same order as query_disks -> aggregate_pixels -> pixel_terms, so the terms
are equal to the unfused route's bit for bit (tests/test_pixel_fold.py).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ..numba_math import luminance3
from .bvh import CHUNK, collect_hits, hit_buffer
from .disk_query import _F, HIT_CAP, NUM_COUNTERS, SMALL_SURFACE_LIMIT, _select_surface, _sorted_hits


@njit(cache=True, inline="always")
def _pow2_at_least(n):
    """The smallest power of two >= n (>= 1); numba's twin of :func:`.buffers.next_pow2`."""
    c = 1
    while c < n:
        c *= 2
    return c


@njit(cache=True)
def _ray_scratch(cap):
    """Per-ray scratch of the query for up to ``cap`` hits: (hits, k_z, k_pos, sd, sback, sid)."""
    return (hit_buffer(cap), np.empty(cap), np.empty(cap, np.int64), np.empty((cap, 8)),
            np.empty(cap, np.bool_), np.empty(cap, np.int64))


@njit(cache=True)
def _grown(a, need):
    """``a`` [E] if it holds ``need`` entries, else a copy with room for the next power of two >= need."""
    if a.shape[0] >= need:
        return a
    b = np.empty(_pow2_at_least(need), a.dtype)
    b[: a.shape[0]] = a
    return b


@njit(cache=True, error_model="numpy")
def _query_into(bvh, ox, oy, oz, wx, wy, wz, tmin, tmax, scratch, arcs, counters, r, disk, ray, w, n_e):
    """Steps 1-6 for one ray r (disk hits with tmin < t < tmax), its entries (disk, ray r, u) written from n_e on.

    The entry buffers must have room for as many entries as the hit buffer
    has hits. Returns (n_e after, n_hits), n_e = -1 if unsupported and
    n_hits > capacity if the hit buffer overflowed (nothing written).
    """
    hits, k_z, k_pos, sd, sback, sid = scratch
    n_hits = collect_hits(bvh, ox, oy, oz, wx, wy, wz, tmin, tmax, hits)
    if n_hits > hits.slot.shape[0]:
        return -1, n_hits
    for q in range(NUM_COUNTERS):
        counters[q] = 0
    nk = _sorted_hits(n_hits, hits, bvh, ox, oy, oz, wx, wy, wz, k_z, k_pos, sd, sback, sid)
    lo, hi, total = _select_surface(nk, sd, sback, ox, oy, oz, wx, wy, wz, arcs, counters)
    if lo < 0:
        return -1, n_hits
    for i in range(lo, hi):
        if sback[i]:
            continue  # colour 0: in the normaliser, not in the output
        disk[n_e], ray[n_e], w[n_e] = sid[i], r, (1.0 - sd[i, _F]) / total
        n_e += 1
    return n_e, n_hits


@njit(cache=True)
def _pixel_terms(j, n_e, disk, ray, w, rho, psi, s2, ns, indirect, heuristic, V, C):
    """Fold one pixel's n_e entries into A, B, B^Y per disk and reduce them to its terms (row j)."""
    with_var = V.shape[0] > 0
    order = np.argsort(disk[:n_e], kind="mergesort")
    acc0 = acc1 = acc2 = 0.0
    h = 0.0
    t = 0
    while t < n_e:
        k = disk[order[t]]
        a0 = a1 = a2 = b0 = b1 = b2 = bl = 0.0
        while t < n_e and disk[order[t]] == k:
            e = order[t]
            r = ray[e]
            w0, w1, w2 = rho[r, 0] * w[e], rho[r, 1] * w[e], rho[r, 2] * w[e]
            a0 += w0
            a1 += w1
            a2 += w2
            b0 += w0 * w0
            b1 += w1 * w1
            b2 += w2 * w2
            y = luminance3(w0, w1, w2)
            bl += y * y
            t += 1
        acc0 += a0 * psi[k, 0]
        acc1 += a1 * psi[k, 1]
        acc2 += a2 * psi[k, 2]
        a_y = luminance3(a0, a1, a2)
        h += max(a_y * a_y - bl, 0.0)
        if with_var:
            _add_variance(V, C, j, k, s2, a0, b0, 0)
            _add_variance(V, C, j, k, s2, a1, b1, 1)
            _add_variance(V, C, j, k, s2, a2, b2, 2)
    if ns > 0:
        indirect[j, 0], indirect[j, 1], indirect[j, 2] = acc0 / ns, acc1 / ns, acc2 / ns
    heuristic[j] = h


@njit(cache=True, inline="always")
def _add_variance(V, C, j, k, s2, a, b, c):
    V[j, c] += b * s2[k, c]
    C[j, c] += max(a * a - b, 0.0) * s2[k, c]


@njit(cache=True)
def _fallback_terms(j, fb_ptr, fb_idx, fb_rho, ns, psi, s2, indirect, heuristic, V, C):
    """Terms of block pixel j from its own pass-1 samples (weights rho_o, normaliser its ns pass-1 rays)."""
    p = j
    n_fb = fb_ptr[p + 1] - fb_ptr[p]
    disk = fb_idx[fb_ptr[p]: fb_ptr[p + 1]]
    ray = np.arange(n_fb)
    _pixel_terms(j, n_fb, disk, ray, np.ones(n_fb), fb_rho[fb_ptr[p]: fb_ptr[p + 1]], psi, s2,
                 ns, indirect, heuristic, V, C)


@njit(parallel=True, cache=True, error_model="numpy")
def fold_kernel(bvh, orig, dirs, cast, band, rho, n, has_disks, psi, s2, fb_ptr, fb_idx, fb_rho, fb_count,
                indirect, heuristic, V, C, n_support, n_unsupported, n_hits):
    """Query and fold the rays of B pixels (ray i of block pixel j is row j * n + i).

    orig, dirs [B n, 3] float64: reconstruction rays (offset origins, unit
    directions); band [B n, 2]: the depth band of each ray's disk hits
    (:func:`~.disk_query.depth_band`); cast [B n] bool: rays queried against the disks (the others,
    a camera ray that saw no lit surface or a ray that leaves the scene, are
    supported with L~ = 0); rho [B n, 3] c_{p,i}. fb_*: the block's fallback
    rows (ptr [B + 1], sample index, rho_o [., 3], pass-1 ray count [B]).
    Outputs per block pixel: indirect [B, 3], heuristic [B], V, C [B, 3] (or
    [0, 3] without s2), n_support [B], unsupported rays and disk hits [B].
    """
    B = n_support.shape[0]
    group = max(1, CHUNK // n)
    n_groups = (B + group - 1) // group
    for g in prange(n_groups):
        cap = HIT_CAP
        scratch = _ray_scratch(cap)
        arcs = np.empty((2, SMALL_SURFACE_LIMIT - 1))
        counters = np.zeros(NUM_COUNTERS, np.int64)
        disk, ray, w = np.empty(32 * n, np.int64), np.empty(32 * n, np.int64), np.empty(32 * n)
        for j in range(g * group, min(B, (g + 1) * group)):
            ns, n_e, unsup, hits_j = 0, 0, 0, 0
            for r in range(j * n, (j + 1) * n):
                if not cast[r]:
                    ns += 1
                    continue
                if not has_disks:
                    unsup += 1
                    continue
                while True:
                    if n_e + cap > disk.shape[0]:
                        disk, ray, w = _grown(disk, n_e + cap), _grown(ray, n_e + cap), _grown(w, n_e + cap)
                    n_out, nh = _query_into(bvh, orig[r, 0], orig[r, 1], orig[r, 2], dirs[r, 0], dirs[r, 1],
                                            dirs[r, 2], band[r, 0], band[r, 1], scratch, arcs, counters, r, disk, ray,
                                            w, n_e)
                    if nh <= cap:
                        break
                    cap = _pow2_at_least(nh)  # re-run with room for every hit, as query_disks does
                    scratch = _ray_scratch(cap)
                hits_j += nh
                if n_out >= 0:
                    ns += 1
                    n_e = n_out
                else:
                    unsup += 1
            n_unsupported[j], n_hits[j] = unsup, hits_j
            if ns == 0:
                n_support[j] = fb_count[j]
                _fallback_terms(j, fb_ptr, fb_idx, fb_rho, float(fb_count[j]), psi, s2, indirect, heuristic, V, C)
                continue
            n_support[j] = ns
            _pixel_terms(j, n_e, disk, ray, w, rho, psi, s2, float(ns), indirect, heuristic, V, C)
