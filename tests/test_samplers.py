"""Tests for reuse_torch.samplers: each sampler against hand-computed scores on tiny Stage1s, the registry."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from reuse_torch.errors import InputError
from reuse_torch.params import Parameters
from reuse_torch.reuse.matrices import ReuseMatrices
from reuse_torch.samplers import (
    SAMPLERS,
    Sampler,
    Stage1,
    allocate,
    get_sampler,
    pixel_moments,
    register_sampler,
    requirements,
)

Y = (0.2126, 0.7152, 0.0722)


@pytest.fixture(autouse=True, scope="module")
def one_torch_thread():
    """The SURE filter runs ~600 tiny torch ops; on a loaded 2-core box each parallel op can cost ms."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def gray(v) -> np.ndarray:
    """[..] -> [.., 3] gray colours (Y(gray(v)) = v up to rounding)."""
    v = np.asarray(v, np.float64)
    return np.stack([v, v, v], axis=-1)


# ---------------------------------------------------------------- uniform, oracle, relvar, geometric


def test_uniform_and_mask():
    st = Stage1(4, 4, mask=np.arange(16) % 2 == 0)
    s = get_sampler("uniform")(st)
    np.testing.assert_array_equal(s, np.ones(16))
    k = get_sampler("uniform").counts(st, 20)
    np.testing.assert_array_equal(k[1::2], 0)
    np.testing.assert_array_equal(k[0::2], [3, 3, 3, 3, 2, 2, 2, 2])


def test_oracle_is_the_variance_map():
    v = np.linspace(0.0, 1.5, 16)
    np.testing.assert_array_equal(get_sampler("oracle")(Stage1(4, 4, oracle_variance=v)), v)


def test_relvar_by_hand():
    mean = np.zeros((4, 3))
    var = np.zeros((4, 3))
    mean[0], var[0] = (1.0, 1.0, 1.0), (0.01, 0.04, 0.09)
    mean[1], var[1] = (0.0, 0.0, 0.0), (0.25, 0.25, 0.25)
    s = get_sampler("relvar")(Stage1(2, 2, mean=mean, var=var))
    # pixel 0: Y(var) = 0.2126*0.01 + 0.7152*0.04 + 0.0722*0.09 = 0.037232, Y(mean) = 1
    assert s[0] == pytest.approx(math.sqrt(0.037232) / math.sqrt(1.0 + 0.01), rel=1e-12)
    # pixel 1: std 0.5 over sqrt(0 + 0.01) = 5
    assert s[1] == pytest.approx(5.0, rel=1e-12)
    assert s[2] == s[3] == 0.0
    assert get_sampler({"type": "relvar", "eps": 1.0})(Stage1(2, 2, mean=mean, var=var))[1] == pytest.approx(0.5)


def test_geometric_by_hand():
    z_min = np.array([1.0, 0.5, 0.0, -1.0, np.nan, 2.0])
    z_max = np.array([2.0, 0.5, 1.0, 1.0, 1.0, np.inf])
    d = np.array([0.01, 0.0, 0.01, 0.01, 0.01, 0.01])
    s = get_sampler("geometric")(Stage1(3, 2, z_min=z_min, z_max=z_max, footprint=d))
    # c O^2 (1 + mu zmax/zmin)^2 (mu O d/zmin + 1)^2 with c=0.4, O=2.8, mu=1
    # pixel 0: 0.4 * 7.84 * 3^2 * (1.028)^2 = 28.224 * 1.056784
    assert s[0] == pytest.approx(28.224 * 1.056784, rel=1e-12)
    # pixel 1: 0.4 * 7.84 * 2^2 * 1^2 = 12.544
    assert s[1] == pytest.approx(12.544, rel=1e-12)
    np.testing.assert_array_equal(s[2:], 0.0)  # z_min <= 0, NaN, inf
    # the sampler's AAF constants are used: c = 0.2, mu = 0.7 at pixel 1: 0.2 * 7.84 * 1.7^2
    s2 = get_sampler({"type": "geometric", "c": 0.2, "mu": 0.7})(Stage1(3, 2, z_min=z_min, z_max=z_max, footprint=d))
    assert s2[1] == pytest.approx(0.2 * 7.84 * 1.7**2, rel=1e-12)


# ---------------------------------------------------------------- covariance, covariance_var


def hand_matrices() -> ReuseMatrices:
    """2 x 2 pixels, 3 cached samples, rows with a gap (entries 3 and 5 unused).

    pixel 0: sample 0 from 2 rays of weight 1 (A = 2, B = 2, B_lum = 2); sample 1 from one ray (A = B = 1)
    pixel 1: sample 2 from 2 rays of weights (1,0,0) and (2,0,0): A = (3,0,0), B = (5,0,0),
             luminance weights 0.2126 and 0.4252: B_lum = 0.2126^2 + 0.4252^2
    pixel 2: no entries
    pixel 3: sample 1 from 3 rays of weight 0.5: A = 1.5, B = B_lum = 0.75
    """
    start = np.array([0, 2, 3, 4])
    length = np.array([2, 1, 0, 1])
    col = np.array([0, 1, 2, 0, 1, 2])
    A = np.array([[2.0] * 3, [1.0] * 3, [3.0, 0, 0], [100.0] * 3, [1.5] * 3, [100.0] * 3])
    B = np.array([[2.0] * 3, [1.0] * 3, [5.0, 0, 0], [1.0] * 3, [0.75] * 3, [1.0] * 3])
    B_lum = np.array([2.0, 1.0, 0.2126**2 + 0.4252**2, 1.0, 0.75, 1.0])
    return ReuseMatrices(3, start, length, col, A, B, B_lum, np.array([2.0, 2.0, 0.0, 3.0]))


def test_covariance_heuristic_by_hand():
    # H_p = sum_k (A_Y^2 - B_lum): pixel 0: (4 - 2) + (1 - 1) = 2; pixel 1: 0.6378^2 - B_lum = 2 * 0.2126 * 0.4252
    # (the cross term of the two rays); pixel 2: 0; pixel 3: 1.5^2 - 0.75 = 1.5 = N (N - 1) w^2 = 6 * 0.25
    expected = [2.0, 2 * 0.2126 * 0.4252, 0.0, 1.5]
    s = get_sampler("covariance")(Stage1(2, 2, matrices=hand_matrices()))
    np.testing.assert_allclose(s, expected, rtol=1e-12, atol=1e-15)
    # a precomputed heuristic wins over the matrices, and suffices alone
    h = np.array([1.0, 2.0, 3.0, 4.0])
    np.testing.assert_array_equal(get_sampler("covariance")(Stage1(2, 2, matrices=hand_matrices(), heuristic=h)), h)
    np.testing.assert_array_equal(get_sampler("covariance")(Stage1(2, 2, heuristic=h)), h)
    with pytest.raises(ValueError, match="matrices"):
        get_sampler("covariance")(Stage1(2, 2))


def test_covariance_var_by_hand():
    s2 = np.array([[1.0, 2.0, 3.0], [0.5, 0.5, 0.5], [4.0, 0.0, 0.0]])
    s = get_sampler("covariance_var")(Stage1(2, 2, matrices=hand_matrices(), psi_var=s2))
    # C_p,c = sum_k (A^2 - B) s2_k,c, then Y-weighted:
    # pixel 0: (4 - 2) * (1, 2, 3) = (2, 4, 6) -> 0.2126*2 + 0.7152*4 + 0.0722*6 = 3.7192; sample 1: A^2 - B = 0
    # pixel 1: (9 - 5) * 4 in R = 16 -> 16 * 0.2126 = 3.4016
    # pixel 3: (2.25 - 0.75) * 0.5 = 0.75 per channel -> 0.75
    np.testing.assert_allclose(s, [3.7192, 3.4016, 0.0, 0.75], rtol=1e-12)
    with pytest.raises(ValueError, match="psi_var"):
        get_sampler("covariance_var")(Stage1(2, 2, matrices=hand_matrices()))


# ---------------------------------------------------------------- contrast


def contrast_stage1() -> Stage1:
    """4 x 4; samples at (x, y) = (0, 0): (1,1,1), (3,1,1); (1, 1): (1,2,1); (3, 3): (0,0,0)."""
    pix = np.array([0, 0, 1 * 4 + 1, 3 * 4 + 3])
    val = np.array([[1.0, 1, 1], [3, 1, 1], [1, 2, 1], [0, 0, 0]])
    return Stage1(4, 4, sample_pixel=pix, sample_value=val)


def test_contrast_over_means_by_hand():
    """The default scores the 3x3 pixels' stage-1 means: (0,0) mean (2,1,1), (1,1) (1,2,1), (3,3) (0,0,0)."""
    st = contrast_stage1()
    st = Stage1(4, 4, sample_pixel=st.sample_pixel, sample_value=st.sample_value,
                mean=np.array([[2.0, 1, 1], [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], [1, 2, 1]] + [[0, 0, 0]] * 10))
    img = get_sampler("contrast")(st).reshape(4, 4)
    # (0, 0): means (2,1,1), (1,2,1): R 1/3 / 0.4, G 1/3 / 0.3, B 0
    assert img[0, 0] == pytest.approx((1 / 3) / 0.3, rel=1e-12)
    # (2, 2): means (1,2,1) and (0,0,0) (pixels without samples do not count): G 1 / 0.3
    assert img[2, 2] == pytest.approx(1 / 0.3, rel=1e-12)
    # (3, 0): no pixel with samples in its window
    assert img[0, 3] == 0.0


def test_contrast_over_samples_by_hand():
    s = get_sampler({"type": "contrast", "over": "samples"})(contrast_stage1())
    img = s.reshape(4, 4)  # [y, x]
    # (0, 0): samples of (0,0), (1,1): R max 3 min 1 -> 2/4 = 0.5 / 0.4; G 2, 1 -> 1/3 / 0.3; B 0
    assert img[0, 0] == pytest.approx(max(0.5 / 0.4, (1 / 3) / 0.3), rel=1e-12)
    # (2, 2): samples of (1,1) and (3,3): R 1, 0 -> 1 / 0.4; G 2, 0 -> 1 / 0.3; B 1, 0 -> 1 / 0.6
    assert img[2, 2] == pytest.approx(1 / 0.3, rel=1e-12)
    # (2, 1): only the sample of (1, 1): max = min -> 0
    assert img[1, 2] == 0.0
    # (3, 0): no samples in its neighbourhood; (3, 3): only a zero sample (max + min = 0)
    assert img[0, 3] == 0.0 and img[3, 3] == 0.0
    # the 3x3 window does not wrap around the image edge: (3, 1) sees nothing from column 0
    assert img[1, 3] == 0.0
    t = get_sampler({"type": "contrast", "over": "samples", "thresholds": [1.0, 1.0, 1.0]})(contrast_stage1()).reshape(4, 4)
    assert t[2, 2] == pytest.approx(1.0)


# ---------------------------------------------------------------- entropy


def test_entropy_by_hand():
    # samples (gray luminances): pixel 0: 1, 1, 2; pixel 1: 3 (one sample); pixel 2: 0, 0; pixel 5: 0, 3
    pix = np.array([0, 0, 0, 1, 2, 2, 5, 5])
    val = gray([1.0, 1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 3.0])
    m = np.zeros((4, 4))
    m[0, 0], m[0, 1], m[1, 1], m[3, 3] = 1.0, 1.0, 2.0, 4.0
    st = Stage1(4, 4, sample_pixel=pix, sample_value=val, mean=gray(m))  # [H, W, 3] is accepted
    s = get_sampler("entropy")(st).reshape(4, 4)
    # pixel 0 inner: q = (1/4, 1/4, 1/2), sum q^2 = 3/8, S = 5/8, S_max = 1 - 1/3 = 2/3 -> C_in = 1 - 15/16 = 1/16
    # pixel 0 inter: means (1, 1, 0, 2) of (0,0), (1,0), (0,1), (1,1): sum q^2 = 6/16, S = 5/8, S_max = 3/4 -> 1/6
    assert s[0, 0] == pytest.approx(0.5 / 16 + 0.5 / 6, rel=1e-12)
    # pixel (3, 3): no samples (C_in = 0); means (0, 0, 0, 4): S = 0 -> C_inter = 1
    assert s[3, 3] == pytest.approx(0.5, rel=1e-12)
    # pixel (2, 2): 9 means with 2 and 4, rest 0: sum q^2 = 20/36, S = 4/9, S_max = 8/9 -> C_inter = 1/2
    assert s[2, 2] == pytest.approx(0.25, rel=1e-12)
    # pixel (1, 1) = index 5: samples 0 and 3 -> q = (0, 1), S = 0 -> C_in = 1;
    # inter over the 9 means around (1, 1): 1, 1, 0, 0, 2, 0, 0, 0, 0 -> sum q^2 = 6/16, S_max = 8/9
    assert s[1, 1] == pytest.approx(0.5 * 1 + 0.5 * (1 - (1 - 6 / 16) / (8 / 9)), rel=1e-12)
    # pixel 1 (one sample) and pixel 2 (all zero): C_in = 0; only inter remains
    only_inter = get_sampler({"type": "entropy", "inner_weight": 0.0})(st).reshape(4, 4)
    assert s[0, 1] == pytest.approx(0.5 * only_inter[0, 1]) and s[0, 2] == pytest.approx(0.5 * only_inter[0, 2])


# ---------------------------------------------------------------- sure


def sure_reference(st: Stage1, scales=(0.0, 1.0, 2.0, 4.0), smooth=4.0, eps=1e-3) -> np.ndarray:
    """SURE score by plain loops over pixels and taps, straight from README, Method M7."""
    H, W = st.height, st.width
    y, v = st.as_image(st.mean), st.as_image(st.var)
    feats = [(st.as_image(st.normal), st.as_image(st.normal_var), 0.8),
             (st.as_image(st.albedo), st.as_image(st.albedo_var), 0.25),
             (st.as_image(st.depth)[..., None], st.as_image(st.depth_var)[..., None], 0.6)]

    def weight(py, px, qy, qx, sigma):
        e = ((py - qy) ** 2 + (px - qx) ** 2) / (2 * sigma**2)
        for f, fv, sf in feats:
            d = sum((f[py, px, c] - f[qy, qx, c]) ** 2 / max(fv[py, px, c] + fv[qy, qx, c], 0.01)
                    for c in range(f.shape[2]))
            e += d / (2 * sf**2)
        return math.exp(-e)

    def filt(img, sigma):
        r = math.floor(2 * sigma + 0.5)
        out, wsum = np.zeros_like(img), np.zeros((H, W))
        for py in range(H):
            for px in range(W):
                for qy in range(max(py - r, 0), min(py + r, H - 1) + 1):
                    for qx in range(max(px - r, 0), min(px + r, W - 1) + 1):
                        w = weight(py, px, qy, qx, sigma)
                        out[py, px] += w * img[qy, qx]
                        wsum[py, px] += w
        return out / wsum[..., None], wsum

    sures, filtered = [], []
    for s in scales:
        F, wsum = (y, np.ones((H, W))) if s == 0 else filt(y, s)
        sure = ((F - y) ** 2 + 2 * v / wsum[..., None] - v).mean(-1)
        sures.append(filt(sure[..., None], smooth)[0][..., 0])
        filtered.append(F)
    best = np.argmin(np.stack(sures), axis=0)
    out = np.zeros((H, W))
    for py in range(H):
        for px in range(W):
            b = best[py, px]
            out[py, px] = max(sures[b][py, px], 0.0) / ((filtered[b][py, px] @ np.array(Y)) ** 2 + eps)
    return out.reshape(-1)


def sure_stage1(W, H, y, v, normal=None, albedo=None, depth=None, rng=None) -> Stage1:
    P = W * H
    z = lambda *s: np.zeros(s)  # noqa: E731
    return Stage1(W, H, mean=y, var=v,
                  normal=z(P, 3) if normal is None else normal, albedo=z(P, 3) if albedo is None else albedo,
                  depth=z(P) if depth is None else depth,
                  normal_var=z(P, 3) if rng is None else 0.02 * rng.random((P, 3)),
                  albedo_var=z(P, 3) if rng is None else 0.02 * rng.random((P, 3)),
                  depth_var=z(P) if rng is None else 0.02 * rng.random(P))


@pytest.mark.parametrize("ye, yc, v", [(0.8, 1.2, 0.05), (1.0, 1.2, 0.1)])
def test_sure_by_hand_constant_features(ye, yc, v):
    """3 x 1 image y = (ye, yc, ye) gray, equal features: the bank is purely spatial."""
    st = sure_stage1(3, 1, gray([ye, yc, ye]), np.full((3, 3), v))

    def centre_and_edge(sigma):  # (F, W) of pixel 1 (taps 0, 1, 2 at dx = -1, 0, 1) and of pixel 0 (dx = 0, 1, 2)
        if sigma == 0:
            return (yc, 1.0), (ye, 1.0)
        g1, g2 = math.exp(-1 / (2 * sigma**2)), math.exp(-4 / (2 * sigma**2))
        W1, W0 = 1 + 2 * g1, 1 + g1 + g2
        return ((yc + 2 * g1 * ye) / W1, W1), ((ye + g1 * yc + g2 * ye) / W0, W0)

    g = math.exp(-1 / 32)  # the smoothing filter (sigma 4, radius 8) between neighbours
    smoothed_centre, F_centre = [], []
    for sigma in (0.0, 1.0, 2.0, 4.0):
        (F1, W1), (F0, W0) = centre_and_edge(sigma)
        sure1 = (F1 - yc) ** 2 + 2 * v / W1 - v
        sure0 = (F0 - ye) ** 2 + 2 * v / W0 - v      # = pixel 2's
        smoothed_centre.append((2 * g * sure0 + sure1) / (1 + 2 * g))
        F_centre.append(F1)
    b = int(np.argmin(smoothed_centre))
    assert b == 3  # the test's own sanity: the widest filter wins (SURE > 0 in case 1, < 0 -> clamped in case 2)
    assert (smoothed_centre[b] > 0) == (v == 0.05)
    expected = max(smoothed_centre[b], 0.0) / (F_centre[b] ** 2 + 1e-3)
    s = get_sampler("sure")(st)
    assert s[1] == pytest.approx(expected, rel=1e-12)
    np.testing.assert_allclose(s, sure_reference(st), rtol=1e-12, atol=0)
    # scale 0 alone: SURE = v everywhere, F = y -> v / (y^2 + 1e-3)
    s0 = get_sampler({"type": "sure", "scales": [0]})(st)
    np.testing.assert_allclose(s0, v / (np.array([ye, yc, ye]) ** 2 + 1e-3), rtol=1e-12)


def random_features_stage1(seed: int, smooth: bool, W: int = 5, H: int = 4) -> Stage1:
    """W x H with random features: rough (weights near 0) or smooth (weights near the spatial Gaussian)."""
    rng = np.random.default_rng(seed)
    P = W * H
    spread = 0.1 if smooth else 1.0
    normal = np.array([0.0, 0.0, 1.0]) + spread * rng.normal(size=(P, 3))
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    y = gray(0.5 + 0.3 * ((np.arange(P) % W) // 3 % 2)) + 0.1 * rng.random((P, 3))  # stripes 3 wide
    return Stage1(W, H, mean=y, var=0.02 * rng.random((P, 3)), normal=normal,
                  albedo=0.5 + spread * 0.1 * rng.random((P, 3)), depth=0.5 + spread * 0.1 * rng.random(P),
                  normal_var=0.01 * rng.random((P, 3)), albedo_var=0.01 * rng.random((P, 3)),
                  depth_var=0.01 * rng.random(P))


@pytest.mark.parametrize("smooth, W, H", [(True, 5, 4), (False, 5, 4), (True, 19, 2)])
def test_sure_matches_loop_reference_with_features(smooth, W, H):
    """19 x 2 is wider than the largest window (radius 8): window radii matter there."""
    st = random_features_stage1(3, smooth, W, H)
    s = get_sampler("sure")(st)
    assert s.shape == (st.num_pixels,) and (s >= 0).all() and (s > 0).mean() > 0.8  # mostly unclamped
    np.testing.assert_allclose(s, sure_reference(st), rtol=1e-10)
    s1 = get_sampler({"type": "sure", "scales": [0, 1]})(st)
    np.testing.assert_allclose(s1, sure_reference(st, scales=(0.0, 1.0)), rtol=1e-10)


def test_sure_feature_edge_blocks_the_filter():
    """Normals differ across the middle of a 6 x 4 image: changing the right half leaves the left half's scores."""
    W, H = 6, 4
    normal = np.zeros((H, W, 3))
    normal[:, :3] = (0, 0, 1)
    normal[:, 3:] = (1, 0, 0)
    rng = np.random.default_rng(0)
    y = rng.random((H, W, 3))
    a = get_sampler("sure")(sure_stage1(W, H, y, np.full((H, W, 3), 0.01), normal=normal))
    y[:, 3:] = 10 * rng.random((H, 3, 3))
    b = get_sampler("sure")(sure_stage1(W, H, y, np.full((H, W, 3), 0.01), normal=normal))
    left = (np.arange(W * H) % W) < 3
    np.testing.assert_allclose(a[left], b[left], rtol=1e-12)
    assert not np.allclose(a[~left], b[~left])


# ---------------------------------------------------------------- Stage1, inputs, registry


def test_stage1_shapes_images_and_errors():
    st = Stage1(3, 2, mean=np.ones((2, 3, 3)), depth=np.arange(6.0).reshape(2, 3))
    assert st.mean.shape == (6, 3) and st.depth.dtype == np.float64
    assert st.as_image(st.depth)[1, 0] == 3.0  # p = y * width + x
    with pytest.raises(ValueError, match="normal"):
        Stage1(3, 2, normal=np.ones((5, 3)))
    with pytest.raises(ValueError, match="sample_value"):
        Stage1(3, 2, sample_pixel=np.array([0, 1]), sample_value=np.ones((3, 3)))
    with pytest.raises(ValueError, match="sample_pixel"):
        Stage1(3, 2, sample_pixel=np.array([0, 6]), sample_value=np.ones((2, 3)))
    with pytest.raises(ValueError, match="psi"):
        Stage1(2, 2, matrices=hand_matrices(), psi_var=np.ones((4, 3)))


def test_pixel_moments():
    mean, var, n = pixel_moments(np.array([0, 0, 0, 2]), gray([1.0, 2.0, 6.0, 5.0]), 3)
    np.testing.assert_array_equal(n, [3, 0, 1])
    np.testing.assert_allclose(mean[:, 0], [3.0, 0.0, 5.0])
    # sample variance of (1, 2, 6) = (4 + 1 + 9) / 2 = 7, of the mean 7 / 3; n < 2 -> 0
    np.testing.assert_allclose(var[:, 1], [7 / 3, 0.0, 0.0])


def test_missing_inputs_name_the_field():
    with pytest.raises(ValueError, match="mean"):
        get_sampler("relvar")(Stage1(2, 2, var=np.zeros((4, 3))))
    with pytest.raises(ValueError, match="sample_pixel"):
        get_sampler("contrast")(Stage1(2, 2))


def test_registry_lookup():
    assert set(SAMPLERS) >= {"uniform", "covariance", "contrast", "entropy", "sure", "geometric",
                             "covariance_var", "relvar", "oracle"}
    s = get_sampler("contrast")
    assert type(s) is SAMPLERS["contrast"] and s.thresholds == (0.4, 0.3, 0.6)
    s = get_sampler({"type": "contrast", "thresholds": [0.1, 0.2, 0.3]})
    assert s.thresholds == (0.1, 0.2, 0.3)
    assert get_sampler(s) is s
    assert get_sampler({"type": "sure", "scales": [0, 2]}).scales == (0.0, 2.0)


def test_registry_errors_name_the_field():
    with pytest.raises(InputError, match=r"unknown sampler 'x'; known: .*\bcontrast\b") as e:
        get_sampler("x")
    assert e.value.field == "sampler"
    with pytest.raises(InputError, match="unknown parameter 'foo'") as e:
        get_sampler({"type": "contrast", "foo": 1})
    assert e.value.field == "sampler.foo"
    with pytest.raises(InputError, match="thresholds") as e:
        get_sampler({"type": "contrast", "thresholds": [1, 2]})
    assert e.value.field == "sampler.thresholds"
    with pytest.raises(InputError, match="type"):
        get_sampler({"thresholds": [1, 2, 3]})
    with pytest.raises(InputError, match="eps"):
        get_sampler({"type": "relvar", "eps": -1})


def test_requirements_union():
    assert requirements([get_sampler("uniform")]) == set()
    need = requirements([get_sampler("contrast"), get_sampler("geometric"), SAMPLERS["covariance_var"]])
    assert need == {"sample_pixel", "sample_value", "mean", "z_min", "z_max", "footprint", "matrices", "psi_var"}
    assert requirements([get_sampler("sure")]) >= {"mean", "var", "normal", "albedo_var", "depth_var"}


@pytest.fixture
def toy_sampler(registry_snapshot):
    """A sampler defined and registered from outside the package: s_p = Y(mean_p)^2 * weight."""

    class ToyParams(Parameters):
        weight: float = 1.0

    @register_sampler
    class ToySampler(Sampler):
        name = "toy_test"
        needs = frozenset({"mean"})
        Params = ToyParams

        def score(self, stage1):
            return self.weight * (stage1.mean @ np.array(Y)) ** 2

    return ToySampler


def test_toy_sampler_through_registry_and_allocation(toy_sampler):
    sampler = get_sampler({"type": "toy_test", "weight": 2.0})
    assert isinstance(sampler, toy_sampler) and requirements([sampler]) == {"mean"}
    mean = gray([[0.0, 1.0], [2.0, 3.0]])  # scores 2 * (0, 1, 4, 9)
    st = Stage1(2, 2, mean=mean, mask=np.array([True, True, True, False]))
    np.testing.assert_allclose(sampler(st), [0.0, 2.0, 8.0, 18.0])
    # r = 10 * (0, 1, 4) / 5 = (0, 2, 8) within the mask (pixel 3 is masked out)
    np.testing.assert_array_equal(sampler.counts(st, 10), [0, 2, 8, 0])
    np.testing.assert_array_equal(allocate(sampler(st), 14), [0, 1, 4, 9])
    with pytest.raises(ValueError, match="already taken"):
        @register_sampler
        class Other(Sampler):
            name = "toy_test"
    with pytest.raises(ValueError, match="unknown Stage1 field"):
        @register_sampler
        class Bad(Sampler):
            name = "toy_bad"
            needs = frozenset({"meen"})
    assert "toy_bad" not in SAMPLERS


def test_scores_nonnegative_on_random_stage1():
    rng = np.random.default_rng(5)
    W, H = 6, 5
    P = W * H
    sp = rng.integers(0, P, 4 * P)
    sv = rng.random((4 * P, 3))
    mean, var, _ = pixel_moments(sp, sv, P)
    st = Stage1(W, H, sample_pixel=sp, sample_value=sv, mean=mean, var=var, normal=rng.random((P, 3)),
                albedo=rng.random((P, 3)), depth=rng.random(P), normal_var=np.zeros((P, 3)),
                albedo_var=np.zeros((P, 3)), depth_var=np.zeros(P), z_min=rng.random(P) + 0.1,
                z_max=rng.random(P) + 1.0, footprint=np.full(P, 0.01), oracle_variance=rng.random(P))
    for name in ("uniform", "contrast", "entropy", "sure", "geometric", "relvar", "oracle"):
        s = get_sampler(name)(st)
        assert s.shape == (P,) and s.dtype == np.float64 and (s >= 0).all(), name
        assert get_sampler(name).counts(st, 7 * P).sum() == 7 * P


# ---------------------------------------------------------------- baselines on a real stage 1


@pytest.fixture(scope="module")
def boxes_stage1():
    """A real stage 1 on boxes_room (32 x 32) at the paper's baseline setting M_1 = 16."""
    from reuse_torch.integrators.adaptive import run_stage1
    from reuse_torch.scene import get_scene
    from reuse_torch.tracer import Tracer

    scene = get_scene("boxes_room", 32, 32)
    needs = requirements([get_sampler(n) for n in ("contrast", "entropy", "sure", "geometric")])
    return run_stage1(scene, Tracer(scene), needs, seed=3, m1=16).stage1


def coefficient_of_variation(score: np.ndarray, mask: np.ndarray) -> float:
    s = score[mask]
    return float(s.std() / s.mean()) if s.mean() > 0 else 0.0


@pytest.mark.parametrize("name", ["contrast", "entropy", "sure", "geometric"])
def test_baseline_scores_have_real_spread_on_a_real_stage1(boxes_stage1, name):
    """Each image-space baseline must tell pixels apart on a real stage 1 (not uniform in disguise)."""
    cv = coefficient_of_variation(get_sampler(name)(boxes_stage1), boxes_stage1.mask)
    assert cv > 0.1, f"{name}: coefficient of variation {cv:.3g} of its stage-1 scores"


def test_contrast_over_indirect_samples_saturates(boxes_stage1):
    """Why ``over: means`` is the default: per-sample indirect contrast saturates near 1/0.3 in every pixel.

    Almost every 3x3 window of indirect-only sample values holds a zero, so
    the Michelson contrast is ~1 per channel: the score is uniform in disguise
    (coefficient of variation ~0.003), where the pixel means spread (~0.3)."""
    samples = get_sampler({"type": "contrast", "over": "samples"})(boxes_stage1)
    means = get_sampler({"type": "contrast", "over": "means"})(boxes_stage1)
    assert np.median(samples[boxes_stage1.mask]) == pytest.approx(1 / 0.3, rel=0.02)
    assert coefficient_of_variation(samples, boxes_stage1.mask) < 0.01
    assert coefficient_of_variation(means, boxes_stage1.mask) > 0.1
