"""reuse_torch.stats: paired differences, jackknife, bias/variance split, verdicts (README, Method M12)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from reuse_torch.stats import (Estimate, bias_variance, combine, fit_inverse_n, jackknife, mean_se, paired_difference,
                               spearman, verdict)


def test_paired_difference_removes_shared_noise():
    """Two methods sharing a large per-seed noise: the paired z sees a small true gap the unpaired bars cannot."""
    rng = np.random.default_rng(0)
    shared = rng.normal(0, 1.0, 32)
    a = {s: 10 + shared[s] for s in range(32)}
    b = {s: 10.05 + shared[s] + rng.normal(0, 0.01) for s in range(32)}
    d = paired_difference(a, b)
    assert d.n == 32
    assert d.value == pytest.approx(0.05, abs=0.01)
    assert d.z > 10
    unpaired = (mean_se(list(b.values())).value - mean_se(list(a.values())).value) / math.hypot(
        mean_se(list(a.values())).se, mean_se(list(b.values())).se)
    assert abs(unpaired) < 1


def test_paired_difference_uses_common_seeds_only():
    d = paired_difference({0: 1.0, 1: 2.0, 2: 5.0}, {0: 2.0, 1: 4.0})
    assert d.n == 2 and d.value == pytest.approx(1.5)


def test_jackknife_of_the_mean_is_the_standard_error():
    """For the mean, the delete-one jackknife SE equals sd / sqrt(n) exactly."""
    x = np.random.default_rng(1).normal(3, 2, 20)
    assert jackknife(np.mean, x).se == pytest.approx(mean_se(x).se, rel=1e-12)


def test_jackknife_se_of_a_variance_ratio_matches_its_spread():
    """Jackknife SE of log(var_b / var_a) over 16 seeds agrees with the spread over many experiments."""
    rng = np.random.default_rng(2)
    est, se = [], []
    for _ in range(200):
        x = rng.normal(0, [1.0, 1.5], size=(16, 2))[:, :, None] * np.ones((1, 1, 8))  # [S, 2, pixels]
        x = x + rng.normal(0, 0.1, x.shape)
        e = jackknife(lambda y: math.log(y[:, 1].var(axis=0, ddof=1).mean() / y[:, 0].var(axis=0, ddof=1).mean()), x)
        est.append(e.value)
        se.append(e.se)
    assert np.mean(est) == pytest.approx(math.log(2.25), abs=0.1)
    assert np.median(se) == pytest.approx(np.std(est), rel=0.3)


def test_bias_variance_recovers_a_known_bias():
    rng = np.random.default_rng(3)
    ref = rng.uniform(0.2, 1.0, (16, 16, 3))
    images = ref + 0.05 + rng.normal(0, 0.1, (64, 16, 16, 3))
    b2, var = bias_variance(images, ref)
    assert b2 == pytest.approx(0.05 ** 2, rel=0.15)
    assert var == pytest.approx(0.01, rel=0.05)
    unbiased = ref + rng.normal(0, 0.1, (64, 16, 16, 3))
    assert abs(bias_variance(unbiased, ref)[0]) < 0.05 ** 2 * 0.1


def test_bias_variance_removes_the_reference_noise():
    rng = np.random.default_rng(4)
    truth = np.full((32, 32, 1), 0.5)
    ref = truth + rng.normal(0, 0.05, truth.shape)  # a noisy reference of known variance
    images = truth + rng.normal(0, 0.02, (32, 32, 32, 1))
    b2_raw, _ = bias_variance(images, ref)
    b2, _ = bias_variance(images, ref, np.full(truth.shape, 0.05 ** 2))
    assert b2_raw == pytest.approx(0.05 ** 2, rel=0.15)
    assert abs(b2) < 0.05 ** 2 * 0.15


def test_fit_inverse_n_recovers_the_split():
    ns = [32, 128, 512, 1024]
    assert fit_inverse_n(ns, [3.0 / n + 0.002 for n in ns]) == pytest.approx((3.0, 0.002), rel=1e-9)
    with pytest.raises(ValueError):
        fit_inverse_n([32], [0.1])


def test_verdicts():
    assert verdict(2.5) == "held" and verdict(-2.5) == "not held" and verdict(1.0) == "not resolved"
    assert verdict(math.nan) == "not resolved"
    assert Estimate(1.0, 0.0, 3).z != Estimate(1.0, 0.0, 3).z  # nan: a zero se decides nothing
    assert combine(["held", "held"]) == "held"
    assert combine(["not held", "not resolved"]) == "not held"
    assert combine(["held", "not held"]) == "partly held"
    assert combine(["not resolved"]) == "not resolved"


def test_spearman_is_a_rank_statistic():
    x = np.random.default_rng(5).uniform(size=(8, 8))
    assert spearman(x, np.exp(5 * x)) == pytest.approx(1.0)
    assert spearman(x, -x) == pytest.approx(-1.0)
