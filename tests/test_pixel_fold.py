"""The fused disk query + fold (reuse/pixel_fold.py) against query_disks -> aggregate_pixels -> ReuseMatrices.pixel_terms."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from reuse_torch.integrators import ilfr
from reuse_torch.reuse.disks import Disks


@pytest.mark.parametrize("n, chunk", [(4, 1 << 17), (3, 3 * 5)])
def test_fused_terms_equal_the_matrix_route_bit_for_bit(cornell_small, n, chunk):
    scene, tracer = cornell_small
    P = scene.camera.num_pixels
    counts = np.where(np.arange(P) % 7 == 0, 0, 2)  # pixels without samples: some fall back, some not
    samples = ilfr.sample_indirect(scene, tracer, counts, 3, psi_variance=True)
    disks = Disks.build(samples, scene.epsilon, r_max=0.002 * scene.diagonal)  # small disks: unsupported rays
    s2 = ilfr.sample_variance(samples)
    fused = ilfr.reconstruct(scene, tracer, disks, n, 4, psi_var=s2, rays_per_chunk=chunk)
    mats = ilfr.reconstruct(scene, tracer, disks, n, 4, psi_var=s2, keep_matrices=True, rays_per_chunk=chunk)
    for k in ("indirect", "heuristic", "V", "C"):
        assert np.array_equal(getattr(fused.terms, k), getattr(mats.terms, k)), k
    assert np.array_equal(fused.n_support, mats.n_support) and np.array_equal(fused.direct, mats.direct)
    assert np.array_equal(fused.fallback_mask, mats.fallback_mask) and fused.fallback_mask.any()
    assert (fused.unsupported_rays, fused.disk_hits) == (mats.unsupported_rays, mats.disk_hits)
    assert fused.unsupported_rays > 0
    assert np.array_equal(mats.matrices.apply(samples.psi), fused.terms.indirect)


def test_fused_terms_equal_the_matrix_route_with_grown_buffers(cornell_small):
    """Disks 6x too large: rays hit dozens to hundreds of them, so the entry buffers (32 per ray at first) and the
    fold's per-disk scratch grow mid-block; the terms must still equal the matrix route's."""
    from reuse_torch.reuse.bvh import build_disk_bvh

    scene, tracer = cornell_small
    P = scene.camera.num_pixels
    samples = ilfr.sample_indirect(scene, tracer, np.full(P, 8), 5)
    base = Disks.build(samples, scene.epsilon)
    radii = 6.0 * base.radii
    disks = Disks(samples, radii, build_disk_bvh(samples.centre, samples.normal, radii))
    fused = ilfr.reconstruct(scene, tracer, disks, 2, 6)
    mats = ilfr.reconstruct(scene, tracer, disks, 2, 6, keep_matrices=True)
    for k in ("indirect", "heuristic"):
        assert np.array_equal(getattr(fused.terms, k), getattr(mats.terms, k)), k
    assert np.array_equal(fused.n_support, mats.n_support)
    assert fused.disk_hits / fused.rays > 32  # beyond the 32 entries per ray the buffers start with


def test_no_disks_every_cast_ray_unsupported(cornell_small):
    scene, tracer = cornell_small
    P = scene.camera.num_pixels
    empty = ilfr.sample_indirect(scene, tracer, np.zeros(P, np.int64), 0)
    rec = ilfr.reconstruct(scene, tracer, Disks.build(empty, scene.epsilon), 4, 0)
    assert (rec.terms.indirect == 0).all() and rec.disk_hits == 0 and rec.unsupported_rays > 0
    assert set(rec.timings) == set(ilfr.reconstruct.__globals__["TIMED_PARTS"])


def test_numpy_camera_rays_equal_the_torch_ones(cornell_small):
    cam = cornell_small[0].camera
    rs = np.random.default_rng(0)
    pix = rs.integers(0, cam.num_pixels, 1000)
    jit = rs.uniform(size=(1000, 2))
    o, d = cam.rays_numpy(pix, jit)
    o_t, d_t = cam.generate_rays(torch.from_numpy(pix), torch.from_numpy(jit))
    assert np.array_equal(o, o_t.numpy()) and np.abs(d - d_t.numpy()).max() < 1e-15


@pytest.mark.parametrize("num_disks", [1, 2, 2047, 2048, 2049, 4097, 254_000, 1 << 22, (1 << 22) + 1, 1 << 33])
def test_sort_disks_equals_numpy_sort(num_disks):
    """The fold's radix sort (one to four passes of equal digits, up to 11 bits) against np.sort, above and below its
    numpy fallback."""
    from reuse_torch.reuse.pixel_terms import RADIX_MIN, sort_disks

    rs = np.random.default_rng(num_disks % 1000)
    for n in (0, 1, RADIX_MIN - 1, RADIX_MIN, 5000):
        n = min(n, num_disks)
        keys = rs.choice(num_disks, n, replace=False) if num_disks < 1 << 24 else np.unique(rs.integers(0, num_disks, n))
        keys = rs.permutation(np.concatenate([keys, [num_disks - 1]]) if n and num_disks - 1 not in keys else keys)
        out = np.full(len(keys) + 3, -7, np.int64)
        sort_disks(keys.astype(np.int64).copy(), len(keys), out, num_disks)
        assert np.array_equal(out[: len(keys)], np.sort(keys)) and (out[len(keys):] == -7).all()


def test_coherent_order_is_a_stable_permutation_of_the_cast_rays_by_cell():
    """Every cast ray once, none of the others; rays in one cell keep their order; cells follow Morton order."""
    from reuse_torch.reuse.pixel_fold import coherent_order

    rs = np.random.default_rng(4)
    R = 4000
    orig, dirs = rs.uniform(-1, 1, (R, 3)), rs.normal(size=(R, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    band = np.stack([np.full(R, 0.1), rs.uniform(0.2, 2.0, R)], 1)
    band[::9, 1] = np.inf  # an open band: the ray's point is x + t_min w
    cast = rs.uniform(size=R) < 0.8
    order = coherent_order(orig, dirs, band, cast, 2)
    assert np.array_equal(np.sort(order), np.flatnonzero(cast))
    t = np.where(np.isfinite(band[:, 1]), band.mean(1), band[:, 0])
    pts = (orig + t[:, None] * dirs)[cast]
    lo, hi = pts.min(0), pts.max(0)
    cell = np.clip(((pts - lo) / (hi - lo) * 4).astype(int), 0, 3)
    key = sum(((cell[:, a] >> b) & 1) << (3 * b + a) for a in range(3) for b in range(2))
    expected = np.flatnonzero(cast)[np.argsort(key, kind="stable")]
    assert np.array_equal(order, expected)


def _morton_codes(pts: np.ndarray, lo: np.ndarray, hi: np.ndarray, bits: int) -> np.ndarray:
    """Morton codes of pts [m, 3] among 2^bits cells per axis of the box lo, hi, clamped to it (0 on a flat axis)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        cell = np.where(hi > lo, (pts - lo) / (hi - lo) * 2**bits, 0.0)
    cell = np.clip(cell.astype(np.int64), 0, 2**bits - 1)
    return sum(((cell[:, a] >> b) & 1) << (3 * b + a) for a in range(3) for b in range(bits))


@pytest.mark.parametrize("threads", [1, 2, 3, 64])
def test_box_order_is_the_stable_morton_order_of_the_rays_in_its_box(threads):
    """Pass 2's coherent order (box_order, README, Method M13, "the coherent order on both cores"): every cast ray
    once, by the Morton cell of its point in the given box (clamped to it), rays of one cell in ray order, whatever
    the number of threads; its scratch holds each ray's code (-1: not cast). In the points' own box it is
    coherent_order's order; with a flat box, the rays' own order."""
    from reuse_torch.reuse.pixel_fold import box_order, coherent_order

    rs = np.random.default_rng(5)
    R, bits = 5000, 3
    orig, dirs = rs.uniform(-1, 1, (R, 3)), rs.normal(size=(R, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    band = np.stack([np.full(R, 0.1), rs.uniform(0.2, 2.0, R)], 1)
    band[::9, 1] = np.inf  # an open band: the ray's point is x + t_min w
    cast = rs.uniform(size=R) < 0.8
    t = np.where(np.isfinite(band[:, 1]), band.mean(1), band[:, 0])
    pts = orig + t[:, None] * dirs
    lo, hi = np.array([-0.5, -0.6, -0.4]), np.array([0.5, 0.3, 0.6])  # inside the points' box: codes clamp
    assert ((pts < lo) | (pts > hi)).any(1)[cast].sum() > R // 10
    code = np.full(R, 99, np.int32)
    order = box_order(orig, dirs, band, cast, lo, hi, bits, code, threads)
    want = _morton_codes(pts, lo, hi, bits)
    assert np.array_equal(code[cast], want[cast]) and (code[~cast] == -1).all()
    assert np.array_equal(order, np.flatnonzero(cast)[np.argsort(want[cast], kind="stable")])
    own = pts[cast].min(0), pts[cast].max(0)
    assert np.array_equal(box_order(orig, dirs, band, cast, *own, bits, code, threads),
                          coherent_order(orig, dirs, band, cast, bits))
    flat = np.zeros(3), np.zeros(3)
    assert np.array_equal(box_order(orig, dirs, band, cast, *flat, bits, code, threads), np.flatnonzero(cast))
    none = np.zeros(R, bool)
    assert len(box_order(orig, dirs, band, none, lo, hi, bits, code, threads)) == 0 and (code == -1).all()


def test_a_second_query_that_answers_otherwise_is_reported_not_written_past(cornell_small, monkeypatch):
    """The fold sizes a pixel's buffers from the rows query_rays wrote; a ray whose row claims more entries than it
    holds is queried again. Doctor one row so that the second query cannot answer as the row says (the ray meets
    no disk): fold_kernel must raise, naming the broken invariant, instead of writing past its buffers."""
    from reuse_torch.reuse import pixel_fold as pf

    scene, tracer = cornell_small
    P = scene.camera.num_pixels
    samples = ilfr.sample_indirect(scene, tracer, np.full(P, 2), 3)
    disks = Disks.build(samples, scene.epsilon)
    B, n = 2, 3
    R = B * n
    orig = np.tile([1e3, 1e3, 1e3], (R, 1))  # far outside the box, pointing away: no disk is met
    dirs = np.tile([1.0, 0.0, 0.0], (R, 1))
    band = np.tile([1e-4, np.inf], (R, 1))
    cast, rho = np.ones(R, np.bool_), np.ones((R, 3))
    psi = np.ascontiguousarray(samples.psi, np.float64)
    E = pf.RAY_ENTRIES
    rows = (np.zeros((R, E), np.int32), np.zeros((R, E)), np.zeros(R, np.int64), np.zeros(R, np.int64))
    real = pf.query_rays

    def doctored(*args):
        out = real(*args)
        ent_n = args[7]  # query_rays(bvh, orig, dirs, band, order, ent_disk, ent_w, ent_n, ray_hits, ...)
        assert (ent_n < 0).all()  # every ray unsupported, as it should be
        ent_n[3] = E + 1  # ray 0 of pixel 1 claims more entries than its row holds
        ent_n[4], args[5][4, :2], args[6][4, :2] = 2, (0, 1), 0.5  # and ray 1 after it has two entries to copy
        return out

    monkeypatch.setattr(pf, "query_rays", doctored)
    outs = (np.zeros((B, 3)), np.zeros(B), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(B), np.zeros(B, np.int64),
            np.zeros(B, np.int64))
    fb = (np.zeros(B + 1, np.int64), np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(B))
    with pytest.raises(RuntimeError, match="1 block pixel"):
        pf.fold_kernel(disks.bvh, orig, dirs, cast, band, rho, n, True, psi, np.zeros((0, 3)), *fb, *outs, *rows)
    assert outs[4][0] == 0 and outs[4][1] == -1  # pixel 0 folded (no support), pixel 1 reported
