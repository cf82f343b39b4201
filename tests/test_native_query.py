"""Tests for the native per-ray disk query (``disk_query4`` in reuse/native/disk_walk.c, README, Method M13).

The native kernel runs query steps 1-5 of a ray in one call: the 4-wide walk,
the sort (the twin of ``surface_select._sorted_hits``) and the surface selection
(the twin of ``surface_select._select_surface``). It must give the numba twins'
answers bit for bit: the same kept hits in the same order, the same accepted
surface, normaliser and counters, on inputs that reach every branch of the
selection (conflicts, small surfaces that cover the ray or merge, several
surfaces), and it must hand a ray it cannot answer to the twins.
"""

from __future__ import annotations

import ctypes
import dataclasses
import subprocess
from pathlib import Path

import numpy as np
import pytest
from numba import njit

import reuse_torch.reuse as reuse_pkg
from reuse_torch import native
from reuse_torch.integrators.ilfr import indirect_mask, reconstruct, sample_indirect
from reuse_torch.native import call_kernel
from reuse_torch.reuse.bvh import STACK, DiskBVH, build_disk_bvh, refit_disk_bvh, without_native_walk
from reuse_torch.reuse.disk_query import (COUNTER_FIELDS, QUERY_CONSTANTS, RESULT_HI, RESULT_KEPT, RESULT_LO,
                                          RESULT_MERGED, RESULT_SMALL_ACCEPTED, RESULT_ZERO_WEIGHT, query_buffer,
                                          query_disks, query_ray)
from reuse_torch.reuse.disks import Disks
from reuse_torch.reuse.surface_select import (_PLANE_SLACK, _TWO_PI, CONFLICT_EPS, HULL_SHRINK, MERGED, NUM_COUNTERS,
                                              SMALL_ACCEPTED, SMALL_SURFACE_LIMIT, ZERO_WEIGHT, _select_surface)
from reuse_torch.reuse.wide_bvh import IO_STACK_CAP, WALK_FN, WALK_LEAVES_FN, WALK_QUERY_FN, WALK_SCAN_FN
from reuse_torch.scene import get_scene
from reuse_torch.tracer import Tracer

from .synthetic import cornell_like_samples, cosine_directions
from .test_disk_query import axis_aligned, open_or_short_bands, random_disks, random_rays
from .test_leaf_list import _rows, scene_like_rays
from .test_wide_bvh import kernel_answers, needs_native


@njit  # not cached: numba would keep it while the library functions it calls change
def _query_all(bvh, x, w, tmin, tmax, cap, stack_cap, out_int, out_total, out_sd, out_sid, out_sback, out_counters):
    """query_ray for each ray: (hits, kept, lo, hi), the total, the kept rows and the counters it adds."""
    buf = query_buffer(cap)
    buf.hits.io[IO_STACK_CAP] = stack_cap
    for i in range(x.shape[0]):
        counters = np.zeros(NUM_COUNTERS, np.int64)
        nh, nk, lo, hi, total = query_ray(bvh, x[i, 0], x[i, 1], x[i, 2], w[i, 0], w[i, 1], w[i, 2], tmin[i], tmax[i],
                                          buf, counters)
        out_int[i, 0], out_int[i, 1], out_int[i, 2], out_int[i, 3] = nh, nk, lo, hi
        out_total[i] = total
        out_counters[i] = counters
        for k in range(nk):
            out_sd[i, k] = buf.sd[k]
            out_sid[i, k] = buf.sid[k]
            out_sback[i, k] = buf.sback[k]


def query_all(bvh, x, w, tmin, tmax, cap=256, stack_cap=STACK):
    R = x.shape[0]
    out = (np.zeros((R, 4), np.int64), np.zeros(R), np.zeros((R, cap, 8)), np.full((R, cap), -1, np.int64),
           np.zeros((R, cap), np.bool_), np.zeros((R, NUM_COUNTERS), np.int64))
    tmin = np.broadcast_to(np.asarray(tmin, float), (R,)).copy()
    tmax = np.broadcast_to(np.asarray(tmax, float), (R,)).copy()
    _query_all(bvh, np.ascontiguousarray(x, float), np.ascontiguousarray(w, float), tmin, tmax, cap, stack_cap, *out)
    return out


def assert_same_answers(bvh, x, w, tmin, tmax, cap=256, **kw):
    """query_ray with the native kernel == query_ray by the numba twins, every output bit for bit."""
    assert bvh.walk[WALK_QUERY_FN] != 0
    a = query_all(bvh, x, w, tmin, tmax, cap, **kw)
    b = query_all(without_native_walk(bvh), x, w, tmin, tmax, cap)
    for name, u, v in zip(("hits, kept, lo, hi", "total", "sd", "sid", "sback", "counters"), a, b):
        assert u.dtype == v.dtype
        same = np.array_equal(u.view(np.int64), v.view(np.int64)) if u.dtype == np.float64 else np.array_equal(u, v)
        assert same, f"the native query and its numba twins differ in {name}"
    return a


def branches_reached(answers) -> dict:
    ints, _, _, _, _, counters = answers
    return {"hits": (ints[:, 0] > 0).mean(), "unsupported": (ints[:, 2] < 0).mean(),
            "surfaces behind": ((ints[:, 2] >= 0) & (ints[:, 3] < ints[:, 1])).mean(),
            "merged": (counters[:, MERGED] > 0).mean(),
            "small accepted": (counters[:, SMALL_ACCEPTED] > 0).mean(), "culled": (ints[:, 1] < ints[:, 0]).mean()}


@needs_native
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_native_query_equals_numba_twins_on_random_disks(seed):
    """Random disks in a unit cube: conflicts, near back faces and small surfaces on most rays."""
    h, n, r, rng = random_disks(seed, m=3000, r_lo=0.01, r_hi=0.08)
    bvh = build_disk_bvh(h, n, r)
    x, w = random_rays(rng, 3000)
    w[:200] = axis_aligned(rng, 200)
    tmax = open_or_short_bands(rng, 3000)
    answers = assert_same_answers(bvh, x, w, 1e-4, tmax)
    reached = branches_reached(answers)
    assert all(v > 0.005 for v in reached.values()), reached


@needs_native
def test_native_query_equals_numba_twins_in_a_cornell_like_room():
    """Walls meeting at edges: one-plane rays, corners with two surfaces, zero-thickness boxes."""
    h, n, o = cornell_like_samples(6000, seed=2)
    r = np.full(len(h), 0.05)
    bvh = refit_disk_bvh(build_disk_bvh(h, n, r * 2), r)
    rng = np.random.default_rng(3)
    answers = assert_same_answers(bvh, h + 1e-4 * n, cosine_directions(n, rng), 1e-4, np.inf)
    reached = branches_reached(answers)
    assert reached["hits"] > 0.5 and reached["small accepted"] > 0 and reached["merged"] > 0, reached


def _build_without_avx512(tmp_path) -> ctypes.CDLL:
    """disk_walk.c compiled with the package's flags plus -mno-avx512f: the build a CPU without AVX-512 gets."""
    out = tmp_path / "disk_walk_avx2.so"
    subprocess.run([*native.compiler(), *native.CFLAGS, "-mno-avx512f", str(native.SOURCE_DIR / "disk_walk.c"), "-o",
                    str(out), "-lm"], check=True, capture_output=True, timeout=300)
    return ctypes.CDLL(str(out))


@needs_native
def test_the_kernel_built_without_avx512_gives_the_same_answers(tmp_path):
    """Where the CPU has AVX-512 the walk records a leaf group's hits by compressing lanes, elsewhere one hit at a
    time (README, Method M13): both builds must answer as the numba twins do, with the buffer roomy and nearly full."""
    lib = _build_without_avx512(tmp_path)
    assert lib.disk_walk_compressed() == 0

    def address(symbol):
        return ctypes.cast(getattr(lib, symbol), ctypes.c_void_p).value

    h, n, r, rng = random_disks(6, m=3000, r_lo=0.01, r_hi=0.2)
    default = build_disk_bvh(h, n, r)
    walk = default.walk.copy()
    walk[WALK_FN], walk[WALK_QUERY_FN] = address("disk_walk4"), address("disk_query4")
    walk[WALK_LEAVES_FN], walk[WALK_SCAN_FN] = address("disk_leaves"), address("disk_query4_scan")
    plain = default._replace(walk=walk)
    x, w = random_rays(rng, 2000)
    tmax = open_or_short_bands(rng, 2000)
    for cap in (256, 6):  # at cap 6 most groups find fewer than four free slots and take the one-hit path
        ints = assert_same_answers(plain, x, w, 1e-4, tmax, cap=cap)[0]
        assert np.array_equal(assert_same_answers(default, x, w, 1e-4, tmax, cap=cap)[0], ints)
    assert (ints[:, 0] > 6).any() and (ints[:, 0] > 0).mean() > 0.5
    orig, dirs, band = scene_like_rays(rng, h, n, 3000)  # and the leaf lists' kernels of both builds
    scanned = np.zeros(1, np.int64)
    walk = _rows(default, orig, dirs, band, 0)
    for tree in (plain, default):
        for a, b in zip(_rows(tree, orig, dirs, band, 64, scanned=scanned), walk):
            np.testing.assert_array_equal(a, b)
        assert scanned[0] > 0.5 * len(orig)


@needs_native
def test_native_query_counts_hits_beyond_the_buffer():
    """A ray with more hits than the buffer holds gets only its count (the caller re-runs it)."""
    h, n, r, rng = random_disks(4, m=2000, r_lo=0.2, r_hi=0.4)
    bvh = build_disk_bvh(h, n, r)
    x, w = random_rays(rng, 400)
    ints = assert_same_answers(bvh, x, w, 1e-4, np.inf, cap=8)[0]
    over = ints[:, 0] > 8
    assert over.any() and (~over).any()
    assert (ints[over, 1] == 0).all() and (ints[over, 2] == -1).all()


@needs_native
def test_native_query_hands_a_stack_overflow_to_the_twins():
    h, n, r, rng = random_disks(5, m=3000, r_lo=0.01, r_hi=0.1)
    bvh = build_disk_bvh(h, n, r)
    x, w = random_rays(rng, 600)
    tiny = query_all(bvh, x, w, 1e-4, np.inf, stack_cap=5)  # the kernel refuses most rays: -1, then the twins
    ref = query_all(without_native_walk(bvh), x, w, 1e-4, np.inf)
    for a, b in zip(tiny, ref):
        np.testing.assert_array_equal(a, b)
    buf = query_buffer(64)
    buf.hits.io[IO_STACK_CAP] = 5  # the hit buffer's record is a view of the query buffer's
    answers = kernel_answers(bvh.walk[WALK_QUERY_FN], bvh.walk, buf.hits.ray, buf.io, x, w, 1e-4, np.inf)
    assert (answers == -1).mean() > 0.5, "the native query should have refused most of these rays"


@needs_native
def test_the_native_walk_with_the_numba_steps_and_a_foreign_record():
    """Two more routes give the twins' answers: the native walk with numba steps 2-5 (no query kernel in the
    record), and a tree carrying another tree's record, which must not be followed."""
    h, n, r, rng = random_disks(6, m=2000, r_lo=0.01, r_hi=0.08)
    bvh = build_disk_bvh(h, n, r)
    x, w = random_rays(rng, 1500)
    ref = query_all(without_native_walk(bvh), x, w, 1e-4, np.inf)
    walk_only = bvh.walk.copy()
    walk_only[WALK_QUERY_FN] = 0
    other = build_disk_bvh(*random_disks(7, m=2000, r_lo=0.01, r_hi=0.08)[:3])
    foreign = DiskBVH(*bvh[:-2], *other[-2:])
    for route in (bvh._replace(walk=walk_only), foreign):
        for a, b in zip(query_all(route, x, w, 1e-4, np.inf), ref):
            np.testing.assert_array_equal(a, b)
    assert ref[0][:, 0].sum() > 0


@needs_native
@pytest.mark.parametrize("seed", [0, 1])
def test_query_disks_is_the_same_with_and_without_the_native_kernels(seed):
    h, n, r, rng = random_disks(seed, m=1500, r_lo=0.02, r_hi=0.12)
    bvh = build_disk_bvh(h, n, r)
    x, w = random_rays(rng, 3000)
    caps = dict(hit_cap=16, out_cap=4)  # small buffers: many rays are re-run with larger ones
    a, b = query_disks(bvh, x, w, 1e-4, **caps), query_disks(without_native_walk(bvh), x, w, 1e-4, **caps)
    assert a.num_retried == b.num_retried > 0
    for field in ("ray_ptr", "disk_idx", "supported", *COUNTER_FIELDS):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    assert np.array_equal(a.weight.view(np.int64), b.weight.view(np.int64))


def test_the_kernel_constants_follow_the_c_enum():
    """QUERY_CONSTANTS is read by position in C: its order must be the C_* enum's."""
    source = (Path(reuse_pkg.__file__).parent / "native" / "disk_walk.c").read_text()
    enum = source.split("enum { C_CONFLICT_EPS")[1].split("}")[0]
    names = ["C_CONFLICT_EPS"] + [s.strip() for s in enum.split(",") if s.strip()]
    values = dict(C_CONFLICT_EPS=CONFLICT_EPS, C_PLANE_SLACK=_PLANE_SLACK, C_SHRINK1=HULL_SHRINK[0],
                  C_SHRINK2=HULL_SHRINK[1], C_SHRINK3=HULL_SHRINK[2], C_PI=np.pi, C_TWO_PI=_TWO_PI,
                  C_SMALL_LIMIT=float(SMALL_SURFACE_LIMIT))
    assert list(QUERY_CONSTANTS) == [values[k] for k in names]


def test_the_switch_turns_the_native_query_off_too(monkeypatch):
    monkeypatch.setenv(native.ENV_SWITCH, "0")
    bvh = build_disk_bvh(*random_disks(0, m=50)[:3])
    assert bvh.walk[WALK_FN] == 0 and bvh.walk[WALK_QUERY_FN] == 0


def jittered_sheets(seed, m=4000):
    """Disks on random planes with normals jittered by about the conflict tolerance (2 degrees), a few of them
    duplicated exactly: the selection's borderline cases (c_a, c_b near +-sin 2 deg, depth ties, small surfaces)."""
    rng = np.random.default_rng(seed)
    planes = rng.normal(size=(40, 3))
    planes /= np.linalg.norm(planes, axis=1, keepdims=True)
    which = rng.integers(0, 40, m)
    h = rng.random((m, 3))
    h -= ((h - 0.5) * planes[which]).sum(1, keepdims=True) * planes[which] * rng.uniform(0.9, 1.0, (m, 1))
    n = planes[which] + rng.normal(scale=np.sin(np.radians(2.0)), size=(m, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    r = rng.uniform(0.01, 0.06, m)
    dup = rng.integers(0, m, m // 20)
    return np.vstack([h, h[dup]]), np.vstack([n, n[dup]]), np.concatenate([r, r[dup] * 0.7]), rng


@needs_native
@pytest.mark.parametrize("seed", [0, 1])
def test_native_query_equals_numba_twins_on_borderline_surfaces(seed):
    h, n, r, rng = jittered_sheets(seed)
    bvh = build_disk_bvh(h, n, r)
    x, w = random_rays(rng, 6000)
    reached = branches_reached(assert_same_answers(bvh, x, w, 1e-4, np.inf))
    assert all(v > 0.005 for v in reached.values()), reached


def _rank_max() -> int:
    """disk_walk.c's RANK_MAX: above it, step 2 runs the insertion sort itself."""
    source = (Path(reuse_pkg.__file__).parent / "native" / "disk_walk.c").read_text()
    return int(source.split("enum { RANK_MAX =")[1].split("}")[0])


@needs_native
def test_the_native_sort_takes_each_of_its_routes_with_the_twins_order():
    """Step 2 in C ranks distinct depths by counting and hands equal depths and long lists to the insertion sort.

    Exact duplicates (same centre and normal, so the same depth on every ray)
    tie; large disks give rays more hits than the ranks' 64-bit mask holds.
    Every route must keep the hits in the twins' order, bit for bit.
    """
    h, n, r, rng = jittered_sheets(2)
    big_h, big_n, big_r, _ = random_disks(7, m=1500, r_lo=0.15, r_hi=0.3)
    h, n, r = np.vstack([h, big_h + 2.0]), np.vstack([n, big_n]), np.concatenate([r, big_r])
    bvh = build_disk_bvh(h, n, r)
    x, w = random_rays(rng, 4000)
    x[2000:] += 2.0  # half the rays through the large disks
    ints, _, sd, _, _, _ = assert_same_answers(bvh, x, w, 1e-4, np.inf)
    kept = ints[:, 1]
    same_depth = [k > 1 and len(np.unique(sd[i, :k, :6], axis=0)) < k for i, k in enumerate(kept)]
    routes = {"ranked": ((kept > 1) & (kept <= _rank_max()) & ~np.array(same_depth)).sum(),
              "tied": np.sum(same_depth), "long": (kept > _rank_max()).sum()}
    assert all(v >= 5 for v in routes.values()), routes


@njit  # not cached, as above
def _select_both(address, sd_all, sback_all, nks, rays, out_native, out_twin):
    """Steps 3-5 on given hits: the C ``disk_select4`` and the numba ``_select_surface``: lo, hi, total bits, the
    merged, small-accepted and zero-weight counts, and the hits kept."""
    buf = query_buffer(sd_all.shape[1])
    kept = np.zeros(1, np.int64)
    for i in range(nks.shape[0]):
        nk = nks[i]
        buf.sd[:nk] = sd_all[i, :nk]
        buf.sback[:nk] = sback_all[i, :nk]
        ray = buf.hits.ray
        ray[:6] = rays[i]
        kept[0] = nk
        call_kernel(address, kept.ctypes.data, ray.ctypes.data, buf.io.ctypes.data)
        res = buf.result
        out_native[i, 0], out_native[i, 1] = res[RESULT_LO], res[RESULT_HI]
        out_native[i, 2] = buf.total[:1].view(np.int64)[0]
        out_native[i, 3], out_native[i, 4] = res[RESULT_MERGED], res[RESULT_SMALL_ACCEPTED]
        out_native[i, 5], out_native[i, 6] = res[RESULT_ZERO_WEIGHT], res[RESULT_KEPT]
        counters = np.zeros(NUM_COUNTERS, np.int64)
        lo, hi, total = _select_surface(nk, buf.sd, buf.sback, rays[i, 0], rays[i, 1], rays[i, 2], rays[i, 3],
                                        rays[i, 4], rays[i, 5], buf.arcs, counters)
        tot = np.empty(1)
        tot[0] = total
        out_twin[i, 0], out_twin[i, 1], out_twin[i, 2] = lo, hi, tot.view(np.int64)[0]
        out_twin[i, 3], out_twin[i, 4] = counters[MERGED], counters[SMALL_ACCEPTED]
        out_twin[i, 5], out_twin[i, 6] = counters[ZERO_WEIGHT], nk


@needs_native
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_native_selection_equals_its_twin_on_arbitrary_hits(seed):
    """Steps 3-5 fuzzed directly: 1-7 hits near the ray with normals near the conflict tolerance and near
    perpendicular to their offsets, f anywhere in [0, 1); every branch of the conflict test and of the coverage
    test is decided by the inputs, not by what a ray query happens to produce."""
    address = native.kernel_address("disk_walk", "disk_select4")
    assert address != 0
    rng = np.random.default_rng(seed)
    R, cap = 20000, 8
    nks = rng.integers(1, 8, R)
    w = rng.normal(size=(R, 3))
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    x = rng.normal(size=(R, 3)) * 0.1
    t = np.sort(rng.uniform(0.5, 1.5, (R, cap)), axis=1)
    lateral = rng.normal(size=(R, cap, 3)) * rng.choice([0.005, 0.03, 0.1], (R, 1, 1))
    centres = x[:, None] + t[..., None] * w[:, None] + lateral
    base = rng.normal(size=(R, 1, 3)) + rng.choice([0.0, 1.0], (R, cap, 1)) * rng.normal(size=(R, cap, 3))
    normals = base + rng.normal(scale=np.sin(np.radians(2.0)), size=(R, cap, 3))
    normals /= np.linalg.norm(normals, axis=2, keepdims=True)
    radii = rng.uniform(0.005, 0.08, (R, cap, 1))
    f = np.where(rng.random((R, cap, 1)) < 0.5, rng.random((R, cap, 1)), rng.uniform(0.7, 1.0, (R, cap, 1)))
    f[rng.random(R) < 0.05] = 1.0  # zero total weight: the surface is skipped (step 5)
    f[rng.random(R) < 0.01, 0] = np.nan
    sd = np.concatenate([centres, normals, radii, f], axis=2)
    sback = rng.random((R, cap)) < 0.3
    a, b = np.zeros((R, 7), np.int64), np.zeros((R, 7), np.int64)
    _select_both(address, sd, sback, nks, np.hstack([x, w]), a, b)
    np.testing.assert_array_equal(a, b)
    assert (a[:, 3] > 0).mean() > 0.05 and (a[:, 4] > 0).mean() > 0.05  # merged and covering small surfaces
    assert (a[:, 1] < nks).mean() > 0.05  # surfaces behind the accepted one
    assert (a[:, 5] > 0).mean() > 0.02 and (a[:, 0] < 0).mean() > 0.01  # zero-weight surfaces, unsupported rays


@needs_native
def test_pass2_gives_the_same_bits_with_and_without_the_native_kernels():
    """The fused query-and-fold of pass 2 (pixel_fold) on a small Cornell box: every pixel term, bit for bit."""
    scene = get_scene("cornell_box", 24, 24)
    tracer = Tracer(scene)
    samples = sample_indirect(scene, tracer, np.where(indirect_mask(scene, tracer), 2, 0), seed=1)
    disks = Disks.build(samples, scene.epsilon)
    twin = dataclasses.replace(disks, bvh=without_native_walk(disks.bvh))
    a, b = (reconstruct(scene, tracer, d, 32, seed=1, keep_matrices=True) for d in (disks, twin))
    assert a.disk_hits == b.disk_hits > 0
    for u, v in ((a.terms.indirect, b.terms.indirect), (a.terms.heuristic, b.terms.heuristic), (a.direct, b.direct)):
        assert np.array_equal(np.asarray(u).view(np.int64), np.asarray(v).view(np.int64))
