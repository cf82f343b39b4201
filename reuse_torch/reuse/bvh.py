"""The disk BVH: every disk a ray or a segment crosses (README, Method M6, query step 1).

A BVH over the disks' exact bounding boxes (leaves of 16), compiled with
numba and parallel over rays: the fastest of the exact approaches measured
(README, Method M13). Its traversal, :func:`collect_hits`, is step 1 of the
pass-2 disk query (:mod:`reuse_torch.reuse.disk_query`) and answers the
segment query that shrinks the radii (:mod:`.segment_query`; README,
Method M6, "radii"). It runs the native 4-wide walk (:mod:`.wide_bvh`,
``native/disk_walk.c``) when that builds, else its numba twin.

Notation (shapes in brackets): M disks with centres h [M, 3], unit normals
n [M, 3], radii R [M]; a ray has origin x [3] and unit direction w [3]; it
crosses disk k at t = ((h - x).n) / (w.n), q = x + t w, with f = |q - h| / R < 1.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np
from numba import njit, prange

from ..native import call_kernel, data_address
from .buffers import as_f64
from .wide_bvh import (IO_BACK, IO_CAP, IO_DIST, IO_F, IO_FIELDS, IO_SLOT, IO_STACK, IO_STACK_CAP, IO_T, IO_Z, WALK_COUNT,
                       WALK_DISK_INDEX, WALK_FN, WALK_START, widen)

LEAF_SIZE = 16  # of 2-32, best at 256x256 (8 is 5 % faster at 128x128, 15 % slower at 256x256)
#: rays per driver batch: bounds the scratch memory to BATCH_RAYS * capacity entries
BATCH_RAYS = 65536
#: rays per parallel work item: buffers are allocated once per chunk, not per ray
CHUNK = 128
#: traversal stack: the BVH is at most D = SAH_DEPTH + log2(M) + 2 deep (median splits below SAH_DEPTH); the binary
#: walk needs D + 1 entries, the 4-wide one 3 D + 1 (it returns -1 rather than overflow, and the binary walk runs)
STACK = 256
#: SAH splits down to this depth, median splits below it
SAH_DEPTH = 48
#: |q - h|^2 > R^2 (1 + 1e-9) means f = |q - h| / R >= 1 whatever the rounding: a cheap exact pre-test
MISS_D2_FACTOR = 1.0 + 1e-9


class DiskBVH(NamedTuple):
    """A BVH over disk bounding boxes, leaves of <= LEAF_SIZE disks.

    Disks are stored in leaf order ("slots"); ``disk_index[slot]`` is the
    caller's index. Node arrays have N rows; a leaf has ``left == -1`` and
    owns slots ``start .. start + count``.
    """

    node_lo: np.ndarray  # [N, 3] float64
    node_hi: np.ndarray  # [N, 3] float64
    left: np.ndarray  # [N] int64, -1 for leaves
    right: np.ndarray  # [N] int64
    start: np.ndarray  # [N] int64
    count: np.ndarray  # [N] int64
    centres: np.ndarray  # [M, 3] float64, slot order
    normals: np.ndarray  # [M, 3] float64, slot order
    radii: np.ndarray  # [M] float64, slot order
    disk_index: np.ndarray  # [M] int64, slot -> caller's disk index
    wide: np.ndarray  # [bytes] uint8: the same tree 4 wide, for the native walk (:mod:`.wide_bvh`)
    walk: np.ndarray  # [WALK_FIELDS] int64: the native walk's record (WALK_FN = 0: the numba walk runs)

    @property
    def num_disks(self) -> int:
        return int(self.radii.shape[0])

    def __reduce__(self):
        # the walk record holds this process's addresses: a copy or an unpickled tree gets its own
        return _disk_bvh, tuple(self[:-2])


_namedtuple_replace = DiskBVH._replace


def _replace_rebuilt(self: DiskBVH, **fields) -> DiskBVH:
    """``DiskBVH._replace``: a tree with some arrays replaced, its 4-wide tree and walk record rebuilt from them.

    Only ``walk`` alone may be replaced as it is (:func:`without_native_walk`): the native kernels read their own
    copies of the slots and pointers to ``start``, ``count`` and ``disk_index``, which must never outlive or
    disagree with them.
    """
    if set(fields) == {"walk"}:
        return _namedtuple_replace(self, **fields)
    if fields.keys() & {"wide", "walk"}:
        raise ValueError("DiskBVH._replace: 'wide' and 'walk' are derived from the other fields")
    return _disk_bvh(*_namedtuple_replace(self, **fields)[:-2])


DiskBVH._replace = _replace_rebuilt  # typing.NamedTuple does not let the class body define _replace


def _disk_bvh(node_lo, node_hi, left, right, start, count, centres, normals, radii, disk_index) -> DiskBVH:
    """A :class:`DiskBVH` from its binary tree and slot-order disks, with its 4-wide tree and walk record."""
    wide, walk = widen(node_lo, node_hi, left, right, start, count, centres, normals, radii, disk_index, MISS_D2_FACTOR)
    return DiskBVH(node_lo, node_hi, left, right, start, count, centres, normals, radii, disk_index, wide, walk)


class HitBuffer(NamedTuple):
    """One ray's traversal scratch: the node stack and room for ``len(slot)`` hits.

    ``ray`` and ``io`` are the native walk's arguments: the ray (x, w, tmin,
    tmax) and pointers to this buffer's arrays (IO_* of ``native/disk_walk.c``).
    """

    stack: np.ndarray  # [STACK] int64
    slot: np.ndarray  # [cap] int64, BVH slot of each hit
    t: np.ndarray  # [cap] float64, distance along the ray
    f: np.ndarray  # [cap] float64, |q - h| / R
    dist: np.ndarray  # [cap] float64, |q - h|
    z: np.ndarray  # [cap] float64, depth w.(h - x) (query step 2)
    back: np.ndarray  # [cap] bool, back-facing: n.(h - x) >= 0 (query step 1)
    ray: np.ndarray  # [8] float64
    io: np.ndarray  # [IO_FIELDS] int64


# ----------------------------------------------------------------------------
# Construction
# ----------------------------------------------------------------------------


def disk_bounds(centres: np.ndarray, normals: np.ndarray, radii: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact AABBs of disks: h +- R sqrt(1 - n_axis^2) per axis. Returns (lo, hi), [M, 3] each.

    The boxes are padded by 1e-9 of the scene scale: the slab test then never
    rejects a box whose disk is hit, whatever its rounding (walls of a
    Cornell box give boxes of zero thickness).
    """
    ext = radii[:, None] * np.sqrt(np.clip(1.0 - normals * normals, 0.0, None))
    scale = (np.abs(centres).max() if len(centres) else 0.0) + (radii.max() if len(radii) else 0.0)
    pad = 1e-9 * (scale + radii[:, None]) + 1e-300
    return centres - ext - pad, centres + ext + pad


@njit(cache=True)
def _half_area(lo, hi, seg, out, reverse):
    """out[i] = half the surface area of the box around disks seg[0..i] (or seg[i..] if reverse)."""
    m = seg.shape[0]
    lx = ly = lz = np.inf
    hx = hy = hz = -np.inf
    for j in range(m):
        i = m - 1 - j if reverse else j
        d = seg[i]
        lx, ly, lz = min(lx, lo[d, 0]), min(ly, lo[d, 1]), min(lz, lo[d, 2])
        hx, hy, hz = max(hx, hi[d, 0]), max(hy, hi[d, 1]), max(hz, hi[d, 2])
        ex, ey, ez = hx - lx, hy - ly, hz - lz
        out[i] = ex * ey + ey * ez + ez * ex


@njit(cache=True)
def _sah_split(lo, hi, lists, s, e, half_leaf, median, left_a, right_a, side, tmp):
    """Split the disks of lists[:, s:e] along the best axis and return the split index.

    ``lists`` [3, M]: the disks sorted by centroid on each axis, every node's
    disks in the same segment s:e of all three (so no node sorts anything).
    Surface area heuristic (MacDonald and Booth 1990): over the three
    centroid axes and every split with >= half_leaf disks per side, minimise
    area(left) n_left + area(right) n_right, areas of the exact disk boxes.
    With ``median``, the split is the middle of the chosen axis (bounds the depth).
    The other two lists are then partitioned stably, left disks first.
    left_a, right_a [M] float, side [M] bool, tmp [M] int: scratch, used at s:e only (so disjoint
    segments may be split at the same time).
    """
    m = e - s
    best_cost, best_axis, best_k = np.inf, 0, m // 2
    for axis in range(3):
        seg = lists[axis, s:e]
        _half_area(lo, hi, seg, left_a[s:e], False)
        _half_area(lo, hi, seg, right_a[s:e], True)
        lo_k, hi_k = (m // 2, m // 2 + 1) if median else (half_leaf, m - half_leaf + 1)
        for k in range(lo_k, hi_k):  # left = the first k disks
            cost = left_a[s + k - 1] * k + right_a[s + k] * (m - k)
            if cost < best_cost:
                best_cost, best_axis, best_k = cost, axis, k
    for i in range(s, e):
        side[lists[best_axis, i]] = i < s + best_k
    for axis in range(3):
        if axis == best_axis:
            continue
        n_left, n_right = 0, best_k
        for i in range(s, e):
            d = lists[axis, i]
            if side[d]:
                tmp[s + n_left] = d
                n_left += 1
            else:
                tmp[s + n_right] = d
                n_right += 1
        lists[axis, s:e] = tmp[s:e]
    return s + best_k


@njit(cache=True, inline="always")
def _grow_box(node_lo, node_hi, node, lo, hi, row):
    """Grow node's box to hold box ``row`` of (lo, hi) (a disk's, or another node's)."""
    for a in range(3):
        node_lo[node, a] = min(node_lo[node, a], lo[row, a])
        node_hi[node, a] = max(node_hi[node, a], hi[row, a])


@njit(cache=True, inline="always")
def _empty_box(node_lo, node_hi, node):
    for a in range(3):
        node_lo[node, a] = np.inf
        node_hi[node, a] = -np.inf


@njit(cache=True)
def _build_range(lo, hi, lists, task, leaf_size, stop_depth, base, nodes, scratch, frontier):
    """Top-down SAH build (:func:`_sah_split`) of one subtree: ``task`` = (node, s, e, depth), the disks lists[:, s:e].

    Children are numbered in pairs from ``base`` as they are made, depth first.
    A node at depth ``stop_depth`` (>= 0) with more than leaf_size disks is
    not built but appended to ``frontier`` [F, 4] as its own task. ``nodes``:
    the node arrays (lo, hi, left, right, start, count), ``scratch``:
    (left_a, right_a, side, tmp) of :func:`_sah_split`. Returns (next free node, tasks appended).
    """
    node_lo, node_hi, left, right, start, count = nodes
    left_a, right_a, side, tmp = scratch
    half_leaf = max(1, (leaf_size + 1) // 2)  # every split leaves >= half_leaf disks per child
    order = lists[0]  # any of the three: each node's disks fill the same segment of all of them
    st = np.empty((STACK, 4), np.int64)
    st[0] = task
    sp, n_nodes, n_front = 1, base, 0
    while sp > 0:
        sp -= 1
        node, s, e, depth = st[sp, 0], st[sp, 1], st[sp, 2], st[sp, 3]
        if depth == stop_depth and e - s > leaf_size:
            frontier[n_front] = st[sp]
            n_front += 1
            continue
        _empty_box(node_lo, node_hi, node)
        for i in range(s, e):
            _grow_box(node_lo, node_hi, node, lo, hi, order[i])
        if e - s <= leaf_size:
            start[node], count[node] = s, e - s
            continue
        mid = _sah_split(lo, hi, lists, s, e, half_leaf, depth >= SAH_DEPTH, left_a, right_a, side, tmp)
        lchild, rchild = n_nodes, n_nodes + 1
        n_nodes += 2
        left[node], right[node] = lchild, rchild
        st[sp, 0], st[sp, 1], st[sp, 2], st[sp, 3] = rchild, mid, e, depth + 1
        st[sp + 1, 0], st[sp + 1, 1], st[sp + 1, 2], st[sp + 1, 3] = lchild, s, mid, depth + 1
        sp += 2
    return n_nodes, n_front


#: the build splits the top levels alone, then builds the (up to 2^BUILD_TOP_LEVELS) subtrees below them in parallel
BUILD_TOP_LEVELS = 3


@njit(parallel=True, cache=True)
def _build_bvh(lo, hi, cent, leaf_size, threads):
    """SAH BVH of disk boxes lo, hi [M, 3] with centroids cent [M, 3]. Returns node arrays and the slot order.

    Sorting once per axis and partitioning the lists at each split gives the
    SAH splits in O(M log M) in all, where sorting every node on three axes
    took O(M log^2 M). The top BUILD_TOP_LEVELS levels are split alone; the
    subtrees below them are built in parallel, each into its own reserved
    range of nodes, dealt to ``threads`` work items, and the ranges are then
    packed together. The tree (its splits, boxes, leaves and child order) is
    the one a serial build makes; only the node numbers differ, and no
    traversal depends on them.
    """
    m = lo.shape[0]
    half_leaf = max(1, (leaf_size + 1) // 2)
    n_top_max = 1 << (BUILD_TOP_LEVELS + 1)
    cap = 2 * (m // half_leaf + 1) + 2 * n_top_max + 1  # the serial bound plus one reserve per subtree
    nodes = (np.empty((cap, 3)), np.empty((cap, 3)), np.full(cap, -1, np.int64), np.full(cap, -1, np.int64),
             np.zeros(cap, np.int64), np.zeros(cap, np.int64))
    lists = np.empty((3, m), np.int64)  # the disks by centroid on each axis (stable: the build is deterministic)
    for a in prange(3):
        lists[a] = np.argsort(cent[:, a], kind="mergesort")
    scratch = (np.empty(m), np.empty(m), np.empty(m, np.bool_), np.empty(m, np.int64))
    frontier = np.empty((n_top_max, 4), np.int64)
    root = np.zeros(4, np.int64)
    root[2] = m
    n_top, n_front = _build_range(lo, hi, lists, root, leaf_size, BUILD_TOP_LEVELS, 1, nodes, scratch, frontier)
    # node ranges: 0 .. n_top for the top levels, then subtree t from base[t + 1], with room for
    # 2 (disks // half_leaf + 1) nodes (its root is numbered already); its build sets end[t + 1]
    base, end = np.empty(n_front + 1, np.int64), np.empty(n_front + 1, np.int64)
    base[0], end[0], free = 0, n_top, n_top
    for t in range(n_front):
        base[t + 1] = end[t + 1] = free
        free += 2 * ((frontier[t, 2] - frontier[t, 1]) // half_leaf + 1)
    # largest subtrees first, dealt to the threads in turn
    by_size = np.argsort(-(frontier[:n_front, 2] - frontier[:n_front, 1]), kind="mergesort")
    unused = np.empty((1, 4), np.int64)
    for w in prange(threads):
        for q in range(w, n_front, threads):
            t = by_size[q]
            end[t + 1], _ = _build_range(lo, hi, lists, frontier[t], leaf_size, -1, base[t + 1], nodes, scratch,
                                         unused)
    return _pack_ranges(nodes, base, end) + (lists[0].copy(),)


@njit(cache=True)
def _pack_ranges(nodes, base, end):
    """The node arrays with the ranges base[t] .. end[t] [T] packed one after another, in order, links renumbered."""
    node_lo, node_hi, left, right, start, count = nodes
    new = np.empty(node_lo.shape[0], np.int64)
    n = 0
    for t in range(base.shape[0]):
        for i in range(base[t], end[t]):
            new[i] = n
            n += 1
    out = (np.empty((n, 3)), np.empty((n, 3)), np.empty(n, np.int64), np.empty(n, np.int64), np.empty(n, np.int64),
           np.empty(n, np.int64))
    for t in range(base.shape[0]):
        for i in range(base[t], end[t]):
            j = new[i]
            out[0][j], out[1][j] = node_lo[i], node_hi[i]
            out[2][j] = new[left[i]] if left[i] >= 0 else -1
            out[3][j] = new[right[i]] if right[i] >= 0 else -1
            out[4][j], out[5][j] = start[i], count[i]
    return out


def build_disk_bvh(centres, normals, radii, leaf_size: int = LEAF_SIZE) -> DiskBVH:
    """BVH over disks (centres [M, 3], unit normals [M, 3], radii [M]); numpy or torch input."""
    h = as_f64(centres, "centres")
    n = as_f64(normals, "normals")
    r = as_f64(radii, "radii", cols=None)
    m = h.shape[0]
    if n.shape[0] != m or r.shape[0] != m:
        raise ValueError(f"centres, normals, radii disagree on M: {m}, {n.shape[0]}, {r.shape[0]}")
    if not (np.isfinite(h).all() and np.isfinite(n).all() and np.isfinite(r).all()):
        raise ValueError("disk data must be finite")
    if (r < 0).any():
        raise ValueError("radii must be >= 0")
    if m == 0:
        z3, z1 = np.zeros((0, 3)), np.zeros(0, np.int64)
        return _disk_bvh(z3, z3, z1, z1, z1, z1, z3, z3, np.zeros(0), z1)
    lo, hi = disk_bounds(h, n, r)
    node_lo, node_hi, left, right, start, count, order = _build_bvh(lo, hi, h, int(leaf_size), numba.get_num_threads())
    return _disk_bvh(node_lo, node_hi, left, right, start, count,
                     np.ascontiguousarray(h[order]), np.ascontiguousarray(n[order]),
                     np.ascontiguousarray(r[order]), order.astype(np.int64))


@njit(cache=True)
def _refit(node_lo, node_hi, left, right, start, count, lo, hi):
    """Node boxes from the slot boxes lo, hi [M, 3], children before parents (a child's index exceeds its parent's)."""
    for node in range(node_lo.shape[0] - 1, -1, -1):
        _empty_box(node_lo, node_hi, node)
        if left[node] < 0:
            for slot in range(start[node], start[node] + count[node]):
                _grow_box(node_lo, node_hi, node, lo, hi, slot)
        else:
            _grow_box(node_lo, node_hi, node, node_lo, node_hi, left[node])
            _grow_box(node_lo, node_hi, node, node_lo, node_hi, right[node])


def without_native_walk(bvh: DiskBVH) -> DiskBVH:
    """The same tree with the native walk switched off: its queries run the numba walk (for comparisons).

    A copy, a pickle or a refit of it gets the native walk again (they rebuild the record).
    """
    return bvh._replace(walk=np.zeros_like(bvh.walk))


def refit_disk_bvh(bvh: DiskBVH, radii) -> DiskBVH:
    """``bvh`` with new radii [M] (caller's disk order): same tree, boxes recomputed bottom-up.

    The boxes are the ones a fresh :func:`build_disk_bvh` would give, so every
    query returns the same hits; only the tree's split choices are those of the
    old radii. The ILFR shrink step only lowers radii, so its BVH serves
    pass 2 after a refit (README, Method M6, radii) instead of a second SAH build.
    """
    r = as_f64(radii, "radii", cols=None)
    if r.shape[0] != bvh.num_disks:
        raise ValueError(f"refit: {r.shape[0]} radii for a BVH of {bvh.num_disks} disks")
    if not np.isfinite(r).all() or (r < 0).any():
        raise ValueError("radii must be finite and >= 0")
    if bvh.num_disks == 0:
        return bvh
    r_slot = np.ascontiguousarray(r[bvh.disk_index])
    lo, hi = disk_bounds(bvh.centres, bvh.normals, r_slot)
    node_lo, node_hi = np.empty_like(bvh.node_lo), np.empty_like(bvh.node_hi)
    _refit(node_lo, node_hi, bvh.left, bvh.right, bvh.start, bvh.count, lo, hi)
    return _disk_bvh(node_lo, node_hi, bvh.left, bvh.right, bvh.start, bvh.count, bvh.centres, bvh.normals, r_slot,
                     bvh.disk_index)


# ----------------------------------------------------------------------------
# Traversal: every disk crossed at tmin < t < tmax (step 1)
# ----------------------------------------------------------------------------


@njit(cache=True, inline="always")
def _safe_inv(d):
    # a zero direction component gives huge, not infinite, slab distances: no inf * 0 = nan
    if abs(d) > 1e-30:
        return 1.0 / d
    return 1e30 if d >= 0.0 else -1e30


@njit(cache=True, inline="always")
def _box_hit(lo, hi, node, oix, oiy, oiz, ix, iy, iz, tmin, tmax):
    """Slab test of the ray x + t w, max(tmin, 0) <= t <= tmax, against node's box; oi* = x * (1 / w).

    The lower end prunes the boxes in front of pass 2's scene-guided band (README, Method M6.7).
    """
    t0, t1 = lo[node, 0] * ix - oix, hi[node, 0] * ix - oix
    tn, tf = min(t0, t1), max(t0, t1)
    t0, t1 = lo[node, 1] * iy - oiy, hi[node, 1] * iy - oiy
    tn, tf = max(tn, min(t0, t1)), min(tf, max(t0, t1))
    t0, t1 = lo[node, 2] * iz - oiz, hi[node, 2] * iz - oiz
    tn, tf = max(tn, min(t0, t1)), min(tf, max(t0, t1))
    return max(tn, tmin, 0.0) <= min(tf, tmax)


@njit(cache=True)
def hit_buffer(cap):
    """A :class:`HitBuffer` for up to ``cap`` hits (allocated once per chunk of rays, inside the kernels)."""
    stack, slot, t, f, dist, z = (np.empty(STACK, np.int64), np.empty(cap, np.int64), np.empty(cap), np.empty(cap),
                                  np.empty(cap), np.empty(cap))
    back = np.empty(cap, np.bool_)
    io = np.empty(IO_FIELDS, np.int64)
    io[IO_SLOT], io[IO_T], io[IO_F], io[IO_DIST] = slot.ctypes.data, t.ctypes.data, f.ctypes.data, dist.ctypes.data
    io[IO_Z], io[IO_BACK], io[IO_CAP] = z.ctypes.data, back.ctypes.data, cap
    io[IO_STACK], io[IO_STACK_CAP] = stack.ctypes.data, STACK
    return HitBuffer(stack, slot, t, f, dist, z, back, np.empty(8), io)


@njit(cache=True, error_model="numpy", inline="always")
def collect_hits(bvh, ox, oy, oz, wx, wy, wz, tmin, tmax, hits):
    """Step 1 for one ray or segment x + t w: store up to ``len(hits.slot)`` hits, return the true number.

    A hit is a disk slot with tmin < t < tmax and f = |q - h| / R < 1, where
    t = ((h - x).n) / (w.n) and q = x + t w; ``bvh`` is a :class:`DiskBVH`,
    ``hits`` a :class:`HitBuffer`, which also gets each hit's depth and
    facing for query step 2 (computed here from the same h - x).
    The native 4-wide walk answers when it is available (same hits, same
    bits, stored in another order); else :func:`collect_hits_binary`. Inlined into its callers (see
    :func:`record_matches`).
    """
    walk = bvh.walk
    if walk[WALK_FN] != 0 and record_matches(bvh):
        n_hits = call_kernel(walk[WALK_FN], data_address(walk),
                             ray_record(hits.ray, ox, oy, oz, wx, wy, wz, tmin, tmax), data_address(hits.io))
        if n_hits >= 0:
            return n_hits
    return collect_hits_binary(bvh, ox, oy, oz, wx, wy, wz, tmin, tmax, hits)


@njit(cache=True, inline="always")
def record_matches(bvh):
    """Does ``bvh.walk`` point at this tree's own leaves and disk indices? (Else, e.g. for a record put in by hand,
    the numba walk runs.) Inlined, as its callers are: it runs for every ray, and a numba call that passes the
    whole DiskBVH costs about 100 ns (the reference counts of its arrays), a seventh of a native query."""
    walk = bvh.walk
    return (walk[WALK_START] == data_address(bvh.start) and walk[WALK_COUNT] == data_address(bvh.count)
            and walk[WALK_DISK_INDEX] == data_address(bvh.disk_index))


@njit(cache=True, inline="always")
def ray_record(ray, ox, oy, oz, wx, wy, wz, tmin, tmax):
    """The native kernels' ray argument: ``ray`` [8] filled with x, w, tmin, tmax; returns its address."""
    ray[0], ray[1], ray[2], ray[3], ray[4], ray[5], ray[6], ray[7] = ox, oy, oz, wx, wy, wz, tmin, tmax
    return data_address(ray)


@njit(cache=True, error_model="numpy")
def collect_hits_binary(bvh, ox, oy, oz, wx, wy, wz, tmin, tmax, hits):
    """:func:`collect_hits` by the numba walk of the binary tree (the native walk's twin)."""
    node_lo, node_hi, left, right, start, count = bvh.node_lo, bvh.node_hi, bvh.left, bvh.right, bvh.start, bvh.count
    dc, dn, dr = bvh.centres, bvh.normals, bvh.radii
    stack, cap = hits.stack, hits.slot.shape[0]
    if node_lo.shape[0] == 0:
        return 0
    ix, iy, iz = _safe_inv(wx), _safe_inv(wy), _safe_inv(wz)
    oix, oiy, oiz = ox * ix, oy * iy, oz * iz
    n_hits = 0
    sp = 0
    if _box_hit(node_lo, node_hi, 0, oix, oiy, oiz, ix, iy, iz, tmin, tmax):
        stack[0] = 0
        sp = 1
    while sp > 0:
        sp -= 1
        node = stack[sp]
        if left[node] >= 0:
            lc, rc = left[node], right[node]
            if _box_hit(node_lo, node_hi, lc, oix, oiy, oiz, ix, iy, iz, tmin, tmax):
                stack[sp] = lc
                sp += 1
            if _box_hit(node_lo, node_hi, rc, oix, oiy, oiz, ix, iy, iz, tmin, tmax):
                stack[sp] = rc
                sp += 1
            continue
        for slot in range(start[node], start[node] + count[node]):
            nx, ny, nz = dn[slot, 0], dn[slot, 1], dn[slot, 2]
            hx, hy, hz = dc[slot, 0] - ox, dc[slot, 1] - oy, dc[slot, 2] - oz
            denom = wx * nx + wy * ny + wz * nz
            num = hx * nx + hy * ny + hz * nz
            t = num / denom
            if not (t > tmin and t < tmax) or denom == 0.0:  # w.n = 0 gives t = +-inf or nan: no hit
                continue
            qx = ox + t * wx - dc[slot, 0]
            qy = oy + t * wy - dc[slot, 1]
            qz = oz + t * wz - dc[slot, 2]
            d2 = qx * qx + qy * qy + qz * qz
            r = dr[slot]
            if d2 > r * r * MISS_D2_FACTOR:  # surely f >= 1: skip the sqrt and the division
                continue
            dist = math.sqrt(d2)
            f = dist / r
            if f < 1.0:
                if n_hits < cap:
                    hits.slot[n_hits] = slot
                    hits.t[n_hits] = t
                    hits.f[n_hits] = f
                    hits.dist[n_hits] = dist
                    hits.z[n_hits] = wx * hx + wy * hy + wz * hz
                    hits.back[n_hits] = num >= 0.0
                n_hits += 1
    return n_hits
