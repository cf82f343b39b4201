"""Tests for the native 4-wide disk walk (reuse_torch.reuse.wide_bvh, reuse/native/disk_walk.c, reuse_torch.native).

The native walk must find exactly the hits of its numba twin (same slots, same
t, f, |q - h|, depth and facing bits) on every kind of input, and fall back to
the twin whenever it cannot answer (README, Method M13).
"""

from __future__ import annotations

import copy
import gc
import pickle
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pytest
from numba import njit

from reuse_torch import native
from reuse_torch.native import call_kernel
from reuse_torch.reuse.bvh import (STACK, DiskBVH, build_disk_bvh, collect_hits, hit_buffer, ray_record,
                                   refit_disk_bvh, without_native_walk)
from reuse_torch.reuse.disk_query import query_disks
from reuse_torch.reuse.wide_bvh import (IO_STACK_CAP, SOA_PAD, WALK_BOXES, WALK_CHILD, WALK_COUNT, WALK_DISK_INDEX,
                                        WALK_FN, WALK_NCHILD, WALK_NODES, WALK_SOA, WALK_START, WIDTH, _views)

from .oracles import query_disks_bruteforce
from .synthetic import cornell_like_samples, cosine_directions
from .test_disk_query import assert_same, axis_aligned, open_or_short_bands, random_disks, random_rays, unit


def avx_machine() -> bool:
    """The kernel's intrinsics are AVX's (256-bit doubles)."""
    try:
        return " avx" in Path("/proc/cpuinfo").read_text()
    except OSError:
        return False


needs_native = pytest.mark.skipif(not (native.compiler() and avx_machine() and native.native_enabled()),
                                  reason="no C compiler or no AVX: the numba walk runs (tested everywhere else)")


@njit  # not cached: numba would keep it while the library functions it calls change
def _collect_all(bvh, x, w, tmin, tmax, cap, stack_cap, out_n, out_slot, out_vals):
    """Each ray's hit count and its first ``cap`` hits sorted by slot: (slot) and (t, f, dist, z, back)."""
    hits = hit_buffer(cap)
    hits.io[IO_STACK_CAP] = stack_cap
    for i in range(x.shape[0]):
        n = collect_hits(bvh, x[i, 0], x[i, 1], x[i, 2], w[i, 0], w[i, 1], w[i, 2], tmin[i], tmax[i], hits)
        out_n[i] = n
        k = min(n, cap)
        order = np.argsort(hits.slot[:k])
        for j in range(k):
            q = order[j]
            out_slot[i, j] = hits.slot[q]
            out_vals[i, j, 0], out_vals[i, j, 1], out_vals[i, j, 2] = hits.t[q], hits.f[q], hits.dist[q]
            out_vals[i, j, 3], out_vals[i, j, 4] = hits.z[q], 1.0 if hits.back[q] else 0.0


def collect_all(bvh, x, w, tmin, tmax, cap=256, stack_cap=STACK):
    R = x.shape[0]
    out_n, out_slot, out_vals = np.zeros(R, np.int64), np.full((R, cap), -1, np.int64), np.zeros((R, cap, 5))
    tmin = np.broadcast_to(np.asarray(tmin, float), (R,)).copy()
    tmax = np.broadcast_to(np.asarray(tmax, float), (R,)).copy()
    _collect_all(bvh, np.ascontiguousarray(x, float), np.ascontiguousarray(w, float), tmin, tmax, cap, stack_cap,
                 out_n, out_slot, out_vals)
    return out_n, out_slot, out_vals


def assert_same_hits(bvh, x, w, tmin, tmax, cap=256, **kw):
    a = collect_all(bvh, x, w, tmin, tmax, cap, **kw)
    b = collect_all(without_native_walk(bvh), x, w, tmin, tmax, cap)
    np.testing.assert_array_equal(a[0], b[0])
    full = a[0] <= cap  # a ray with more hits stores the first cap in walk order: only its count is defined
    np.testing.assert_array_equal(a[1][full], b[1][full])
    bits = lambda v: v[full].view(np.int64)  # noqa: E731  (-0.0 and 0.0 differ here)
    assert np.array_equal(bits(a[2]), bits(b[2])), "t, f, |q - h|, depth or facing differ in some bit"
    return a[0]


# ----------------------------------------------------------------------------
# The collapse
# ----------------------------------------------------------------------------


def lane_box(boxes, k, i):
    return (np.array([boxes[k, a * WIDTH + i] for a in range(3)]),
            np.array([boxes[k, (3 + a) * WIDTH + i] for a in range(3)]))


def test_collapse_keeps_every_leaf_once_with_its_binary_box():
    """Every binary leaf is one lane of one wide node, with the leaf's box; an inner lane's box is the union of
    its wide node's lanes (the binary node it stands for); children come after parents."""
    h, n, r, _ = random_disks(3, m=3000, r_lo=0.002, r_hi=0.03)
    bvh = build_disk_bvh(h, n, r)
    n4 = int(bvh.walk[WALK_NODES])
    boxes, child, nchild, soa = _views(bvh.wide, n4, bvh.num_disks + SOA_PAD)
    assert ((nchild >= 2) & (nchild <= WIDTH)).all()
    assert nchild.mean() > 3, "the collapse should fill most wide nodes (only pairs of leaves stay 2 wide)"
    leaves = []
    for k in range(n4):
        for i in range(nchild[k]):
            c = child[k, i]
            lo, hi = lane_box(boxes, k, i)
            if c < 0:
                leaves.append(~c)
                np.testing.assert_array_equal(lo, bvh.node_lo[~c])
                np.testing.assert_array_equal(hi, bvh.node_hi[~c])
                continue
            assert c > k
            sub = [lane_box(boxes, c, j) for j in range(nchild[c])]
            np.testing.assert_array_equal(lo, np.min([b[0] for b in sub], axis=0))
            np.testing.assert_array_equal(hi, np.max([b[1] for b in sub], axis=0))
    assert sorted(leaves) == np.flatnonzero(bvh.left < 0).tolist()
    np.testing.assert_array_equal(soa[0:3, : bvh.num_disks], bvh.centres.T)
    np.testing.assert_array_equal(soa[3:6, : bvh.num_disks], bvh.normals.T)
    np.testing.assert_array_equal(soa[7, : bvh.num_disks], bvh.radii)


def test_single_leaf_and_empty_trees():
    h, n, r, rng = random_disks(4, m=5)
    x, w = random_rays(rng, 500)
    small = build_disk_bvh(h, n, r)
    assert small.left.shape[0] == 1 and small.walk[WALK_NODES] == 1  # the root is a leaf
    assert assert_same_hits(small, x, w, 1e-4, np.inf).sum() > 0
    empty = build_disk_bvh(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))
    assert collect_all(empty, x[:5], w[:5], 1e-4, np.inf)[0].sum() == 0


# ----------------------------------------------------------------------------
# Native walk == numba walk
# ----------------------------------------------------------------------------


@needs_native
def test_native_walk_builds_here():
    """On a machine with a compiler and AVX the native walk must be in use (a silent fallback would hide it)."""
    bvh = build_disk_bvh(*random_disks(0, m=50)[:3])
    assert bvh.walk[WALK_FN] != 0


@needs_native
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_native_walk_equals_numba_walk_on_random_disks(seed):
    h, n, r, rng = random_disks(seed, m=4000, r_lo=0.005, r_hi=0.08)
    bvh = build_disk_bvh(h, n, r)
    x, w = random_rays(rng, 4000)
    w[np.arange(300), rng.integers(0, 3, 300)] = 0.0  # a direction component exactly zero: the slab test's 1 / w
    w[:300] = unit(w[:300])
    w[300:400] = axis_aligned(rng, 100)
    tmax = open_or_short_bands(rng, 4000)
    tmin = rng.uniform(-0.05, 0.05, 4000)  # below 0: the box test clamps at 0, the disk test does not
    counts = assert_same_hits(bvh, x, w, tmin, tmax)
    assert counts.mean() > 2 and (counts == 0).any()


@needs_native
def test_native_walk_equals_numba_walk_on_a_cornell_like_room():
    """Axis-aligned walls give boxes of zero thickness (only the 1e-9 padding) and rays in their planes."""
    h, n, o = cornell_like_samples(6000, seed=1)
    r = np.full(len(h), 0.04)
    bvh = refit_disk_bvh(build_disk_bvh(h, n, r * 2), r)  # a refit tree, as pass 2 gets it
    rng = np.random.default_rng(5)
    w = cosine_directions(n, rng)
    x = h + 1e-4 * n
    counts = assert_same_hits(bvh, x, w, 1e-4, np.inf)
    assert counts.mean() > 1
    # segments lying in a wall's plane
    w2 = unit(np.cross(n, rng.normal(size=n.shape)))
    assert_same_hits(bvh, h, w2, 1e-4, 0.3)


@needs_native
def test_native_walk_counts_hits_beyond_the_buffer():
    h, n, r, rng = random_disks(6, m=2000, r_lo=0.2, r_hi=0.4)  # large overlapping disks: many hits per ray
    bvh = build_disk_bvh(h, n, r)
    x, w = random_rays(rng, 500)
    counts = assert_same_hits(bvh, x, w, 1e-4, np.inf, cap=8)
    assert (counts > 8).any()


@needs_native
def test_stack_overflow_falls_back_to_the_numba_walk():
    """A native walk that would overflow its stack returns -1 and the numba walk answers: same hits."""
    h, n, r, rng = random_disks(7, m=3000, r_lo=0.01, r_hi=0.1)
    bvh = build_disk_bvh(h, n, r)
    x, w = random_rays(rng, 800)
    ref = collect_all(without_native_walk(bvh), x, w, 1e-4, np.inf)
    tiny = collect_all(bvh, x, w, 1e-4, np.inf, stack_cap=5)  # room for one node's children only
    for a, b in zip(tiny, ref):
        np.testing.assert_array_equal(a, b)
    hits = hit_buffer(64)
    hits.io[IO_STACK_CAP] = 5
    answers = kernel_answers(bvh.walk[WALK_FN], bvh.walk, hits.ray, hits.io, x, w, 1e-4, np.inf)
    assert (answers == -1).mean() > 0.5, "the native walk should have refused most of these rays"


@njit  # not cached: numba would keep it while the library functions it calls change
def kernel_answers(address, walk, ray, io, x, w, tmin, tmax):
    """What the native kernel at ``address`` itself returns for each ray x + t w (-1: it would overflow its stack),
    given the tree record ``walk``, a ray record ``ray`` [8] and a buffer record ``io``."""
    out = np.empty(x.shape[0], np.int64)
    for i in range(x.shape[0]):
        out[i] = call_kernel(address, walk.ctypes.data, ray_record(ray, x[i, 0], x[i, 1], x[i, 2], w[i, 0], w[i, 1],
                                                                     w[i, 2], tmin, tmax), io.ctypes.data)
    return out


@needs_native
@pytest.mark.parametrize("seed", [0, 1])
def test_pass2_query_with_native_walk_matches_bruteforce(seed):
    h, n, r, rng = random_disks(seed)
    bvh = build_disk_bvh(h, n, r)
    assert bvh.walk[WALK_FN] != 0
    x, w = random_rays(rng)
    assert_same(query_disks(bvh, x, w, 1e-4), query_disks_bruteforce(h, n, r, x, w, 1e-4))


@pytest.mark.parametrize("seed", [0, 1])
def test_pass2_query_with_numba_walk_matches_bruteforce(seed, monkeypatch):
    monkeypatch.setenv(native.ENV_SWITCH, "0")
    h, n, r, rng = random_disks(seed)
    bvh = build_disk_bvh(h, n, r)
    assert bvh.walk[WALK_FN] == 0
    x, w = random_rays(rng)
    assert_same(query_disks(bvh, x, w, 1e-4), query_disks_bruteforce(h, n, r, x, w, 1e-4))


def test_copies_and_pickles_get_their_own_walk_record():
    """The record holds addresses of the tree's own arrays: a copy must point at its copy's arrays."""
    h, n, r, rng = random_disks(8, m=500)
    bvh = build_disk_bvh(h, n, r)
    x, w = random_rays(rng, 300)
    ref = collect_all(bvh, x, w, 1e-4, np.inf)
    fn = bvh.walk[WALK_FN]
    copies = (pickle.loads(pickle.dumps(bvh)), copy.deepcopy(bvh))
    del bvh  # the copies must not lean on the original's memory
    gc.collect()
    for other in copies:
        assert other.walk[WALK_FN] == fn
        assert_record_points_into(other)
        for a, b in zip(collect_all(other, x, w, 1e-4, np.inf), ref):
            np.testing.assert_array_equal(a, b)


def assert_record_points_into(bvh):
    """Every pointer of the walk record refers to this tree's own arrays."""
    n4 = int(bvh.walk[WALK_NODES])
    boxes, child, nchild, soa = _views(bvh.wide, n4, bvh.num_disks + SOA_PAD)
    assert bvh.walk[WALK_START] == bvh.start.ctypes.data and bvh.walk[WALK_COUNT] == bvh.count.ctypes.data
    assert bvh.walk[WALK_DISK_INDEX] == bvh.disk_index.ctypes.data
    for field, arr in ((WALK_BOXES, boxes), (WALK_CHILD, child), (WALK_NCHILD, nchild), (WALK_SOA, soa)):
        assert bvh.walk[field] == arr.ctypes.data


@needs_native
def test_replacing_fields_rebuilds_the_wide_tree():
    """``_replace`` of any array rebuilds the 4-wide tree and its record; a hand-made record is not followed."""
    h, n, r, rng = random_disks(9, m=2000, r_lo=0.01, r_hi=0.1)
    bvh = build_disk_bvh(h, n, r)
    x, w = random_rays(rng, 800)
    half = bvh._replace(radii=bvh.radii * 0.5)  # the boxes still hold the full disks: conservative, so exact
    assert_record_points_into(half)
    counts = assert_same_hits(half, x, w, 1e-4, np.inf)
    assert counts.sum() < collect_all(bvh, x, w, 1e-4, np.inf)[0].sum()
    with pytest.raises(ValueError, match="derived"):
        bvh._replace(wide=bvh.wide, radii=bvh.radii)
    other = build_disk_bvh(*random_disks(10, m=2000, r_lo=0.01, r_hi=0.1)[:3])
    foreign = DiskBVH(*other[:-2], *bvh[-2:])  # other's tree with bvh's wide tree and record, built by hand
    ref = collect_all(without_native_walk(other), x, w, 1e-4, np.inf)
    for a, b in zip(collect_all(foreign, x, w, 1e-4, np.inf), ref):
        np.testing.assert_array_equal(a, b)


# ----------------------------------------------------------------------------
# The loader
# ----------------------------------------------------------------------------


@njit  # not cached: numba would keep it while the intrinsics change
def _addresses_and_prefetched_sum(a2, a1):
    """(data_address == ctypes.data for a 2-D array, a row slice and a strided view; a sum with prefetches)."""
    same = (native.data_address(a2) == a2.ctypes.data and native.data_address(a2[3:]) == a2[3:].ctypes.data
            and native.data_address(a1[::2]) == a1[::2].ctypes.data)
    s = 0.0
    for i in range(a2.shape[0]):
        native.prefetch(native.data_address(a2) + (i + 8) * a2.strides[0])  # past the end too: a hint never faults
        s += a2[i, 0]
    return same, s


def test_data_address_is_the_array_pointer_and_prefetch_changes_nothing():
    a2, a1 = np.random.default_rng(0).random((100, 3)), np.arange(10.0)
    same, s = _addresses_and_prefetched_sum(a2, a1)
    assert same
    assert s == float(np.cumsum(a2[:, 0])[-1])  # the same additions in the same order


@needs_native
def test_a_compiler_command_with_arguments(monkeypatch, tmp_path):
    monkeypatch.setenv("CC", f"{native.compiler()[0]} -w")
    monkeypatch.setenv("REUSE_TORCH_CACHE", str(tmp_path))
    monkeypatch.setattr(native, "_libraries", {})
    assert native.kernel_address("disk_walk", "disk_walk4") != 0


def test_switch_turns_the_native_walk_off(monkeypatch):
    monkeypatch.setenv(native.ENV_SWITCH, "off")
    assert native.kernel_address("disk_walk", "disk_walk4") == 0
    assert build_disk_bvh(*random_disks(0, m=50)[:3]).walk[WALK_FN] == 0


def test_a_broken_compiler_warns_and_falls_back(monkeypatch, tmp_path):
    monkeypatch.setenv("CC", "false")  # exits 1 without output
    monkeypatch.setenv("REUSE_TORCH_CACHE", str(tmp_path))
    monkeypatch.setattr(native, "_libraries", {})
    with pytest.warns(RuntimeWarning, match="could not build disk_walk.c with false"):
        assert native.kernel_address("disk_walk", "disk_walk4") == 0
    assert list(tmp_path.iterdir()) == []  # no half-written library left behind


@needs_native
def test_library_is_built_once_into_the_cache(monkeypatch, tmp_path):
    monkeypatch.setenv("REUSE_TORCH_CACHE", str(tmp_path))
    monkeypatch.setattr(native, "_libraries", {})
    assert native.kernel_address("disk_walk", "disk_walk4") != 0
    (lib,) = tmp_path.glob("disk_walk-*.so")
    assert not list(tmp_path.glob("*.tmp"))
    stamp = lib.stat().st_mtime_ns
    monkeypatch.setattr(native, "_libraries", {})
    monkeypatch.setattr(subprocess, "run", lambda *a, **k: pytest.fail("compiled again"))
    assert native.kernel_address("disk_walk", "disk_walk4") != 0
    assert lib.stat().st_mtime_ns == stamp


@needs_native
def test_an_unwritable_cache_falls_back_to_the_temporary_directory(monkeypatch, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    monkeypatch.setenv("REUSE_TORCH_CACHE", str(blocker / "cache"))  # cannot be created, even by root
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    monkeypatch.setattr(native, "_libraries", {})
    assert native.kernel_address("disk_walk", "disk_walk4") != 0
    assert len(list((tmp_path / "tmp").glob("reuse_torch-*/disk_walk-*.so"))) == 1
