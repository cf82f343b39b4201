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

from reuse_torch.reuse.bvh import build_disk_bvh, without_native_walk
from reuse_torch.reuse.disk_query import LIST_CAP, batch_box, leaf_list, query_buffer, query_ray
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
@pytest.mark.parametrize("seed", [0, 1])
def test_a_leaf_list_is_every_leaf_whose_box_overlaps_and_no_other(seed):
    h, n, r, rng = random_disks(seed, m=4000, r_lo=0.005, r_hi=0.03)
    bvh = build_disk_bvh(h, n, r)
    c, e = rng.random((300, 3)), rng.uniform(0.0, 0.3, (300, 3))
    e[:20] = 0.0  # a point
    e[20:40, rng.integers(0, 3)] = 0.0  # flat boxes
    boxes = np.concatenate([c - e, c + e], axis=1)
    boxes[40:50] = [-1.0, -1.0, -1.0, 2.0, 2.0, 2.0]  # every leaf: more than a list holds
    boxes[50:60, :3] = boxes[50:60, 3:] = 5.0  # nothing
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


def _rows(bvh, orig, dirs, band, list_rays, entries=RAY_ENTRIES):
    order = coherent_order(orig, dirs, band, np.ones(len(orig), np.bool_), 5)
    R = len(orig)
    rows = (np.zeros((R, entries), np.int32), np.zeros((R, entries)), np.zeros(R, np.int64), np.zeros(R, np.int64))
    query_rays(bvh, orig, dirs, band, order, *rows, 2, list_rays)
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
    walk = _rows(bvh, orig, dirs, band, 0)
    assert (walk[3] > 0).mean() > 0.5 and (walk[2] > 0).sum() > 2000
    for list_rays in (1, 7, 64, 500):
        for a, b in zip(_rows(bvh, orig, dirs, band, list_rays), walk):
            np.testing.assert_array_equal(a, b)
    for a, b in zip(_rows(without_native_walk(bvh), orig, dirs, band, 64), walk):  # the numba twins
        np.testing.assert_array_equal(a, b)


@needs_native
def test_leaf_lists_with_buffers_that_overflow_give_the_walks_rows():
    """Rays with more hits than the query buffer (re-run with a larger one, after which the batch walks) and
    batches with more leaves than a list holds (they walk)."""
    h, n, r, rng = random_disks(3, m=6000, r_lo=0.05, r_hi=0.3)
    bvh = build_disk_bvh(h, n, r)
    orig, dirs = random_rays(rng, 3000)
    band = np.stack([np.full(3000, 1e-4), rng.uniform(0.01, 2.0, 3000)], 1)
    walk = _rows(bvh, orig, dirs, band, 0, entries=4)
    assert walk[3].max() > 256 and (walk[2] > 4).any()  # past HIT_CAP, and past the rows the fold re-queries
    for a, b in zip(_rows(bvh, orig, dirs, band, 64, entries=4), walk):
        np.testing.assert_array_equal(a, b)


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
