"""Tests for reuse_torch.metrics."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from reuse_torch.metrics import (
    IMAGE_METRICS,
    RELMSE_FORMULA,
    RunningMoments,
    flip,
    mean_and_stderr,
    mse,
    per_pixel_error,
    psnr,
    relmse,
    rmse,
    ssim,
)

C1 = 0.01**2  # SSIM's (K1 L)^2 with L = 1 (C2 cancels for constant images)


def display(v: float) -> float:
    """D(v): the sRGB OETF (IEC 61966-2-1) of clamp(v, 0, 1), the display values SSIM and PSNR compare."""
    v = min(max(v, 0.0), 1.0)
    return 12.92 * v if v <= 0.0031308 else 1.055 * v ** (1 / 2.4) - 0.055


def test_mse_rmse_relmse_by_hand():
    x = np.array([[[1.0, 2.0, 3.0], [0.0, 0.0, 0.0]]])
    y = np.array([[[1.0, 1.0, 1.0], [0.0, 0.1, 1.0]]])
    # squared errors: 0, 1, 4, 0, 0.01, 1 -> sum 6.01, mean 6.01 / 6
    assert mse(x, y) == pytest.approx(6.01 / 6, rel=1e-15)
    assert rmse(x, y) == pytest.approx(math.sqrt(6.01 / 6), rel=1e-15)
    # relative: 0/1.01, 1/1.01, 4/1.01, 0/0.01, 0.01/0.02, 1/1.01
    assert relmse(x, y) == pytest.approx((6 / 1.01 + 0.5) / 6, rel=1e-14)
    assert relmse(x, y, eps=1.0) == pytest.approx((1 / 2 + 4 / 2 + 0.01 / 1.01 + 1 / 2) / 6, rel=1e-14)
    assert RELMSE_FORMULA == "mean((x - y)^2 / (y^2 + 1e-2))"
    e = per_pixel_error(x, y)
    assert e.shape == (1, 2) and e.mean() == pytest.approx(relmse(x, y), rel=1e-14)
    assert per_pixel_error(x, y, "se").mean() == pytest.approx(mse(x, y), rel=1e-14)


def test_metrics_float64_and_torch():
    # float32 inputs whose difference is below float32 resolution of the squares
    y = torch.full((4, 4, 3), 1e4, dtype=torch.float32)
    x = y + 1.0
    assert mse(x, y) == 1.0 and rmse(x.numpy(), y) == 1.0
    # squared values would overflow float32 (1e20^2) if squared before conversion
    big = torch.full((1, 1, 3), 1e20, dtype=torch.float32)
    assert math.isfinite(mse(big, torch.zeros_like(big)))


def test_metric_errors_name_argument():
    a, b = np.ones((2, 2, 3)), np.ones((2, 2, 3))
    with pytest.raises(ValueError, match="shape"):
        rmse(a, np.ones((2, 3, 3)))
    bad = a.copy()
    bad[0, 0, 0] = math.nan
    with pytest.raises(ValueError, match=r"x \(estimate\)"):
        rmse(bad, b)
    with pytest.raises(ValueError, match=r"y \(reference\)"):
        rmse(a, np.where(bad != bad, math.inf, b))
    with pytest.raises(ValueError, match="y"):
        relmse(a, bad)


def test_ssim_by_hand():
    rng = np.random.default_rng(0)
    y = rng.uniform(0.0, 2.0, size=(16, 16, 3))
    assert ssim(y, y) == 1.0 and ssim(torch.from_numpy(y).float(), y.astype(np.float32)) == 1.0
    x = np.clip(y + rng.normal(0.0, 0.1, y.shape), 0.0, None)
    assert ssim(x, y) == pytest.approx(ssim(y, x), rel=1e-12) and ssim(x, y) < 1.0
    # constant images: sigma_x = sigma_y = sigma_xy = 0, so SSIM = (2 mu_x mu_y + C1) / (mu_x^2 + mu_y^2 + C1)
    # per channel, mu = D(value); channel 0 on the OETF's linear segment, 1 on its power segment, 2 saturated
    ref, est = (0.002, 0.5, 1.0), (0.003, 0.25, 2.0)
    by_hand = [(2 * display(e) * display(r) + C1) / (display(e) ** 2 + display(r) ** 2 + C1) for e, r in zip(est, ref)]
    assert by_hand[2] == 1.0 and by_hand[0] == pytest.approx(0.926465540, rel=1e-8)
    const = lambda c: np.broadcast_to(np.array(c), (12, 12, 3))  # noqa: E731
    assert ssim(const(est), const(ref)) == pytest.approx(np.mean(by_hand), rel=1e-12)
    assert ssim(const((1.0,) * 3), const((0.0,) * 3)) == pytest.approx(C1 / (1 + C1), rel=1e-9)
    levels = [ssim(np.clip(y + rng.normal(0.0, s, y.shape), 0.0, None), y) for s in (0.01, 0.05, 0.2)]
    assert 1.0 > levels[0] > levels[1] > levels[2]
    with pytest.raises(ValueError, match="H, W >= 11"):
        ssim(y[:10], y[:10])


def test_psnr_by_hand():
    y = np.full((4, 5, 3), 0.002)
    # linear OETF segment: D(x) - D(y) = 12.92 * 0.001 everywhere
    assert psnr(y + 0.001, y) == pytest.approx(-20 * math.log10(12.92e-3), rel=1e-12)
    assert psnr(np.ones(7), np.zeros(7)) == pytest.approx(0.0, abs=1e-12)  # MSE 1 at peak 1; any shape
    assert psnr(np.full((4, 4, 3), 0.5), np.zeros((4, 4, 3))) == pytest.approx(-20 * math.log10(display(0.5)), rel=1e-12)
    assert psnr(y, y) == math.inf and psnr(2 * np.ones(3), 3 * np.ones(3)) == math.inf  # both saturate at 1


def test_flip_identity_and_monotone():
    rng = np.random.default_rng(3)
    y = rng.uniform(0.0, 2.0, size=(32, 32, 3))
    assert flip(y, y) == 0.0 and flip(torch.from_numpy(y), y) == 0.0
    scaled = [flip(s * y, y) for s in (1.01, 1.05, 1.2, 2.0)]
    noisy = [flip(np.clip(y + rng.normal(0.0, s, y.shape), 0.0, None), y) for s in (0.01, 0.05, 0.2, 1.0)]
    for errs in (scaled, noisy):
        assert 0.0 < errs[0] and all(a < b for a, b in zip(errs, errs[1:])) and errs[-1] <= 1.0
    x = y - 0.5  # negative radiance clamps to 0
    assert flip(x, y) == flip(np.maximum(x, 0.0), y) > 0.0
    assert flip(y, y * 1.05, ppd=30.0) != flip(y, y * 1.05)
    with pytest.raises(ValueError, match="black"):
        flip(y, np.zeros_like(y))
    with pytest.raises(ValueError, match=r"\[H, W, 3\]"):
        flip(y[..., :2], y[..., :2])


def test_image_metrics_registry():
    assert set(IMAGE_METRICS) == {"mse", "rmse", "relmse", "ssim", "psnr", "flip"}
    assert IMAGE_METRICS["mse"] is mse and IMAGE_METRICS["flip"] is flip
    y = np.random.default_rng(4).uniform(0.0, 1.0, size=(16, 16, 3))
    for name, fn in IMAGE_METRICS.items():
        assert type(fn(y * 1.1, torch.from_numpy(y))) is float, name


@pytest.mark.parametrize("name", ["ssim", "psnr", "flip"])
def test_image_metrics_reject_nan_and_shape_mismatch(name):
    fn = IMAGE_METRICS[name]
    y = np.random.default_rng(5).uniform(0.0, 1.0, size=(16, 16, 3))
    bad = y.copy()
    bad[3, 4, 1] = math.nan
    with pytest.raises(ValueError, match=r"x \(estimate\) has 1 non-finite"):
        fn(bad, y)
    with pytest.raises(ValueError, match=r"y \(reference\) has 1 non-finite"):
        fn(y, np.where(np.isnan(bad), math.inf, bad))
    with pytest.raises(ValueError, match="shape mismatch"):
        fn(y, y[:, :15])


def test_mean_and_stderr():
    v = [1.0, 2.0, 4.0]
    m, s = mean_and_stderr(v)
    assert m == pytest.approx(7 / 3)
    var = ((1 - 7 / 3) ** 2 + (2 - 7 / 3) ** 2 + (4 - 7 / 3) ** 2) / 2
    assert s == pytest.approx(math.sqrt(var / 3))
    m1, s1 = mean_and_stderr(torch.tensor([5.0]))
    assert m1 == 5.0 and math.isnan(s1)
    with pytest.raises(ValueError):
        mean_and_stderr([])


@pytest.mark.parametrize("seed", range(5))
def test_running_moments_merge_matches_numpy(seed):
    rng = np.random.default_rng(seed)
    data = rng.normal(3.0, 2.0, size=1000)
    cuts = np.sort(rng.choice(np.arange(1, data.size), size=rng.integers(1, 8), replace=False))
    parts = np.split(data, cuts)
    total = RunningMoments()
    for i, part in enumerate(parts):
        rm = RunningMoments()
        if i % 2:
            rm.add_batch(part)
        else:
            for v in part:
                rm.add(v)
        total.merge(rm)
    assert total.count == data.size
    assert total.mean == pytest.approx(np.mean(data), rel=1e-13)
    assert total.variance() == pytest.approx(np.var(data, ddof=1), rel=1e-12)
    assert total.variance(ddof=0) == pytest.approx(np.var(data), rel=1e-12)


def test_running_moments_large_offset_stable():
    rng = np.random.default_rng(1)
    data = 1e9 + rng.normal(0.0, 1e-3, size=4000)
    noise = data - 1e9  # exact (Sterbenz): the noise as actually represented in `data`
    for cuts in ([1000, 2500], [1, 3999], list(range(100, 4000, 100))):
        total = RunningMoments()
        for i, part in enumerate(np.split(data, cuts)):
            rm = RunningMoments()
            if i % 2:
                rm.add_batch(part)
            else:
                for v in part:
                    rm.add(v)
            total.merge(rm)
        assert total.variance() == pytest.approx(np.var(noise, ddof=1), rel=1e-9)
        assert abs(total.mean - (1e9 + np.mean(noise))) <= 2.5e-7  # 2 ulp at 1e9
    one = RunningMoments()
    for v in data:
        one.add(v)
    assert one.variance() == pytest.approx(np.var(noise, ddof=1), rel=1e-9)
    naive = np.mean(data**2) - np.mean(data) ** 2  # the formula RunningMoments must not use
    assert abs(naive - np.var(noise)) > 10 * np.var(noise)


def test_running_moments_elementwise_and_edge_cases():
    rng = np.random.default_rng(2)
    samples = rng.uniform(size=(50, 2, 3, 3))
    rm = RunningMoments()
    for s in torch.from_numpy(samples):
        rm.add(s)
    np.testing.assert_allclose(rm.mean, samples.mean(0), rtol=1e-13)
    np.testing.assert_allclose(rm.variance(), samples.var(0, ddof=1), rtol=1e-12)
    with pytest.raises(ValueError, match="shape"):
        rm.add(np.zeros(3))
    with pytest.raises(ValueError, match="non-finite"):
        rm.add(np.full((2, 3, 3), math.nan))
    single = RunningMoments().add(2.0)
    assert single.count == 1 and single.mean == 2.0 and math.isnan(single.variance())
    assert single.variance(ddof=0) == 0.0
    empty = RunningMoments()
    assert math.isnan(empty.mean) and empty.merge(RunningMoments()).count == 0
    assert RunningMoments().merge(single).mean == 2.0
