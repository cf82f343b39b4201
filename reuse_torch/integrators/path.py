"""Path tracing: the reference every reuse method is judged against.

Unidirectional path tracing of Lambertian scenes with next-event estimation
of area lights, combined with cosine BSDF sampling by multiple importance
sampling (Veach 1997, ch. 9, power heuristic), and Russian roulette
(pbrt-v4 section 13.1.1). One parallel numba kernel traces each path from
its first hit to its end, calling Embree per ray
(:mod:`reuse_torch.integrators.path_kernel`): no per-bounce Python.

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
from typing import Literal, get_args

import numba
import numpy as np
import torch
from pydantic import Field, field_validator

from .. import rng, shading
from ..film import Render, pixel_chunks
from ..params import Count, Depth, Parameters
from ..progress import NO_PROGRESS, Progress, as_progress
from ..scene.scene import Scene
from ..tracer import Hits, Tracer
from .base import Method, register_method
from .path_kernel import MAX_BOUNCES, trace_paths

#: direct-light estimators: NEE + BSDF sampling (power heuristic), NEE only, BSDF sampling only
Estimator = Literal["mis", "bsdf", "light"]
ESTIMATORS: tuple[str, ...] = get_args(Estimator)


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
    or "bsdf" (BSDF sampling only); all three are unbiased. One fused
    kernel traces every path to its end (:func:`path_kernel.trace_paths`).
    ``first_hits``: the first rays' closest hits when the caller has them.
    """
    if estimator not in ESTIMATORS:
        raise ValueError(f"estimator must be one of {ESTIMATORS}, got {estimator!r}")
    code = {"mis": shading.MIS, "light": shading.LIGHT_ONLY, "bsdf": shading.BSDF_ONLY}[estimator]
    R = len(origins)
    out = np.empty((3, R, 3))  # emitted, direct, indirect
    if first_hits is not None:
        first = (first_hits.prim.numpy(), first_hits.position.numpy(), first_hits.t.numpy())
    else:
        first = (np.empty(0, np.int64), np.empty((0, 3)), np.empty(0))
    segments = MAX_BOUNCES + 1 if max_depth < 0 else max_depth
    trace_paths(tracer.rtc.handle, _f64(origins), _f64(directions), np.uint64(key),
                np.ascontiguousarray(sample_index.numpy(), dtype=np.int64), int(dim0), *first, first_hits is not None,
                *_shading_tables(scene), code, int(segments), int(rr_depth), out, numba.get_num_threads())
    return PathRadiance(*(torch.from_numpy(a) for a in out))


@numba.njit(cache=True, parallel=True)
def _film_add(emitted, direct, indirect, spp, sums) -> int:
    """Per-pixel sums of n pixels' samples (emitted, direct, indirect [n spp, 3], pixel-major) into sums [4, n, 3].

    sums[0..3]: image, direct (emitted + scattered once), indirect, image^2,
    each summed sequentially over the pixel's samples (README, Method M10: a
    fixed order, so independent of chunking). A sample with a non-finite
    value counts as black; returns how many there were.
    """
    bad = 0
    for p in numba.prange(sums.shape[1]):
        for c in range(3):
            for k in range(4):
                sums[k, p, c] = 0.0
        for s in range(p * spp, (p + 1) * spp):
            ok = True
            for c in range(3):
                ok = ok and math.isfinite(emitted[s, c]) and math.isfinite(direct[s, c]) and math.isfinite(indirect[s, c])
            if not ok:
                bad += 1
            for c in range(3):
                dl = emitted[s, c] + direct[s, c] if ok else 0.0
                il = indirect[s, c] if ok else 0.0
                img = dl + il
                sums[0, p, c] += img
                sums[1, p, c] += dl
                sums[2, p, c] += il
                sums[3, p, c] += img * img
    return bad


def _f64(a: torch.Tensor) -> np.ndarray:
    return np.ascontiguousarray(a.numpy(), dtype=np.float64)


def _shading_tables(scene: Scene) -> tuple:
    """The per-face and per-emitter numpy tables :func:`path_kernel.trace_paths` reads (cached on the scene)."""
    def build():
        em = scene.emitters()
        arrays = (torch.from_numpy(scene.vertices), scene.normals(), scene.albedo(), scene.emission(), scene.two_sided(),
                  em.pdf_area_per_face, scene.face_scale(),
                  em.cdf, em.vertices, em.normal, em.emission, em.two_sided, em.pdf_area,
                  em.vertices.abs().amax(dim=(1, 2)))
        return tuple(np.ascontiguousarray(a.numpy()) for a in arrays)
    return scene._cached("shading_tables", build)


class PathParams(Parameters):
    """Parameters of the path tracer (README, Method M10)."""

    spp: Count = Field(64, description="samples (camera paths) per pixel, jittered, box filter")
    max_depth: Depth = Field(-1, description="longest path in segments counting the camera ray, -1: unbounded "
                                             "(Mitsuba's convention)")
    rr_depth: Count = Field(5, description="first path vertex at which Russian roulette may end a path")
    estimator: Estimator = Field(
        "mis", description="direct light: NEE + BSDF sampling with the power heuristic (mis), NEE only (light) "
                           "or BSDF sampling only (bsdf)")

    @field_validator("max_depth")
    @classmethod
    def _depth(cls, v: int) -> int:
        if v == 0:
            raise ValueError("must be -1 (unbounded) or >= 1, got 0")
        return v


@register_method
class PathTracer(Method):
    """Unidirectional path tracing with NEE + MIS: the reference every reuse method is judged against."""

    name = "path"
    summary = "path tracing with NEE + BSDF sampling (power-heuristic MIS) and Russian roulette: the reference"
    Params = PathParams
    rate_keys = ("spp",)
    preview = {"spp": 1}

    def render(self, scene: Scene, tracer: Tracer, seed: int, params: PathParams,
               progress: Progress = NO_PROGRESS, rays_per_chunk: int = 1 << 17) -> Render:
        """Path-traced image of ``scene`` at ``params.spp`` jittered samples per pixel (box filter).

        Layers: ``image`` (all light), ``direct`` (emitted + scattered once),
        ``indirect`` (scattered twice or more), ``variance`` (per-pixel variance
        of the image estimate, i.e. sample variance / spp). Metadata counts the
        non-finite samples that were zeroed.
        """
        spp = params.spp
        cam = scene.camera
        P = cam.num_pixels
        key = rng.stream_key(seed, rng.PASS_CAMERA)
        sums = np.zeros((4, P, 3))  # image, direct, indirect, image^2
        nonfinite = 0
        t0 = time.perf_counter()
        progress.plan(("path tracing", P * spp)).stage("path tracing")
        for pixels in pixel_chunks(P, spp, rays_per_chunk):  # numpy and numba only: no torch threads per chunk
            progress.update(len(pixels) * spp)
            p0, n = int(pixels[0]), len(pixels)
            pix = np.repeat(np.arange(p0, p0 + n, dtype=np.int64), spp)
            sample = torch.from_numpy(pix * spp + np.tile(np.arange(spp, dtype=np.int64), n))
            o, d = cam.generate_rays(torch.from_numpy(pix), rng.uniform(key, sample, 0, 2))
            L = path_radiance(scene, tracer, o, d, key, sample, dim0=2, max_depth=params.max_depth,
                              rr_depth=params.rr_depth, estimator=params.estimator)
            nonfinite += _film_add(L.emitted.numpy(), L.direct.numpy(), L.indirect.numpy(), spp, sums[:, p0:p0 + n])
        elapsed = time.perf_counter() - t0
        shape = (cam.height, cam.width, 3)
        total, sum_sq = (torch.from_numpy(a) for a in (sums[0], sums[3]))
        layers = {k: (torch.from_numpy(v) / spp).reshape(shape) for k, v in zip(("image", "direct", "indirect"), sums)}
        mean = total / spp
        var = (sum_sq / spp - mean**2).clamp_min(0) * (spp / max(spp - 1, 1)) / spp
        layers["variance"] = var.reshape(shape)
        meta = {
            "method": "path", "scene": scene.name, "spp": spp, "seed": seed, "max_depth": params.max_depth,
            "rr_depth": params.rr_depth, "estimator": params.estimator, "width": cam.width, "height": cam.height,
            "time_s": elapsed, "nonfinite_samples": nonfinite, "samples_spent": P * spp,
        }
        return Render(layers, meta)

    def stem(self, params: PathParams) -> str:
        return f"{params.spp}spp"

    def estimate_rays(self, params: PathParams, num_pixels: int) -> float:
        return float(num_pixels) * params.spp

    def estimate_memory(self, params: PathParams, num_pixels: int) -> int:
        # per pixel: 4 float64 RGB sums and the output layers; per chunk: ~1 KB per path in flight
        return 200 * num_pixels + 1024 * (1 << 17) + (64 << 20)


def render_path(scene: Scene, spp: int | None = None, seed: int = 0, *, tracer: Tracer | None = None,
                progress: Progress | bool = False, rays_per_chunk: int = 1 << 17, **params) -> Render:
    """:class:`PathTracer` as a function: ``render_path(scene, 256, seed=0, max_depth=3)``.

    ``spp`` and the keywords are :class:`PathParams` fields (validated; defaults from there).
    """
    method = PathTracer()
    p = method.params(params, **({} if spp is None else {"spp": spp}))
    return method.render(scene, tracer or Tracer(scene), seed, p, as_progress(progress, "path"), rays_per_chunk)
