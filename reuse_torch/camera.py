"""Pinhole camera: right-handed world, image x to the right, y down, pixel (0, 0) top-left.

Rays go through ``pixel + jitter`` with the jitter uniform in [0, 1)^2, i.e. a
box pixel filter (pbrt-v4 section 5.4 with a box filter of radius 0.5).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from .errors import SceneError


@dataclass(frozen=True)
class Camera:
    origin: tuple[float, float, float]
    target: tuple[float, float, float]
    up: tuple[float, float, float]
    fov_y_deg: float
    width: int
    height: int

    def validate(self, source: str = "<builtin>") -> "Camera":
        """Raise :class:`SceneError` naming the field for a degenerate camera."""
        o, t, u = (np.asarray(x, np.float64) for x in (self.origin, self.target, self.up))
        for name, v in (("origin", o), ("target", t), ("up", u)):
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise SceneError(source, f"camera.{name}", "expected 3 finite numbers")
        fwd = t - o
        if np.linalg.norm(fwd) <= 1e-12 * max(1.0, np.linalg.norm(o)):
            raise SceneError(source, "camera.target", "target equals origin: no view direction")
        if np.linalg.norm(u) == 0:
            raise SceneError(source, "camera.up", "up is the zero vector")
        sin = np.linalg.norm(np.cross(fwd / np.linalg.norm(fwd), u / np.linalg.norm(u)))
        if sin < 1e-6:
            raise SceneError(source, "camera.up", "up is parallel to the view direction")
        if not (math.isfinite(self.fov_y_deg) and 0.0 < self.fov_y_deg < 180.0):
            raise SceneError(source, "camera.fov_y_deg", f"must be in (0, 180), got {self.fov_y_deg}")
        for name in ("width", "height"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 1:
                raise SceneError(source, f"camera.{name}", f"must be a positive integer, got {v!r}")
        return self

    def with_resolution(self, width: int, height: int) -> "Camera":
        return Camera(self.origin, self.target, self.up, self.fov_y_deg, int(width), int(height))

    @property
    def num_pixels(self) -> int:
        return self.width * self.height

    def frame(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Orthonormal (right, up, forward) in world space, float64."""
        o, t, u = (np.asarray(x, np.float64) for x in (self.origin, self.target, self.up))
        fwd = (t - o) / np.linalg.norm(t - o)
        right = np.cross(fwd, u)
        right /= np.linalg.norm(right)
        true_up = np.cross(right, fwd)
        return right, true_up, fwd

    def pixel_footprint(self, distance: torch.Tensor) -> torch.Tensor:
        """Width of one pixel at camera distance ``distance`` (aaf.md: d = 2 t tan(fov/2) / H)."""
        return 2.0 * distance * math.tan(math.radians(self.fov_y_deg) / 2) / self.height

    def generate_rays(self, pixel: torch.Tensor, jitter: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Camera rays through ``pixel + jitter``.

        pixel: [R] int64 linear pixel index (y * width + x); jitter: [R, 2] in [0, 1).
        Returns origins [R, 3] and unit directions [R, 3], float64.
        """
        right, up, fwd = (torch.from_numpy(v) for v in self.frame())
        x = (pixel % self.width).to(torch.float64) + jitter[:, 0]
        y = (pixel // self.width).to(torch.float64) + jitter[:, 1]
        tan_half = math.tan(math.radians(self.fov_y_deg) / 2)
        aspect = self.width / self.height
        sx = (2.0 * x / self.width - 1.0) * tan_half * aspect
        sy = (1.0 - 2.0 * y / self.height) * tan_half
        d = fwd[None] + sx[:, None] * right[None] + sy[:, None] * up[None]
        d = d / torch.linalg.norm(d, dim=1, keepdim=True)
        o = torch.as_tensor(self.origin, dtype=torch.float64).expand_as(d)
        return o.contiguous(), d
