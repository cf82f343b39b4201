"""Tests for reuse_torch.metrics."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from reuse_torch.metrics import (
    RELMSE_FORMULA,
    RunningMoments,
    mean_and_stderr,
    mse,
    per_pixel_error,
    relmse,
    rmse,
)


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
