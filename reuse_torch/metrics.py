"""Image error metrics and running moments, all in float64.

Inputs (torch tensors or numpy arrays, typically [H, W, 3] with ``x`` the
estimate and ``y`` the reference) are converted to float64 *before* any
arithmetic, so float32 renders do not lose the error to cancellation.

relMSE (relative MSE as used in the adaptive-sampling/denoising literature,
e.g. Rousselle et al. 2011; here with eps = 1e-2)::

    relmse(x, y) = mean((x - y)^2 / (y^2 + eps)),  eps = 1e-2

Write :data:`RELMSE_FORMULA` next to any reported relMSE number.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np
import torch

RELMSE_EPS = 1e-2
RELMSE_FORMULA = "mean((x - y)^2 / (y^2 + 1e-2))"

ArrayLike = torch.Tensor | np.ndarray


def as_float64(v: ArrayLike | float | Iterable[float], name: str = "input") -> np.ndarray:
    """Tensor/array/sequence -> float64 numpy array (a copy for tensors)."""
    if isinstance(v, torch.Tensor):
        return v.detach().cpu().to(torch.float64).numpy()
    return np.asarray(v, dtype=np.float64)


def _pair(fn: str, x: ArrayLike, y: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """float64 copies of ``x``, ``y``; ValueError on shape mismatch, empty or non-finite input."""
    a, b = as_float64(x), as_float64(y)
    if a.shape != b.shape:
        raise ValueError(f"{fn}: shape mismatch, x (estimate) {a.shape} vs y (reference) {b.shape}")
    if a.size == 0:
        raise ValueError(f"{fn}: empty inputs")
    for arg, v in (("x (estimate)", a), ("y (reference)", b)):
        bad = int((~np.isfinite(v)).sum())
        if bad:
            raise ValueError(f"{fn}: argument {arg} has {bad} non-finite values (NaN/Inf)")
    return a, b


def mse(x: ArrayLike, y: ArrayLike) -> float:
    """Mean squared error ``mean((x - y)^2)`` over all elements of [H, W, C] (any shape)."""
    a, b = _pair("mse", x, y)
    return float(np.mean((a - b) ** 2))


def rmse(x: ArrayLike, y: ArrayLike) -> float:
    """Root mean squared error ``sqrt(mean((x - y)^2))``."""
    a, b = _pair("rmse", x, y)
    return math.sqrt(float(np.mean((a - b) ** 2)))


def relmse(x: ArrayLike, y: ArrayLike, eps: float = RELMSE_EPS) -> float:
    """Relative MSE ``mean((x - y)^2 / (y^2 + eps))``, ``y`` the reference (see :data:`RELMSE_FORMULA`)."""
    a, b = _pair("relmse", x, y)
    return float(np.mean((a - b) ** 2 / (b**2 + eps)))


def per_pixel_error(x: ArrayLike, y: ArrayLike, metric: str = "relse", eps: float = RELMSE_EPS) -> np.ndarray:
    """Per-pixel error map, float64 [H, W] (channel mean for [H, W, C] inputs).

    ``metric``: ``"se"`` = (x - y)^2, ``"relse"`` = (x - y)^2 / (y^2 + eps), ``"abs"`` = |x - y|.
    So ``per_pixel_error(x, y, "se").mean() == mse(x, y)`` and likewise for relse/relmse.
    """
    a, b = _pair("per_pixel_error", x, y)
    d = a - b
    if metric == "se":
        e = d**2
    elif metric == "relse":
        e = d**2 / (b**2 + eps)
    elif metric == "abs":
        e = np.abs(d)
    else:
        raise ValueError(f"per_pixel_error: unknown metric {metric!r} (se, relse, abs)")
    return e.mean(axis=2) if e.ndim == 3 else e


def mean_and_stderr(values: ArrayLike | Iterable[float]) -> tuple[float, float]:
    """Sample mean and its standard error ``std(values, ddof=1) / sqrt(n)`` of a 1-D sample.

    For ``n == 1`` the standard error is undefined and returned as ``nan`` (not 0,
    which would claim a perfectly certain estimate). Raises on empty/non-finite input.
    """
    v = as_float64(values).ravel()
    if v.size == 0:
        raise ValueError("mean_and_stderr: empty input")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"mean_and_stderr: {int((~np.isfinite(v)).sum())} non-finite values")
    if v.size == 1:
        return float(v[0]), math.nan
    return float(v.mean()), float(v.std(ddof=1) / math.sqrt(v.size))


class RunningMoments:
    """Streaming mean/variance in float64, element-wise over samples of a fixed shape.

    ``add`` is Welford's update (Welford 1962; Knuth TAOCP vol. 2, 4.2.2)::

        n += 1;  d = x - mean;  mean += d / n;  M2 += d * (x - mean)

    ``merge``/``add_batch`` use Chan, Golub & LeVeque (1979) for sets A, B::

        n = nA + nB;  d = meanB - meanA
        mean = meanA + d * nB / n;  M2 = M2A + M2B + d^2 * nA * nB / n

    Both work on deviations from the mean, so a large common offset (1e9 + noise)
    does not cancel the variance the way ``E[x^2] - E[x]^2`` would. On top of that
    the moments are kept for ``x - K`` with ``K`` the first sample ("shifted data",
    Chan et al. 1983), so the running mean holds only the small deviations and its
    rounding does not grow with the offset.
    The sample shape (scalar, or e.g. [H, W, 3] for per-pixel variance) is fixed
    by the first sample.
    """

    def __init__(self) -> None:
        self.count: int = 0
        self._shift: np.ndarray | None = None  # K
        self._mean: np.ndarray | None = None  # mean of x - K
        self._m2: np.ndarray | None = None  # sum of squared deviations from the mean

    def _check(self, v: np.ndarray, shape: tuple[int, ...], what: str) -> None:
        if not np.all(np.isfinite(v)):
            raise ValueError(f"RunningMoments.{what}: {int((~np.isfinite(v)).sum())} non-finite values")
        if self._mean is not None and shape != self._mean.shape:
            raise ValueError(f"RunningMoments.{what}: sample shape {shape} != {self._mean.shape}")

    def add(self, x: ArrayLike | float) -> "RunningMoments":
        """Add one sample ``x`` (scalar or array of the sample shape); returns ``self``."""
        v = as_float64(x)
        self._check(v, v.shape, "add")
        if self._mean is None:
            self.count, self._shift = 1, v.copy()
            self._mean, self._m2 = np.zeros_like(v), np.zeros_like(v)
            return self
        v = v - self._shift
        self.count += 1
        d = v - self._mean
        self._mean = self._mean + d / self.count
        self._m2 = self._m2 + d * (v - self._mean)
        return self

    def add_batch(self, xs: ArrayLike | Iterable[float]) -> "RunningMoments":
        """Add samples ``xs`` [N, *sample_shape] (two-pass moments of the batch, then Chan merge)."""
        v = as_float64(xs)
        if v.ndim == 0:
            raise ValueError("RunningMoments.add_batch: expected [N, ...], got a scalar")
        if v.shape[0] == 0:
            return self
        self._check(v, v.shape[1:], "add_batch")
        other = RunningMoments()
        other.count, other._shift = v.shape[0], v[0].copy()
        s = v - other._shift
        other._mean = s.mean(axis=0)
        other._m2 = ((s - other._mean) ** 2).sum(axis=0)
        return self.merge(other)

    def merge(self, other: "RunningMoments") -> "RunningMoments":
        """Fold ``other`` into ``self`` (Chan et al. parallel formula); returns ``self``."""
        if other.count == 0:
            return self
        if self.count == 0:
            self.count = other.count
            self._shift, self._mean, self._m2 = other._shift.copy(), other._mean.copy(), other._m2.copy()
            return self
        if other._mean.shape != self._mean.shape:
            raise ValueError(f"RunningMoments.merge: shape {other._mean.shape} != {self._mean.shape}")
        na, nb = self.count, other.count
        n = na + nb
        d = (other._shift - self._shift) + other._mean - self._mean  # meanB - meanA
        self._mean = self._mean + d * (nb / n)
        self._m2 = self._m2 + other._m2 + d**2 * (na * nb / n)
        self.count = n
        return self

    @property
    def mean(self) -> float | np.ndarray:
        """Running mean (float for scalar samples); ``nan`` before any sample."""
        if self._mean is None:
            return math.nan
        m = self._shift + self._mean
        return float(m) if m.ndim == 0 else m

    def variance(self, ddof: int = 1) -> float | np.ndarray:
        """``M2 / (n - ddof)``; ``nan`` where ``n <= ddof`` (e.g. a single sample with ddof=1)."""
        if self._m2 is None:
            return math.nan
        v = self._m2 / (self.count - ddof) if self.count > ddof else np.full_like(self._m2, math.nan)
        return float(v) if v.ndim == 0 else v

    def std(self, ddof: int = 1) -> float | np.ndarray:
        """``sqrt(variance(ddof))``."""
        v = np.sqrt(self.variance(ddof))
        return float(v) if np.ndim(v) == 0 else v

    def __repr__(self) -> str:
        return f"RunningMoments(count={self.count}, shape={None if self._mean is None else self._mean.shape})"
