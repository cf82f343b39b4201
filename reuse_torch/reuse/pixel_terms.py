"""A pixel's terms from its reconstruction entries: the per-disk sums and their reductions (README, Methods M2-M4).

The fold of :mod:`.pixel_fold` hands each pixel's entries (disk k, ray i,
u_{p,i,k}) here, in the order the unfused route lists them. :func:`fold_entries`
groups the weights w_{p,i,k} = c_{p,i} u_{p,i,k} by disk into A_{p,k}, B_{p,k}
and the luminance B^Y_{p,k} through a disk -> slot map, sorts only the
distinct disks (:func:`sort_disks`), and reduces them in ascending disk index
to indirect = sum_k A psi / N_s, H_p and, given s_k^2, V_p and C_p: the
additions of :meth:`~.matrices.ReuseMatrices.pixel_terms`, so the same bits.
A pixel with no supported ray takes its pass-1 row (:func:`fallback_terms`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from ..native import data_address, prefetch, prefetch_lines
from ..numba_math import luminance3
from .buffers import pow2_at_least


class FoldScratch(NamedTuple):
    """One thread's scratch for grouping a pixel's entries by disk without sorting them.

    ``slot_of`` [M] int32 maps a disk to its row of ``acc`` (-1: not seen in
    this pixel; reset after each pixel); ``acc`` [E, 7] holds the per-disk
    sums (A rgb, B rgb, B^Y; B rgb only where V_p and C_p are asked for), ``distinct`` [E] the disks in first-seen order
    and ``sorted_`` [E] the same disks sorted (:func:`sort_disks`).
    """

    slot_of: np.ndarray
    acc: np.ndarray
    distinct: np.ndarray
    sorted_: np.ndarray


@njit(cache=True)
def fold_scratch(slot_of, n_entries):
    """A :class:`FoldScratch` over ``slot_of`` (all -1) with room for ``n_entries`` distinct disks."""
    return FoldScratch(slot_of, np.empty((n_entries, 7)), np.empty(n_entries, np.int64),
                       np.empty(n_entries, np.int64))


#: digit width of the radix sort of a pixel's disks
RADIX_BITS = 11
#: below this many disks a pixel's disks are sorted by numpy's sort (the radix sort's counts would dominate)
RADIX_MIN = 512


@njit(cache=True)
def sort_disks(keys, n, out, num_disks):
    """``out[:n]`` = the n distinct disk indices keys[:n] (each in [0, num_disks)) in ascending order; keys is scratch.

    A least-significant-digit radix sort, ceil(log2(M) / RADIX_BITS) passes
    (two below 4 M disks) on digits of equal width (at most RADIX_BITS; fewer
    counters to clear and sum than one full digit and a short one: x0.97-0.98
    of the fold, README M13): at N = 512 a pixel has ~4 200 distinct disks,
    which it sorts about 10x faster than a comparison sort. Distinct keys
    have one sorted order, so the algorithm never changes an answer.
    """
    if n < RADIX_MIN:
        out[:n] = np.sort(keys[:n])
        return
    n_bits = 1
    while (1 << n_bits) < num_disks:
        n_bits += 1
    passes = (n_bits + RADIX_BITS - 1) // RADIX_BITS
    digit = (n_bits + passes - 1) // passes  # the passes' digits as even as can be: 9 + 9 bits, not 11 + 7
    mask = (1 << digit) - 1
    count = np.empty(mask + 2, np.int64)
    src, dst = keys, out
    if passes % 2 == 0:  # the last pass must write into out
        out[:n] = keys[:n]
        src, dst = out, keys
    for q in range(passes):
        shift = q * digit
        count[:] = 0
        for i in range(n):
            count[((src[i] >> shift) & mask) + 1] += 1
        for d in range(mask + 1):
            count[d + 1] += count[d]
        for i in range(n):
            d = (src[i] >> shift) & mask
            dst[count[d]] = src[i]
            count[d] += 1
        src, dst = dst, src


#: iterations ahead at which the fold prefetches the disk-indexed rows it will read (:func:`fold_entries`). On a
#: captured block of 2^19 rays (2 threads, alternated in one process, the same bits) the fold with it took x0.51
#: (boxes_room) and x0.67 (Cornell box) of its time without; 64 against 32 ahead x0.96, 16 against 32 x1.17, 128
#: against 64 x1.03; fetching both cache lines a row may straddle, against its first alone, x0.89 (README, Method M13)
FOLD_AHEAD = 64


@njit(cache=True)
def fold_entries(j, n_e, disk, ray, w, rho, psi, s2, ns, scratch, indirect, heuristic, V, C):
    """Fold one pixel's n_e entries into A, B, B^Y per disk and reduce them to its terms (row j).

    Each disk's sums run over its entries in entry order and the reductions
    over disks in ascending disk index: the additions of a stable sort by
    disk (the order of :func:`~.matrices.aggregate_pixels`), without sorting
    the entries -- only the pixel's distinct disks are sorted.

    Both loops read rows of disk-indexed arrays (``slot_of`` [M], psi and
    s_k^2 [M, 3]) in an order the hardware cannot predict: at N = 512 a pixel's
    ~5 300 entries touch ~4 200 distinct disks (``boxes_room``, M_p = 4) spread over the whole scene. So each
    loop prefetches the rows :data:`FOLD_AHEAD` iterations ahead (a hint: no
    other effect), and their cache misses overlap the work in between (README,
    Method M13, "the fold's rows fetched ahead").
    """
    with_var = V.shape[0] > 0
    slot_of, acc, distinct = scratch.slot_of, scratch.acc, scratch.distinct
    # the bases of the row addresses taken once: native.prefetch_row, which takes them per call, made the fold
    # x1.025 (z = 5.3, captured block)
    at_slot, at_psi, at_s2 = data_address(slot_of), data_address(psi), data_address(s2)
    n_d = 0
    for e in range(n_e):
        if e + FOLD_AHEAD < n_e:
            prefetch(at_slot + disk[e + FOLD_AHEAD] * slot_of.strides[0])
        # Without a branch on whether disk k is new to the pixel: a new disk takes the next slot, and its sums
        # start from 0.0 (0.0 + x is x, as 0.0 += x was). Which entries meet a new disk is what the branch predictor
        # could not know (README, Method M13, "the fold without branches").
        k = disk[e]
        s = slot_of[k]
        fresh = s < 0
        s = n_d if fresh else s
        slot_of[k] = s
        distinct[n_d] = k  # kept only where fresh: otherwise the next new disk overwrites it
        n_d += fresh
        r, w_e = ray[e], w[e]
        w0, w1, w2 = rho[r, 0] * w_e, rho[r, 1] * w_e, rho[r, 2] * w_e
        y = luminance3(w0, w1, w2)
        acc[s, 0] = (0.0 if fresh else acc[s, 0]) + w0
        acc[s, 1] = (0.0 if fresh else acc[s, 1]) + w1
        acc[s, 2] = (0.0 if fresh else acc[s, 2]) + w2
        if with_var:  # B's colour sums feed only V_p and C_p (x0.94 of the fold without them, README M13)
            acc[s, 3] = (0.0 if fresh else acc[s, 3]) + w0 * w0
            acc[s, 4] = (0.0 if fresh else acc[s, 4]) + w1 * w1
            acc[s, 5] = (0.0 if fresh else acc[s, 5]) + w2 * w2
        acc[s, 6] = (0.0 if fresh else acc[s, 6]) + y * y
    sort_disks(distinct, n_d, scratch.sorted_, slot_of.shape[0])
    keys = scratch.sorted_
    acc0 = acc1 = acc2 = 0.0
    h = 0.0
    for i in range(n_d):
        if i + FOLD_AHEAD < n_d:
            ahead = keys[i + FOLD_AHEAD]
            prefetch(at_slot + ahead * slot_of.strides[0])
            prefetch_lines(at_psi + ahead * psi.strides[0], psi.shape[1] * psi.itemsize)
            if with_var:
                prefetch_lines(at_s2 + ahead * s2.strides[0], s2.shape[1] * s2.itemsize)
        k = keys[i]
        s = slot_of[k]
        slot_of[k] = -1  # clean for the next pixel
        a0, a1, a2, bl = acc[s, 0], acc[s, 1], acc[s, 2], acc[s, 6]
        acc0 += a0 * psi[k, 0]
        acc1 += a1 * psi[k, 1]
        acc2 += a2 * psi[k, 2]
        a_y = luminance3(a0, a1, a2)
        h += max(a_y * a_y - bl, 0.0)
        if with_var:
            _add_variance(V, C, j, k, s2, a0, acc[s, 3], 0)
            _add_variance(V, C, j, k, s2, a1, acc[s, 4], 1)
            _add_variance(V, C, j, k, s2, a2, acc[s, 5], 2)
    if ns > 0:
        indirect[j, 0], indirect[j, 1], indirect[j, 2] = acc0 / ns, acc1 / ns, acc2 / ns
    heuristic[j] = h


@njit(cache=True, inline="always")
def _add_variance(V, C, j, k, s2, a, b, c):
    """Disk k's share of V_p and C_p in channel c (README, Method M3): B s_k^2 and max(A^2 - B, 0) s_k^2."""
    V[j, c] += b * s2[k, c]
    C[j, c] += max(a * a - b, 0.0) * s2[k, c]


@njit(cache=True)
def fallback_terms(j, fb_ptr, fb_idx, fb_rho, ns, psi, s2, scratch, indirect, heuristic, V, C):
    """Terms of block pixel j from its own pass-1 samples (weights rho_o, normaliser its ns pass-1 rays): the
    fallback of a pixel with no supported reconstruction ray (README, Method M6, pass 2, step 6)."""
    p = j
    n_fb = fb_ptr[p + 1] - fb_ptr[p]
    disk = fb_idx[fb_ptr[p]: fb_ptr[p + 1]]
    ray = np.arange(n_fb)
    if scratch.acc.shape[0] < n_fb:
        scratch = fold_scratch(scratch.slot_of, pow2_at_least(n_fb))
    fold_entries(j, n_fb, disk, ray, np.ones(n_fb), fb_rho[fb_ptr[p]: fb_ptr[p + 1]], psi, s2,
                 ns, scratch, indirect, heuristic, V, C)
