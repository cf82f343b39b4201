"""8-bit PNG previews of linear renders, and :func:`save_image`, the one call integrators use.

Display encoding is the sRGB OETF (IEC 61966-2-1; pbrt-v4 ``LinearToSRGB``):

    srgb(x) = 12.92 x                    if x <= 0.0031308
              1.055 x^(1/2.4) - 0.055    otherwise

applied to ``clamp(x * 2^exposure, 0, 1)``, then ``floor(255 srgb + 1/2)``.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import skimage.io
import torch

from .atomic import atomic_path
from .exr import MAIN_LAYER, write_exr

ArrayLike = torch.Tensor | np.ndarray


def _f64(x: ArrayLike) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().to(torch.float64).numpy()
    return np.asarray(x, dtype=np.float64)


def _check_finite(a: np.ndarray, what: str) -> None:
    bad = ~np.isfinite(a)
    if bad.any():
        raise ValueError(f"{what}: {int(bad.sum())} non-finite values (NaN/Inf) in the image")


def srgb_oetf(x: np.ndarray) -> np.ndarray:
    """sRGB encode linear ``x`` in [0, 1] (float64, any shape); formula in the module docstring."""
    x = np.asarray(x, dtype=np.float64)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(np.maximum(x, 0.0031308), 1.0 / 2.4) - 0.055)


def tonemap_srgb(img: ArrayLike, exposure: float = 0.0) -> np.ndarray:
    """Linear [H, W, 3] -> uint8 [H, W, 3]: ``x * 2^exposure``, clamp to [0, 1], sRGB OETF, round.

    Raises ``ValueError`` on NaN/Inf (they would otherwise silently clamp to a colour).
    """
    a = _f64(img)
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"tonemap_srgb: expected [H, W, 3], got {a.shape}")
    _check_finite(a, "tonemap_srgb")
    v = srgb_oetf(np.clip(a * 2.0**exposure, 0.0, 1.0))
    return np.floor(v * 255.0 + 0.5).astype(np.uint8)


def write_png(path: str | os.PathLike, img: ArrayLike, exposure: float = 0.0) -> Path:
    """Atomically write the sRGB preview (:func:`tonemap_srgb`) of linear [H, W, 3] ``img``."""
    u8 = tonemap_srgb(img, exposure)
    with atomic_path(path) as tmp:
        skimage.io.imsave(tmp, u8, check_contrast=False)
    return Path(path)


def _colormap(t: np.ndarray) -> np.ndarray:
    """[H, W] in [0, 1] -> float [H, W, 3]: matplotlib 'inferno' if available, else grayscale."""
    try:
        from matplotlib import colormaps

        return colormaps["inferno"](t)[..., :3]
    except ImportError:
        return np.repeat(t[..., None], 3, axis=2)


def write_false_color_png(
    path: str | os.PathLike, scalar_map: ArrayLike, vmax: float | None = None, vmin: float = 0.0,
    colorbar: bool = False, label: str = "",
) -> float:
    """Atomically write a false-colour PNG of ``scalar_map`` [H, W]; return the ``vmax`` used.

    ``t = clamp((v - vmin) / (vmax - vmin), 0, 1)`` through 'inferno' (perceptually
    uniform; grayscale without matplotlib). ``vmax`` defaults to the 99th percentile
    so a few outliers do not wash out the map. Raises ``ValueError`` on NaN/Inf.
    With ``colorbar`` a labelled scale (``label``, vmin .. vmax) is drawn under
    the map, and a map narrower than :data:`COLORBAR_MIN_WIDTH` is magnified
    by an integer factor (nearest neighbour) so the scale's numbers fit.
    """
    a = _f64(scalar_map)
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[..., 0]
    if a.ndim != 2:
        raise ValueError(f"write_false_color_png: expected [H, W], got {a.shape}")
    _check_finite(a, "write_false_color_png")
    vmax = float(np.percentile(a, 99.0)) if vmax is None else float(vmax)
    span = vmax - vmin if vmax > vmin else 1.0
    rgb = _colormap(np.clip((a - vmin) / span, 0.0, 1.0))
    u8 = np.floor(rgb * 255.0 + 0.5).astype(np.uint8)
    if colorbar:
        k = max(1, -(-COLORBAR_MIN_WIDTH // u8.shape[1]))
        u8 = np.repeat(np.repeat(u8, k, axis=0), k, axis=1)
        u8 = np.concatenate([u8, _colorbar(u8.shape[1], vmin, vmin + span, label)], axis=0)
    with atomic_path(path) as tmp:
        skimage.io.imsave(tmp, u8, check_contrast=False)
    return vmax


#: the narrowest false-colour preview with a colour bar (narrower maps are magnified)
COLORBAR_MIN_WIDTH = 256
COLORBAR_HEIGHT = 56


def _colorbar(width: int, vmin: float, vmax: float, label: str) -> np.ndarray:
    """[COLORBAR_HEIGHT, width, 3] uint8: the 'inferno' scale from vmin to vmax with its numbers and label."""
    from matplotlib import colormaps
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure

    dpi = 100
    fig = Figure(figsize=(width / dpi, COLORBAR_HEIGHT / dpi), dpi=dpi, facecolor="white")
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0.08, 0.42, 0.84, 0.22))
    bar = fig.colorbar(ScalarMappable(Normalize(vmin, vmax), colormaps["inferno"]), cax=ax, orientation="horizontal")
    bar.ax.tick_params(labelsize=7, length=2, pad=1)
    bar.ax.xaxis.get_offset_text().set_fontsize(7)
    bar.ax.xaxis.get_offset_text().set_position((1.05, 0))
    if label:
        fig.text(0.02, 0.96, label, fontsize=7, va="top", ha="left")
    canvas.draw()
    img = np.asarray(canvas.buffer_rgba())[..., :3]
    return np.ascontiguousarray(img[:COLORBAR_HEIGHT, :width])


def nonfinite_counts(layers: Mapping[str, ArrayLike], dtype=np.float32) -> dict[str, int]:
    """Values per layer that are NaN/Inf, or overflow ``dtype`` (what an EXR stores), for the layers that have any."""
    out = {}
    for k, v in layers.items():
        with np.errstate(over="ignore"):
            n = int((~np.isfinite(_f64(v).astype(dtype))).sum())
        if n:
            out[k] = n
    return out


#: layers holding statistics rather than radiance: previewed in false colour
FALSE_COLOR_LAYERS = ("variance", "indirect_variance", "V", "C", "predicted_variance", "heuristic", "support", "allocation", "score")


def save_image(
    path_without_suffix: str | os.PathLike,
    layers: Mapping[str, ArrayLike],
    metadata: Mapping[str, Any] | None = None,
    exposure: float = 0.0,
    half: bool = False,
    false_color: tuple[str, ...] = FALSE_COLOR_LAYERS,
    allow_nonfinite: bool = False,
) -> list[Path]:
    """Write ``<p>.exr`` (all layers + metadata, :func:`write_exr`) and a PNG per layer.

    The main layer (``""``/``"rgb"``, else the first layer) goes to ``<p>.png``, every
    other layer to ``<p>.<layer>.png``; [H, W] layers, and RGB layers named in
    ``false_color`` (variances, not radiance: their channel mean), use
    :func:`write_false_color_png`.
    The suffix is appended (not substituted), so ``p = "out/cbox_1.5"`` is fine.
    The EXR is written first, so NaN/Inf pixels raise before any file is created;
    with ``allow_nonfinite`` they are written as they are into the EXR (the
    caller says so: :func:`nonfinite_counts`) and shown as 0 in the previews.
    Returns the written paths, EXR first.
    """
    base = str(path_without_suffix)
    out = [write_exr(base + ".exr", layers, metadata, half=half, allow_nonfinite=allow_nonfinite)]
    if allow_nonfinite:
        layers = {k: np.nan_to_num(_f64(v), nan=0.0, posinf=0.0, neginf=0.0) for k, v in layers.items()}
    names = list(layers)
    main = next((n for n in names if n in ("", MAIN_LAYER)), names[0])
    for name in names:
        png = Path(base + ".png" if name == main else f"{base}.{name}.png")
        img = _f64(layers[name])
        if img.ndim == 3 and (img.shape[2] == 1 or name in false_color):
            img = img.mean(axis=2)
        if img.ndim == 2:
            rgb_mean = np.ndim(layers[name]) == 3 and np.shape(layers[name])[2] == 3
            write_false_color_png(png, img, colorbar=True, label=f"{name} (mean of R, G, B)" if rgb_mean else name)
        else:
            write_png(png, img, exposure)
        out.append(png)
    return out
