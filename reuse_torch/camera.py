"""Pinhole camera: right-handed world, image x to the right, y down, pixel (0, 0) top-left.

Rays go through ``pixel + jitter`` with the jitter uniform in [0, 1)^2, i.e. a
box pixel filter (pbrt-v4 section 5.4 with a box filter of radius 0.5).

The camera's checks are scale-free: every tolerance is relative to the
camera's own vectors, so a camera is valid (or not) whatever the unit of
length. The bounds that float32 ray tracing sets on coordinates are the
scene's (:data:`reuse_torch.scene.scene.MAX_COORDINATE`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
import torch

from .errors import SceneError
from .numba_math import norm3
from .params import kind

#: the largest image side in pixels (a width or height above it is a typo, not a render)
MAX_RESOLUTION = 16384
#: target and origin closer than this times their size give no view direction
SAME_POINT_RTOL = 1e-12
#: up closer to the view direction than this (sine of the angle) gives no image orientation
PARALLEL_SIN = 1e-6


def resolution_problem(v) -> str | None:
    """Why ``v`` is not a valid image width or height (a positive integer <= MAX_RESOLUTION), or None."""
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)):
        return f"expected a positive integer, got {kind(v)}"
    if v < 1:
        return f"expected a positive integer, got {v}"
    if v > MAX_RESOLUTION:
        return f"must be <= {MAX_RESOLUTION} pixels, got {v}"
    return None


def unit(v: np.ndarray) -> np.ndarray | None:
    """``v / |v|`` computed without over- or underflow of ``|v|^2`` (any finite scale), None for zero."""
    m = float(np.max(np.abs(v)))
    if m == 0.0 or not math.isfinite(m):
        return None
    w = v / m
    return w / np.linalg.norm(w)


@dataclass(frozen=True)
class Camera:
    origin: tuple[float, float, float]
    target: tuple[float, float, float]
    up: tuple[float, float, float]
    fov_y_deg: float
    width: int
    height: int

    def validate(self, source: str = "<builtin>") -> "Camera":
        """Raise :class:`SceneError` naming the field for a degenerate camera.

        Scale-free: ``target`` equals ``origin`` when ``|target - origin| <=
        SAME_POINT_RTOL * max(|origin|, |target|)`` (so a camera 1e-30 or 1e30
        across is as valid as one 1 across), and ``up`` is parallel to the view
        direction when the sine of their angle is below ``PARALLEL_SIN``.
        """
        o, t, u = (np.asarray(x, np.float64) for x in (self.origin, self.target, self.up))
        for name, v in (("origin", o), ("target", t), ("up", u)):
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise SceneError(source, f"camera.{name}", "expected 3 finite numbers")
        size = max(float(np.max(np.abs(o))), float(np.max(np.abs(t))))
        o_s, t_s = (o / size, t / size) if size > 0 else (o, t)  # in units of the camera's size: no overflow
        fwd = t_s - o_s
        if size == 0 or np.linalg.norm(fwd) <= SAME_POINT_RTOL * max(np.linalg.norm(o_s), np.linalg.norm(t_s)):
            raise SceneError(source, "camera.target",
                             f"target equals origin (to a relative {SAME_POINT_RTOL:g}): no view direction")
        if not np.any(u != 0):
            raise SceneError(source, "camera.up", "up is the zero vector")
        sin = np.linalg.norm(np.cross(unit(fwd), unit(u)))
        if sin < PARALLEL_SIN:
            raise SceneError(source, "camera.up", "up is parallel to the view direction")
        if isinstance(self.fov_y_deg, bool) or not isinstance(self.fov_y_deg, (int, float, np.floating, np.integer)):
            raise SceneError(source, "camera.fov_y_deg", f"expected a number, got {kind(self.fov_y_deg)}")
        if not (math.isfinite(self.fov_y_deg) and 0.0 < self.fov_y_deg < 180.0):
            raise SceneError(source, "camera.fov_y_deg", f"must be in (0, 180) degrees, got {self.fov_y_deg}")
        for name in ("width", "height"):
            problem = resolution_problem(getattr(self, name))
            if problem:
                raise SceneError(source, f"camera.{name}", problem)
        return self

    def with_resolution(self, width: int, height: int) -> "Camera":
        """The same camera with another image size; :class:`SceneError` at ``camera.width (override)``
        (or height) for a size that is not a positive integer <= MAX_RESOLUTION."""
        for name, v in (("width", width), ("height", height)):
            problem = resolution_problem(v)
            if problem:
                raise SceneError(None, f"camera.{name} (override)", problem)
        return Camera(self.origin, self.target, self.up, self.fov_y_deg, int(width), int(height))

    @property
    def num_pixels(self) -> int:
        return self.width * self.height

    def frame(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Orthonormal (right, up, forward) in world space, float64."""
        o, t, u = (np.asarray(x, np.float64) for x in (self.origin, self.target, self.up))
        size = max(float(np.max(np.abs(o))), float(np.max(np.abs(t))))
        fwd = unit(t / size - o / size)  # scale-free (see validate)
        right = unit(np.cross(fwd, unit(u)))
        true_up = np.cross(right, fwd)
        return right, true_up, fwd

    def pixel_footprint(self, distance: torch.Tensor) -> torch.Tensor:
        """Width of one pixel at camera distance ``distance`` (README, Method M8: d = 2 t tan(fov/2) / H)."""
        return 2.0 * distance * math.tan(math.radians(self.fov_y_deg) / 2) / self.height

    def ray_constants(self) -> tuple:
        """(width, height, tan(fov_y / 2), aspect, right [3], up [3], forward [3]): what :func:`ray_direction` reads."""
        right, up, fwd = self.frame()
        return self.width, self.height, math.tan(math.radians(self.fov_y_deg) / 2), self.width / self.height, right, up, fwd

    def generate_rays(self, pixel: torch.Tensor, jitter: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Camera rays through ``pixel + jitter``.

        pixel: [R] int64 linear pixel index (y * width + x); jitter: [R, 2] in [0, 1).
        Returns origins [R, 3] and unit directions [R, 3], float64 (:func:`ray_direction`).
        """
        o, d = self.rays_numpy(pixel.numpy(), jitter.numpy())  # numpy, not torch: no torch threads per batch
        return torch.from_numpy(o), torch.from_numpy(d)

    def rays_numpy(self, pixel: np.ndarray, jitter: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`generate_rays` on numpy arrays: pixel [R] int64, jitter [R, 2]; origins and directions [R, 3].

        The same kernel (:func:`ray_direction`), so the same bits, without the torch wrapping.
        """
        d = np.empty((len(pixel), 3))
        _ray_directions(np.ascontiguousarray(pixel, np.int64), np.ascontiguousarray(jitter, np.float64),
                        *self.ray_constants(), d)
        return np.broadcast_to(np.asarray(self.origin, np.float64), d.shape).copy(), d


@numba.njit(cache=True, inline="always")
def ray_direction(pixel, jx, jy, width, height, tan_half, aspect, right, up, fwd):
    """Unit direction of the camera ray through pixel ``pixel`` + (jx, jy) (linear index, y down).

    s = (2 x / W - 1) tan(fov/2) aspect, t = (1 - 2 y / H) tan(fov/2),
    d = normalize(forward + s right + t up); the arithmetic (and the norm,
    :func:`reuse_torch.numba_math.norm3`) of the earlier torch code, so rays
    equal its rays bit for bit.
    """
    x = np.float64(pixel % width) + jx
    y = np.float64(pixel // width) + jy
    sx = (2.0 * x / width - 1.0) * tan_half * aspect
    sy = (1.0 - 2.0 * y / height) * tan_half
    dx = fwd[0] + sx * right[0] + sy * up[0]
    dy = fwd[1] + sx * right[1] + sy * up[1]
    dz = fwd[2] + sx * right[2] + sy * up[2]
    n = norm3(dx, dy, dz)
    return dx / n, dy / n, dz / n


@numba.njit(cache=True, parallel=True)
def _ray_directions(pixel, jitter, width, height, tan_half, aspect, right, up, fwd, out):
    """out [R, 3] = :func:`ray_direction` of pixel [R] + jitter [R, 2]."""
    for r in numba.prange(pixel.shape[0]):
        out[r, 0], out[r, 1], out[r, 2] = ray_direction(pixel[r], jitter[r, 0], jitter[r, 1], width, height,
                                                        tan_half, aspect, right, up, fwd)
