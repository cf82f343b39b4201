"""ILFR: reuse matrices against the paper's sums, the variance split, convergence, determinism."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import reuse_torch.integrators.ilfr as ilfr
from reuse_torch.integrators.ilfr import render_ilfr
from reuse_torch.integrators.path import render_path
from reuse_torch.reuse.disks import Disks
from reuse_torch.reuse.matrices import LUMA, aggregate_pixels
from reuse_torch.scene import builtin_scene
from reuse_torch.tracer import Tracer

from .conftest import furnace_scene
from .oracles import heuristic_bruteforce

# ----------------------------------------------------------------------------- matrices
def random_rays(rs, P: int, N: int, M: int, p_unsupported: float = 0.2):
    """Random per-ray reconstruction weights: CSR over P*N rays, each using a few of M disks."""
    R = P * N
    rows = []
    supported = rs.uniform(size=R) > p_unsupported
    for r in range(R):
        if not supported[r]:
            rows.append((np.zeros(0, np.int64), np.zeros(0)))
            continue
        k = rs.integers(1, 5)
        idx = rs.choice(M, size=k, replace=False)
        u = rs.uniform(0.1, 1.0, size=k)
        rows.append((idx, u / u.sum()))
    ptr = np.zeros(R + 1, np.int64)
    np.cumsum([len(r[0]) for r in rows], out=ptr[1:])
    idx = np.concatenate([r[0] for r in rows]).astype(np.int64)
    w = np.concatenate([r[1] for r in rows])
    rho = rs.uniform(0.2, 0.9, size=(R, 3))
    return ptr, idx, w, rho, supported


def dense_weights(ptr, idx, w, rho, r0, r1, M) -> np.ndarray:
    """w_{i,k,c} = rho_{i,c} u_{i,k} as a dense [rays, M, 3] array."""
    out = np.zeros((r1 - r0, M, 3))
    for r in range(r0, r1):
        for e in range(ptr[r], ptr[r + 1]):
            out[r - r0, idx[e]] += rho[r] * w[e]
    return out


def no_fallback(P: int):
    return np.zeros(P + 1, np.int64), np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(P, np.int64)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_heuristic_and_variance_terms_equal_the_paper_sums(seed):
    rs = np.random.default_rng(seed)
    P, N, M = 6, 7, 9
    ptr, idx, w, rho, sup = random_rays(rs, P, N, M)
    mats = aggregate_pixels(ptr, idx, w, rho, sup, N, M, no_fallback(P))
    psi = rs.uniform(0, 2, size=(M, 3))
    s2 = rs.uniform(0, 1, size=(M, 3))
    terms = mats.pixel_terms(psi, s2)
    for p in range(P):
        W = dense_weights(ptr, idx, w, rho, p * N, (p + 1) * N, M)  # [N, M, 3]
        ns = sup[p * N : (p + 1) * N].sum()
        # eq. (8): O(N^2 M) double sum on luminance weights
        assert terms.heuristic[p] == pytest.approx(heuristic_bruteforce(W @ LUMA), rel=1e-12, abs=1e-12)
        # eq. (2): I = (1/N_s) sum_i l_i, l_i = sum_k w psi
        assert np.allclose(terms.indirect[p], (W * psi).sum((0, 1)) / ns, rtol=1e-12)
        # eqs. (4), (7): V = sum_i sum_k w^2 s^2, C = sum_{i != j} sum_k w_i w_j s^2
        V = (W**2 * s2).sum((0, 1))
        C = sum((W[i] * W[j] * s2).sum(0) for i in range(N) for j in range(N) if i != j)
        assert np.allclose(terms.V[p], V, rtol=1e-12) and np.allclose(terms.C[p], C, rtol=1e-12, atol=1e-15)
        assert mats.n_support[p] == ns


def test_fallback_row_and_torch_csr():
    rs = np.random.default_rng(5)
    P, N, M = 3, 4, 5
    ptr, idx, w, rho, sup = random_rays(rs, P, N, M, p_unsupported=0.0)
    sup[N : 2 * N] = False  # pixel 1: no supported ray
    ptr = ptr.copy()
    # pixel 1's rays keep no entries
    lens = np.diff(ptr)
    keep = np.repeat(~np.isin(np.arange(P * N), np.arange(N, 2 * N)), lens)
    lens[N : 2 * N] = 0
    ptr = np.concatenate([[0], np.cumsum(lens)])
    idx, w = idx[keep], w[keep]
    fb = (np.array([0, 0, 3, 3]), np.array([0, 2, 4]), np.full((3, 3), 0.5), np.array([0, 6, 0]))
    mats = aggregate_pixels(ptr, idx, w, rho, sup, N, M, fb)
    psi = rs.uniform(size=(M, 3))
    out = mats.apply(psi)
    assert np.allclose(out[1], 0.5 * psi[[0, 2, 4]].sum(0) / 6)  # own pass-1 estimate over its 6 pass-1 rays
    dense = mats.csr(mats.A[:, 0]).to_dense().numpy()
    assert np.allclose(dense @ psi[:, 0] / np.maximum(mats.n_support, 1), out[:, 0])


def test_torch_sparse_product_equals_the_fused_kernel(cornell_small):
    """I_indirect = A psi / N_s by torch.mv on the per-channel CSR matrices A_c, against the
    fused numba kernel's image of a real reconstruction (fallback rows included)."""
    scene, tracer = cornell_small
    samples = ilfr.sample_indirect(scene, tracer, np.full(scene.camera.num_pixels, 2), seed=4)
    rec = ilfr.reconstruct(scene, tracer, Disks.build(samples, scene.epsilon), 16, 4, keep_matrices=True)
    mats, fused = rec.matrices, rec.terms.indirect
    A = mats.channel_csr()
    assert all(a.layout == torch.sparse_csr and a.dtype == torch.float64 for a in A)
    assert A[0].shape == (scene.camera.num_pixels, samples.num_samples) and A[0].values().numel() == mats.nnz
    product = mats.apply_torch(samples.psi, A)
    assert isinstance(product, torch.Tensor) and product.shape == fused.shape
    assert (fused > 0).mean() > 0.9
    np.testing.assert_allclose(product.numpy(), fused, rtol=1e-12, atol=0)
    np.testing.assert_array_equal(mats.apply(samples.psi), fused)


# ----------------------------------------------------------------------------- the method
@pytest.fixture(scope="module")
def cornell16():
    scene = builtin_scene("cornell_box", 16, 16)
    return scene, Tracer(scene)


def test_covariance_term_vanishes_without_reuse(cornell16):
    """N = 1: no cached sample can be reused twice within a pixel, so C_p = 0 exactly."""
    scene, tracer = cornell16
    r = render_ilfr(scene, mp=2, n=1, seed=3, tracer=tracer, variance_maps=True)
    assert torch.all(r.layers["C"] == 0)
    assert r.layers["V"].sum() > 0
    r = render_ilfr(scene, mp=2, n=16, seed=3, tracer=tracer, variance_maps=True)
    assert r.layers["C"].sum() > 0


def test_measured_variance_splits_into_a_1_over_n_and_a_constant_term(cornell16):
    """The paper's central claim on *measured* variance (README, Methods M3 and M12.7), not the model's algebra.

    Per-pixel variance over 6 seeds, mean over pixels, at N = 4, 32, 256 and
    M_p = 1, 8, fitted by Var(N) = V/N + C. Measured on this scene: the fit is
    within 8% at every N; at M_p = 1, C is 5x V/256 (covariance dominates at high
    N) while V/4 is 13x C; C falls about 3x from M_p = 1 to 8.
    """
    from reuse_torch.stats import fit_inverse_n

    scene, tracer = cornell16
    ns = [4, 32, 256]
    fits = {}
    for mp in (1, 8):
        var = [np.stack([render_ilfr(scene, mp=mp, n=n, seed=s, tracer=tracer).layers["indirect"].numpy()
                         for s in range(6)]).var(0, ddof=1).mean() for n in ns]
        v, c = fit_inverse_n(ns, var)
        assert all(abs((v / n + c) / x - 1) < 0.25 for n, x in zip(ns, var)), (mp, var, v, c)
        fits[mp] = (v, c)
    (v1, c1), (v8, c8) = fits[1], fits[8]
    assert c1 > 2 * v1 / 256  # covariance term dominates at a high reconstruction rate
    assert v1 / 4 > 3 * c1 and v8 / 4 > 3 * c8  # variance term dominates at a low one
    assert c8 < c1 / 1.5  # more cached samples per pixel: less shared noise


def test_predicted_variance_matches_empirical_variance(cornell16):
    scene, tracer = cornell16
    runs = [render_ilfr(scene, mp=1, n=32, seed=100 + s, tracer=tracer, variance_maps=True) for s in range(24)]
    emp = np.var(np.stack([r.layers["indirect"].numpy() for r in runs]), axis=0, ddof=1).mean(-1)
    pred = np.mean([r.layers["predicted_variance"].numpy() for r in runs], axis=0).mean(-1)
    m = emp > 0
    ratio = pred[m] / emp[m]
    assert np.mean((ratio > 1 / 3) & (ratio < 3)) > 0.7, np.percentile(ratio, [10, 50, 90])
    assert np.corrcoef(pred[m], emp[m])[0, 1] > 0.5
    # and the heuristic map of cheap renders (M = 1, N = 16; the mean of 3, one alone ranges 0.29-0.36 here) ranks
    # the measured variance (the paper's Fig. 3)
    from scipy.stats import spearmanr

    h = np.mean([render_ilfr(scene, mp=1, n=16, seed=s, tracer=tracer).layers["heuristic"].numpy() for s in (1, 2, 3)], 0)
    assert spearmanr(h[m], emp[m])[0] > 0.3


def block_means(img: np.ndarray, k: int) -> np.ndarray:
    h, w, c = img.shape
    return img.reshape(h // k, k, w // k, k, c).mean((1, 3))


def test_converges_to_the_path_traced_reference(cornell16):
    scene, tracer = cornell16
    ref = render_path(scene, 2048, seed=7, tracer=tracer)
    ref_ind = ref.layers["indirect"].numpy()
    errs = {}
    for mp in (1, 8, 64):
        r = render_ilfr(scene, mp=mp, n=64, seed=1, tracer=tracer)
        ind = r.layers["indirect"].numpy()
        errs[mp] = np.sqrt(np.mean((block_means(ind, 4) - block_means(ref_ind, 4)) ** 2))
        bias = ind.mean() / ref_ind.mean() - 1
    assert errs[64] < errs[1], errs
    assert errs[64] < 0.05 * ref_ind.mean() * 3, errs  # 4x4 block means within ~15 % of the mean level
    assert abs(bias) < 0.03, bias


@pytest.mark.parametrize("passes", [0, 1])
def test_white_furnace(passes):
    """Closed box of albedo a, emission Le: ILFR reconstructs the constant psi exactly, so I = Le / (1 - a)."""
    a, le = 0.5, np.array([1.0, 0.5, 0.25])
    scene = furnace_scene(a, tuple(le))
    r = render_ilfr(scene, mp=4, n=32, seed=2, recursive_passes=passes)
    mean = r.image.reshape(-1, 3).mean(0).numpy()
    assert np.allclose(mean, le / (1 - a), rtol=0.03), mean
    assert r.metadata["unsupported_rays"] < 0.01 * r.metadata["reconstruction_rays"]


def test_deterministic_by_seed_however_chunked(cornell16):
    scene, tracer = cornell16
    a = render_ilfr(scene, mp=2, n=16, seed=9, tracer=tracer)
    b = render_ilfr(scene, mp=2, n=16, seed=9, tracer=Tracer(scene, threads=1))
    c = render_ilfr(scene, mp=2, n=16, seed=10, tracer=tracer)
    for k in a.layers:
        assert torch.equal(a.layers[k], b.layers[k]), k
    assert not torch.equal(a.image, c.image)
    # chunking of both passes changes nothing
    samples = ilfr.sample_indirect(scene, tracer, np.full(256, 2), 9, samples_per_chunk=97)
    samples_ref = ilfr.sample_indirect(scene, tracer, np.full(256, 2), 9)
    assert np.array_equal(samples.psi, samples_ref.psi)
    disks = Disks.build(samples, scene.epsilon)
    r1 = ilfr.reconstruct(scene, tracer, disks, 16, 9, rays_per_chunk=16 * 7)
    r2 = ilfr.reconstruct(scene, tracer, disks, 16, 9)
    assert np.array_equal(r1.terms.indirect, r2.terms.indirect) and np.array_equal(r1.direct, r2.direct)


def test_nonfinite_indirect_samples_are_zeroed_and_counted(cornell16, monkeypatch):
    scene, tracer = cornell16
    real = ilfr.path_radiance

    def poisoned(*args, **kwargs):
        out = real(*args, **kwargs)
        if kwargs.get("max_depth", -1) < 0:  # pass 1 sub-paths only
            out.indirect[::5] = float("inf")
        return out

    monkeypatch.setattr(ilfr, "path_radiance", poisoned)
    r = ilfr.render_ilfr(scene, mp=1, n=8, seed=0, tracer=tracer)
    assert r.metadata["nonfinite_samples"] == len(range(0, r.metadata["indirect_samples"], 5))
    assert all(torch.isfinite(v).all() for v in r.layers.values())


def test_recursive_filtering_counts_gather_rays_that_leave_the_scene(cornell16):
    """Open Cornell box: ~17 % of gather rays escape; dropping them instead of counting L~ = 0
    brightened psi by ~8 %, so the mean level must stay within 3 %. This is not a claim that filtering is
    unbiased: it blurs psi across disks (a local bias the paper's Fig. 6 names); check_claims measures that
    bias per pixel as bias^2 against the reference (README, Method M12.6)."""
    scene, tracer = cornell16
    plain = render_ilfr(scene, mp=16, n=32, seed=1, tracer=tracer).layers["indirect"].mean().item()
    filt = render_ilfr(scene, mp=16, n=32, seed=1, tracer=tracer, recursive_passes=1).layers["indirect"].mean().item()
    assert abs(filt / plain - 1) < 0.03, (filt, plain)


@pytest.mark.parametrize("query", ["scene", "disks"])
def test_the_trace_kernels_bands_are_depth_band_of_its_rays_scene_hits(cornell16, query):
    """Pass 2's fused trace kernel computes each reconstruction ray's depth band itself (README, Method M6.7):
    it must equal scene_band of the ray's own scene hit, which query_in_scene computes from a separate Embree query,
    and a row with no ray (a camera ray that saw nothing, or a black surface) gets the band of no hit."""
    from reuse_torch import rng
    from reuse_torch.integrators import ilfr_pass2
    from reuse_torch.reuse.disk_query import depth_band

    scene, tracer = cornell16
    n, P = 8, scene.camera.num_pixels
    block = ilfr_pass2._trace_block(scene, tracer, np.arange(P), n, rng.stream_key(4, rng.PASS_RECONSTRUCT),
                                    ilfr_pass2._Clock(), query)
    ray = np.abs(block.dirs).sum(1) > 0
    assert 0 < ray.sum() < len(ray)  # both kinds of rows are tested
    hit = tracer.intersect(torch.from_numpy(block.orig[ray]), torch.from_numpy(block.dirs[ray]))
    cast, band = ilfr_pass2.scene_band(scene, hit, scene.epsilon, query)
    assert np.array_equal(block.cast[ray], cast) and not block.cast[~ray].any()
    assert np.array_equal(block.band[ray], band)
    assert np.array_equal(block.band[~ray], depth_band(np.full((~ray).sum(), np.inf), scene.epsilon, mode=query))
    assert np.isfinite(block.band[block.cast]).all() == (query == "scene")
    # any pixels in any order, repeated too: each block row is that pixel's row of the whole image's block
    pixels = np.array([200, 5, 77, 5])
    part = ilfr_pass2._trace_block(scene, tracer, pixels, n, rng.stream_key(4, rng.PASS_RECONSTRUCT),
                                   ilfr_pass2._Clock(), query)
    rows = (pixels[:, None] * n + np.arange(n)).ravel()
    for name in ("orig", "dirs", "cast", "band", "rho", "light"):
        assert np.array_equal(getattr(part, name), getattr(block, name)[rows]), name


def test_the_coherent_orders_box_changes_no_value(cornell16):
    """The coherent order only paces the disk query: a block folded in the order of the disk centres' box
    (reconstruct's), of the block's own rays, or of a flat box (the rays' own order) must give the same terms."""
    from reuse_torch import rng
    from reuse_torch.integrators import ilfr_pass2

    scene, tracer = cornell16
    n, P = 8, scene.camera.num_pixels
    samples = ilfr.sample_indirect(scene, tracer, np.full(P, 2), 3)
    disks = Disks.build(samples, scene.epsilon)
    block = ilfr_pass2._trace_block(scene, tracer, np.arange(P), n, rng.stream_key(2, rng.PASS_RECONSTRUCT),
                                    ilfr_pass2._Clock())
    rows = ilfr_pass2._FallbackRows(samples).rows(0, P)
    box = ilfr_pass2.coherent_box(disks)
    assert box is not None and (box[1] > box[0]).all()
    results = [ilfr_pass2._fold_block(disks, block, n, scene.epsilon, samples.psi, None, rows, False, order_box=b)
               for b in (box, None, (np.zeros(3), np.zeros(3)))]
    for terms, n_support, unsup, hits, _ in results[1:]:
        want = results[0]
        assert np.array_equal(terms.indirect, want[0].indirect) and np.array_equal(terms.heuristic, want[0].heuristic)
        assert np.array_equal(n_support, want[1]) and np.array_equal(unsup, want[2]) and hits == want[3]
    assert results[0][3] > 0
    empty = ilfr.sample_indirect(scene, tracer, np.zeros(P, np.int64), 0)
    assert ilfr_pass2.coherent_box(Disks.build(empty, scene.epsilon)) is None


@pytest.mark.parametrize("steps", [1, 2, 3, 4, 5])
def test_a_rays_trace_does_not_depend_on_the_rays_beside_it_in_its_packet(cornell16, steps):
    """The trace kernel traces 8 consecutive rays as one Embree packet (README, Method M13, "rays in packets"):
    each ray's row, at every ``steps``, must be the same whichever rays share its packet. n = 5 and a block
    shifted by one pixel put every ray beside other rays (and in another lane), with camera rays that miss,
    black and emitting faces and shadow rays not cast among them (a lane left valid from the group before, or a
    lane read at the wrong index, changes some rows)."""
    from reuse_torch import rng, rtcore
    from reuse_torch.integrators import ilfr_pass2

    scene, tracer = cornell16
    n, P, key = 5, scene.camera.num_pixels, rng.stream_key(9, rng.PASS_RECONSTRUCT)
    assert n % rtcore.PACKET != 0
    whole = ilfr_pass2._trace_block(scene, tracer, np.arange(P), n, key, ilfr_pass2._Clock(), steps=steps)
    shifted = ilfr_pass2._trace_block(scene, tracer, np.arange(1, P), n, key, ilfr_pass2._Clock(), steps=steps)
    for name in ("orig", "dirs", "cast", "band", "rho", "light"):
        assert np.array_equal(getattr(shifted, name), getattr(whole, name)[n:]), name
    if steps == 5:
        ray = np.abs(whole.dirs).sum(1) > 0
        assert 0 < ray.sum() < len(ray) and whole.cast.any() and (whole.light > 0).any()


def test_the_trace_kernel_is_the_same_for_any_thread_count(cornell16):
    """The kernel's threads take its blocks of rays from a shared counter: no output row may depend on how many
    (1 to more work items than blocks, and a last block that is not full)."""
    from reuse_torch import rng
    from reuse_torch.integrators import ilfr_pass2, path_kernel

    scene, tracer = cornell16
    n, pixels = 5, np.arange(scene.camera.num_pixels - 3)
    assert len(pixels) * n % path_kernel.BLOCK != 0
    blocks = [ilfr_pass2._trace_block(scene, tracer, pixels, n, rng.stream_key(6, rng.PASS_RECONSTRUCT),
                                      ilfr_pass2._Clock(), threads=t) for t in (1, 2, 3, 64)]
    assert blocks[0].cast.any()
    for other in blocks[1:]:
        for name in ("orig", "dirs", "cast", "band", "rho", "light", "nonfinite"):
            assert np.array_equal(getattr(other, name), getattr(blocks[0], name)), name


@pytest.mark.parametrize("poison_f, poison_i", [(np.nan, -7), (1.0, 0)])
def test_a_reused_workspace_changes_no_value(cornell16, poison_f, poison_i):
    """reconstruct writes every block into one workspace's buffers (README, Method M13, "block buffers"): blocks
    traced and folded in buffers full of another block's values, of NaN, or of entries that would count (disk 0,
    weight 1, as the fold's fixed runs of entries copy past a ray's own), and a last block that fills only part of
    them, must give what fresh buffers give."""
    from reuse_torch import rng
    from reuse_torch.integrators import ilfr_pass2

    scene, tracer = cornell16
    n, P = 8, scene.camera.num_pixels
    samples = ilfr.sample_indirect(scene, tracer, np.full(P, 2), 3)
    disks = Disks.build(samples, scene.epsilon)
    key = rng.stream_key(2, rng.PASS_RECONSTRUCT)
    rows = ilfr_pass2._FallbackRows(samples)

    def block_terms(p0, p1, workspace=None):
        block = ilfr_pass2._trace_block(scene, tracer, np.arange(p0, p1), n, key, ilfr_pass2._Clock(),
                                        workspace=workspace)
        terms, n_support, unsup, hits, _ = ilfr_pass2._fold_block(disks, block, n, scene.epsilon, samples.psi, None,
                                                                  rows.rows(p0, p1), False, workspace)
        # copies: a block's arrays are views of the workspace, which the next block overwrites
        return tuple(np.copy(a) for a in (block.light, block.orig, block.rho, terms.indirect, terms.heuristic,
                                          n_support, unsup, hits))

    fresh = [block_terms(0, P // 2), block_terms(P // 2, P - 7)]
    workspace = ilfr_pass2._Workspace(P // 2 * n)
    for part in ("trace", "query"):  # poison every buffer
        for a in workspace.rows(P // 2 * n, part):
            a[...] = poison_f if a.dtype.kind == "f" else poison_i
    block = ilfr_pass2._trace_block(scene, tracer, np.arange(4), n, key, ilfr_pass2._Clock(), workspace=workspace)
    assert np.shares_memory(block.orig, workspace.rows(4 * n, "trace")[1])  # the workspace is really written into
    reused = [block_terms(0, P // 2, workspace), block_terms(P // 2, P - 7, workspace)]
    for want, got in zip(fresh, reused):
        for a, b in zip(want, got):
            assert np.array_equal(a, b)
    with pytest.raises(ValueError, match="does not fit"):
        workspace.rows(P // 2 * n + 1, "trace")


def test_query_modes(cornell16):
    """``query: scene`` (default) and ``disks`` (ilfr.md's faithful query) both render; a wrong name is refused."""
    from reuse_torch.errors import InputError

    scene, tracer = cornell16
    a = render_ilfr(scene, mp=2, n=16, seed=3, tracer=tracer)
    b = render_ilfr(scene, mp=2, n=16, seed=3, tracer=tracer, query="disks")
    assert a.metadata["query"] == "scene" and b.metadata["query"] == "disks"
    assert torch.equal(a.layers["direct"], b.layers["direct"])  # only the indirect part differs
    assert not torch.equal(a.layers["indirect"], b.layers["indirect"])
    with pytest.raises(InputError, match="query"):
        render_ilfr(scene, mp=2, n=16, seed=3, tracer=tracer, query="embree")
