"""The film: per-pixel accumulation of samples and the :class:`Render` every method returns.

Shared by all rendering methods: named image layers built from per-pixel
arrays, float64 sums in a fixed order (bitwise independent of how pixels are
chunked), and the policy for non-finite samples (zeroed and counted, never
allowed to poison a pixel).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
import torch


@dataclass
class Render:
    """A rendered result: named layers [H, W, 3] float64 plus metadata."""

    layers: dict[str, torch.Tensor]
    metadata: dict

    @property
    def image(self) -> torch.Tensor:
        return self.layers["image"]


def image_layers(camera, **per_pixel: np.ndarray) -> dict[str, torch.Tensor]:
    """Named layers [H, W, ...] float64 from per-pixel arrays [P, ...] (row-major pixels)."""
    return {k: torch.from_numpy(np.ascontiguousarray(v, np.float64)).reshape(camera.height, camera.width, *np.shape(v)[1:])
            for k, v in per_pixel.items()}


def zero_nonfinite(*values: torch.Tensor) -> tuple[torch.Tensor, int]:
    """[R] bool mask of samples whose values are all finite, and the count of the others.

    Callers zero the non-finite samples (rather than let one NaN poison a pixel) and report the count.
    """
    ok = torch.ones(len(values[0]), dtype=torch.bool)
    for v in values:
        ok &= torch.isfinite(v).all(dim=-1)
    return ok, int((~ok).sum())


class PixelAccumulator:
    """Per-pixel float64 sums of samples, in an order that does not depend on chunking.

    Samples of one pixel always arrive in one chunk as a [pixels, spp, C]
    block and are summed sequentially over spp, so the result is bitwise
    independent of the chunk size.
    """

    def __init__(self, num_pixels: int, names: tuple[str, ...]):
        self.sum = {k: torch.zeros(num_pixels, 3, dtype=torch.float64) for k in names}
        self.sum_sq = torch.zeros(num_pixels, 3, dtype=torch.float64)

    def add(self, pixels: torch.Tensor, values: dict[str, torch.Tensor], spp: int, squared_of: str) -> None:
        for k, v in values.items():
            self.sum[k][pixels] = sum_samples(v.reshape(len(pixels), spp, 3))
        self.sum_sq[pixels] = sum_samples(values[squared_of].reshape(len(pixels), spp, 3) ** 2)


def sum_samples(block: torch.Tensor) -> torch.Tensor:
    """[P, C] float64 sums over the sample axis of block [P, S, C], sequential in s.

    The order of additions is fixed per pixel, so the sums do not depend on how
    many pixels a chunk holds (a library reduction may change its order with the shape).
    Each pixel's sums are 0.0 + x_0 + x_1 + ... in float64, computed in parallel over
    pixels (:func:`_sum_sequential`): as a torch loop over s, they took about 20 ns per
    ILFR reconstruction ray on one thread (README, Method M13, "serial steps").
    """
    values = block.detach().numpy()
    out = np.empty((values.shape[0], values.shape[2]), np.float64)
    _sum_sequential(values, out)
    return torch.from_numpy(out)


@numba.njit(parallel=True, cache=True)
def _sum_sequential(values, out):
    """out [P, C] = sum over s of values [P, S, C] (any real dtype), each pixel's from 0.0 in order of s, in float64."""
    for p in numba.prange(values.shape[0]):
        for c in range(values.shape[2]):
            out[p, c] = 0.0
        for s in range(values.shape[1]):
            for c in range(values.shape[2]):
                out[p, c] += np.float64(values[p, s, c])


def pixel_sum(pixel: np.ndarray, values: np.ndarray, num_pixels: int) -> np.ndarray:
    """Per-pixel float64 sums [P, ...] of per-sample ``values`` [S, ...] owned by ``pixel`` [S] (empty S gives 0s)."""
    v = np.asarray(values, np.float64)
    flat = v.reshape(len(v), int(np.prod(v.shape[1:])))
    out = np.stack([np.bincount(pixel, flat[:, c], minlength=num_pixels) for c in range(flat.shape[1])], 1)
    return out.astype(np.float64, copy=False).reshape((num_pixels,) + v.shape[1:])


def pixel_chunks(num_pixels: int, spp: int, rays_per_chunk: int):
    """Consecutive pixel ranges whose spp samples make about ``rays_per_chunk`` rays."""
    step = max(1, rays_per_chunk // max(spp, 1))
    for start in range(0, num_pixels, step):
        yield torch.arange(start, min(num_pixels, start + step), dtype=torch.int64)
