"""The pass-2 disk query fused with the fold into per-pixel terms: two parallel passes per block of pixels.

README, Method M6 (pass 2, query steps 1-6, and M6.4's "coherent order")
and Methods M2-M4 (the per-pixel terms). For a block of pixels with N
reconstruction rays each:

1. :func:`query_rays`, parallel over rays taken in coherent order
   (:func:`box_order`, :func:`coherent_order`: the Morton order of where they meet the disks, so rays that read
   the same BVH nodes and disks run one after another): the exact disk query of
   each ray (the very functions of :mod:`reuse_torch.reuse.disk_query`:
   steps 1-5 in the native kernel where it builds, called directly
   (:func:`~.disk_query.native_query`), step 1 by a scan of the leaf list
   its batch of rays shares (:func:`~.disk_query.leaf_list`); else, and for
   a ray the kernel refuses, :func:`~.disk_query.query_ray` and its numba twins;
   a ray with more hits than the buffer holds is re-run with a buffer sized
   from its count, as there), its entries (disk, u) kept in a row of its own;
2. :func:`fold_pixels`, parallel over pixels: a pixel's entries gathered
   ray by ray, then folded into its terms by :mod:`.pixel_terms` (the weights
   w_{p,i,k} = c_{p,i} u_{p,i,k} grouped by disk into A_{p,k}, B_{p,k} and
   B^Y_{p,k}, summed in the order of a stable sort by disk index, the order
   :func:`~.matrices.aggregate_pixels` sums in; then indirect = sum_k A psi / N_s,
   H_p, and with s_k^2 also V_p, C_p); a pixel with no supported ray uses its
   pass-1 fallback row (README, Method M6, step 6).

The pixel matrices are never materialised, and the rows of step 1 hold at
most :data:`RAY_ENTRIES` entries per ray of one block (a ray with more is queried again in
step 2), so memory stays at the size of one block's rays. The additions
happen in the same order as query_disks -> aggregate_pixels -> ReuseMatrices.pixel_terms,
so the terms are equal to the unfused route's bit for bit, whatever the ray
order and the thread count (tests/test_pixel_fold.py).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ..native import data_address, prefetch_row
from ..work_queue import new_counter, take
from .disk_query import (HIT_CAP, LIST_RAYS, RESULT_HI, RESULT_LO, batch_box, has_leaf_lists, has_native_query,
                         leaf_list, native_query, query_buffer, query_ray)
from .buffers import pow2_at_least
from .morton import cell_code
from .pixel_terms import fallback_terms, fold_entries, fold_scratch
from .surface_select import _F, NUM_COUNTERS
from .wide_bvh import WALK_QUERY_FN, WALK_SCAN_FN


@njit(cache=True)
def _grown(a, need):
    """``a`` [E] if it holds ``need`` entries, else a copy with room for the next power of two >= need."""
    if a.shape[0] >= need:
        return a
    b = np.empty(pow2_at_least(need), a.dtype)
    b[: a.shape[0]] = a
    return b


@njit(cache=True, error_model="numpy")
def _query_into(bvh, ox, oy, oz, wx, wy, wz, tmin, tmax, scratch, counters, r, disk, ray, w, n_e):
    """Steps 1-6 for one ray r (disk hits with tmin < t < tmax), its entries (disk, ray r, u) written from n_e on.

    The entry buffers must have room for as many entries as the hit buffer
    has hits. Returns (n_e after, n_hits), n_e = -1 if unsupported and
    n_hits > capacity if the hit buffer overflowed (nothing written).
    """
    for q in range(NUM_COUNTERS):
        counters[q] = 0
    n_hits, _, lo, hi, total = query_ray(bvh, ox, oy, oz, wx, wy, wz, tmin, tmax, scratch, counters)
    if n_hits > scratch.hits.slot.shape[0]:
        return -1, n_hits
    sd, sback, sid = scratch.sd, scratch.sback, scratch.sid
    if lo < 0:
        return -1, n_hits
    for i in range(lo, hi):
        if sback[i]:
            continue  # colour 0: in the normaliser, not in the output
        disk[n_e], ray[n_e], w[n_e] = sid[i], r, (1.0 - sd[i, _F]) / total
        n_e += 1
    return n_e, n_hits


@njit(cache=True)
def _pixel_counts(j, n, E, has_disks, cast, ent_n, ray_hits):
    """Block pixel j's counts from its queried rays j n .. (j + 1) n - 1 (:func:`query_rays`): (supported rays,
    unsupported rays, disk hits, entries, most hits of a ray whose entries its row does not hold (0: none))."""
    ns, unsup, hits_j, n_tot, requery_hits = 0, 0, 0, 0, 0
    for r in range(j * n, (j + 1) * n):
        if not cast[r]:
            ns += 1  # supported with L~ = 0
            continue
        if not has_disks:
            unsup += 1
            continue
        hits_j += ray_hits[r]
        k = ent_n[r]
        if k < 0:
            unsup += 1
            continue
        ns += 1
        n_tot += k
        if k > E:
            requery_hits = max(requery_hits, ray_hits[r])
    return ns, unsup, hits_j, n_tot, requery_hits


@njit(cache=True, error_model="numpy")
def _gather_entries(j, n, E, has_disks, cast, ent_n, ent_disk, ent_w, bvh, orig, dirs, band, scratch, counters,
                    disk, ray, w):
    """Block pixel j's entries (disk, ray, u) into disk, ray, w in ray order, as the unfused route lists them; a
    ray with more than E entries is queried again with ``scratch``, sized by the caller from :func:`_pixel_counts`.
    Returns their number, or -1 (nothing more written) where a re-queried ray would not answer as it did in
    :func:`query_rays`: where the entry buffers lack room for as many entries as the buffer holds hits, or where
    it is unsupported now. The query is deterministic, so -1 means a broken invariant, which the caller reports."""
    n_e = 0
    for r in range(j * n, (j + 1) * n):
        k = ent_n[r]
        if not cast[r] or not has_disks or k < 0:
            continue
        if k > E:  # the row holds only E of them: query the ray again
            if n_e + scratch.hits.slot.shape[0] > disk.shape[0]:
                return -1  # no room for as many entries as it has hits: never, unless the re-query answers otherwise
            n_e, _ = _query_into(bvh, orig[r, 0], orig[r, 1], orig[r, 2], dirs[r, 0], dirs[r, 1], dirs[r, 2],
                                 band[r, 0], band[r, 1], scratch, counters, r, disk, ray, w, n_e)
            if n_e < 0:
                return -1  # unsupported now, supported in query_rays: likewise
            continue
        if k <= GATHER_RUN <= E and n_e + GATHER_RUN <= disk.shape[0]:
            # a fixed run of entries, those past k included (the next ray's overwrite them, or they lie past the
            # pixel's n_e): a loop of one length, with no exit that depends on k (README, Method M13, "the fold
            # without branches")
            for e in range(GATHER_RUN):
                disk[n_e + e], ray[n_e + e], w[n_e + e] = ent_disk[r, e], r, ent_w[r, e]
            n_e += k
            continue
        for e in range(k):
            disk[n_e], ray[n_e], w[n_e] = ent_disk[r, e], r, ent_w[r, e]
            n_e += 1
    return n_e


#: entries :func:`_gather_entries` copies for every ray with at most that many (99 % of them at 256x256, M_p = 4)
GATHER_RUN = 16


#: entries a ray keeps between the query and the fold; a ray with more is queried again by the fold. At
#: 256x256, M_p = 4 a queried ray has 10.5-10.9 entries; 1.2 % have more than 16, 0.01 % more than 20, none
#: more than 24. Rows of 24 rather than 32 made the fold x0.88-0.91 (less memory to stream) and rows of 16
#: x1.02-1.08 (re-queries) on a captured block of 2^19 rays (README, Method M13, "block buffers")
RAY_ENTRIES = 24
#: bits per axis of the coherence key: 2^(3 ORDER_BITS) cells over the block's box of scene hits
ORDER_BITS = 5


@njit(cache=True, inline="always")
def order_point(ox, oy, oz, wx, wy, wz, t0, t1):
    """Where a ray meets the disks, for the coherent order: x + t_mid w, t_mid the middle of its band (t0, t1), or
    t0 when the band is open."""
    t = t0 if not np.isfinite(t1) else 0.5 * (t0 + t1)
    return ox + t * wx, oy + t * wy, oz + t * wz


@njit(cache=True)
def coherent_order(orig, dirs, band, cast, bits=ORDER_BITS):
    """The cast rays (indices into [R]) in the Morton order of where they meet the disks (README, Method M6.4).

    A ray's point is :func:`order_point`, ordered by :func:`box_order` over
    2^bits cells per axis of the points' bounding box (found here, in a serial pass). Rays that meet the
    same part of the scene then run one after the other and share the BVH
    nodes and disks in cache; the order changes only the speed, never an answer.
    """
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for r in range(orig.shape[0]):
        if cast[r]:
            q = order_point(orig[r, 0], orig[r, 1], orig[r, 2], dirs[r, 0], dirs[r, 1], dirs[r, 2], band[r, 0],
                            band[r, 1])
            for a in range(3):
                lo[a], hi[a] = min(lo[a], q[a]), max(hi[a], q[a])
    return box_order(orig, dirs, band, cast, lo, hi, bits, np.empty(orig.shape[0], np.int32))


@njit(cache=True, parallel=True)
def box_order(orig, dirs, band, cast, lo, hi, bits, code, threads=1):
    """The cast rays (indices into [R]) in the Morton order of their :func:`order_point` in the box lo, hi [3].

    The order :func:`coherent_order` gives in its points' own box, here in a box fixed in advance, so that no pass
    over the rays finds the box and both cores take part: each of ``threads`` runs of rays writes its rays' codes
    (code [R] int32, scratch: :func:`~.morton.cell_code`, -1 where not cast) and counts them per cell; then each
    run places its rays, a cell's rays run by run. That is the stable order by code
    (:func:`~.morton.code_order`) for any number of threads.
    """
    R = orig.shape[0]
    cells = 1 << (3 * bits)
    run = (R + threads - 1) // threads
    count = np.zeros((threads, cells), np.int64)  # a row per run: no two threads count into one cache line
    for t in prange(threads):
        for r in range(t * run, min(R, (t + 1) * run)):
            c = -1
            if cast[r]:
                qx, qy, qz = order_point(orig[r, 0], orig[r, 1], orig[r, 2], dirs[r, 0], dirs[r, 1], dirs[r, 2],
                                         band[r, 0], band[r, 1])
                c = cell_code(qx, qy, qz, lo, hi, bits)
                count[t, c] += 1
            code[r] = c
    total = 0  # count becomes the first position of each (cell, run): cells in order, a cell's runs in order
    for c in range(cells):
        for t in range(threads):
            k = count[t, c]
            count[t, c] = total
            total += k
    out = np.empty(total, np.int64)
    for t in prange(threads):
        for r in range(t * run, min(R, (t + 1) * run)):
            c = code[r]
            if c >= 0:
                out[count[t, c]] = r
                count[t, c] += 1
    return out


#: batches per work item of :func:`query_rays` (only an item's first batch finds its rows not fetched ahead)
QUERY_BATCHES = 8


#: entries of a ray's rows the query's prefetch covers: a queried ray has 10.5-10.9 on average (see RAY_ENTRIES);
#: 8 and 24 took x1.009 and x1.011 the query time of 16 on a captured block (not resolved either way; README M13)
ROW_AHEAD_ENTRIES = 16


@njit(cache=True, inline="always")
def _prefetch_rows(r, orig, dirs, band, ent_disk, ent_w, ent_n, ray_hits):
    """Fetch ray r's rows of the query's inputs and outputs into cache (a hint: no other effect).

    In the coherent order consecutive rays lie far apart in memory, so each
    ray's rows miss the cache; fetched a batch of rays ahead, those misses overlap
    the current batch's queries instead of adding to them (README, Method M13, "leaf lists"). Every cache line
    of a row is fetched (a row of three float64 may straddle two; an entry row spans two or three), but of the
    entry rows only the first :data:`ROW_AHEAD_ENTRIES` entries (README, Method M13, "the fold's rows fetched ahead").
    """
    prefetch_row(orig, r)
    prefetch_row(dirs, r)
    prefetch_row(band, r)
    prefetch_row(ent_disk, r, ROW_AHEAD_ENTRIES * ent_disk.itemsize)
    prefetch_row(ent_w, r, ROW_AHEAD_ENTRIES * ent_w.itemsize)
    prefetch_row(ent_n, r)
    prefetch_row(ray_hits, r)


@njit(cache=True, inline="always")
def _row_entries(r, lo, hi, total, sd, sback, sid, ent_disk, ent_w):
    """Ray r's entries (disk, u) of the accepted surface, sorted positions lo..hi of the query buffer's sd, sback,
    sid, into its rows ent_disk[r], ent_w[r] (the first E of them); returns their number (-1: unsupported)."""
    if lo < 0:
        return -1
    E, n_out = ent_disk.shape[1], 0
    for k in range(lo, hi):
        if sback[k]:
            continue  # colour 0: in the normaliser, not in the output
        if n_out < E:
            ent_disk[r, n_out], ent_w[r, n_out] = sid[k], (1.0 - sd[k, _F]) / total
        n_out += 1
    return n_out


@njit(cache=True, inline="always")
def _buffer_parts(buf):
    """What the ray loop of :func:`query_rays` reads of the query buffer ``buf``, taken out once per buffer (taken
    out for every ray, the reference counts of its arrays cost about 6 % of the query: README, Method M13, "ray
    loops without reference counts"): the ray record, the record's address, the result, the total, sd, sback, sid."""
    return buf.hits.ray, data_address(buf.io), buf.result, buf.total, buf.sd, buf.sback, buf.sid


@njit(parallel=True, cache=True, error_model="numpy")
def query_rays(bvh, orig, dirs, band, order, ent_disk, ent_w, ent_n, ray_hits, threads=1, list_rays=LIST_RAYS):
    """Steps 1-6 for the rays ``order`` [Q] (:func:`coherent_order`), each into its own row of the entry arrays.

    ent_disk [R, E] int32, ent_w [R, E]: ray r's first E entries (disk, u)
    front to back; ent_n [R]: its number of entries (-1: unsupported; more
    than E: the fold queries it again); ray_hits [R]: its disk hits (step 1).
    Each of ``threads`` work items takes the next item of :data:`QUERY_BATCHES` batches of ``order`` until
    none is left (:mod:`reuse_torch.work_queue`). Every ``list_rays`` consecutive rays share one
    :func:`~.disk_query.leaf_list` for step 1 (0: each ray walks the tree; batches of
    :data:`~.disk_query.LIST_RAYS` then only pace the prefetches); the answers are the same either way.
    Returns how many rays were queried through a list (the others walked).

    Each ray calls the native kernel directly (:func:`~.disk_query.native_query`) with the buffer's parts taken
    out once (:func:`_buffer_parts`); :func:`~.disk_query.query_ray` answers a ray the kernel refuses, and every
    ray where the kernel is not built.
    """
    Q = order.shape[0]
    batch = list_rays if list_rays > 0 else LIST_RAYS
    lists = list_rays > 0 and has_leaf_lists(bvh)
    item = QUERY_BATCHES * batch  # rays per work item
    n_items, counter = (Q + item - 1) // item, new_counter()
    scanned = np.zeros(threads, np.int64)
    walk = bvh.walk  # query_ray's native route, its test taken once for all rays
    native = has_native_query(bvh)
    walk_addr, fn_walk, fn_scan = data_address(walk), walk[WALK_QUERY_FN], walk[WALK_SCAN_FN]
    for t in prange(threads):
        cap = HIT_CAP
        buf = query_buffer(cap)
        ray_rec, io_addr, res, tot, sd, sback, sid = _buffer_parts(buf)
        counters = np.zeros(NUM_COUNTERS, np.int64)  # query_ray's (the native calls skip them: nothing reads them)
        n_scanned = 0
        while True:
            c = take(counter)
            if c >= n_items:
                break
            end = min(Q, (c + 1) * item)
            for i in range(c * item, min(end, c * item + batch)):  # the first batch's rows, all misses at once
                _prefetch_rows(order[i], orig, dirs, band, ent_disk, ent_w, ent_n, ray_hits)
            for i0 in range(c * item, end, batch):
                i1 = min(end, i0 + batch)
                scan = lists and batch_box(orig, dirs, band, order, i0, i1, buf.box) and leaf_list(bvh, buf)
                for i in range(i0, i1):
                    if i + batch < end:
                        _prefetch_rows(order[i + batch], orig, dirs, band, ent_disk, ent_w, ent_n, ray_hits)
                    r = order[i]
                    ox, oy, oz, wx, wy, wz = orig[r, 0], orig[r, 1], orig[r, 2], dirs[r, 0], dirs[r, 1], dirs[r, 2]
                    nh = -1
                    if native:
                        nh = native_query(fn_scan if scan else fn_walk, walk_addr, ray_rec, io_addr, ox, oy, oz,
                                          wx, wy, wz, band[r, 0], band[r, 1])
                        lo, hi, total = res[RESULT_LO], res[RESULT_HI], tot[0]
                    if nh < 0:  # refused for its stack (query_ray's numba walk answers), or no native kernel
                        nh, _, lo, hi, total = query_ray(bvh, ox, oy, oz, wx, wy, wz, band[r, 0], band[r, 1], buf,
                                                         counters, scan)
                    n_scanned += scan
                    while nh > cap:  # re-run with room for every hit, as query_disks does
                        cap = pow2_at_least(nh)
                        buf = query_buffer(cap)
                        ray_rec, io_addr, res, tot, sd, sback, sid = _buffer_parts(buf)
                        nh, _, lo, hi, total = query_ray(bvh, ox, oy, oz, wx, wy, wz, band[r, 0], band[r, 1], buf,
                                                         counters)
                        # the new buffer has no leaf list: the batch's next rays walk
                        scan = False
                    ray_hits[r] = nh
                    ent_n[r] = _row_entries(r, lo, hi, total, sd, sback, sid, ent_disk, ent_w)
        scanned[t] = n_scanned
    return scanned.sum()


@njit(parallel=True, cache=True, error_model="numpy")
def fold_pixels(bvh, orig, dirs, cast, band, rho, n, has_disks, ent_disk, ent_w, ent_n, ray_hits, psi, s2,
                fb_ptr, fb_idx, fb_rho, fb_count, indirect, heuristic, V, C, n_support, n_unsupported, n_hits,
                threads=1):
    """Fold the queried rays of B pixels (:func:`query_rays`) into their terms; arguments as :func:`fold_kernel`'s.

    A pixel's entries are gathered ray by ray in ray order, as the unfused
    route lists them; a ray with more than E entries is queried again here.
    """
    B = n_support.shape[0]
    E = ent_disk.shape[1]
    # One work item per thread, each taking the next pixel until none is left (reuse_torch.work_queue: as
    # prange items, contiguous pixels would leave one thread idle behind a cheap part of the image, background
    # or sky). Each item owns its scratch and a disk -> slot map [M], kept clean, so no pixel's terms depend
    # on which thread folded it.
    counter = new_counter()
    for t in prange(threads):
        slot_of = np.full(psi.shape[0], -1, np.int32)
        cap = HIT_CAP
        scratch = query_buffer(cap)
        counters = np.zeros(NUM_COUNTERS, np.int64)
        disk, ray, w = np.empty(32 * n, np.int64), np.empty(32 * n, np.int64), np.empty(32 * n)
        fold = fold_scratch(slot_of, 32 * n)
        while True:
            j = take(counter)
            if j >= B:
                break
            # the pixel's counts first, and its buffers grown to them, so that no array is reassigned in the
            # loop over its rays (a loop that may reassign one pays two reference counts per ray: README, Method M13,
            # "ray loops without reference counts")
            ns, unsup, hits_j, n_tot, requery_hits = _pixel_counts(j, n, E, has_disks, cast, ent_n, ray_hits)
            if requery_hits > 0:
                cap = max(cap, pow2_at_least(requery_hits))
                if scratch.hits.slot.shape[0] < cap:
                    scratch = query_buffer(cap)
            need = n_tot + cap  # (a re-queried ray writes up to cap entries, from its entries' position on)
            if need > disk.shape[0]:
                disk, ray, w = _grown(disk, need), _grown(ray, need), _grown(w, need)
            n_e = _gather_entries(j, n, E, has_disks, cast, ent_n, ent_disk, ent_w, bvh, orig, dirs, band, scratch,
                                  counters, disk, ray, w)
            n_unsupported[j], n_hits[j] = unsup, hits_j
            if n_e < 0:
                n_support[j] = -1  # fold_kernel raises
                continue
            if ns == 0:
                n_support[j] = fb_count[j]
                fallback_terms(j, fb_ptr, fb_idx, fb_rho, float(fb_count[j]), psi, s2, fold, indirect, heuristic, V, C)
                continue
            n_support[j] = ns
            if fold.acc.shape[0] < n_e:
                fold = fold_scratch(fold.slot_of, disk.shape[0])
            fold_entries(j, n_e, disk, ray, w, rho, psi, s2, float(ns), fold, indirect, heuristic, V, C)


def block_order(orig, dirs, band, cast, ray_hits, threads=1, order_box=None):
    """The coherent order of a block's cast rays, as :func:`fold_kernel` queries them: :func:`box_order` in
    ``order_box`` (lo, hi [3]), on ``threads``, its codes in ``ray_hits`` [R] int64 as scratch (overwritten), or
    without a box :func:`coherent_order` (serial)."""
    if order_box is None:
        return coherent_order(orig, dirs, band, cast, ORDER_BITS)
    code = ray_hits.view(np.int32)[: len(cast)]
    return box_order(orig, dirs, band, cast, order_box[0], order_box[1], ORDER_BITS, code, threads)


def fold_kernel(bvh, orig, dirs, cast, band, rho, n, has_disks, psi, s2, fb_ptr, fb_idx, fb_rho, fb_count,
                indirect, heuristic, V, C, n_support, n_unsupported, n_hits, ent_disk, ent_w, ent_n, ray_hits,
                threads=1, order_box=None):
    """Query and fold the rays of B pixels (ray i of block pixel j is row j * n + i) into their terms.

    orig, dirs [B n, 3] float64: reconstruction rays (offset origins, unit
    directions); band [B n, 2]: the depth band of each ray's disk hits
    (:func:`~.disk_query.depth_band`); cast [B n] bool: rays queried against the disks (the others,
    a camera ray that saw no lit surface or a ray that leaves the scene, are
    supported with L~ = 0); rho [B n, 3] c_{p,i}. fb_*: the block's fallback
    rows (ptr [B + 1], sample index, rho_o [., 3], pass-1 ray count [B]).
    Outputs per block pixel: indirect [B, 3], heuristic [B], V, C [B, 3] (or
    [0, 3] without s2), n_support [B], unsupported rays and disk hits [B].
    Scratch (overwritten): ent_disk [B n, E] int32, ent_w [B n, E], ent_n, ray_hits [B n] int64, the rows
    :func:`query_rays` hands to :func:`fold_pixels` (E = :data:`RAY_ENTRIES`; the caller keeps them from block to
    block). threads: parallel work items (the numba thread count); the result does not depend on it.
    order_box: (lo, hi [3]) of the coherent order (:func:`box_order`, on both cores; pass 2 gives the disk centres'
    box), default the cast rays' own box (:func:`coherent_order`, serial). The order changes only the speed.

    Two parallel passes: the query of every cast ray in coherent order
    (:func:`query_rays`), then the fold pixel by pixel (:func:`fold_pixels`).
    """
    ent_n[:] = 0
    if has_disks:
        order = block_order(orig, dirs, band, cast, ray_hits, threads, order_box)
    ray_hits[:] = 0
    if has_disks:
        query_rays(bvh, orig, dirs, band, order, ent_disk, ent_w, ent_n, ray_hits, threads)
    fold_pixels(bvh, orig, dirs, cast, band, rho, n, has_disks, ent_disk, ent_w, ent_n, ray_hits, psi, s2,
                fb_ptr, fb_idx, fb_rho, fb_count, indirect, heuristic, V, C, n_support, n_unsupported, n_hits, threads)
    if n_support.shape[0] and n_support.min() < 0:
        raise RuntimeError(f"pixel_fold: {int((n_support < 0).sum())} block pixel(s) have a ray whose second disk "
                           "query answered otherwise than its first (the query must be deterministic)")
