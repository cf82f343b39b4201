"""Path tracing: the reference every reuse method is judged against.

Unidirectional path tracing of Lambertian scenes with next-event estimation
of area lights, combined with cosine BSDF sampling by multiple importance
sampling (Veach 1997, ch. 9, power heuristic), and Russian roulette
(pbrt-v4 section 13.1.1). Wavefront style: every bounce is one batch of
Embree queries and a few torch operations over all live paths.

Radiance is split by the number of scattering events, so the reuse methods
can take the part they do not reuse from the same code:

- ``emitted``: emission seen directly along the first ray,
- ``direct``:  light scattered once (at the first vertex) -- NEE + MIS,
- ``indirect``: light scattered two or more times.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import torch
from tqdm import tqdm

import numpy as np

from .. import rng, shading
from ..scene.scene import Scene
from ..tracer import Hits, Tracer

ESTIMATORS = ("mis", "bsdf", "light")
DIMS_PER_BOUNCE = 6  # NEE: 3, BSDF direction: 2, Russian roulette: 1
MAX_BOUNCES = 1024  # safety cap for max_depth = -1 (RR ends paths long before)


@dataclass
class PathRadiance:
    """Per-ray radiance estimates [R, 3] float64, split by scattering order."""

    emitted: torch.Tensor
    direct: torch.Tensor
    indirect: torch.Tensor

    @property
    def total(self) -> torch.Tensor:
        return self.emitted + self.direct + self.indirect


def path_radiance(
    scene: Scene,
    tracer: Tracer,
    origins: torch.Tensor,
    directions: torch.Tensor,
    key: int,
    sample_index: torch.Tensor,
    dim0: int = 0,
    max_depth: int = -1,
    rr_depth: int = 5,
    estimator: str = "mis",
    first_hits: Hits | None = None,
) -> PathRadiance:
    """Radiance arriving along each ray, by path tracing (the rendering equation, Kajiya 1986).

    origins, directions: [R, 3]; sample_index: [R] int64 counter of each
    path's random stream (dimensions dim0, dim0 + 1, ...). ``max_depth`` is
    the longest path in segments counting the first ray, as in Mitsuba
    (-1: unbounded, ended by Russian roulette from vertex ``rr_depth``).
    ``estimator``: "mis" (NEE + BSDF, power heuristic), "light" (NEE only)
    or "bsdf" (BSDF sampling only); all three are unbiased. Each bounce is
    one fused shading kernel (:func:`reuse_torch.shading.shade_vertices`)
    between Embree queries.
    """
    if estimator not in ESTIMATORS:
        raise ValueError(f"estimator must be one of {ESTIMATORS}, got {estimator!r}")
    code = {"mis": shading.MIS, "light": shading.LIGHT_ONLY, "bsdf": shading.BSDF_ONLY}[estimator]
    R = len(origins)
    out = [np.zeros((R, 3)) for _ in range(3)]  # emitted, direct, indirect
    hits = first_hits if first_hits is not None else tracer.intersect(origins, directions)
    live = np.flatnonzero(hits.mask.numpy())
    pos, face_n, prim, t = (getattr(hits, f).numpy()[live] for f in ("position", "normal", "prim", "t"))
    d = directions.numpy()[live]
    pdf_prev = np.full(len(live), shading.CAMERA_RAY)
    beta = np.ones((len(live), 3))
    tables = _shading_tables(scene)
    sample = sample_index.numpy()
    segments = MAX_BOUNCES + 1 if max_depth < 0 else max_depth
    for depth in range(MAX_BOUNCES):  # ``depth``: index of the vertex being shaded, 0 = first hit
        L = len(live)
        if L == 0 or depth + 1 > segments:
            break
        u = rng.uniform(key, torch.from_numpy(sample[live]), dim0 + DIMS_PER_BOUNCE * depth, DIMS_PER_BOUNCE).numpy()
        do_more = depth + 2 <= segments
        # light-only: the next vertex adds only NEE, which needs one more segment
        do_extend = do_more if code != shading.LIGHT_ONLY else depth + 3 <= segments
        o3 = [np.empty((L, 3)) for _ in range(7)]  # emit, nee_o, nee_d, nee_val, next_o, next_d, next_beta
        nee_tmax, next_pdf, alive = np.empty(L), np.empty(L), np.empty(L, bool)
        shading.shade_vertices(
            pos, face_n, d, prim, t, pdf_prev, beta, u, *tables, tracer.scale, code,
            do_more and code != shading.BSDF_ONLY, do_extend, depth + 1 >= rr_depth,
            o3[0], o3[1], o3[2], nee_tmax, o3[3], o3[4], o3[5], o3[6], next_pdf, alive,
        )
        # vertex 0's emission is seen directly; vertex k >= 1's closes a path scattered k times
        out[min(depth, 2)][live] += o3[0]
        shadow = np.flatnonzero(nee_tmax > 0)
        if len(shadow):
            blocked = tracer.occluded(*(torch.from_numpy(a[shadow]) for a in (o3[1], o3[2], nee_tmax))).numpy()
            vis = shadow[~blocked]
            out[1 if depth == 0 else 2][live[vis]] += o3[3][vis]
        keep = np.flatnonzero(alive)
        nxt = tracer.intersect(torch.from_numpy(o3[4][keep]), torch.from_numpy(o3[5][keep]))
        m = nxt.mask.numpy()
        keep = keep[m]
        live, d, beta, pdf_prev = live[keep], o3[5][keep], o3[6][keep], next_pdf[keep]
        pos, face_n, prim, t = (getattr(nxt, f).numpy()[m] for f in ("position", "normal", "prim", "t"))
    return PathRadiance(*(torch.from_numpy(a) for a in out))


def _shading_tables(scene: Scene) -> tuple:
    """The per-face and per-emitter numpy tables :func:`shading.shade_vertices` reads (cached on the scene)."""
    def build():
        em = scene.emitters()
        arrays = (scene.albedo(), scene.emission(), scene.two_sided(), em.pdf_area_per_face,
                  em.cdf, em.vertices, em.normal, em.emission, em.two_sided, em.pdf_area)
        return tuple(np.ascontiguousarray(a.numpy()) for a in arrays)
    return scene._cached("shading_tables", build)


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
    """
    acc = torch.zeros(block.shape[0], block.shape[2], dtype=torch.float64)
    for s in range(block.shape[1]):
        acc += block[:, s]
    return acc


def pixel_chunks(num_pixels: int, spp: int, rays_per_chunk: int):
    """Consecutive pixel ranges whose spp samples make about ``rays_per_chunk`` rays."""
    step = max(1, rays_per_chunk // max(spp, 1))
    for start in range(0, num_pixels, step):
        yield torch.arange(start, min(num_pixels, start + step), dtype=torch.int64)


def render_path(
    scene: Scene,
    spp: int,
    seed: int = 0,
    max_depth: int = -1,
    rr_depth: int = 5,
    estimator: str = "mis",
    tracer: Tracer | None = None,
    progress: bool = False,
    rays_per_chunk: int = 1 << 17,
) -> Render:
    """Path-traced image of ``scene`` at ``spp`` jittered samples per pixel (box filter).

    Layers: ``image`` (all light), ``direct`` (emitted + scattered once),
    ``indirect`` (scattered twice or more), ``variance`` (per-pixel variance
    of the image estimate, i.e. sample variance / spp). Metadata counts the
    non-finite samples that were zeroed.
    """
    if spp < 1:
        raise ValueError(f"spp must be >= 1, got {spp}")
    tracer = tracer or Tracer(scene)
    cam = scene.camera
    P = cam.num_pixels
    key = rng.stream_key(seed, rng.PASS_CAMERA)
    acc = PixelAccumulator(P, ("image", "direct", "indirect"))
    nonfinite = 0
    t0 = time.perf_counter()
    bar = tqdm(total=P * spp, desc=f"path {cam.width}x{cam.height} @ {spp} spp", disable=not progress, unit="path", unit_scale=True)
    for pixels in pixel_chunks(P, spp, rays_per_chunk):
        bar.update(len(pixels) * spp)
        pix = pixels.repeat_interleave(spp)
        sample = pix * spp + torch.arange(spp, dtype=torch.int64).repeat(len(pixels))
        jitter = rng.uniform(key, sample, 0, 2)
        o, d = cam.generate_rays(pix, jitter)
        L = path_radiance(scene, tracer, o, d, key, sample, dim0=2, max_depth=max_depth, rr_depth=rr_depth, estimator=estimator)
        ok, bad = zero_nonfinite(L.emitted, L.direct, L.indirect)
        nonfinite += bad
        direct = torch.where(ok[:, None], L.emitted + L.direct, 0.0)
        indirect = torch.where(ok[:, None], L.indirect, 0.0)
        acc.add(pixels, {"image": direct + indirect, "direct": direct, "indirect": indirect}, spp, squared_of="image")
    bar.close()
    elapsed = time.perf_counter() - t0
    shape = (cam.height, cam.width, 3)
    layers = {k: (v / spp).reshape(shape) for k, v in acc.sum.items()}
    mean = acc.sum["image"] / spp
    var = (acc.sum_sq / spp - mean**2).clamp_min(0) * (spp / max(spp - 1, 1)) / spp
    layers["variance"] = var.reshape(shape)
    meta = {
        "method": "path", "scene": scene.name, "spp": spp, "seed": seed, "max_depth": max_depth,
        "rr_depth": rr_depth, "estimator": estimator, "width": cam.width, "height": cam.height,
        "time_s": elapsed, "nonfinite_samples": nonfinite,
    }
    return Render(layers, meta)
