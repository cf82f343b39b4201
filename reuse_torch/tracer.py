"""Ray tracing with Embree (through embreex), torch tensors in and out.

embreex takes float32 [R, 3] arrays, traces serially on the calling thread
and releases the GIL, so a small thread pool splits each batch across the
cores (design.md: ~1.3-1.6x on two cores). Its ``tnear`` is fixed at 0, so
ray origins are offset off the surface instead, with the integer-ULP method
of Waechter and Binder, "A fast and robust method for avoiding
self-intersection", Ray Tracing Gems, ch. 6, 2019, made scale-aware by
scaling its near-origin constants with the scene size.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import torch
from embreex import rtcore_scene
from embreex.mesh_construction import TriangleMesh
from embreex.rtcore import EmbreeDevice

from .scene.scene import Scene

_INT_SCALE = 256.0  # Waechter-Binder constants (float32 ULP counts)
_ORIGIN = 1.0 / 32.0
_FLOAT_SCALE = 1.0 / 65536.0


@dataclass
class Hits:
    """Closest hits of R rays (misses: mask False, t = inf, prim = -1).

    mask [R] bool, t [R] float64, prim [R] int64, bary [R, 2] (Embree's u, v:
    weights of vertices 1 and 2), position [R, 3] float64 (from barycentrics),
    normal [R, 3] unit geometric face normal (not flipped), material [R] int64.
    """

    mask: torch.Tensor
    t: torch.Tensor
    prim: torch.Tensor
    bary: torch.Tensor
    position: torch.Tensor
    normal: torch.Tensor
    material: torch.Tensor

    def __len__(self) -> int:
        return len(self.mask)

    def select(self, idx: torch.Tensor) -> "Hits":
        return Hits(*(getattr(self, f)[idx] for f in self.__dataclass_fields__))


def default_threads() -> int:
    return max(1, min(os.cpu_count() or 1, int(os.environ.get("REUSE_TORCH_TRACE_THREADS", os.cpu_count() or 1))))


class Tracer:
    """Closest-hit and occlusion queries against one scene.

    Holds an Embree scene (not picklable: every worker process builds its own)
    and a thread pool. Batches of at most ``batch`` rays bound the memory of
    Embree's output arrays.
    """

    def __init__(self, scene: Scene, threads: int | None = None, batch: int = 1 << 20):
        self.scene = scene
        self.threads = threads or default_threads()
        self.batch = batch
        self._device = EmbreeDevice()
        self._embree = rtcore_scene.EmbreeScene(self._device)
        self._mesh = TriangleMesh(self._embree, np.ascontiguousarray(scene.vertices, dtype=np.float32))
        self._pool = ThreadPoolExecutor(self.threads) if self.threads > 1 else None
        self._vertices = torch.from_numpy(scene.vertices)
        self._normals = scene.normals()
        self._material = torch.from_numpy(scene.material)
        lo, hi = scene.bounds
        self.scale = float(max(np.abs(lo).max(), np.abs(hi).max(), scene.diagonal, 1e-30))

    # -- raw embree --------------------------------------------------------------
    def _run(self, o: np.ndarray, d: np.ndarray, dists: np.ndarray | None, query: str, output: bool):
        """embreex ``run`` over thread-split slices; concatenated outputs."""
        n = len(o)
        parts = self.threads if (self._pool is not None and n >= 4096) else 1
        bounds = np.linspace(0, n, parts + 1).astype(int)

        def one(i):
            s = slice(bounds[i], bounds[i + 1])
            kw = {} if dists is None else {"dists": dists[s]}
            if output:
                return self._embree.run(o[s], d[s], query=query, output=1, **kw)
            return self._embree.run(o[s], d[s], query=query, **kw)

        res = list(self._pool.map(one, range(parts))) if parts > 1 else [one(0)]
        if output:
            return {k: np.concatenate([r[k] for r in res]) for k in ("tfar", "primID", "u", "v")}
        return np.concatenate(res)

    def _batches(self, n: int):
        for start in range(0, n, self.batch):
            yield slice(start, min(n, start + self.batch))

    # -- queries -----------------------------------------------------------------
    def intersect(self, origins: torch.Tensor, directions: torch.Tensor) -> Hits:
        """Closest hit along each ray. origins, directions: [R, 3] (directions unit length)."""
        o = np.ascontiguousarray(origins.numpy(), dtype=np.float32)
        d = np.ascontiguousarray(directions.numpy(), dtype=np.float32)
        n = len(o)
        prim = np.empty(n, np.int64)
        uv = np.empty((n, 2), np.float64)
        t = np.empty(n, np.float64)
        for s in self._batches(n):
            r = self._run(o[s], d[s], None, "INTERSECT", True)
            prim[s], t[s], uv[s, 0], uv[s, 1] = r["primID"], r["tfar"], r["u"], r["v"]
        return self._hits(torch.from_numpy(prim), torch.from_numpy(t), torch.from_numpy(uv))

    def _hits(self, prim: torch.Tensor, t: torch.Tensor, uv: torch.Tensor) -> Hits:
        mask = prim >= 0
        safe = prim.clamp_min(0)
        tri = self._vertices[safe]  # [R, 3, 3]
        b0 = 1.0 - uv[:, 0] - uv[:, 1]
        pos = b0[:, None] * tri[:, 0] + uv[:, :1] * tri[:, 1] + uv[:, 1:] * tri[:, 2]
        t = torch.where(mask, t, torch.full_like(t, float("inf")))
        return Hits(mask, t, torch.where(mask, prim, -1), uv, pos, self._normals[safe], torch.where(mask, self._material[safe], -1))

    def occluded(self, origins: torch.Tensor, directions: torch.Tensor, tmax: torch.Tensor) -> torch.Tensor:
        """[R] bool: something is hit along origin + t direction for 0 < t < tmax."""
        o = np.ascontiguousarray(origins.numpy(), dtype=np.float32)
        d = np.ascontiguousarray(directions.numpy(), dtype=np.float32)
        dist = np.ascontiguousarray(tmax.numpy(), dtype=np.float32)
        out = np.empty(len(o), bool)
        for s in self._batches(len(o)):
            out[s] = self._run(o[s], d[s], dist[s], "OCCLUDED", False) >= 0
        return torch.from_numpy(out)

    def offset_origin(self, p: torch.Tensor, n: torch.Tensor) -> torch.Tensor:
        """Move points p [R, 3] off their surface along n [R, 3] (flip n to the side rays leave to).

        Waechter-Binder: step the float32 representation by int_scale * n ULPs,
        or, near the origin where ULPs are tiny, by float_scale * n in scene units.
        """
        p32 = p.to(torch.float32)
        of_i = (_INT_SCALE * n).to(torch.int32)
        p_i = p32.view(torch.int32)
        stepped = torch.where(p32 < 0, p_i - of_i, p_i + of_i).view(torch.float32)
        near = p32.abs() < _ORIGIN * self.scale
        out = torch.where(near, p32 + (_FLOAT_SCALE * self.scale) * n.to(torch.float32), stepped)
        return out.to(torch.float64)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None
