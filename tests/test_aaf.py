"""AAF (README, Method M8): the filter against brute force, W psi, H/V/C, picks, Mehta's formulas, images."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from reuse_torch import rng
from reuse_torch.color import LUMA
from reuse_torch.integrators import render_aaf, render_path
from reuse_torch.integrators.aaf import dithered_counts, filter_geometry, mehta_paths, mehta_radius
from reuse_torch.reuse.aaf_filter import (
    MAX_ANGLE, FilterGeometry, filter_matrix, filter_separable, pick_table, tap_weights, window_groups,
)

from .conftest import furnace_scene


def geometry(width, height, seed=0, radius=2, z_min=1.0, bumpy=True, tilt=0.06):
    """A wavy surface seen from above: positions [P, 3], normals [P, 3] (some tilted past 5 degrees)."""
    g = np.random.default_rng(seed)
    x, y = np.meshgrid(np.arange(width) * 0.05, np.arange(height) * 0.05)
    z = 0.02 * g.standard_normal(x.shape) if bumpy else np.zeros_like(x)
    pos = np.stack([x, y, z], -1).reshape(-1, 3)
    n = np.tile([0.0, 0.0, 1.0], (width * height, 1))
    if bumpy:
        n[:, :2] += g.normal(0.0, tilt, (width * height, 2))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    hit = np.ones(width * height, bool)
    if bumpy:
        hit[g.integers(0, width * height, 2)] = False
    t = torch.from_numpy
    return FilterGeometry(width, height, t(pos), t(n), t(hit), t(np.full(width * height, z_min)),
                          t(np.full(width * height, radius, np.int64)), 1.0, 2.8)


def brute_weight(g: FilterGeometry, c: int, t: int) -> float:
    """The unnormalised 1-D weight of tap t for centre c (M8.4, M8.5), one pair at a time."""
    if not (g.hit[c] and g.hit[t]):
        return 0.0
    pc, pt, nc, nt = (a.numpy() for a in (g.position[c], g.position[t], g.normal[c], g.normal[t]))
    angle = math.acos(min(1.0, max(-1.0, float(nc @ nt))))
    delta = pt - pc
    zmin = float(g.z_min[c])
    if angle >= math.radians(5) or np.linalg.norm(delta) >= zmin:
        return 0.0
    rp2 = max(float(delta @ delta - (delta @ nc) ** 2), 0.0)
    s = g.mu**2 * (g.O * (1 + 50 * angle) / zmin) ** 2 * rp2
    return math.exp(-2 * s) if s <= 2 else 0.0


def brute_pass(g: FilterGeometry, axis: int) -> np.ndarray:
    """[P, P] normalised 1-D pass as a dense matrix (the floor rule included)."""
    P, W = g.num_pixels, g.width
    F = np.zeros((P, P))
    for c in range(P):
        x, y = c % W, c // W
        R = int(g.radius[c])
        for o in range(-R, R + 1):
            xx, yy = (x + o, y) if axis == 0 else (x, y + o)
            if 0 <= xx < W and 0 <= yy < g.height:
                F[c, yy * W + xx] = brute_weight(g, c, yy * W + xx)
        s = F[c].sum()
        if s > 1e-4:
            F[c] /= s
        else:
            F[c] = 0.0
            F[c, c] = 1.0
    return F


def one_sample_each(P):
    return np.arange(P), torch.arange(P)


def test_constant_psi_stays_constant_where_no_tap_is_rejected():
    g = geometry(9, 7, bumpy=False, radius=3)
    gh, gv = tap_weights(g, 0), tap_weights(g, 1)
    assert (gh[:, 1:-1] > 0).any() and (gh >= 0).all()
    picks = pick_table(np.arange(g.num_pixels), g.width, g.height, g.r_max, rng.stream_key(0, rng.PASS_AAF))
    out = filter_separable(torch.full((g.num_pixels, 3), 0.37, dtype=torch.float64), gh, gv, picks, g.width)
    assert torch.allclose(out, torch.tensor(0.37, dtype=torch.float64), rtol=0, atol=1e-14)


def test_taps_across_a_depth_or_normal_discontinuity_get_weight_zero():
    W, H = 8, 3
    g = geometry(W, H, bumpy=False, radius=3, z_min=0.5)
    pos, n = g.position.clone(), g.normal.clone()
    x = torch.arange(W * H) % W
    pos[x >= 4, 2] += 0.6  # depth step of more than z_min at x = 4 in rows 0-1 ...
    a = MAX_ANGLE * 1.01
    right = (x >= 4) & (torch.arange(W * H) // W == 2)
    pos[right, 2] -= 0.6  # ... and in row 2 a normal crease instead
    n[right] = torch.tensor([math.sin(a), 0.0, math.cos(a)], dtype=torch.float64)
    g = FilterGeometry(W, H, pos, n, g.hit, g.z_min, g.radius, g.mu, g.O)
    gh = tap_weights(g, 0)
    for c in range(W * H):
        for o in range(-3, 4):
            t = c % W + o
            if 0 <= t < W:
                crosses = (c % W < 4) != (t < 4)
                assert (gh[c, o + 3] == 0) == crosses, (c, o)


def test_separable_filter_equals_direct_2d_evaluation():
    g = geometry(7, 6, seed=3, radius=2, z_min=0.12)
    psi = torch.from_numpy(np.random.default_rng(1).random((g.num_pixels, 3)))
    pixel, _ = one_sample_each(g.num_pixels)
    picks = pick_table(pixel, g.width, g.height, g.r_max, rng.stream_key(0, rng.PASS_AAF))
    out = filter_separable(psi, tap_weights(g, 0), tap_weights(g, 1), picks, g.width).numpy()
    Fh, Fv = brute_pass(g, 0), brute_pass(g, 1)
    direct = np.zeros_like(out)
    for p in range(g.num_pixels):  # out_p = sum_m sum_t Fv[p, m] Fh[m, t] psi_t, one term at a time
        for m in range(g.num_pixels):
            for t in range(g.num_pixels):
                direct[p] += Fv[p, m] * Fh[m, t] * psi[t].numpy()
    assert 0 < (Fh > 0).sum() < g.num_pixels * 5  # some taps were rejected
    assert np.allclose(out, direct, rtol=0, atol=1e-13)


def random_samples(P, seed=0):
    """Cached samples: 1-3 per pixel, in random pixel order; psi [M, 3]."""
    g = np.random.default_rng(seed)
    counts = g.integers(1, 4, P)
    pixel = g.permutation(np.repeat(np.arange(P), counts))
    return pixel, torch.from_numpy(g.random((len(pixel), 3)))


def test_W_psi_equals_the_filtered_image():
    g = geometry(9, 8, seed=5, radius=3, z_min=0.15)
    pixel, psi = random_samples(g.num_pixels)
    rho = torch.from_numpy(np.random.default_rng(2).random((g.num_pixels, 3)))
    gh, gv = tap_weights(g, 0), tap_weights(g, 1)
    picks = pick_table(pixel, g.width, g.height, g.r_max, rng.stream_key(4, rng.PASS_AAF))
    assert len(np.unique(picks[picks >= 0].numpy())) > g.num_pixels  # taps read different samples of one pixel
    image = rho * filter_separable(psi, gh, gv, picks, g.width)
    W = filter_matrix(rho, gh, gv, picks, g.width, len(pixel), rows_per_chunk=7)  # several row blocks
    assert np.allclose(W.apply(psi.numpy()), image.numpy(), rtol=0, atol=1e-14)
    assert torch.allclose(W.apply_torch(psi), image, rtol=0, atol=1e-14)
    assert np.allclose(W.B, W.A**2) and (W.n_support == 1).all()


def test_window_groups_are_clipped_square_windows():
    ptr, members = window_groups(5, 4, 1)
    assert ptr[1] - ptr[0] == 4 and ptr[7] - ptr[6] == 9  # corner, interior
    assert sorted(members[ptr[6]:ptr[7]]) == [0, 1, 2, 5, 6, 7, 10, 11, 12]


def test_H_V_C_of_windows_equal_their_brute_force_double_sums():
    g = geometry(6, 5, seed=7, radius=2, z_min=0.3, tilt=0.02)
    pixel, psi = random_samples(g.num_pixels, seed=3)
    rho = torch.from_numpy(np.random.default_rng(4).random((g.num_pixels, 3)))
    picks = pick_table(pixel, g.width, g.height, g.r_max, rng.stream_key(1, rng.PASS_AAF))
    W = filter_matrix(rho, tap_weights(g, 0), tap_weights(g, 1), picks, g.width, len(pixel))
    s2 = np.random.default_rng(5).random((len(pixel), 3))
    ptr, members = window_groups(g.width, g.height, 1)
    terms = W.grouped_terms(ptr, members, s2, entries_per_chunk=50)  # several blocks of windows
    dense = np.stack([c.to_dense().numpy() for c in W.channel_csr()], -1)  # [P, M, 3]
    for c in range(g.num_pixels):
        omega = members[ptr[c]:ptr[c + 1]]
        wy = dense[omega] @ LUMA  # [T, M]
        h = v = cc = 0.0
        for k in range(len(pixel)):
            for i, p in enumerate(omega):
                v = v + dense[p, k] ** 2 * s2[k]
                for j, q in enumerate(omega):
                    if p != q:
                        h += wy[i, k] * wy[j, k]
                        cc = cc + dense[p, k] * dense[q, k] * s2[k]
        assert np.isclose(terms.heuristic[c], h, rtol=1e-12, atol=0), c
        assert np.allclose(terms.V[c], v, rtol=1e-12, atol=0) and np.allclose(terms.C[c], cc, rtol=1e-12, atol=1e-300)
    assert (terms.heuristic > 0).mean() > 0.5


def test_random_pick_is_deterministic_per_seed_and_independent_across_pixel_tap_pairs():
    width = height = 64
    pixel = np.repeat(np.arange(width * height), 2)  # two cached samples per pixel: 2p and 2p + 1
    key = rng.stream_key(3, rng.PASS_AAF)
    a = pick_table(pixel, width, height, 3, key)
    assert torch.equal(a, pick_table(pixel, width, height, 3, key))
    assert not torch.equal(a, pick_table(pixel, width, height, 3, rng.stream_key(4, rng.PASS_AAF)))
    j = (a % 2).double()  # which of the tap pixel's two samples
    inside = a >= 0
    x = torch.arange(width * height) % width
    assert torch.equal(inside[:, 3], torch.ones(width * height, dtype=torch.bool))
    n = int(inside.sum())
    z = (j[inside].mean() - 0.5) / math.sqrt(0.25 / n)
    assert abs(z) < 4, z
    # the same tap pixel read from two intermediate pixels (m, o) and (m + 1, o - 1): agreement 1/2 if independent
    ok = (x < width - 1)[:, None] & inside[:, 1:]
    same = (j[:-1, 1:] == j[1:, :-1])[ok[:-1]].double()
    z = (same.mean() - 0.5) / math.sqrt(0.25 / len(same))
    assert abs(z) < 4, z
    # and two taps of one pixel
    same = (j[:, 2] == j[:, 4])[inside[:, 2] & inside[:, 4]].double()
    assert abs((same.mean() - 0.5) / math.sqrt(0.25 / len(same))) < 4


def test_pick_counts_are_uniform_over_three_samples():
    pixel = np.repeat(np.arange(32 * 32), 3)
    a = pick_table(pixel, 32, 32, 2, rng.stream_key(0, rng.PASS_AAF))
    j = (a[a >= 0] % 3).numpy()
    freq = np.bincount(j, minlength=3) / len(j)
    assert np.all(np.abs(freq - 1 / 3) < 4 * math.sqrt(2 / 9 / len(j))), freq


def test_mehta_sample_count_and_window_radius_by_hand():
    z_min, z_max, d = np.array([0.5, 1.0, 10.0, 0.01]), np.array([2.0, 1.0, 10.0, 1.0]), np.full(4, 0.01)
    # n = 0.4 * 2.8^2 (1 + z_max/z_min)^2 (2.8 d / z_min + 1)^2
    # 0.5/2: 3.136 * 25 * 1.056^2 = 87.43 -> ceil(sqrt) = 10 -> 100; 1/1: 12.544 * 1.028^2 = 13.26 -> 16;
    # 10/10: 12.544 * 1.0028^2 = 12.61 -> 16; 0.01/1: huge -> 100 -> 100
    assert mehta_paths(z_min, z_max, d, 0.4, 1.0, 2.8).tolist() == [100, 16, 16, 100]
    # mu = 0.7 clamps n at 70 -> ceil(sqrt(70))^2 = 81; c = 0.01: 0.0784 * 4 * 1.056 -> clamp 1 -> 1
    assert mehta_paths(np.array([0.01]), np.array([1.0]), np.array([0.01]), 0.4, 0.7, 2.8).tolist() == [81]
    assert mehta_paths(np.array([1.0]), np.array([1.0]), np.array([0.01]), 0.01, 1.0, 2.8).tolist() == [1]
    # R = floor(clamp(2 z_min / (mu O d), 1, 50)): 1 / 0.028 = 35.7 -> 35; 0.1 / 0.028 = 3.57 -> 3; 0.01 -> 1; 10 -> 50
    r = mehta_radius(np.array([0.5, 0.05, 0.005, 5.0, 0.0]), np.full(5, 0.01), 1.0, 2.8)
    assert r.tolist() == [35, 3, 1, 50, 0]
    assert mehta_radius(np.array([0.5]), np.array([0.01]), 0.7, 2.8).tolist() == [50]  # 1 / 0.0196 = 51.0


def test_fractional_samples_per_pixel_have_exact_totals_and_spread():
    mask = np.ones(32 * 32, bool)
    mask[:40] = False
    c = dithered_counts(mask, 32, 1.5)
    assert c.sum() == mask.sum() + round(0.5 * mask.sum()) and set(np.unique(c[mask])) == {1, 2} and (c[~mask] == 0).all()
    two = (c == 2).reshape(32, 32)
    assert abs(two[:16].sum() - two[16:].sum()) < 0.1 * two.sum()  # both halves of the image get about half
    c = dithered_counts(mask, 32, 2.8)
    assert c.sum() == 2 * mask.sum() + round(0.8 * mask.sum()) and set(np.unique(c[mask])) == {2, 3}


def test_white_furnace():
    """Closed box of albedo a emitting Le: the cached psi are all Le / (1 - a), so is the image."""
    a, le = 0.5, np.array([1.0, 0.5, 0.25])
    scene = furnace_scene(a, tuple(le))
    for mode in ("fixed", "mehta"):
        r = render_aaf(scene, seed=2, mode=mode, radius=2, paths=4)
        mean = r.image.reshape(-1, 3).mean(0).numpy()
        assert np.allclose(mean, le / (1 - a), rtol=0.03), (mode, mean)


def test_converges_to_the_path_tracer_as_the_window_shrinks_and_samples_grow(cornell_small):
    scene, tracer = cornell_small
    ref = render_path(scene, 1024, seed=100, tracer=tracer).layers["indirect"].numpy()
    errs = []
    for radius, paths in ((4, 1), (2, 4), (1, 16), (0, 64)):
        ind = np.mean([render_aaf(scene, seed=s, tracer=tracer, mode="fixed", radius=radius, paths=paths, direct_spp=1)
                       .layers["indirect"].numpy() for s in range(2)], 0)
        errs.append(float(np.sqrt(np.mean((ind - ref) ** 2))))
    assert all(b < a for a, b in zip(errs, errs[1:])), errs
    assert abs(ind.mean() / ref.mean() - 1) < 0.03, (ind.mean(), ref.mean())


def test_same_seed_same_image_and_cached_samples_per_pixel(cornell_small):
    scene, tracer = cornell_small
    a = render_aaf(scene, seed=5, tracer=tracer, mode="fixed", radius=2, mp=1.5, paths=2)
    b = render_aaf(scene, seed=5, tracer=tracer, mode="fixed", radius=2, mp=1.5, paths=2)
    c = render_aaf(scene, seed=6, tracer=tracer, mode="fixed", radius=2, mp=1.5, paths=2)
    assert all(torch.equal(a.layers[k], b.layers[k]) for k in a.layers)
    assert not torch.equal(a.image, c.image)
    n = int((a.layers["allocation"] > 0).sum())
    assert a.metadata["cached_samples"] == n + round(0.5 * n)


def final_window_heuristic(scene, tracer, seed, counts, radius):
    """Mean H_Omega [P] of the filter on ``counts`` [P] cached samples per pixel (s_k^2 = const in C_Omega)."""
    from reuse_torch.integrators.aaf import Filtered, gbuffer, window_heuristic

    gb = gbuffer(scene, tracer, seed)
    pixel = np.repeat(np.arange(len(counts)), counts)
    g = filter_geometry(gb, np.full(len(counts), radius), 1.0, 2.8)
    gh, gv = tap_weights(g, 0), tap_weights(g, 1)
    picks = pick_table(pixel, gb.width, gb.height, radius, rng.stream_key(seed, rng.PASS_AAF))
    W = Filtered(None, gh, gv, picks).matrices(gb, len(pixel))
    return float(window_heuristic(W, gb.width, gb.height, radius).mean())


@pytest.mark.slow
def test_covariance_adaptive_beats_uniform_at_equal_cached_samples():
    """Paired over 8 seeds on boxes_room 48x48, 1.5 P cached samples each: uniform (ordered dither) against
    covariance-guided AAF (M_1 = 1, Mbar_2 = 0.5 by the stage-1 H_Omega).

    What the allocation lowers is the covariance between the pixels of a
    window: the final filter's window heuristic (C_Omega for a constant
    s_k^2) must be below uniform's by more than 2 paired standard errors.
    The per-pixel error must not differ (|z| < 3): with random picks a pixel
    reads every tap pixel once, and one of K iid samples has the variance of
    one, so the per-pixel variance does not depend on the allocation
    (README, Method M8, "What random picks cannot do").
    """
    from reuse_torch.integrators import render_aaf_adaptive
    from reuse_torch.scene import builtin_scene
    from reuse_torch.tracer import Tracer

    scene = builtin_scene("boxes_room", 48, 48)
    tracer = Tracer(scene)
    r = 5
    ref = render_path(scene, 2048, seed=1000, tracer=tracer).layers["indirect"].numpy()
    dh, de = [], []
    for s in range(8):
        common = dict(seed=s, tracer=tracer, radius=r, paths=4, direct_spp=1)
        u = render_aaf(scene, mode="fixed", mp=1.5, **common)
        a = render_aaf_adaptive(scene, "covariance", m1=1, mbar2=0.5, **common)
        assert a.metadata["cached_samples"] == u.metadata["cached_samples"]
        counts = [x.layers["allocation"].numpy().reshape(-1).astype(np.int64) for x in (a, u)]
        dh.append(final_window_heuristic(scene, tracer, s, counts[0], r) - final_window_heuristic(scene, tracer, s,
                                                                                                  counts[1], r))
        de.append(np.sqrt(np.mean((a.layers["indirect"].numpy() - ref) ** 2))
                  - np.sqrt(np.mean((u.layers["indirect"].numpy() - ref) ** 2)))
    z = lambda d: np.mean(d) / (np.std(d, ddof=1) / np.sqrt(len(d)))  # noqa: E731
    assert z(dh) < -2, (np.mean(dh), z(dh))
    assert abs(z(de)) < 3, (np.mean(de), z(de))


def test_readme_aaf_example_runs(capsys):
    from .test_readme import python_blocks

    block = next(b for b in python_blocks() if b.startswith("from reuse_torch.integrators import render_aaf"))
    exec(compile(block, "README.md", "exec"), {})
    samples = [int(v) for v in capsys.readouterr().out.split()[:2]]
    assert samples[0] == samples[1] > 32 * 32
