"""Statistics for claims about methods (README, Method M12): paired differences, jackknife, verdicts.

Every run of an experiment is one seed, and all methods of an experiment
share their seeds (common random numbers: the same seed gives the same camera
rays, and direct light from the same streams). Per-seed differences between
two methods are therefore the quantity to test: their spread is the noise of
the *difference*, much smaller than the noise of either method, and an
unpaired test (two separate error bars) throws that away.

Statistics that are not a mean over seeds (a per-pixel variance over seeds,
a ratio of two such variances) get their standard error from the jackknife
over seeds (delete-one; Efron and Tibshirani 1993, ch. 11), which needs only
the per-seed images.

A claim "A < B" is *held* when z = mean(B - A) / se >= 2, *not held* when
z <= -2, and *not resolved* otherwise: the test cannot decide at this size.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

#: |z| at which a claim is decided (two standard errors: about 2.3% one-sided)
Z_DECIDE = 2.0


@dataclass(frozen=True)
class Estimate:
    """A statistic with its standard error over ``n`` seeds; ``z`` = value / se (nan if se = 0 or n < 2)."""

    value: float
    se: float
    n: int

    @property
    def z(self) -> float:
        return self.value / self.se if self.se > 0 and math.isfinite(self.se) else math.nan

    def text(self, fmt: str = ".3g") -> str:
        return f"{self.value:{fmt}} ± {self.se:{fmt}} (z = {self.z:+.1f}, n = {self.n})"


def mean_se(x) -> Estimate:
    """Mean of ``x`` [n] and its standard error sd / sqrt(n) (sd with ddof = 1)."""
    x = np.asarray(x, dtype=np.float64)
    n = x.size
    se = float(x.std(ddof=1) / math.sqrt(n)) if n > 1 else math.nan
    return Estimate(float(x.mean()) if n else math.nan, se, n)


def paired_difference(a: dict, b: dict) -> Estimate:
    """Mean over common seeds of ``b[s] - a[s]`` with its standard error.

    ``a``, ``b``: {seed: value}. Positive means a is lower than b; ``z`` >= 2
    decides "a < b". Seeds present in only one of them are left out (a failed run).
    """
    seeds = sorted(set(a) & set(b))
    return mean_se([float(b[s]) - float(a[s]) for s in seeds])


def jackknife(statistic: Callable[[np.ndarray], float], samples: np.ndarray) -> Estimate:
    """Delete-one jackknife of ``statistic(samples)`` over the first axis (seeds).

    ``samples``: [S, ...] per-seed data; ``statistic`` maps [S', ...] to a float.
    se^2 = (S - 1) / S * sum_i (theta_(i) - theta_(.))^2.
    """
    s = samples.shape[0]
    full = float(statistic(samples))
    if s < 3:
        return Estimate(full, math.nan, s)
    loo = np.array([statistic(np.delete(samples, i, axis=0)) for i in range(s)], dtype=np.float64)
    se = math.sqrt((s - 1) / s * float(((loo - loo.mean()) ** 2).sum()))
    return Estimate(full, se, s)


def verdict(z: float, z_decide: float = Z_DECIDE) -> str:
    """'held' (z >= z_decide), 'not held' (z <= -z_decide) or 'not resolved'."""
    if not math.isfinite(z):
        return "not resolved"
    return "held" if z >= z_decide else "not held" if z <= -z_decide else "not resolved"


def combine(verdicts: list[str]) -> str:
    """One verdict for a claim made of sub-claims: held if all held, not held if any is not held."""
    if verdicts and all(v == "held" for v in verdicts):
        return "held"
    if any(v == "not held" for v in verdicts):
        return "not held" if not any(v == "held" for v in verdicts) else "partly held"
    return "not resolved" if not any(v == "held" for v in verdicts) else "partly held (rest not resolved)"


def bias_variance(images: np.ndarray, reference: np.ndarray, reference_variance: np.ndarray | None = None
                  ) -> tuple[float, float]:
    """MSE split into (bias^2, variance), means over pixels (README, Method M12).

    ``images``: [S, H, W, C] per-seed renders; ``reference``: [H, W, C]; its
    own noise ``reference_variance`` [H, W, C] (variance of the reference's
    mean) is taken out of bias^2, as is the noise of the mean over seeds:
    E[(mean_S - ref)^2] = bias^2 + var / S + var_ref.
    """
    s = images.shape[0]
    mean = images.mean(axis=0, dtype=np.float64)
    var = images.var(axis=0, ddof=1, dtype=np.float64) if s > 1 else np.zeros_like(mean)
    sq = (mean - reference) ** 2 - var / s
    if reference_variance is not None:
        sq = sq - reference_variance
    return float(sq.mean()), float(var.mean())


def fit_inverse_n(ns, variances) -> tuple[float, float]:
    """Least-squares fit of Var(N) = a / N + b over ``ns`` [K] (K >= 2) with relative residuals (README, Method M3).

    The ILFR variance of a pixel at N reconstruction rays splits into a term
    falling as 1/N (the rays: the variance term V) and one that does not (the
    cached samples shared by all rays: the covariance term C); fitting the
    measured variance over several N splits it without the model's s_k^2.
    Returns (a, b): V at N is a / N, C is b.
    """
    n = np.asarray(ns, np.float64)
    v = np.asarray(variances, np.float64)
    if n.size < 2 or np.any(v <= 0):
        raise ValueError("fit_inverse_n needs >= 2 values of N with positive variances")
    X = np.stack([1 / n, np.ones_like(n)], axis=1) / v[:, None]
    coef, *_ = np.linalg.lstsq(X, np.ones_like(v), rcond=None)
    return float(coef[0]), float(coef[1])


def spearman(x: np.ndarray, y: np.ndarray) -> float:
    """Spearman rank correlation of two flattened maps (ties get average ranks)."""
    from scipy.stats import spearmanr

    r = spearmanr(np.ravel(x), np.ravel(y)).statistic
    return float(r)
