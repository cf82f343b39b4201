"""Ray tracing with Embree (through embreex), torch tensors in and out.

embreex takes float32 [R, 3] arrays, traces serially on the calling thread
and releases the GIL, so a small thread pool splits each batch across the
cores (README, Method M13: ~1.3x on two cores). Its ``tnear`` is fixed at 0, so
ray origins are offset off the surface instead, with the integer-ULP method
of Waechter and Binder, "A fast and robust method for avoiding
self-intersection", Ray Tracing Gems, ch. 6, 2019, made scale-aware by
scaling its near-origin constants with the scene size.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numba
import numpy as np
import torch
from embreex import rtcore_scene
from embreex.mesh_construction import TriangleMesh
from embreex.rtcore import EmbreeDevice

from .rtcore import RtcScene
from .scene.scene import Scene
from .shading import offset_points


@numba.njit(cache=True, nogil=True)
def _hit_records(prim32, tfar, u, v, vertices, normals, material, out_prim, out_t, out_uv, out_pos, out_n, out_mat):
    """Hit records of one slice of rays from Embree's raw output (fused; runs in the tracing thread).

    position = (1 - u - v) v0 + u v1 + v v2 in float64 (more accurate than o + t d).
    """
    for r in range(prim32.shape[0]):
        f = prim32[r]
        if f < 0:
            out_prim[r], out_t[r], out_mat[r] = -1, np.inf, -1
            out_uv[r, 0] = out_uv[r, 1] = 0.0
            for c in range(3):
                out_pos[r, c] = 0.0
                out_n[r, c] = 0.0
            continue
        b1, b2 = np.float64(u[r]), np.float64(v[r])
        b0 = 1.0 - b1 - b2
        out_prim[r], out_t[r], out_mat[r] = f, tfar[r], material[f]
        out_uv[r, 0], out_uv[r, 1] = b1, b2
        for c in range(3):
            out_pos[r, c] = b0 * vertices[f, 0, c] + b1 * vertices[f, 1, c] + b2 * vertices[f, 2, c]
            out_n[r, c] = normals[f, c]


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
        """The hits at indices ``idx`` [K] int64 (or where the mask ``idx`` [R] bool is set)."""
        if idx.dtype == torch.bool:
            idx = torch.nonzero(idx).flatten()
        return Hits(*(getattr(self, f).index_select(0, idx) for f in self.__dataclass_fields__))


def _f32(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float32)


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
        self._normals_np = np.ascontiguousarray(scene.normals().numpy())
        self._rtc: RtcScene | None = None

    @property
    def rtc(self) -> RtcScene:
        """The same triangles as an Embree scene for numba kernels (:mod:`reuse_torch.rtcore`), built on first use.

        Its hits equal :meth:`intersect`'s and :meth:`occluded`'s bit for bit (same library, scene flags and rays).
        """
        if self._rtc is None:
            self._rtc = RtcScene(self.scene.vertices)
        return self._rtc

    # -- queries -----------------------------------------------------------------
    def intersect(self, origins: torch.Tensor, directions: torch.Tensor) -> Hits:
        """Closest hit along each ray. origins, directions: [R, 3] (directions unit length)."""
        o, d = origins.numpy(), directions.numpy()
        n = len(o)
        out = (np.empty(n, np.int64), np.empty(n, np.float64), np.empty((n, 2)), np.empty((n, 3)), np.empty((n, 3)), np.empty(n, np.int64))
        tables = (self.scene.vertices, self._normals_np, self.scene.material)

        def trace(s: slice) -> None:
            r = self._embree.run(_f32(o[s]), _f32(d[s]), output=1)  # conversion inside the threads
            _hit_records(r["primID"], r["tfar"], r["u"], r["v"], *tables, *(a[s] for a in out))

        self._map(trace, n)
        prim, t, uv, pos, nrm, mat = (torch.from_numpy(a) for a in out)
        return Hits(prim >= 0, t, prim, uv, pos, nrm, mat)

    def _map(self, fn, n: int) -> None:
        """Apply ``fn(slice)`` to batches of at most ``batch`` rays, split over the thread pool."""
        parts = max(self.threads if self._pool is not None and n >= 4096 else 1, -(-n // self.batch))
        bounds = np.linspace(0, n, parts + 1).astype(int)
        slices = [slice(bounds[i], bounds[i + 1]) for i in range(parts)]
        if self._pool is None or parts == 1:
            for s in slices:
                fn(s)
        else:
            list(self._pool.map(fn, slices))

    def occluded(self, origins: torch.Tensor, directions: torch.Tensor, tmax: torch.Tensor) -> torch.Tensor:
        """[R] bool: something is hit along origin + t direction for 0 < t < tmax."""
        o, d, dist = origins.numpy(), directions.numpy(), tmax.numpy()
        out = np.empty(len(o), bool)

        def trace(s: slice) -> None:
            out[s] = self._embree.run(_f32(o[s]), _f32(d[s]), dists=_f32(dist[s]), query="OCCLUDED") >= 0

        self._map(trace, len(o))
        return torch.from_numpy(out)

    def offset_origin(self, p: torch.Tensor, n: torch.Tensor, prim: torch.Tensor) -> torch.Tensor:
        """Points p [R, 3] on triangles prim [R] moved off their surface along n [R, 3] (the side rays leave to).

        Waechter-Binder offsets scaled by each hit triangle's own magnitude
        (:func:`reuse_torch.shading.offset_coord`).
        """
        out = np.empty(tuple(p.shape))
        scale = self.scene.face_scale().numpy()[np.asarray(prim, dtype=np.int64)]
        offset_points(np.ascontiguousarray(p.numpy(), dtype=np.float64),
                      np.ascontiguousarray(n.numpy(), dtype=np.float64), np.ascontiguousarray(scale), out)
        return torch.from_numpy(out)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None
