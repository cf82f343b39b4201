"""The views of a panel: linear images and false-colour maps, their formulas and shared colour scales.

Every panel of a page (a method, a sampler, a configuration point, an EXR, or
the reference) holds some of the views below, keyed by name; the viewer shows
the same view in every panel. RGB views (``image``, ``seed``, ``indirect``)
are linear radiance, shown at the page's exposure through the sRGB OETF
(:func:`reuse_torch.io.preview.tonemap_srgb`). Scalar views are [H, W] float
maps shown in false colour on one scale per view, shared by all panels (so a
colour means the same number everywhere; the colour bar gives the scale).

Error maps, per pixel, channel mean (``x`` the panel's image, ``y`` the
reference, ``eps`` = :data:`reuse_torch.metrics.RELMSE_EPS`)::

    relmse  = mean_c (x - y)^2 / (y^2 + eps)                      one image (compare)
    relmse  = mean_c [(xbar - y)^2 + (n-1)/n s^2] / (y^2 + eps)   over n seeds (experiments)
    abs     = mean_c |x - y|          (experiments: x = xbar, the mean over seeds)

with ``xbar`` the per-pixel mean over seeds and ``s^2`` the unbiased
per-pixel variance over seeds. The seed form is the per-pixel relative squared
error averaged over the seeds, ``(1/n) sum_s (x_s - y)^2 = (xbar - y)^2 +
(n-1)/n s^2``, so the map's mean over the pixels is the mean over seeds of the
runs' relMSE (the table's number).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..metrics import RELMSE_EPS


@dataclass(frozen=True)
class ViewSpec:
    """How a view is named, drawn and explained."""

    key: str
    title: str
    kind: str  # "rgb" (linear radiance, exposure applies) or "scalar" (false colour)
    description: str
    colormap: str = ""  # scalar views: a matplotlib colormap name
    scale: str = ""  # scalar views: "log" or "linear" (log falls back to linear for signed data)


#: every view a page can hold, in the order the viewer lists them
VIEWS: dict[str, ViewSpec] = {v.key: v for v in (
    ViewSpec("image", "image", "rgb", "the rendered image (experiments: the per-pixel mean over seeds)"),
    ViewSpec("seed", "one render", "rgb", "the image of one run (the point's first finished seed): its noise"),
    ViewSpec("indirect", "indirect", "rgb", "the indirect light alone (experiments: mean over seeds)"),
    ViewSpec("relmse", "relMSE", "scalar", "per-pixel relative squared error against the reference, "
             f"mean_c (x - y)^2 / (y^2 + {RELMSE_EPS:g}) (experiments: averaged over the seeds)", "inferno", "log"),
    ViewSpec("relmse_indirect", "relMSE (indirect)", "scalar", "relMSE of the indirect layer alone",
             "inferno", "log"),
    ViewSpec("abs", "|error|", "scalar", "per-pixel absolute error against the reference, mean_c |x - y| "
             "(experiments: of the mean over seeds, i.e. bias plus the noise left after averaging)", "inferno", "log"),
    ViewSpec("variance", "variance", "scalar", "per-pixel variance of the estimate, channel mean (experiments: "
             "over seeds, unbiased; a path-traced EXR's own layer: sample variance / spp)", "magma", "log"),
    ViewSpec("indirect_variance", "variance (indirect)", "scalar", "per-pixel variance over seeds of the "
             "indirect layer (channel mean)", "magma", "log"),
    ViewSpec("heuristic", "heuristic", "scalar", "the covariance heuristic H_p = sum_k (A_pk^2 - B_pk) "
             "(README, Method M4; mean over seeds)", "magma", "log"),
    ViewSpec("allocation", "allocation", "scalar", "stage-2 samples per pixel (mean over seeds)",
             "viridis", "linear"),
    ViewSpec("score", "score", "scalar", "the sampler's per-pixel score (mean over seeds)", "magma", "log"),
    ViewSpec("predicted_variance", "predicted variance", "scalar", "the variance the method predicts per pixel",
             "magma", "log"),
    ViewSpec("support", "support", "scalar", "fraction of reconstruction rays that found a disk", "viridis",
             "linear"),
    ViewSpec("V", "V_p", "scalar", "the variance term V_p of the split (README, Method M3)", "magma", "log"),
    ViewSpec("C", "C_p", "scalar", "the covariance term C_p of the split (README, Method M3)", "magma", "log"),
)}

#: statistic layers of an EXR shown as they are (channel mean of RGB ones)
STAT_LAYERS = ("variance", "indirect_variance", "heuristic", "allocation", "score", "predicted_variance",
               "support", "V", "C")
LOG_RANGE = 1e4  # a log scale spans at most this factor below its top
TOP_PERCENTILE = 99.5  # a log scale's top: so a few outliers do not wash out the map


def channel_mean(a: np.ndarray) -> np.ndarray:
    """[H, W, C] -> [H, W] float64 (mean over channels); [H, W] unchanged (as float64)."""
    a = np.asarray(a, dtype=np.float64)
    return a.mean(axis=2) if a.ndim == 3 else a


def relmse_map(x: np.ndarray, y: np.ndarray, variance: np.ndarray | None = None, n: int = 1) -> np.ndarray:
    """[H, W] per-pixel relMSE (module docstring); with ``variance`` (s^2, [H, W, 3]) over ``n`` seeds."""
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    se = (x - y) ** 2
    if variance is not None and n > 1:
        se = se + (n - 1) / n * np.asarray(variance, np.float64)
    return channel_mean(se / (y**2 + RELMSE_EPS))


def abs_map(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """[H, W] ``mean_c |x - y|``."""
    return channel_mean(np.abs(np.asarray(x, np.float64) - np.asarray(y, np.float64)))


def shared_scale(spec: ViewSpec, maps: list[np.ndarray]) -> dict:
    """One colour scale for a scalar view over all panels: ``{scale, vmin, vmax}``.

    ``log`` (non-negative data with a positive value): ``vmax`` is the
    :data:`TOP_PERCENTILE` percentile of the positive values of all panels,
    ``vmin = max(smallest positive value, vmax / LOG_RANGE)``; values at or
    below ``vmin`` (zeros included) take the lowest colour. ``linear`` (and
    log views with signed or all-zero data): ``[min, max]`` of all panels,
    ``vmin = 0`` for non-negative data; a constant map gets ``[v - 1, v + 1]``
    around 0 or ``[0, v]``.
    """
    values = np.concatenate([np.asarray(m, np.float64).ravel() for m in maps]) if maps else np.zeros(1)
    lo, hi = float(values.min()), float(values.max())
    positive = values[values > 0]
    if spec.scale == "log" and lo >= 0 and positive.size:
        vmax = float(np.percentile(positive, TOP_PERCENTILE))
        vmin = max(float(positive.min()), vmax / LOG_RANGE)
        if not vmax > vmin:
            vmin = vmax / 10.0
        return {"scale": "log", "vmin": vmin, "vmax": vmax}
    vmin = 0.0 if lo >= 0 else lo
    vmax = hi
    if not vmax > vmin:
        vmin, vmax = (vmin, vmin + 1.0) if vmin == 0 else (min(0.0, vmin), max(0.0, vmax))
        if vmax == vmin:
            vmin, vmax = vmin - 1.0, vmin + 1.0
    return {"scale": "linear", "vmin": vmin, "vmax": vmax}


def colour_index(v: np.ndarray, scale: dict) -> np.ndarray:
    """The colormap entry (0..255) of each value, as the viewer computes it::

        t = (f(v) - f(vmin)) / (f(vmax) - f(vmin)), clamped to [0, 1];  f = log10 (log) or identity
        index = floor(255 t + 1/2)

    (log: values <= 0 take index 0). Used by the tests to check the viewer's colours.
    """
    v = np.asarray(v, np.float64)
    lo, hi = scale["vmin"], scale["vmax"]
    if scale["scale"] == "log":
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (np.log10(np.where(v > 0, v, lo)) - math.log10(lo)) / (math.log10(hi) - math.log10(lo))
    else:
        t = (v - lo) / (hi - lo)
    return np.floor(255.0 * np.clip(t, 0.0, 1.0) + 0.5).astype(np.int64)


def colormap_table(name: str) -> str:
    """A matplotlib colormap as 256 RGB triples, hex (``"000004010005..."``, 1536 characters)."""
    from matplotlib import colormaps

    rgb = colormaps[name](np.linspace(0.0, 1.0, 256))[:, :3]
    return np.floor(rgb * 255.0 + 0.5).astype(np.uint8).tobytes().hex()
