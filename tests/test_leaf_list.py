"""Tests for the leaf lists of the pass-2 query (``disk_leaves`` and ``disk_query4_scan``, README, Method M13).

A batch of rays that lie close together shares one list of the leaves whose
boxes overlap a padded box around all its segments; each ray's step 1 then
scans that list instead of walking the tree. The list must be exactly the
leaves a brute force over the binary tree finds (in boxes as the tree holds
them), and a query through it must answer as the walk does, bit for bit, for
every batch size, for rays along the axes and along the disks' planes, for
batches whose lists overflow and for rays whose hits overflow the buffer.
"""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit

from reuse_torch import native
from reuse_torch.reuse.bvh import build_disk_bvh, refit_disk_bvh, without_native_walk
from reuse_torch.reuse.disk_query import HIT_CAP, LIST_CAP, LIST_RAYS, batch_box, leaf_list, query_buffer, query_ray
from reuse_torch.reuse.pixel_fold import RAY_ENTRIES, coherent_order, query_rays
from reuse_torch.reuse.surface_select import NUM_COUNTERS
from reuse_torch.reuse.wide_bvh import IO_LIST_N

from .test_disk_query import axis_aligned, random_disks, random_rays, unit
from .test_wide_bvh import needs_native


@njit  # not cached: numba would keep it while the library functions it calls change
def _lists(bvh, boxes, leaves, list_boxes):
    """leaf_list for each box [B, 6]: its length (-1: not listed), leaves [B, LIST_CAP], their boxes [B, LIST_CAP, 6]."""
    buf = query_buffer(16)
    n = np.empty(boxes.shape[0], np.int64)
    for b in range(boxes.shape[0]):
        buf.box[:] = boxes[b]
        n[b] = buf.io[IO_LIST_N] if leaf_list(bvh, buf) else -1
        for i in range(max(n[b], 0)):
            leaves[b, i] = buf.list_leaf[i]
            for c in range(6):
                list_boxes[b, i, c] = buf.list_box[i // 4, 4 * c + i % 4]
    return n


def leaf_lists(bvh, boxes):
    boxes = np.ascontiguousarray(boxes, np.float64)
    leaves, list_boxes = np.zeros((len(boxes), LIST_CAP), np.int64), np.zeros((len(boxes), LIST_CAP, 6))
    return _lists(bvh, boxes, leaves, list_boxes), leaves, list_boxes


def overlapping_leaves(bvh, box):
    """The binary leaves whose boxes overlap ``box`` [6], by brute force."""
    leaf = np.flatnonzero(bvh.left < 0)
    lo, hi = bvh.node_lo[leaf], bvh.node_hi[leaf]
    return leaf[((lo <= box[3:]) & (hi >= box[:3])).all(axis=1)]


@needs_native
@pytest.mark.parametrize("seed, refit", [(0, False), (1, True)])
def test_a_leaf_list_is_every_leaf_whose_box_overlaps_and_no_other(seed, refit):
    h, n, r, rng = random_disks(seed, m=4000, r_lo=0.005, r_hi=0.03)
    bvh = refit_disk_bvh(build_disk_bvh(h, n, 2 * r), r) if refit else build_disk_bvh(h, n, r)  # pass 2's tree
    c, e = rng.random((300, 3)), rng.uniform(0.0, 0.3, (300, 3))
    e[:20] = 0.0  # a point
    e[20:40, rng.integers(0, 3)] = 0.0  # flat boxes
    boxes = np.concatenate([c - e, c + e], axis=1)
    boxes[40:50] = [-1.0, -1.0, -1.0, 2.0, 2.0, 2.0]  # every leaf: more than a list holds
    boxes[50:60, :3] = boxes[50:60, 3:] = 5.0  # nothing
    leaf = np.flatnonzero(bvh.left < 0)[rng.integers(0, (bvh.left < 0).sum(), 40)]
    boxes[60:80] = np.concatenate([bvh.node_lo[leaf[:20]], bvh.node_hi[leaf[:20]]], 1)  # a leaf's own box
    boxes[80:100, :3] = boxes[80:100, 3:] = bvh.node_hi[leaf[20:]]  # the corner of a leaf's box: touching counts
    n_list, leaves, list_boxes = leaf_lists(bvh, boxes)
    assert (bvh.left < 0).sum() > LIST_CAP and (n_list[40:50] == -1).all() and (n_list[50:60] == 0).all()
    for b in range(len(boxes)):
        want = overlapping_leaves(bvh, boxes[b])
        if len(want) > LIST_CAP:
            assert n_list[b] == -1
            continue
        got = leaves[b, : n_list[b]]
        assert n_list[b] == len(want) and len(set(got)) == len(got) and set(got) == set(want)
        np.testing.assert_array_equal(list_boxes[b, : n_list[b]], np.concatenate([bvh.node_lo[got], bvh.node_hi[got]], 1))
    assert ((n_list > 8) & (n_list <= LIST_CAP)).sum() > 100
    for b in range(60, 100):  # the leaf whose box it is, or touches, is listed
        assert leaf[b - 60] in set(leaves[b, : n_list[b]])


@needs_native
def test_a_tree_that_is_one_leaf_lists_it():
    h, n, r, _ = random_disks(2, m=10)
    bvh = build_disk_bvh(h, n, r)
    assert (bvh.left < 0).sum() == 1
    n_list, leaves, _ = leaf_lists(bvh, np.array([[0.2, 0.2, 0.2, 0.3, 0.3, 0.3], [5.0, 5.0, 5.0, 6.0, 6.0, 6.0]]))
    assert list(n_list) == [1, 0] and leaves[0, 0] == 0


def _rows(bvh, orig, dirs, band, list_rays, entries=RAY_ENTRIES, scanned=None):
    """query_rays' rows (ent_disk, ent_w, ent_n, ray_hits) in the coherent order; ``scanned`` [1] gets how many
    rays went through a list."""
    order = coherent_order(orig, dirs, band, np.ones(len(orig), np.bool_), 5)
    R = len(orig)
    rows = (np.zeros((R, entries), np.int32), np.zeros((R, entries)), np.zeros(R, np.int64), np.zeros(R, np.int64))
    n = query_rays(bvh, orig, dirs, band, order, *rows, 2, list_rays)
    if scanned is not None:
        scanned[0] = n
    return rows


def scene_like_rays(rng, h, n, num):
    """Rays that end on disks, with the scene mode's short bands about that end, some along an axis, some along a
    disk's plane (where the slab and plane tests are at their edge), a few with open or NaN bands."""
    k = rng.integers(0, len(h), num)
    dirs = unit(rng.normal(size=(num, 3)))
    dirs[: num // 8] = axis_aligned(rng, num // 8)
    plane = slice(num // 8, num // 4)  # in the plane of the disk they end on
    d = dirs[plane] - (dirs[plane] * n[k[plane]]).sum(1, keepdims=True) * n[k[plane]]
    dirs[plane] = unit(d)
    t = rng.uniform(0.02, 0.5, num)
    orig = h[k] + 0.3 * rng.uniform(-1, 1, (num, 3)) * 0.01 - t[:, None] * dirs
    band = np.stack([t * 0.98 - 1e-3, t * 1.02 + 1e-3], 1)
    band[-20:-10, 1] = np.inf
    band[-10:, 0] = np.nan
    return orig, dirs, band


@needs_native
@pytest.mark.parametrize("seed", [0, 1])
def test_queries_through_leaf_lists_give_the_walks_rows_bit_for_bit(seed):
    h, n, r, rng = random_disks(seed, m=6000, r_lo=0.004, r_hi=0.04)
    snapped = rng.random(len(h)) < 0.3  # disks in axis planes, for rays that run along them
    n[snapped] = np.eye(3)[rng.integers(0, 3, snapped.sum())]
    h[snapped, 0] = np.round(h[snapped, 0] * 8) / 8
    bvh = build_disk_bvh(h, n, r)
    orig, dirs, band = scene_like_rays(rng, h, n, 8000)
    scanned = np.zeros(1, np.int64)
    walk = _rows(bvh, orig, dirs, band, 0, scanned=scanned)
    assert scanned[0] == 0 and (walk[3] > 0).mean() > 0.5 and (walk[2] > 0).sum() > 2000
    for list_rays in (1, 7, 64, 500):
        for a, b in zip(_rows(bvh, orig, dirs, band, list_rays, scanned=scanned), walk):
            np.testing.assert_array_equal(a, b)
        # most batches listed their leaves (batches of 500 rays often overflow a list: they walk)
        assert scanned[0] > (0.5 if list_rays <= 64 else 0.1) * len(orig), (list_rays, scanned[0])
    for a, b in zip(_rows(without_native_walk(bvh), orig, dirs, band, 64, scanned=scanned), walk):  # numba twins
        np.testing.assert_array_equal(a, b)
    assert scanned[0] == 0


@needs_native
def test_lists_longer_than_a_chunk_of_met_leaves_give_the_walks_rows():
    """The scan gathers the leaves a ray meets a chunk of list entries at a time (``met_leaves`` in disk_walk.c):
    batches whose lists run over several chunks must still answer as the walk does, bit for bit."""
    chunk = native.load_library("disk_walk").disk_met_chunk()
    h, n, r, rng = random_disks(7, m=6000, r_lo=0.004, r_hi=0.04)
    bvh = build_disk_bvh(h, n, r)
    orig, dirs, band = scene_like_rays(rng, h, n, 8000)
    list_rays = 200
    order = coherent_order(orig, dirs, band, np.ones(len(orig), np.bool_), 5)
    boxes = []
    for i0 in range(0, len(order), list_rays):
        box = np.zeros(6)
        if batch_box(orig, dirs, band, order, i0, min(len(order), i0 + list_rays), box):
            boxes.append(box)
    n_list = leaf_lists(bvh, np.array(boxes))[0]
    assert ((n_list > chunk) & (n_list <= LIST_CAP)).sum() >= 5, (chunk, np.sort(n_list))
    assert ((n_list > 2 * chunk) & (n_list <= LIST_CAP)).sum() >= 2  # three chunks or more
    for a, b in zip(_rows(bvh, orig, dirs, band, list_rays), _rows(bvh, orig, dirs, band, 0)):
        np.testing.assert_array_equal(a, b)


@needs_native
def test_listed_rays_whose_hits_overflow_the_buffer_give_the_walks_rows():
    """A stack of 3000 nearly parallel disks, crossed by rays with short bands: the batches list all 190 or so
    leaves, and many rays have more hits than the query buffer holds (re-run with a larger one, after which the
    batch walks), many fewer."""
    rng = np.random.default_rng(3)
    m = 3000
    h = np.column_stack([rng.uniform(0.4, 0.6, (m, 2)), rng.uniform(0.45, 0.55, m)])
    n = unit(np.column_stack([rng.normal(0, 0.05, (m, 2)), np.ones(m)]))
    bvh = build_disk_bvh(h, n, rng.uniform(0.02, 0.06, m))
    orig = np.column_stack([rng.uniform(0.3, 0.7, (2000, 2)), np.zeros(2000)])
    dirs = unit(np.column_stack([rng.normal(0, 0.05, (2000, 2)), np.ones(2000)]))
    band = np.stack([np.full(2000, 0.3), rng.uniform(0.5, 0.7, 2000)], 1)
    scanned = np.zeros(1, np.int64)
    walk = _rows(bvh, orig, dirs, band, 0, entries=4)
    rows = _rows(bvh, orig, dirs, band, LIST_RAYS, entries=4, scanned=scanned)
    assert 0.1 < (walk[3] > HIT_CAP).mean() < 0.9
    assert scanned[0] > 0.1 * len(orig)  # listed batches, each scanned up to its first overflowing ray
    for a, b in zip(rows, walk):
        np.testing.assert_array_equal(a, b)


@needs_native
def test_batches_with_more_leaves_than_a_list_holds_walk():
    h, n, r, rng = random_disks(3, m=6000, r_lo=0.05, r_hi=0.3)
    bvh = build_disk_bvh(h, n, r)
    orig, dirs = random_rays(rng, 3000)
    band = np.stack([np.full(3000, 1e-4), rng.uniform(1.0, 2.0, 3000)], 1)
    scanned = np.zeros(1, np.int64)
    walk = _rows(bvh, orig, dirs, band, 0)
    for a, b in zip(_rows(bvh, orig, dirs, band, 64, scanned=scanned), walk):
        np.testing.assert_array_equal(a, b)
    assert scanned[0] < 0.1 * len(orig)


@njit
def _scan_with_list_of(bvh, list_bvh, box, x, w, tmin, tmax):
    """query_ray with scan after a leaf list of ``list_bvh`` for ``box`` [6], and with the walk: (hits, kept, lo,
    hi) of both per ray, and whether the list was made."""
    out = np.empty((x.shape[0], 8), np.int64)
    buf, counters = query_buffer(64), np.zeros(NUM_COUNTERS, np.int64)
    buf.box[:] = box
    listed = leaf_list(list_bvh, buf)
    for i in range(x.shape[0]):
        a = query_ray(bvh, x[i, 0], x[i, 1], x[i, 2], w[i, 0], w[i, 1], w[i, 2], tmin, tmax, buf, counters, True)
        b = query_ray(bvh, x[i, 0], x[i, 1], x[i, 2], w[i, 0], w[i, 1], w[i, 2], tmin, tmax, buf, counters)
        out[i, :4], out[i, 4:] = a[:4], b[:4]
    return out, listed


@needs_native
def test_a_list_for_another_box_or_tree_is_not_used():
    """The scan checks that the list's box holds the ray's segment and that it was made for this tree; else it
    walks. Rays far outside the list's box, and a list of another tree, give the walk's answers."""
    h, n, r, rng = random_disks(4, m=2000, r_lo=0.01, r_hi=0.08)
    bvh, other = build_disk_bvh(h, n, r), build_disk_bvh(*random_disks(5, m=1000, r_lo=0.01, r_hi=0.08)[:3])
    x, w = random_rays(rng, 500)
    small = np.array([0.0, 0.0, 0.0, 0.05, 0.05, 0.05])
    for list_bvh, box in ((bvh, small), (other, np.array([-1.0, -1.0, -1.0, 2.0, 2.0, 2.0]))):
        out, listed = _scan_with_list_of(bvh, list_bvh, box, x, w, 1e-4, 0.5)
        assert listed
        np.testing.assert_array_equal(out[:, :4], out[:, 4:])
        assert (out[:, 0] > 0).mean() > 0.3


@njit
def _scan_without_list(bvh, x, w, tmin, tmax):
    """query_ray with scan on a fresh buffer (no list) and with the walk: their (hits, kept, lo, hi)."""
    out = np.empty((x.shape[0], 8), np.int64)
    buf, counters = query_buffer(64), np.zeros(NUM_COUNTERS, np.int64)
    for i in range(x.shape[0]):
        a = query_ray(bvh, x[i, 0], x[i, 1], x[i, 2], w[i, 0], w[i, 1], w[i, 2], tmin, tmax, buf, counters, True)
        b = query_ray(bvh, x[i, 0], x[i, 1], x[i, 2], w[i, 0], w[i, 1], w[i, 2], tmin, tmax, buf, counters)
        out[i, :4], out[i, 4:] = a[:4], b[:4]
    return out


@needs_native
def test_a_scan_without_a_list_walks():
    h, n, r, rng = random_disks(4, m=2000, r_lo=0.01, r_hi=0.08)
    bvh = build_disk_bvh(h, n, r)
    x, w = random_rays(rng, 500)
    out = _scan_without_list(bvh, x, w, 1e-4, np.inf)
    np.testing.assert_array_equal(out[:, :4], out[:, 4:])
    assert (out[:, 0] > 0).mean() > 0.5


def test_a_batch_box_holds_its_segments_and_refuses_open_ones():
    rng = np.random.default_rng(5)
    orig, dirs = rng.normal(size=(50, 3)) * 100, unit(rng.normal(size=(50, 3)))
    band = np.sort(rng.uniform(0.0, 3.0, (50, 2)), axis=1)
    box = np.zeros(6)
    order = np.arange(50)
    assert batch_box(orig, dirs, band, order, 0, 50, box)
    for t in (band[:, :1], band[:, 1:]):
        p = orig + t * dirs
        assert (p > box[:3]).all() and (p < box[3:]).all()
    assert not batch_box(orig, dirs, band, order, 10, 10, box)  # empty
    band[7, 1] = np.inf
    assert not batch_box(orig, dirs, band, order, 0, 50, box) and batch_box(orig, dirs, band, order, 8, 50, box)
    band[9, 0] = np.nan
    assert not batch_box(orig, dirs, band, order, 8, 50, box)
