"""Image error metrics and running moments, in float64 (FLIP: float32 inside its library).

Inputs (torch tensors or numpy arrays, typically [H, W, 3] with ``x`` the
estimate and ``y`` the reference) are converted to float64 *before* any
arithmetic, so float32 renders do not lose the error to cancellation.

relMSE (relative MSE as used in the adaptive-sampling/denoising literature,
e.g. Rousselle et al. 2011; here with eps = 1e-2)::

    relmse(x, y) = mean((x - y)^2 / (y^2 + eps)),  eps = 1e-2

Write :data:`RELMSE_FORMULA` next to any reported relMSE number.

SSIM and PSNR compare the images as the PNG preview shows them
(:func:`reuse_torch.io.preview.tonemap_srgb` at exposure 0, before 8-bit rounding),
per channel::

    D(x) = srgb_oetf(clamp(x, 0, 1))   (IEC 61966-2-1), in [0, 1]

so their data range (SSIM's L, PSNR's peak) is 1 whatever the scene; radiance
above 1 saturates there, and only FLIP (HDR mode), MSE and relMSE see it.
FLIP takes the linear radiance itself (HDR-FLIP).
:data:`IMAGE_METRICS` names them all.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable

import flip_evaluator
import numpy as np
import torch
from skimage.metrics import structural_similarity

from .io.preview import srgb_oetf


class UndefinedMetric(ValueError):
    """The metric has no value for this reference (FLIP of a black reference): not applicable, not a failure."""

RELMSE_EPS = 1e-2
RELMSE_FORMULA = "mean((x - y)^2 / (y^2 + 1e-2))"
SSIM_K1, SSIM_K2, SSIM_SIGMA = 0.01, 0.03, 1.5  # Wang et al. 2004: K1, K2, Gaussian window sigma
FLIP_PPD = 0.7 * (3840 / 0.7) * math.pi / 180  # 67.02 px/degree: 0.7 m from a 0.7 m wide 3840-pixel monitor (FLIP's default)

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


def _rgb(fn: str, x: ArrayLike, y: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_pair`, and both [H, W, 3]."""
    a, b = _pair(fn, x, y)
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"{fn}: expected [H, W, 3] images, got {a.shape}")
    return a, b


def _display(v: np.ndarray) -> np.ndarray:
    """``D(v) = srgb_oetf(clamp(v, 0, 1))``, the preview's display values (module docstring)."""
    return srgb_oetf(np.clip(v, 0.0, 1.0))


def ssim(x: ArrayLike, y: ArrayLike) -> float:
    """Mean structural similarity (Wang et al. 2004, IEEE TIP 13(4)) of the display values ``D(x)``, ``D(y)``.

    Per channel, local statistics under an 11 x 11 Gaussian window (sigma 1.5, population
    moments), with ``C1 = (K1 L)^2``, ``C2 = (K2 L)^2``, ``K1 = 0.01``, ``K2 = 0.03``, ``L = 1``::

        SSIM = (2 mu_x mu_y + C1) (2 sigma_xy + C2) / ((mu_x^2 + mu_y^2 + C1) (sigma_x^2 + sigma_y^2 + C2))

    averaged over the pixels at least 5 from the border, then over the 3 channels
    (``skimage.metrics.structural_similarity`` with the paper's settings, float64).
    1 for identical images; needs H, W >= 11.
    """
    a, b = _rgb("ssim", x, y)
    if min(a.shape[:2]) < 11:
        raise ValueError(f"ssim: needs H, W >= 11 (the 11 x 11 window), got {a.shape}")
    return float(structural_similarity(
        _display(a), _display(b), data_range=1.0, channel_axis=2, gaussian_weights=True,
        sigma=SSIM_SIGMA, use_sample_covariance=False, K1=SSIM_K1, K2=SSIM_K2,
    ))


def psnr(x: ArrayLike, y: ArrayLike) -> float:
    """Peak signal-to-noise ratio in dB of the display values, peak 1 (display white), any shape::

        PSNR = 10 log10(1 / mean((D(x) - D(y))^2)),   inf if D(x) == D(y)

    (e.g. Huynh-Thu & Ghanbari 2008, Electronics Letters 44(13)). The peak is fixed rather than
    max(y): on linear radiance that would be the emitter's value, so the score would move with
    whether a light is in frame.
    """
    a, b = _pair("psnr", x, y)
    e = float(np.mean((_display(a) - _display(b)) ** 2))
    return math.inf if e == 0.0 else -10.0 * math.log10(e)


def flip(x: ArrayLike, y: ArrayLike, ppd: float = FLIP_PPD) -> float:
    """Mean HDR-FLIP error of estimate ``x`` against reference ``y`` (linear RGB), in [0, 1], 0 if identical.

    FLIP (Andersson et al. 2020, Proc. ACM CGIT 3(2)) is a per-pixel perceptual difference of
    LDR images viewed at ``ppd`` pixels per degree (default :data:`FLIP_PPD`). HDR-FLIP
    (Andersson et al. 2021, Eurographics short papers) suits linear renders: both images are
    exposed by ``2^c`` and ACES tone-mapped for ``c`` in ``max(2, ceil(c_max - c_min))`` equal
    steps over ``[c_min, c_max] = [log2(t / Y_max), log2(t / Y_median)]`` (luminances Y of the
    reference; t the ACES input that maps to 0.85); LDR-FLIP runs at each exposure and the
    per-pixel maximum is kept. Returned: the mean of that map, in float64 (NVIDIA's
    ``flip-evaluator`` computes in float32). LDR mode would take [0, 1] sRGB images at a
    single exposure, clipping the highlights.

    Negative values (which reconstructions can produce) are clamped to 0. A black reference
    (max luminance <= 2^-20) has no exposure range: :class:`UndefinedMetric` (the library would exit the process).
    """
    a, b = _rgb("flip", x, y)
    a, b = np.maximum(a, 0.0), np.maximum(b, 0.0)
    if float((b @ np.array([0.2126, 0.7152, 0.0722])).max()) <= 2.0**-20:  # Rec. 709 luminance
        raise UndefinedMetric("flip: the reference is black (max luminance <= 2^-20); HDR-FLIP has no exposure range")
    if not ppd > 0:
        raise ValueError(f"flip: ppd must be > 0, got {ppd}")
    err, _, _ = flip_evaluator.evaluate(
        np.ascontiguousarray(b, dtype=np.float32), np.ascontiguousarray(a, dtype=np.float32), "HDR",
        applyMagma=False, computeMeanError=False, parameters={"ppd": float(ppd)},
    )
    return float(np.mean(err, dtype=np.float64))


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


IMAGE_METRICS: dict[str, Callable[[ArrayLike, ArrayLike], float]] = {
    "mse": mse, "rmse": rmse, "relmse": relmse, "ssim": ssim, "psnr": psnr, "flip": flip,
}
"""Image metrics by name, each ``f(estimate, reference) -> float``: the harness looks metrics up here."""
