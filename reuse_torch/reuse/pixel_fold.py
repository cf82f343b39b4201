"""The pass-2 disk query fused with the fold into per-pixel terms: one parallel pass per block of pixels.

README, Method M6 (pass 2, query steps 1-6) and Methods M2-M4 (the per-pixel
terms). For a block of pixels with N reconstruction rays each, one numba
kernel, parallel over pixels, runs per pixel:

1. the exact disk query of each of its rays (the very functions of
   :mod:`reuse_torch.reuse.disk_query`: :func:`~.bvh.collect_hits`, its
   ``_sorted_hits`` and ``_select_surface``; a ray with more hits than the
   buffer holds is re-run with a buffer sized from its count, as there);
2. the weights w_{p,i,k} = c_{p,i} u_{p,i,k} of its rays, grouped by disk
   into A_{p,k}, B_{p,k} and the luminance B^Y_{p,k}, summed in the order of
   a stable sort by disk index (the order :func:`~.matrices.aggregate_pixels`
   sums in) through a disk -> slot map, so only the distinct disks are sorted;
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

from typing import NamedTuple

import numpy as np
from numba import njit, prange

from ..numba_math import luminance3
from .bvh import collect_hits, hit_buffer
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


class _FoldScratch(NamedTuple):
    """One thread's scratch for grouping a pixel's entries by disk without sorting them.

    ``slot_of`` [M] int32 maps a disk to its row of ``acc`` (-1: not seen in
    this pixel; reset after each pixel); ``acc`` [E, 7] holds the per-disk
    sums (A rgb, B rgb, B^Y) and ``distinct`` [E] the disks in first-seen order.
    """

    slot_of: np.ndarray
    acc: np.ndarray
    distinct: np.ndarray


@njit(cache=True)
def _fold_scratch(slot_of, n_entries):
    """A :class:`_FoldScratch` over ``slot_of`` (all -1) with room for ``n_entries`` distinct disks."""
    return _FoldScratch(slot_of, np.empty((n_entries, 7)), np.empty(n_entries, np.int64))


@njit(cache=True)
def _pixel_terms(j, n_e, disk, ray, w, rho, psi, s2, ns, scratch, indirect, heuristic, V, C):
    """Fold one pixel's n_e entries into A, B, B^Y per disk and reduce them to its terms (row j).

    Each disk's sums run over its entries in entry order and the reductions
    over disks in ascending disk index: the additions of a stable sort by
    disk (the order of :func:`~.matrices.aggregate_pixels`), without sorting
    the entries -- only the pixel's distinct disks are sorted.
    """
    with_var = V.shape[0] > 0
    slot_of, acc, distinct = scratch.slot_of, scratch.acc, scratch.distinct
    n_d = 0
    for e in range(n_e):
        k = disk[e]
        s = slot_of[k]
        if s < 0:
            s = n_d
            slot_of[k] = s
            distinct[s] = k
            n_d += 1
            for q in range(7):
                acc[s, q] = 0.0
        r = ray[e]
        w0, w1, w2 = rho[r, 0] * w[e], rho[r, 1] * w[e], rho[r, 2] * w[e]
        acc[s, 0] += w0
        acc[s, 1] += w1
        acc[s, 2] += w2
        acc[s, 3] += w0 * w0
        acc[s, 4] += w1 * w1
        acc[s, 5] += w2 * w2
        y = luminance3(w0, w1, w2)
        acc[s, 6] += y * y
    keys = np.sort(distinct[:n_d])
    acc0 = acc1 = acc2 = 0.0
    h = 0.0
    for i in range(n_d):
        k = keys[i]
        s = slot_of[k]
        slot_of[k] = -1  # clean for the next pixel
        a0, a1, a2, b0, b1, b2, bl = acc[s, 0], acc[s, 1], acc[s, 2], acc[s, 3], acc[s, 4], acc[s, 5], acc[s, 6]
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
def _fallback_terms(j, fb_ptr, fb_idx, fb_rho, ns, psi, s2, scratch, indirect, heuristic, V, C):
    """Terms of block pixel j from its own pass-1 samples (weights rho_o, normaliser its ns pass-1 rays)."""
    p = j
    n_fb = fb_ptr[p + 1] - fb_ptr[p]
    disk = fb_idx[fb_ptr[p]: fb_ptr[p + 1]]
    ray = np.arange(n_fb)
    if scratch.acc.shape[0] < n_fb:
        scratch = _fold_scratch(scratch.slot_of, _pow2_at_least(n_fb))
    _pixel_terms(j, n_fb, disk, ray, np.ones(n_fb), fb_rho[fb_ptr[p]: fb_ptr[p + 1]], psi, s2,
                 ns, scratch, indirect, heuristic, V, C)


@njit(parallel=True, cache=True, error_model="numpy")
def fold_kernel(bvh, orig, dirs, cast, band, rho, n, has_disks, psi, s2, fb_ptr, fb_idx, fb_rho, fb_count,
                indirect, heuristic, V, C, n_support, n_unsupported, n_hits, threads=1):
    """Query and fold the rays of B pixels (ray i of block pixel j is row j * n + i).

    orig, dirs [B n, 3] float64: reconstruction rays (offset origins, unit
    directions); band [B n, 2]: the depth band of each ray's disk hits
    (:func:`~.disk_query.depth_band`); cast [B n] bool: rays queried against the disks (the others,
    a camera ray that saw no lit surface or a ray that leaves the scene, are
    supported with L~ = 0); rho [B n, 3] c_{p,i}. fb_*: the block's fallback
    rows (ptr [B + 1], sample index, rho_o [., 3], pass-1 ray count [B]).
    Outputs per block pixel: indirect [B, 3], heuristic [B], V, C [B, 3] (or
    [0, 3] without s2), n_support [B], unsupported rays and disk hits [B].
    threads: parallel work items (the numba thread count); the result does not depend on it.
    """
    B = n_support.shape[0]
    # One work item per thread, each taking every threads-th pixel: numba's OpenMP layer hands each thread
    # a contiguous range of items, so with contiguous pixels a cheap part of the image (background, sky)
    # would leave one thread idle. Each item owns its scratch and a disk -> slot map [M], kept clean.
    for t in prange(threads):
        slot_of = np.full(psi.shape[0], -1, np.int32)
        cap = HIT_CAP
        scratch = _ray_scratch(cap)
        arcs = np.empty((2, SMALL_SURFACE_LIMIT - 1))
        counters = np.zeros(NUM_COUNTERS, np.int64)
        disk, ray, w = np.empty(32 * n, np.int64), np.empty(32 * n, np.int64), np.empty(32 * n)
        fold = _fold_scratch(slot_of, 32 * n)
        for j in range(t, B, threads):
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
                _fallback_terms(j, fb_ptr, fb_idx, fb_rho, float(fb_count[j]), psi, s2, fold, indirect, heuristic, V, C)
                continue
            n_support[j] = ns
            if fold.acc.shape[0] < n_e:
                fold = _fold_scratch(fold.slot_of, disk.shape[0])
            _pixel_terms(j, n_e, disk, ray, w, rho, psi, s2, float(ns), fold, indirect, heuristic, V, C)
