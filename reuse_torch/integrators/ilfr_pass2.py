"""ILFR pass 2: N reconstruction rays per pixel, direct light by MIS, the disks folded into pixel terms.

README, Method M6 (pass 2) with the reconstruction written as I = direct +
A psi / N_s (README, Method M2). Per block of pixels:

1.-3. one fused parallel kernel
   (:func:`reuse_torch.integrators.pass2_kernel.trace_reconstruction_rays`)
   traces each camera ray to its primary hit x (Embree, closest hit),
   shades x as the path tracer does (emission seen at x, one NEE sample
   with the power heuristic and its shadow ray, one cosine-weighted
   direction: the reconstruction ray) and traces the reconstruction ray
   (Embree, closest hit). A reconstruction ray that hits an emitter is the
   BSDF sample of the direct-light estimate (its emission, MIS-weighted as in
   the path tracer, joins the direct light), so MIS costs no extra ray; one
   that leaves the scene is supported with L~ = 0;
4. the disk query of the rays that stay in the scene and the fold of their
   weights into each pixel's terms (indirect, H_p, V_p, C_p) in one
   parallel pass (:func:`reuse_torch.reuse.pixel_fold.fold_kernel`), or,
   with ``keep_matrices``, the query's CSR rows aggregated into the pixel
   matrices A, B (:func:`~reuse_torch.reuse.matrices.aggregate_pixels`),
   with the same terms bit for bit.

Random streams: ray i of pixel p has counter p * N + i and draws dimensions
0-1 (pixel jitter), 2-4 (NEE at x) and 8-9 (the reconstruction direction),
so the NEE samples and reconstruction directions are those of the earlier
light-only estimator.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numba
import numpy as np
import torch

from .. import rng
from ..film import sum_samples
from ..progress import NO_PROGRESS, Progress
from ..reuse.bvh import build_disk_bvh
from ..reuse.disk_query import check_query_mode, depth_band, query_disks
from ..reuse.disks import Disks
from ..reuse.matrices import PixelTerms, ReuseMatrices, aggregate_pixels
from ..reuse.pixel_fold import RAY_ENTRIES, fold_kernel
from ..reuse.samples import IndirectSamples
from ..scene.scene import Scene
from ..tracer import Tracer
from . import pass2_kernel
from .path import _shading_tables

@dataclass
class Reconstruction:
    """Pass-2 result: direct light [P, 3], per-pixel terms, N_s [P], counters, and the
    reuse matrices themselves when asked for (``keep_matrices``)."""

    direct: np.ndarray
    terms: PixelTerms
    n_support: np.ndarray
    matrices: ReuseMatrices | None
    rays: int
    unsupported_rays: int
    fallback_pixels: int
    disk_hits: int
    time_s: float

    fallback_mask: np.ndarray  # [P] bool: pixels whose row is their pass-1 estimate
    nonfinite: int = 0  # direct-light samples that were NaN/Inf, zeroed
    timings: dict = field(default_factory=dict)  # {part of TIMED_PARTS: (wall s, CPU s of all threads)}

    def supported_fraction(self, n: int) -> np.ndarray:
        """[P] N_s / N of the pixels (fallback pixels: 0)."""
        frac = self.n_support / n
        frac[self.fallback_mask] = 0.0
        return frac


class _FallbackRows:
    """Each pixel's own pass-1 samples as CSR rows (README, Method M6, step 6), sorted by pixel once."""

    def __init__(self, samples: IndirectSamples):
        self.samples = samples
        self.order = np.argsort(samples.pixel, kind="stable")
        self.by_pixel = samples.pixel[self.order]

    def rows(self, p0: int, p1: int):
        """(ptr [p1 - p0 + 1], sample index, rho_o [., 3], pass-1 ray count [p1 - p0]) of pixels p0 .. p1 - 1."""
        lo, hi = np.searchsorted(self.by_pixel, [p0, p1], side="left")
        idx = self.order[lo:hi]
        ptr = np.zeros(p1 - p0 + 1, np.int64)
        np.cumsum(np.bincount(self.by_pixel[lo:hi] - p0, minlength=p1 - p0), out=ptr[1:])
        return ptr, idx.astype(np.int64), self.samples.rho_o[idx], self.samples.rays[p0:p1]


@dataclass
class SceneDiskQuery:
    """Disk-query weights u_{i,k} of R rays in CSR form (row i: ``disk_idx``, ``weight``
    [ray_ptr[i]:ray_ptr[i+1]]), rays that leave the scene resolved first."""

    ray_ptr: np.ndarray  # [R + 1]
    disk_idx: np.ndarray  # [nnz]
    weight: np.ndarray  # [nnz]
    supported: np.ndarray  # [R] bool: counts in N_s
    disk_hits: int


def query_in_scene(tracer: Tracer, disks: Disks, o: torch.Tensor, d: torch.Tensor, eps: float,
                   rows: np.ndarray | None = None, num_rays: int | None = None, query: str = "scene") -> SceneDiskQuery:
    """The disk query (README, Method M6, steps 1-6) of rays o, d [K, 3] that stay in the scene.

    The result has one row per ray of a batch of ``num_rays``: ray j is row
    ``rows[j]`` (increasing; default: ray j is row j of K). A row no ray
    stands for is supported with L~ = 0 (pass 2: a camera ray that sees no
    surface, or a black one). A ray that leaves the scene (one Embree query
    tells) sees the black sky: it is supported with L~ = 0 and needs no disk
    query. Pass 1 makes no disks for escaped rays, so without this test open
    scenes come out too bright. ``query`` picks the disk hits a ray may use
    (:func:`scene_band`).
    """
    K = len(o)
    rows = np.arange(K) if rows is None else np.asarray(rows, np.int64)
    R = K if num_rays is None else int(num_rays)
    hit = tracer.intersect(o, d) if K else None
    cast, band = scene_band(tracer.scene, hit, eps, query) if K else (np.zeros(0, bool), np.zeros((0, 2)))
    return rows_query(disks, R, rows[cast], o.numpy()[cast], d.numpy()[cast], eps, band[cast])


def scene_band(scene: Scene, hit, eps: float, query: str) -> tuple[np.ndarray, np.ndarray]:
    """(cast [K] bool, band [K, 2]) of K rays from their scene hits ``hit`` (README, Method M6.7).

    cast: the rays to query against the disks: those that hit the scene and,
    with ``query="scene"``, hit a surface that reflects light (a ray that hits
    a black surface or an emitter is supported with L~ = 0: no disk lies on
    it, and its emission is direct light). band: the depth band of each ray's
    disk hits (:func:`~reuse_torch.reuse.disk_query.depth_band`).
    """
    cast = hit.mask.numpy().copy()
    if query == "scene":
        cast &= scene.reflecting_faces()[np.clip(hit.prim.numpy(), 0, None)]
    t = np.where(cast, hit.t.numpy(), np.inf)
    return cast, depth_band(t, eps, mode=query)


def rows_query(disks: Disks, R: int, cast: np.ndarray, o: np.ndarray, d: np.ndarray, eps: float,
               band: np.ndarray | None = None) -> SceneDiskQuery:
    """The disk query of rays o, d [K, 3] (depth ``band`` [K, 2], default the faithful one) as CSR rows
    ``cast`` [K] (increasing) of R; the other rows are supported and empty (L~ = 0)."""
    supported, counts = np.ones(R, bool), np.zeros(R, np.int64)
    supported[cast] = False  # until the disks support them
    disk_idx, weight, hits = np.zeros(0, np.int64), np.zeros(0), 0
    if len(cast) and disks.samples.num_samples > 0:
        q = query_disks(disks.bvh, o, d, eps, band=band)
        counts[cast], supported[cast] = np.diff(q.ray_ptr), q.supported
        disk_idx, weight, hits = q.disk_idx, q.weight, q.total_hits
    ray_ptr = np.zeros(R + 1, np.int64)
    np.cumsum(counts, out=ray_ptr[1:])
    return SceneDiskQuery(ray_ptr, disk_idx, weight, supported, hits)


#: the parts of a reconstruction timed in :attr:`Reconstruction.timings` (seconds), in pipeline order
TIMED_PARTS = ("trace and shade", "disk query + fold", "bookkeeping")
#: rays per block (README, Method M13, "block size"): 2^19 rather than 2^17 made a 256x256, N = 256 render
#: x0.86 as long (paired), since a block's coherent order then packs rays closer together and there are 4x
#: fewer parallel kernels to start; 2^20 gained nothing more. A block's buffers (_Workspace) hold about
#: 420 B per ray, ~220 MB
RAYS_PER_BLOCK = 1 << 19


@dataclass
class _Clock:
    """Accumulates wall time and process CPU time (all threads) per named part (:data:`TIMED_PARTS`)."""

    parts: dict = field(default_factory=lambda: {k: [0.0, 0.0] for k in TIMED_PARTS})
    last: tuple = field(default_factory=lambda: (time.perf_counter(), time.process_time()))

    def tick(self, part: str) -> None:
        now = (time.perf_counter(), time.process_time())
        for i in range(2):
            self.parts[part][i] += now[i] - self.last[i]
        self.last = now

    def timings(self) -> dict:
        """{part: (wall s, CPU s)}."""
        return {k: tuple(v) for k, v in self.parts.items()}


@dataclass
class _Block:
    """One block's reconstruction rays, a row per camera ray (R = B n).

    orig, dirs [R, 3]: the reconstruction rays; cast [R] bool: queried
    against the disks; band [R, 2]: the depth band of their disk hits; rho [R, 3]: c_{p,i} (0 where the camera ray saw no lit
    surface); light [R, 3]: the direct-light samples; nonfinite: how many of
    those were zeroed.
    """

    orig: np.ndarray
    dirs: np.ndarray
    cast: np.ndarray
    band: np.ndarray
    rho: np.ndarray
    light: np.ndarray
    nonfinite: int


class _Workspace:
    """The arrays of one block, allocated once per reconstruction and shared by all its blocks (README, Method M13,
    "block buffers").

    A block of 2^19 rays holds about 220 MB (417 B per ray): the trace kernel's outputs
    (light, orig, dirs, rho [R, 3], band [R, 2], cast [R]) and the query's
    rows (ent_disk [R, E] int32, ent_w [R, E], ent_n, ray_hits [R] int64,
    :func:`~reuse_torch.reuse.pixel_fold.fold_kernel`). Allocated afresh per
    block, that memory came back from the system each time as new pages for
    the kernel to fault in and zero; :meth:`rows` hands out views of the first
    R rows instead, each part allocated when first asked for. Every kernel writes a row
    before it reads it, so the reuse changes no value.
    """

    def __init__(self, rays: int):
        self.rays = rays
        self._parts: dict[str, tuple] = {}

    def rows(self, R: int, part: str) -> tuple:
        """Views of the first R rows of ``part``'s arrays ("trace": light, orig, dirs, rho, band, cast; "query":
        ent_disk, ent_w, ent_n, ray_hits), allocated for ``rays`` rows on first use."""
        if R > self.rays:
            raise ValueError(f"a block of {R} rays does not fit a workspace of {self.rays}")
        if part not in self._parts:
            self._parts[part] = _PARTS[part](self.rays)
        return tuple(a[:R] for a in self._parts[part])


_PARTS = {
    "trace": lambda rays: tuple(np.empty((rays, k)) for k in (3, 3, 3, 3, 2)) + (np.empty(rays, bool),),
    "query": lambda rays: (np.empty((rays, RAY_ENTRIES), np.int32), np.empty((rays, RAY_ENTRIES)),
                           np.empty(rays, np.int64), np.empty(rays, np.int64)),
}


def _trace_block(scene: Scene, tracer: Tracer, pixels: np.ndarray, n: int, key: int, clock: _Clock,
                 query: str = "scene", steps: int = pass2_kernel.ALL_STEPS, threads: int | None = None,
                 workspace: _Workspace | None = None) -> _Block:
    """Steps 1-3 of the module docstring for ``pixels`` [B]: the block's rays and direct light, in one fused
    kernel (:func:`~reuse_torch.integrators.pass2_kernel.trace_reconstruction_rays`; ``steps``: profiling only;
    ``threads``: its work items, default numba's thread count, which the result does not depend on), written
    into ``workspace``'s arrays (default: new ones)."""
    check_query_mode(query)
    R = len(pixels) * n
    light, orig, dirs, rho, band, cast = (_Workspace(R) if workspace is None else workspace).rows(R, "trace")
    cam = scene.camera
    bad = pass2_kernel.trace_reconstruction_rays(
        tracer.rtc.handle, np.ascontiguousarray(pixels, np.int64), int(n), np.uint64(key),
        np.asarray(cam.origin, np.float64), *cam.ray_constants(), *_shading_tables(scene), scene.reflecting_faces(),
        scene.emissive_faces(), query == "scene", float(scene.epsilon), int(steps), light, orig, dirs, rho, cast, band,
        threads or numba.get_num_threads())
    clock.tick("trace and shade")
    return _Block(orig, dirs, cast, band, rho, light, int(bad))


def _fold_block(disks: Disks, block: _Block, n: int, eps: float, psi, s2, fallback, keep_matrices: bool,
                workspace: _Workspace | None = None, order_box: tuple | None = None):
    """Step 4: (terms, n_support [B], unsupported rays per pixel [B], disk hits, matrices or None) of one block
    (the query's rows in ``workspace``, default new ones; ``order_box``: the box of the query's coherent order,
    :func:`coherent_box`, default the block's own, which costs a serial pass; it changes the speed only)."""
    M = disks.samples.num_samples
    B = len(block.cast) // n
    if keep_matrices:
        cast = np.flatnonzero(block.cast)
        q = rows_query(disks, len(block.cast), cast, block.orig[cast], block.dirs[cast], eps, block.band[cast])
        mats = aggregate_pixels(q.ray_ptr, q.disk_idx, q.weight, block.rho, q.supported, n, M, fallback)
        unsup = (~q.supported).reshape(B, n).sum(1)
        return mats.pixel_terms(psi, s2), mats.n_support, unsup, q.disk_hits, mats
    terms = PixelTerms.empty(B, s2 is not None)
    n_support, n_unsup, n_hits = np.zeros(B), np.zeros(B, np.int64), np.zeros(B, np.int64)
    fb_ptr, fb_idx, fb_rho, fb_count = fallback
    bvh = disks.bvh if disks.bvh is not None else build_disk_bvh(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))
    fold_kernel(bvh, block.orig, block.dirs, block.cast, block.band, block.rho, n, M > 0,
                np.ascontiguousarray(psi, np.float64), np.zeros((0, 3)) if s2 is None else np.ascontiguousarray(s2, np.float64),
                fb_ptr, fb_idx, np.ascontiguousarray(fb_rho), fb_count.astype(np.float64),
                terms.indirect, terms.heuristic, terms.V, terms.C, n_support, n_unsup, n_hits,
                *(_Workspace(len(block.cast)) if workspace is None else workspace).rows(len(block.cast), "query"),
                numba.get_num_threads(), order_box)
    return terms, n_support, n_unsup, int(n_hits.sum()), None


def coherent_box(disks: Disks) -> tuple[np.ndarray, np.ndarray] | None:
    """(lo, hi [3]): the box of pass 2's coherent order, the disk centres' (None without disks).

    Queried rays meet the disks inside it, up to a radius, so the order's cells cover where the query's work is;
    a point outside falls into a cell at the box's edge.
    """
    c = disks.samples.centre
    return (np.asarray(c.min(0), np.float64), np.asarray(c.max(0), np.float64)) if len(c) else None


def reconstruct(
    scene: Scene,
    tracer: Tracer,
    disks: Disks,
    n: int,
    seed: int,
    psi: np.ndarray | None = None,
    psi_var: np.ndarray | None = None,
    keep_matrices: bool = False,
    tag: int = rng.PASS_RECONSTRUCT,
    progress: Progress = NO_PROGRESS,
    rays_per_chunk: int = RAYS_PER_BLOCK,
    query: str = "scene",
) -> Reconstruction:
    """Pass 2: ``n`` reconstruction rays per pixel, folded into per-pixel terms (README, Method M6, pass 2).

    Per block of about ``rays_per_chunk`` rays, the steps of the module
    docstring; the terms are for ``psi`` (default: the samples' own) and,
    given ``psi_var`` (s_k^2), include V_p and C_p. Direct light is the path
    tracer's estimate at x (emission seen, NEE + BSDF sampling with the power
    heuristic). A camera ray that sees no surface (or a black one) is
    supported with value 0, as is a reconstruction ray that leaves the scene.
    A ray the disks do not support is left out of N_s; a pixel with no
    supported ray falls back to its own pass-1 estimate. The matrices are
    kept only with ``keep_matrices`` (at N = 512 they hold ~10^3 entries per
    pixel); the time of each part is in ``Reconstruction.timings``. ``query``:
    ``"scene"`` (default) uses only the disks near each ray's own scene hit,
    ``"disks"`` the faithful query of the disks alone (README, Method M6.7).
    """
    t0 = time.perf_counter()
    clock = _Clock()
    psi = disks.samples.psi if psi is None else psi
    P = scene.camera.num_pixels
    key = rng.stream_key(seed, tag)
    direct, n_support, fallback = np.zeros((P, 3)), np.zeros(P), np.zeros(P, bool)
    terms = PixelTerms.empty(P, psi_var is not None)
    parts: list[ReuseMatrices] = []
    unsupported = hits_total = nonfinite = 0
    fallback_rows = _FallbackRows(disks.samples)
    step = max(1, rays_per_chunk // max(n, 1))
    workspace = _Workspace(min(step, P) * n)
    box = coherent_box(disks)
    for p0 in range(0, P, step):
        p1 = min(P, p0 + step)
        block = _trace_block(scene, tracer, np.arange(p0, p1), n, key, clock, query, workspace=workspace)
        t_b, ns_b, unsup_b, hits_b, mats = _fold_block(disks, block, n, scene.epsilon, psi, psi_var,
                                                       fallback_rows.rows(p0, p1), keep_matrices, workspace, box)
        clock.tick("disk query + fold")
        direct[p0:p1] = sum_samples(torch.from_numpy(block.light.reshape(p1 - p0, n, 3))).numpy() / n
        terms.assign(slice(p0, p1), t_b)
        n_support[p0:p1] = ns_b
        fallback[p0:p1] = unsup_b == n  # no supported ray: the pass-1 fallback row
        unsupported += int(unsup_b.sum())
        hits_total += hits_b
        nonfinite += block.nonfinite
        if keep_matrices:
            parts.append(mats)
        progress.update((p1 - p0) * n)
        clock.tick("bookkeeping")
    mats = ReuseMatrices.concat(parts, disks.samples.num_samples) if keep_matrices else None
    return Reconstruction(direct, terms, n_support, mats, P * n, unsupported, int(fallback.sum()), hits_total,
                          time.perf_counter() - t0, fallback, nonfinite, clock.timings())
