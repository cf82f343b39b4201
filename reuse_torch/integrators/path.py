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

import math
import time
from dataclasses import dataclass

import torch
from tqdm import tqdm

from .. import rng
from ..lights import emitted, lambert_brdf, light_pdf_solid_angle, next_event
from ..sampling import cosine_hemisphere, dot, power_heuristic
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


def facing_normal(normal: torch.Tensor, incoming: torch.Tensor) -> torch.Tensor:
    """Geometric normals [R, 3] flipped to the side the incoming directions [R, 3] arrive from."""
    return torch.where((dot(normal, incoming) < 0)[:, None], normal, -normal)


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
    or "bsdf" (BSDF sampling only); all three are unbiased.
    """
    if estimator not in ESTIMATORS:
        raise ValueError(f"estimator must be one of {ESTIMATORS}, got {estimator!r}")
    R = len(origins)
    hits = first_hits if first_hits is not None else tracer.intersect(origins, directions)
    out = PathRadiance(emitted(scene, hits, directions), torch.zeros(R, 3, dtype=torch.float64), torch.zeros(R, 3, dtype=torch.float64))
    live = torch.nonzero(hits.mask).flatten()
    hits, d = hits.select(live), directions[live]
    beta = torch.ones(len(live), 3, dtype=torch.float64)
    limit = MAX_BOUNCES if max_depth < 0 else max_depth - 1
    albedo = scene.albedo()
    for depth in range(min(limit, MAX_BOUNCES)):
        if len(live) == 0:
            break
        x, n = hits.position, facing_normal(hits.normal, d)
        rho = albedo[hits.prim]
        u = rng.uniform(key, sample_index[live], dim0 + DIMS_PER_BOUNCE * depth, DIMS_PER_BOUNCE)
        acc = out.direct if depth == 0 else out.indirect
        if estimator != "bsdf":
            nee = next_event(scene, tracer, x, n, u[:, 0:3], mis=estimator == "mis")
            acc.index_add_(0, live, beta * lambert_brdf(rho) * nee.radiance)
        # cosine BSDF sampling: f cos / pdf = rho
        wi = cosine_hemisphere(u[:, 3:5], n)
        pdf_bsdf = dot(n, wi).clamp_min(0) / math.pi
        beta = beta * rho
        if depth + 1 >= rr_depth:
            survive_p = beta.max(dim=1).values.clamp(max=1.0)
            keep = u[:, 5] < survive_p
            beta = beta[keep] / survive_p[keep, None]
            live, x, n, wi, pdf_bsdf = live[keep], x[keep], n[keep], wi[keep], pdf_bsdf[keep]
        nxt = tracer.intersect(tracer.offset_origin(x, n), wi)
        if estimator != "light":
            w = 1.0
            if estimator == "mis":
                w = power_heuristic(pdf_bsdf, light_pdf_solid_angle(scene, nxt, wi))[:, None]
            acc.index_add_(0, live, beta * emitted(scene, nxt, wi) * w)
        alive = nxt.mask & (beta.max(dim=1).values > 0)
        live, hits, d, beta = live[alive], nxt.select(alive), wi[alive], beta[alive]
    return out


@dataclass
class Render:
    """A rendered result: named layers [H, W, 3] float64 plus metadata."""

    layers: dict[str, torch.Tensor]
    metadata: dict

    @property
    def image(self) -> torch.Tensor:
        return self.layers["image"]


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
            block = v.reshape(len(pixels), spp, 3)
            acc = torch.zeros(len(pixels), 3, dtype=torch.float64)
            for s in range(spp):
                acc += block[:, s]
            self.sum[k][pixels] = acc
        block = values[squared_of].reshape(len(pixels), spp, 3)
        acc = torch.zeros(len(pixels), 3, dtype=torch.float64)
        for s in range(spp):
            acc += block[:, s] ** 2
        self.sum_sq[pixels] = acc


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
