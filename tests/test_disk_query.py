"""Tests for reuse_torch.reuse.disk_query: the numba BVH query against the brute force (README, Method M6)."""

from __future__ import annotations

import math

import numba
import numpy as np
import pytest
import torch
from scipy.spatial import Delaunay

from reuse_torch.reuse.bvh import build_disk_bvh, refit_disk_bvh
from reuse_torch.reuse.disk_query import COUNTER_FIELDS, query_disks
from reuse_torch.reuse.surface_select import _F, _N, _R, HULL_SHRINK, _covers, _first_conflict, _one_plane
from reuse_torch.reuse.radii import compute_radii, knn_radii, radii_and_bvh
from reuse_torch.reuse.segment_query import query_disks_segments

from .oracles import _bf_covers, query_disks_bruteforce
from .synthetic import cornell_like_points, cornell_like_samples, cosine_directions

EPS = 1e-4


def unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def query_both(h, n, r, x, w, eps=EPS, **kw):
    return query_disks(build_disk_bvh(h, n, r), x, w, eps, **kw), query_disks_bruteforce(h, n, r, x, w, eps)


def assert_same(fast, slow):
    """Same supported mask, same (ray, disk) pairs in the same (depth) order, weights to 1e-12."""
    np.testing.assert_array_equal(fast.supported, slow.supported)
    np.testing.assert_array_equal(fast.ray_ptr, slow.ray_ptr)
    np.testing.assert_array_equal(fast.disk_idx, slow.disk_idx)
    np.testing.assert_allclose(fast.weight, slow.weight, rtol=0, atol=1e-12)
    for name in COUNTER_FIELDS:
        np.testing.assert_array_equal(getattr(fast, name), getattr(slow, name), err_msg=name)


def row(res, i):
    lo, hi = res.ray_ptr[i], res.ray_ptr[i + 1]
    return res.disk_idx[lo:hi], res.weight[lo:hi]


def random_disks(seed, m=200, r_lo=0.05, r_hi=0.25):
    rng = np.random.default_rng(seed)
    return rng.random((m, 3)), unit(rng.normal(size=(m, 3))), rng.uniform(r_lo, r_hi, m), rng


def random_rays(rng, num=2000):
    return rng.random((num, 3)), unit(rng.normal(size=(num, 3)))


def axis_aligned(rng, num):
    """[num, 3] directions along +-x, +-y or +-z: the slab tests' zero components."""
    return np.eye(3)[rng.integers(0, 3, num)] * rng.choice([-1.0, 1.0], (num, 1))


def open_or_short_bands(rng, num):
    """[num] band ends t_max: infinite for about half the rays, 0.05-1 for the rest."""
    return np.where(rng.random(num) < 0.5, np.inf, rng.uniform(0.05, 1.0, num))


def row_sums(res):
    return np.add.reduceat(np.append(res.weight, 0.0), res.ray_ptr[:-1]) * (np.diff(res.ray_ptr) > 0)


# ----------------------------------------------------------------------------
# Against the brute force
# ----------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_random_disks_match_bruteforce(seed):
    h, n, r, rng = random_disks(seed)
    x, w = random_rays(rng)
    fast, slow = query_both(h, n, r, x, w)
    assert_same(fast, slow)
    # the test is only worth something if every branch of steps 2-6 ran
    assert fast.num_culled.sum() > 0 and fast.num_merged.sum() > 0 and fast.num_small_accepted.sum() > 0
    assert fast.supported.any() and not fast.supported.all()


@pytest.mark.parametrize("seed", [0, 1])
def test_cornell_like_matches_bruteforce(seed):
    """Disks with ILFR radii (KNN + shrink) in a room with two blocks, cosine rays off the walls."""
    eps = 1e-3
    h, n, o = cornell_like_samples(400, seed)
    r = compute_radii(h, n, o, eps)
    rng = np.random.default_rng(seed + 10)
    x, nx = cornell_like_points(2000, rng, eps)
    fast, slow = query_both(h, n, r, x, cosine_directions(nx, rng), eps)
    assert_same(fast, slow)
    assert fast.supported.mean() > 0.9


def _subtree_disks(bvh, node):
    """The caller's indices of the disks under ``node``."""
    if bvh.left[node] < 0:
        return set(bvh.disk_index[bvh.start[node]: bvh.start[node] + bvh.count[node]].tolist())
    return _subtree_disks(bvh, bvh.left[node]) | _subtree_disks(bvh, bvh.right[node])


def _half_area_of(lo, hi):
    e = hi.max(0) - lo.min(0)
    return e[0] * e[1] + e[1] * e[2] + e[2] * e[0]


@pytest.mark.parametrize("tied", [False, True])
def test_sah_build_splits_where_the_brute_force_sah_does(tied):
    """The presorted SAH build against the definition: at the root and at its children, the left child holds the
    first k disks by centroid on one axis (ties by disk index), with the axis and k (>= half a leaf per side) of least
    area(left) k + area(right) (m - k), at every node (the top levels are split alone, the subtrees below them in
    parallel); the boxes hold their disks, the leaves tile the slots."""
    from reuse_torch.reuse.bvh import BUILD_TOP_LEVELS, LEAF_SIZE, disk_bounds

    h, n, r, rng = random_disks(7, m=600)
    if tied:  # a wall: every centroid shares z, and x takes 5 values, as on axis-aligned geometry
        h[:, 2] = 0.5
        h[:, 0] = rng.integers(0, 5, len(h)) / 4.0
        n[:] = (0.0, 0.0, 1.0)
    bvh = build_disk_bvh(h, n, r)
    lo, hi = disk_bounds(h, n, r)
    half = (LEAF_SIZE + 1) // 2

    def best_split(ids):
        ids = np.array(sorted(ids))
        best = (np.inf, None)
        for axis in range(3):
            seq = ids[np.argsort(h[ids, axis], kind="mergesort")]
            for k in range(half, len(seq) - half + 1):
                a, b = seq[:k], seq[k:]
                cost = _half_area_of(lo[a], hi[a]) * k + _half_area_of(lo[b], hi[b]) * (len(seq) - k)
                if cost < best[0]:
                    best = (cost, set(a.tolist()))
        return best[1]

    internal = np.flatnonzero(bvh.left >= 0)
    assert len(internal) > 2 ** (BUILD_TOP_LEVELS + 1)  # below the serial top levels, subtrees built in parallel
    for node in internal:
        assert _subtree_disks(bvh, bvh.left[node]) == best_split(_subtree_disks(bvh, node))
    assert np.array_equal(np.sort(bvh.disk_index), np.arange(len(h)))
    leaves = np.flatnonzero(bvh.left < 0)
    assert (bvh.count[leaves] <= LEAF_SIZE).all() and (bvh.count[leaves] >= 1).all()
    slots = np.concatenate([np.arange(bvh.start[k], bvh.start[k] + bvh.count[k]) for k in leaves])
    assert np.array_equal(np.sort(slots), np.arange(len(h)))
    for node in range(len(bvh.left)):
        ids = np.array(sorted(_subtree_disks(bvh, node)))
        assert (bvh.node_lo[node] <= lo[ids].min(0)).all() and (bvh.node_hi[node] >= hi[ids].max(0)).all()


@pytest.mark.parametrize("seed", [0, 1])
def test_refit_bvh_answers_like_a_fresh_build(seed):
    """The shrink step's BVH refit to the final radii (radii_and_bvh) gives the brute force's answers."""
    eps = 1e-3
    h, n, o = cornell_like_samples(400, seed)
    r, bvh = radii_and_bvh(h, n, o, eps)
    assert (r < np.maximum(knn_radii(h, n), eps)).any()  # the shrink step changed radii, so the refit matters
    np.testing.assert_array_equal(bvh.radii, r[bvh.disk_index])
    rng = np.random.default_rng(seed + 20)
    x, nx = cornell_like_points(2000, rng, eps)
    w = cosine_directions(nx, rng)
    assert_same(query_disks(bvh, x, w, eps), query_disks_bruteforce(h, n, r, x, w, eps))
    # a refit to much larger radii must still find every hit (the boxes grow)
    big = refit_disk_bvh(bvh, 3.0 * r)
    assert_same(query_disks(big, x, w, eps), query_disks_bruteforce(h, n, 3.0 * r, x, w, eps))
    with pytest.raises(ValueError, match="radii"):
        refit_disk_bvh(bvh, r[:-1])


def test_layers_of_tilted_disks_match_bruteforce_and_sum_to_one():
    """Disks on random heights all facing up, rays from above: no back face anywhere,
    so every supported ray's weights sum to 1."""
    rng = np.random.default_rng(7)
    m = 300
    h = np.column_stack([rng.random(m), rng.random(m), rng.integers(0, 4, m) * 0.3 + 0.02 * rng.random(m)])
    n = np.tile([0.0, 0.0, 1.0], (m, 1))
    r = rng.uniform(0.05, 0.2, m)
    x = np.column_stack([rng.random(2000), rng.random(2000), np.full(2000, 2.0)])
    w = unit(np.column_stack([rng.normal(0, 0.3, 2000), rng.normal(0, 0.3, 2000), -np.ones(2000)]))
    fast, slow = query_both(h, n, r, x, w)
    assert_same(fast, slow)
    sums = row_sums(fast)
    np.testing.assert_allclose(sums[fast.supported], 1.0, rtol=0, atol=1e-12)
    assert (np.diff(fast.ray_ptr)[~fast.supported] == 0).all()
    assert fast.num_culled.sum() == 0 and fast.num_merged.sum() > 0


# ----------------------------------------------------------------------------
# Constructed cases
# ----------------------------------------------------------------------------


def disk_grid(z, spacing=0.1, radius=0.15, half=1.0, normal=(0.0, 0.0, 1.0)):
    g = np.arange(-half, half + 1e-9, spacing)
    xx, yy = np.meshgrid(g, g)
    h = np.column_stack([xx.ravel(), yy.ravel(), np.full(xx.size, z)])
    return h, np.tile(normal, (len(h), 1)), np.full(len(h), radius)


@pytest.mark.parametrize("seed", [0, 1])
def test_depth_band_matches_bruteforce(seed):
    """The scene-guided query (README, Method M6.7): per-ray bands [t_min, t_max] against the brute force with the
    same bands; the faithful band (eps, inf) gives the default query bit for bit."""
    from reuse_torch.reuse.disk_query import depth_band

    h, n, r, rng = random_disks(seed)
    x, w = random_rays(rng, 1000)
    band = depth_band(rng.uniform(0.05, 1.2, len(x)), EPS)
    bvh = build_disk_bvh(h, n, r)
    fast = query_disks(bvh, x, w, EPS, band=band)
    assert_same(fast, query_disks_bruteforce(h, n, r, x, w, EPS, band=band))
    faithful = query_disks(bvh, x, w, EPS)
    assert_same(query_disks(bvh, x, w, EPS, band=depth_band(None, EPS, len(x))), faithful)
    assert fast.num_hits.sum() < faithful.num_hits.sum()  # the band did drop hits


def test_depth_band_is_the_formula_of_m6_7():
    """depth_band, ray by ray through band_at (which pass 2's trace kernel calls), is README M6.7's band as numpy
    writes it, bit for bit (signed zeros and NaN payloads too): NaN, infinite, zero, negative and tiny hit distances
    included, for eps > 0 (a scene's epsilon is positive)."""
    from reuse_torch.reuse.disk_query import BAND_SLACK, QUERY_MODES, depth_band

    def formula(t, eps, mode):
        if mode == "disks":
            return np.tile([eps, np.inf], (len(t), 1))
        return np.stack([np.maximum(eps, t * (1 - BAND_SLACK) - 10 * eps), t * (1 + BAND_SLACK) + 10 * eps], axis=1)

    rng = np.random.default_rng(0)
    t = np.concatenate([rng.uniform(0, 10, 2000), rng.uniform(0, 1e-3, 200),
                        [0.0, -0.0, np.inf, -np.inf, np.nan, -1.0, 1e-300, 1e300]])
    for eps in (1e-3, 5e-4, 1e-9, 1e-300):
        for mode in QUERY_MODES:
            got = depth_band(t, eps, mode=mode)
            assert got.shape == (len(t), 2) and got.dtype == np.float64
            assert np.array_equal(got.view(np.int64), formula(t, eps, mode).view(np.int64)), (eps, mode)
        assert np.array_equal(depth_band(None, eps, n=3), formula(np.zeros(3), eps, "disks"))
    with pytest.raises(ValueError, match="query mode"):
        depth_band(t, 1e-3, mode="embree")


def test_scene_band_ignores_disks_behind_the_hit_surface():
    """A ray that hits a surface with no disk where it lands must not take the colour of disks behind it."""
    from reuse_torch.reuse.disk_query import depth_band

    back = disk_grid(-1.0)  # disks on a plane behind the surface the rays hit (at z = 0, none there)
    x = np.tile([0.0, 0.0, 1.0], (4, 1))
    w = np.tile([0.0, 0.0, -1.0], (4, 1))
    bvh = build_disk_bvh(*back)
    assert query_disks(bvh, x, w, EPS).supported.all()  # the faithful query takes the plane behind
    banded = query_disks(bvh, x, w, EPS, band=depth_band(np.full(4, 1.0), EPS))
    assert not banded.supported.any() and banded.num_hits.sum() == 0


def test_occluding_layers_take_the_front_one():
    front = disk_grid(0.0)
    back = disk_grid(-1.0)
    h, n, r = (np.concatenate([a, b]) for a, b in zip(front, back))
    rng = np.random.default_rng(3)
    x = np.column_stack([rng.uniform(-0.5, 0.5, 500), rng.uniform(-0.5, 0.5, 500), np.ones(500)])
    w = unit(np.column_stack([rng.normal(0, 0.1, 500), rng.normal(0, 0.1, 500), -np.ones(500)]))
    fast, slow = query_both(h, n, r, x, w)
    assert_same(fast, slow)
    assert fast.supported.all()
    assert (fast.disk_idx < len(front[0])).all(), "a disk of the hidden layer got weight"
    assert (fast.num_hits > np.diff(fast.ray_ptr)).all(), "both layers should have been hit"
    np.testing.assert_allclose(row_sums(fast), 1.0, rtol=0, atol=1e-12)


def test_back_face_closer_than_radius_is_dropped():
    # disk 1 unit ahead, its normal pointing away from the ray origin (seen from behind), R = 2 > z = 1
    h, n, r = np.array([[0.0, 0.0, 1.0]]), np.array([[0.0, 0.0, 1.0]]), np.array([2.0])
    x, w = np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]])
    fast, slow = query_both(h, n, r, x, w)
    assert_same(fast, slow)
    assert fast.num_hits[0] == 1 and fast.num_culled[0] == 1 and not fast.supported[0]


def test_back_face_farther_than_radius_is_kept_with_colour_zero():
    # coplanar pair 1 unit ahead: disk 0 seen from behind (R = 0.5 < z = 1), disk 1 from the front
    h = np.array([[0.1, 0.0, 1.0], [-0.1, 0.0, 1.0]])
    n = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]])
    r = np.array([0.5, 0.4])
    x, w = np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]])
    fast, slow = query_both(h, n, r, x, w)
    assert_same(fast, slow)
    assert fast.supported[0] and fast.num_culled[0] == 0
    idx, wt = row(fast, 0)
    f0, f1 = 0.1 / 0.5, 0.1 / 0.4
    assert idx.tolist() == [1], "the back face is in the normaliser, not in the output"
    assert wt[0] == pytest.approx((1 - f1) / ((1 - f0) + (1 - f1)), rel=1e-14)

    # alone, the back face still supports the ray, with L~ = 0: supported, empty row
    fast1, slow1 = query_both(h[:1], n[:1], r[:1], x, w)
    assert_same(fast1, slow1)
    assert fast1.supported[0] and np.diff(fast1.ray_ptr)[0] == 0


def small_disk_in_front_of_wall(extra_small=()):
    """A wall of disks at z = 0 facing +z, one (or more) small disks 1 unit in front of it."""
    wall = disk_grid(0.0, spacing=0.1, radius=0.15, half=0.6)
    small_h = np.array([[0.0, 0.0, 1.0], *extra_small])
    h = np.concatenate([small_h, wall[0]])
    n = np.concatenate([np.tile([0.0, 0.0, 1.0], (len(small_h), 1)), wall[1]])
    r = np.concatenate([np.full(len(small_h), 0.2), wall[2]])
    return h, n, r


def test_small_surface_accepted_inside_shrunken_footprint_merged_outside():
    h, n, r = small_disk_in_front_of_wall()
    # vertical rays from z = 3 through the small disk at offsets giving f = 0.3 (inside 0.5 R) and f = 0.7
    x = np.array([[0.06, 0.0, 3.0], [0.14, 0.0, 3.0]])
    w = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, -1.0]])
    fast, slow = query_both(h, n, r, x, w)
    assert_same(fast, slow)
    idx, wt = row(fast, 0)
    assert idx.tolist() == [0] and wt.tolist() == [1.0]
    assert fast.num_small_accepted[0] == 1 and fast.num_merged[0] == 0
    idx, wt = row(fast, 1)
    assert idx[0] == 0 and len(idx) > 1 and fast.num_merged[1] == 1, "small surface merged into the wall"
    np.testing.assert_allclose(wt.sum(), 1.0, rtol=0, atol=1e-12)
    assert wt[0] == pytest.approx(0.3 / (0.3 + sum(1 - np.linalg.norm(h[k, :2] - [0.14, 0]) / r[k] for k in idx[1:])))


def test_two_disk_surface_covers_the_ray_between_its_disks():
    """Our reading of step 4 (see disk_query docstring): the convex hull of the shrunken
    footprints, not just their union. Two overlapping disks R = 0.2 with centres 0.28
    apart: a ray through the midpoint has f = 0.7 >= 0.6 for both, yet lies in the hull."""
    h, n, r = small_disk_in_front_of_wall(extra_small=[(0.28, 0.0, 1.0)])
    x = np.array([[0.14, 0.0, 3.0], [0.14, 0.13, 3.0]])  # midpoint; and 0.13 off it: outside the 0.12 stadium
    w = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, -1.0]])
    fast, slow = query_both(h, n, r, x, w)
    assert_same(fast, slow)
    assert sorted(row(fast, 0)[0].tolist()) == [0, 1] and fast.num_small_accepted[0] == 1
    assert fast.num_merged[1] == 1 and len(row(fast, 1)[0]) > 2


def test_ray_with_zero_hits_is_unsupported():
    h, n, r = disk_grid(0.0)
    x = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    w = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]])  # away from the disks; toward them
    fast, slow = query_both(h, n, r, x, w)
    assert_same(fast, slow)
    assert not fast.supported[0] and fast.num_hits[0] == 0 and fast.ray_ptr[1] == 0
    assert fast.supported[1]


def test_empty_disk_set_and_no_rays():
    empty = build_disk_bvh(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))
    res = query_disks(empty, np.zeros((3, 3)), np.tile([0.0, 0.0, 1.0], (3, 1)), EPS)
    assert not res.supported.any() and res.ray_ptr.tolist() == [0, 0, 0, 0]
    h, n, r = disk_grid(0.0)
    res = query_disks(build_disk_bvh(h, n, r), np.zeros((0, 3)), np.zeros((0, 3)), EPS)
    assert res.ray_ptr.tolist() == [0] and len(res.weight) == 0


def test_buffer_overflow_is_rerun_not_truncated():
    h, n, r, rng = random_disks(5, r_lo=0.2, r_hi=0.4)
    x, w = random_rays(rng, 500)
    bvh = build_disk_bvh(h, n, r)
    small = query_disks(bvh, x, w, EPS, hit_cap=4, out_cap=2, batch=97)
    default = query_disks(bvh, x, w, EPS)
    assert small.num_retried > 0 and small.num_hits.max() > 4
    for a, b in zip(small[:-1], default[:-1]):
        np.testing.assert_array_equal(a, b)


# ----------------------------------------------------------------------------
# Step 4 coverage predicate against a polygon convex hull
# ----------------------------------------------------------------------------


def rim_points(h, n, radius, k, scale=1.0):
    a = unit(np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0]))
    b = np.cross(n, a)
    th = 2 * np.pi * np.arange(k) / k
    return h + scale * radius * (np.cos(th)[:, None] * a + np.sin(th)[:, None] * b)


def test_coverage_predicate_matches_polygon_hull():
    """Ray = the z axis. Inscribed rim polygons give a hull inside the true one and
    circumscribed ones a hull outside it; where they agree, the predicate must too."""
    rng = np.random.default_rng(11)
    x, w = np.zeros(3), np.array([0.0, 0.0, 1.0])
    k = 256
    checked = {True: 0, False: 0}
    for trial in range(400):
        m = 1 + trial % 3
        hs = np.column_stack([rng.uniform(-0.3, 0.3, (m, 2)), rng.uniform(1.0, 2.0, m)])
        ns = unit(rng.normal(size=(m, 3)) + [0.0, 0.0, -1.5])
        rs = rng.uniform(0.1, 0.4, m)
        s = HULL_SHRINK[m - 1]
        inner = np.concatenate([rim_points(hh, nn, s * rr, k)[:, :2] for hh, nn, rr in zip(hs, ns, rs)])
        outer = np.concatenate([rim_points(hh, nn, s * rr, k, 1 / math.cos(math.pi / k))[:, :2]
                                for hh, nn, rr in zip(hs, ns, rs)])
        in_inner = Delaunay(inner).find_simplex([[0.0, 0.0]])[0] >= 0
        in_outer = Delaunay(outer).find_simplex([[0.0, 0.0]])[0] >= 0
        if in_inner != in_outer:
            continue  # too close to the boundary to decide with polygons
        # f = 1 everywhere: skip the f < shrink shortcut, exercise the cones
        expected = bool(in_inner)
        assert _bf_covers(x, w, list(hs), list(ns), list(rs), [1.0] * m) == expected
        sd = np.zeros((m, 8))
        sd[:, :3], sd[:, _N:_N + 3], sd[:, _R], sd[:, _F] = hs, ns, rs, 1.0
        assert _covers(0, m, sd, *x, *w, np.empty(3), np.empty(3)) == expected
        checked[expected] += 1
    assert min(checked.values()) > 50


def near_plane_hits(rng, n, tilt, offset, spread, scale):
    """``sd`` [n, 8] of n disks of radii 0.05-0.1 near the plane z = 0 (centres within ``spread``), all times
    ``scale``; normals tilted by up to ``tilt`` radians, centres off the plane by up to ``offset`` x radius:
    near the coplanar clause's threshold."""
    sd = np.zeros((n, 8))
    r = rng.uniform(0.05, 0.1, n) * scale
    sd[:, :2] = rng.uniform(-1, 1, (n, 2)) * spread * scale
    sd[:, 2] = rng.uniform(-1, 1, n) * offset * r
    th, ph = rng.uniform(0, tilt, n), rng.uniform(0, 2 * np.pi, n)
    sd[:, _N:_N + 3] = np.column_stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)])
    sd[:, _R], sd[:, _F] = r, rng.uniform(0, 1, n)
    return sd


@pytest.mark.parametrize("scale", [1e-6, 1.0, 1e6])
def test_one_plane_shortcut_only_where_no_pair_conflicts(scale):
    """Step 3's O(n) shortcut (`_one_plane`) is conservative: where it fires, the O(n^2) definition finds no
    conflict either; and it fires on the hit sets of one flat wall (disks around one point), its use."""
    rng = np.random.default_rng(5)
    fired, tried = np.zeros((3, 2), int), np.zeros((3, 2), int)
    for trial in range(6000):
        tilt_i, spread_i = trial % 3, trial // 3 % 2
        offset = (0.0, 0.3, 0.6, 1.2)[trial // 6 % 4]
        n = 2 + trial % 15
        sd = near_plane_hits(rng, n, (0.0, 0.02, 0.3)[tilt_i], offset, (0.1, 1.0)[spread_i], scale)
        back = rng.random(n) < 0.2
        if _one_plane(0, n, sd):
            assert _first_conflict(0, n, sd, back) == n, (tilt_i, offset, n)
            fired[tilt_i, spread_i] += offset == 0.0
        tried[tilt_i, spread_i] += offset == 0.0
    # coplanar centres within about a radius of each other, normals equal or tilted by 0.02 rad: it fires
    assert fired[0, 0] == tried[0, 0] and fired[1, 0] >= 0.9 * tried[1, 0], (fired, tried)


# ----------------------------------------------------------------------------
# Segment query, inputs, determinism
# ----------------------------------------------------------------------------


def test_segment_query_matches_bruteforce():
    h, n, r, rng = random_disks(4)
    o, e = rng.random((300, 3)), rng.random((300, 3))
    eps = 1e-3
    res = query_disks_segments(build_disk_bvh(h, n, r), o, e, eps, cap=2)
    length = np.linalg.norm(e - o, axis=1)
    d = (e - o) / length[:, None]
    t = ((h[None] - o[:, None]) * n[None]).sum(-1) / (d @ n.T)
    q = o[:, None] + t[..., None] * d[:, None]
    dist = np.linalg.norm(q - h[None], axis=-1)
    cross = (t > eps) & (t < length[:, None] - eps) & (dist < r[None])
    for s in range(len(o)):
        lo, hi = res.seg_ptr[s], res.seg_ptr[s + 1]
        order = np.argsort(res.disk_idx[lo:hi])
        assert res.disk_idx[lo:hi][order].tolist() == np.flatnonzero(cross[s]).tolist()
        np.testing.assert_allclose(res.dist[lo:hi][order], dist[s, cross[s]], rtol=1e-12)
        np.testing.assert_allclose(res.t[lo:hi][order], t[s, cross[s]], rtol=1e-12)
    assert np.diff(res.seg_ptr).max() > 2, "the cap-2 buffer should have overflowed somewhere"


def test_torch_inputs_accepted():
    h, n, r, rng = random_disks(6)
    x, w = random_rays(rng, 300)
    ref = query_disks(build_disk_bvh(h, n, r), x, w, EPS)
    res = query_disks(build_disk_bvh(*map(torch.from_numpy, (h, n, r))), torch.from_numpy(x), torch.from_numpy(w), EPS)
    for a, b in zip(res, ref):
        np.testing.assert_array_equal(a, b)


def test_bvh_build_is_the_same_for_any_thread_count():
    """The subtrees below the top levels are built in parallel into reserved node ranges, then packed: the arrays
    must not depend on how the subtrees were dealt to the threads."""
    h, n, r, _ = random_disks(9, m=20000)
    threads = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        serial = build_disk_bvh(h, n, r)
    finally:
        numba.set_num_threads(threads)
    assert threads > 1
    parallel = build_disk_bvh(h, n, r)
    for name in serial._fields:
        if name != "walk":  # the native walk's record holds addresses of each tree's own arrays
            assert np.array_equal(getattr(serial, name), getattr(parallel, name)), name
    leaves = parallel.left < 0
    assert (parallel.left[~leaves] > np.flatnonzero(~leaves)).all()  # children after parents: what refit relies on
    assert np.array_equal(np.sort(np.concatenate([parallel.left[~leaves], parallel.right[~leaves]])),
                          np.arange(1, len(parallel.left)))  # every node but the root is a child exactly once


def test_deterministic_across_runs_threads_and_batches():
    h, n, r, rng = random_disks(8)
    x, w = random_rays(rng, 3000)
    bvh = build_disk_bvh(h, n, r)
    first = query_disks(bvh, x, w, EPS)
    again = query_disks(build_disk_bvh(h, n, r), x, w, EPS)
    threads = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        serial = query_disks(bvh, x, w, EPS, batch=1000)
    finally:
        numba.set_num_threads(threads)
    for other in (again, serial):
        for a, b in zip(first, other):
            assert np.array_equal(a, b)  # bitwise, weights included
