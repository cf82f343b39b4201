"""Photon mapping with final gathering: the method ``photon`` (README, Method M9; the seed paper's Fig. 8).

Jensen, "Realistic image synthesis using photon mapping" (2001), ch. 7-9:

- an indirect photon map (:mod:`reuse_torch.reuse.photon_map`): ``ppp`` x P
  photons shot from the area lights, stored from their second hit on;
- final gathering (:func:`final_gather`): N_p jittered camera rays per pixel;
  direct light at the primary hit x by the path tracer's NEE (+ MIS, its
  ``estimator``; :func:`~reuse_torch.integrators.path.path_radiance`), and one
  cosine-weighted gather ray to y, where NEE (light sampling, emission at y
  left out as in M1) plus the kNN photon estimate give the light reflected
  toward x. The ray's value is rho_x [NEE(y) + L_pm(y)] (eq. M9.3).

The photon part is a reuse: photon q enters gather ray i of pixel p with the
weight w_{p,i,q} = rho_x rho_y K(d; r) / pi (eq. M9.4, K the normalised
kernel), so the per-pixel matrices A, B, the heuristic H_p and the V / C split
come from the shared :mod:`reuse_torch.reuse.matrices` code with photons as
columns and their powers as psi. For the split, Var[Phi_q] is taken as
Phi_q^2: for independent (Poisson) photons the variance of a sum
sum_q f(x_q) Phi_q is sum_q f^2 Phi_q^2 (Campbell's theorem), so
(V_p + C_p) / N_p^2 predicts the photon part's variance with the gather rays held fixed.

``gather_sampler: covariance`` is an experiment of ours, not the paper's:
photons cannot be aimed per pixel, so N_1 gather rays per pixel give H_p,
and the allocation routine (:func:`reuse_torch.samplers.allocate`) spreads
the same total N x P gather rays in proportion to it (floor ``floor``,
the N_1 stage-1 rays pooled: they are the first N_1 rays of every pixel).

Random numbers (README, Method M11): photons on tag ``PASS_PHOTON``; gather
rays on (``PASS_PHOTON``, 1), counter p * 2^24 + i, dimensions 0-1 jitter,
2-7 direct light at x, 8-9 the gather direction, 10-15 NEE at y. A pixel's
first rays are the same at every N_p, so uniform and adaptive runs are paired.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Annotated, Literal, Optional

import numpy as np
import torch
from pydantic import Field

from .. import rng
from ..errors import InputError
from ..film import Render, image_layers, pixel_sum, zero_nonfinite
from ..params import Count, NonNegative, Parameters
from ..progress import NO_PROGRESS, Progress, as_progress
from ..reuse import photon_map as pm
from ..reuse.matrices import PixelTerms, ReuseMatrices, aggregate_pixels
from ..samplers import allocate
from ..sampling import cosine_hemisphere
from ..scene.scene import Scene
from ..tracer import Tracer
from .base import Method, register_method
from .ilfr import SAMPLE_STRIDE, _surface_frame
from .path import Estimator, path_radiance

GATHER_STREAM = 1  # spawn key of the gather rays under PASS_PHOTON


class PhotonParams(Parameters):
    """Parameters of photon mapping with final gathering (README, Method M9)."""

    ppp: Annotated[float, Field(gt=0.0, le=4096.0)] = Field(
        1.0, description="photons emitted per pixel: round(ppp x P) photons in all")
    k: Annotated[int, Field(ge=2, le=4096)] = Field(50, description="k, nearest photons of the radiance estimate")
    r_max: Optional[Annotated[float, Field(gt=0.0, le=1.0)]] = Field(
        0.1, description="largest estimate radius, as a fraction of the scene's length scale (README M0); null: no cap")
    kernel: pm.Kernel = Field("box", description="estimate kernel: box (uniform), cone (Jensen, k = 1) or "
                                                 "epanechnikov")
    n: Count = Field(512, description="N, final-gather rays per pixel (the mean, with gather_sampler covariance)")
    direct: Estimator = Field("mis", description="direct light at the primary hit: the path tracer's estimator "
                                                 "(mis, light, bsdf)")
    gather_sampler: Literal["uniform", "covariance"] = Field(
        "uniform", description="gather rays per pixel: uniform N, or allocated by H_p from N_1 stage-1 rays")
    n1: Count = Field(32, description="N_1, stage-1 gather rays per pixel (gather_sampler covariance)")
    floor: NonNegative = Field(16, description="fewest gather rays a pixel gets (gather_sampler covariance; "
                                               "at least N_1)")
    variance_maps: bool = Field(False, description="also write V, C and the predicted variance of the photon part")

    def photons(self, num_pixels: int) -> int:
        return max(1, int(round(self.ppp * num_pixels)))


@dataclass
class Gathered:
    """Final-gathering result per pixel: direct [P, 3], indirect [P, 3] (photons + NEE at y), terms of the
    photon part (H_p, V, C), distinct photons per pixel [P], gather rays per pixel [P], counters."""

    direct: np.ndarray
    indirect: np.ndarray
    terms: PixelTerms
    photons_per_pixel: np.ndarray
    counts: np.ndarray
    knn_queries: int
    knn_time_s: float
    time_s: float
    nonfinite: int
    mean_radius: float
    matrices: ReuseMatrices | None = None


@dataclass
class GatherRays:
    """The gather rays of a block of B pixels (R rays, pixel by pixel, ray i of a pixel at counter p 2^24 + i).

    ``local`` [R]: the ray's pixel in the block; ``light`` [R, 3]: emitted +
    direct light at x; ``nee_y`` [R, 3]: rho_x NEE(y) (0 without a gather hit);
    ``rows`` [G]: the rays with a gather hit (increasing), ``weights`` their
    kNN kernel weights K (G CSR rows) and ``rho`` [G, 3] = rho_x rho_y / pi, so
    w_{p,i,q} = rho K (eq. M9.4).
    """

    local: np.ndarray
    light: np.ndarray
    nee_y: np.ndarray
    rows: np.ndarray
    weights: pm.PhotonWeights
    rho: np.ndarray
    nonfinite: int
    knn_s: float


def gather_rays(scene: Scene, tracer: Tracer, pmap: pm.PhotonMap, pixels: np.ndarray, counts: np.ndarray,
                key: int, p: PhotonParams) -> GatherRays:
    """Trace ``counts`` [B] gather rays for each of ``pixels`` [B] (README, Method M9, final gathering)."""
    local = np.repeat(np.arange(len(pixels)), counts)
    i = np.arange(len(local)) - np.repeat(np.cumsum(counts) - counts, counts)
    pix = pixels[local]
    sid = torch.from_numpy(pix * SAMPLE_STRIDE + i)
    o_cam, d_cam = scene.camera.generate_rays(torch.from_numpy(pix), rng.uniform(key, sid, 0, 2))
    prim = tracer.intersect(o_cam, d_cam)
    L = path_radiance(scene, tracer, o_cam, d_cam, key, sid, dim0=2, max_depth=2, estimator=p.direct, first_hits=prim)
    light = L.emitted + L.direct
    x, nx, rho_x = _surface_frame(scene, prim, d_cam)
    valid = torch.nonzero(prim.mask & (rho_x.amax(1) > 0)).flatten()
    dg = cosine_hemisphere(rng.uniform(key, sid[valid], 8, 2), nx[valid])
    og = tracer.offset_origin(x[valid], nx[valid], prim.prim[valid])
    gh = tracer.intersect(og, dg)
    Ly = path_radiance(scene, tracer, og, dg, key, sid[valid], dim0=10, max_depth=2, estimator="light", first_hits=gh)
    y, ny, rho_y = _surface_frame(scene, gh, dg)
    seen = torch.nonzero(gh.mask & (rho_y.amax(1) > 0)).flatten()  # black surfaces reflect no photon light
    y, ny, rho_y = y[seen], ny[seen], rho_y[seen]
    t0 = time.perf_counter()
    r_max = None if p.r_max is None else p.r_max * scene.length_scale
    w = pm.estimate_weights(pmap, y.numpy(), ny.numpy(), p.k, r_max, p.kernel, workers=tracer.threads)
    knn_s = time.perf_counter() - t0
    rows = valid[seen].numpy()
    nee_y = torch.zeros(len(pix), 3, dtype=torch.float64)
    nee_y[valid] = rho_x[valid] * Ly.direct
    ok, bad = zero_nonfinite(light, nee_y)
    light, nee_y = torch.where(ok[:, None], light, 0.0).numpy(), torch.where(ok[:, None], nee_y, 0.0).numpy()
    rho = torch.where(ok[rows][:, None], rho_x[rows] * rho_y / np.pi, 0.0).numpy()
    return GatherRays(local, light, nee_y, rows, w, rho, bad, knn_s)


def fold_block(g: GatherRays, counts: np.ndarray, pmap: pm.PhotonMap, s2: np.ndarray | None):
    """A block's gather rays -> (direct [B, 3], indirect [B, 3], terms, matrices) (eq. M9.5).

    The rays are laid out in B x Nmax slots (Nmax: the block's largest count);
    the slots past a pixel's count are unsupported empty rows, so
    :func:`~reuse_torch.reuse.matrices.aggregate_pixels` sees N_s = N_p. The
    slots of ``rows`` increase with them, so the weights' CSR rows are in slot order.
    """
    B, nmax = len(counts), int(counts.max())
    slot = g.local * nmax + (np.arange(len(g.local)) - np.repeat(np.cumsum(counts) - counts, counts))
    S = B * nmax
    cnt = np.zeros(S, np.int64)
    cnt[slot[g.rows]] = np.diff(g.weights.ptr)
    ptr = np.zeros(S + 1, np.int64)
    np.cumsum(cnt, out=ptr[1:])
    rho = np.zeros((S, 3))
    rho[slot[g.rows]] = g.rho
    supported = np.zeros(S, bool)
    supported[slot] = True
    empty = (np.zeros(B + 1, np.int64), np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(B, np.int64))
    mats = aggregate_pixels(ptr, g.weights.photon, g.weights.weight, rho, supported, nmax, pmap.num_photons, empty)
    terms = mats.pixel_terms(pmap.power, s2)
    direct = pixel_sum(g.local, g.light, B) / counts[:, None]
    indirect = terms.indirect + pixel_sum(g.local, g.nee_y, B) / counts[:, None]
    return direct, indirect, terms, mats


def final_gather(scene: Scene, tracer: Tracer, pmap: pm.PhotonMap, counts: np.ndarray, seed: int, p: PhotonParams,
                 keep_matrices: bool = False, progress: Progress = NO_PROGRESS,
                 rays_per_chunk: int = 1 << 16) -> Gathered:
    """Final gathering with ``counts`` [P] gather rays per pixel (README, Method M9, eq. M9.5).

    Per block of pixels: camera rays, direct light at x, one gather ray each,
    NEE and the kNN photon weights at y, folded into the block's A, B
    (:func:`~reuse_torch.reuse.matrices.aggregate_pixels`, rays padded to the
    block's largest count with unsupported empty rows).
    """
    t0 = time.perf_counter()
    counts = np.asarray(counts, np.int64)
    P = scene.camera.num_pixels
    if counts.shape != (P,) or (counts < 1).any() or (counts >= SAMPLE_STRIDE).any():
        raise ValueError(f"counts must be [P={P}] integers in [1, {SAMPLE_STRIDE})")
    key = rng.stream_key(seed, rng.PASS_PHOTON, GATHER_STREAM)
    s2 = pmap.power**2 if p.variance_maps else None
    direct, indirect = np.zeros((P, 3)), np.zeros((P, 3))
    terms = PixelTerms.empty(P, s2 is not None)
    ppx = np.zeros(P)
    parts: list[ReuseMatrices] = []
    queries = bad = 0
    knn_s = radius = 0.0
    block = (np.cumsum(counts) - counts) // rays_per_chunk  # block of each pixel, by its first ray
    bounds = np.concatenate([[0], np.flatnonzero(np.diff(block)) + 1, [P]])
    for p0, p1 in zip(bounds[:-1], bounds[1:]):
        blk = np.arange(p0, p1)
        g = gather_rays(scene, tracer, pmap, blk, counts[p0:p1], key, p)
        direct[p0:p1], indirect[p0:p1], t, mats = fold_block(g, counts[p0:p1], pmap, s2)
        terms.assign(slice(p0, p1), t)
        ppx[p0:p1] = mats.length
        queries, knn_s, bad = queries + len(g.rows), knn_s + g.knn_s, bad + g.nonfinite
        radius += float(g.weights.radius.sum())
        if keep_matrices:
            parts.append(mats)
        progress.update(int(counts[p0:p1].sum()))
    mats = ReuseMatrices.concat(parts, pmap.num_photons) if keep_matrices else None
    return Gathered(direct, indirect, terms, ppx, counts, queries, knn_s, time.perf_counter() - t0, bad,
                    radius / max(queries, 1), mats)




# --------------------------------------------------------------------------- the method
def gather_counts(scene: Scene, tracer: Tracer, pmap: pm.PhotonMap, seed: int, p: PhotonParams,
                  progress: Progress = NO_PROGRESS) -> tuple[np.ndarray, np.ndarray | None]:
    """Gather rays per pixel [P] and the stage-1 H_p [P] (None for ``uniform``).

    covariance: H_p from N_1 rays per pixel (the first N_1 of every pixel's
    stream, so they are pooled into the final gather), then the budget N x P
    split by :func:`~reuse_torch.samplers.allocate` with floor max(floor, N_1).
    """
    P = scene.camera.num_pixels
    if p.gather_sampler == "uniform":
        return np.full(P, p.n, np.int64), None
    stage1 = final_gather(scene, tracer, pmap, np.full(P, p.n1, np.int64), seed, p.model_copy(
        update={"variance_maps": False}), progress=progress)
    h = stage1.terms.heuristic
    return allocate(h, p.n * P, floor=max(p.floor, p.n1)), h


@register_method
class PhotonMapping(Method):
    """Photon mapping with final gathering (the seed paper's Fig. 8 baseline) and its photon reuse matrix."""

    name = "photon"
    summary = "photon mapping with final gathering (Jensen): kNN photon estimates reused by N gather rays per pixel"
    Params = PhotonParams
    rate_keys = ("ppp", "n")
    preview = {"ppp": 0.5, "n": 2, "n1": 1, "floor": 1}

    def unused(self, params: PhotonParams) -> dict[str, str]:
        why = "has no effect with gather_sampler uniform (it sets the covariance gather sampler's stage 1)"
        return {} if params.gather_sampler == "covariance" else {"n1": why, "floor": why}

    def check_inputs(self, params: PhotonParams) -> None:
        if params.gather_sampler == "covariance":
            if params.n1 > params.n:
                raise InputError(None, "n1", f"stage-1 gather rays N_1 = {params.n1} exceed the mean N = {params.n}")
            if params.floor > params.n:
                raise InputError(None, "floor", f"floor {params.floor} exceeds the mean N = {params.n}: the budget "
                                                "N x P cannot give every pixel that many")

    def render(self, scene: Scene, tracer: Tracer, seed: int, params: PhotonParams,
               progress: Progress = NO_PROGRESS) -> Render:
        """Photon-mapped image. Layers: image, direct, indirect, heuristic (H_p of the photon part),
        photons_per_pixel (distinct photons in the pixel's row of A), gather_rays (N_p), and with
        ``variance_maps`` V, C (divided by N_p^2) and predicted_variance."""
        p = params
        self.check_inputs(p)
        cam = scene.camera
        P = cam.num_pixels
        t0 = time.perf_counter()
        stage1 = P * p.n1 if p.gather_sampler == "covariance" else 0
        progress.plan(("photons", p.photons(P)), ("stage 1", stage1), ("final gathering", P * p.n))
        progress.stage("photons")
        pmap = pm.trace_photons(scene, tracer, p.photons(P), seed)
        progress.update(pmap.emitted)
        progress.stage("stage 1")
        counts, _ = gather_counts(scene, tracer, pmap, seed, p, progress)
        t1 = time.perf_counter()
        progress.stage("final gathering")
        g = final_gather(scene, tracer, pmap, counts, seed, p, progress=progress)
        t2 = time.perf_counter()
        layers = image_layers(cam, image=g.direct + g.indirect, direct=g.direct, indirect=g.indirect,
                              heuristic=g.terms.heuristic, photons_per_pixel=g.photons_per_pixel,
                              gather_rays=counts.astype(np.float64))
        if p.variance_maps:
            n2 = (counts.astype(np.float64) ** 2)[:, None]
            layers.update(image_layers(cam, V=g.terms.V / n2, C=g.terms.C / n2,
                                       predicted_variance=g.terms.predicted_variance(counts.astype(np.float64))))
        meta = {
            "method": "photon", "scene": scene.name, "seed": seed, "width": cam.width, "height": cam.height,
            **{k: v for k, v in p.as_dict().items()}, "photons_emitted": pmap.emitted,
            "photons_stored": pmap.num_photons, "photon_segments": pmap.segments, "time_photons_s": pmap.time_s,
            "gather_rays_total": int(counts.sum()), "stage1_gather_rays": stage1, "knn_queries": g.knn_queries,
            "time_knn_s": g.knn_time_s, "time_gather_s": g.time_s, "time_stage1_s": t1 - t0 - pmap.time_s,
            "mean_radius": g.mean_radius, "mean_photons_per_pixel": float(g.photons_per_pixel.mean()),
            "samples_spent": pmap.emitted, "time_s": t2 - t0, "nonfinite_samples": g.nonfinite,
        }
        return Render(layers, meta)

    def stem(self, params: PhotonParams) -> str:
        ad = f"_{params.gather_sampler}" if params.gather_sampler != "uniform" else ""
        return f"ppp{params.ppp:g}_n{params.n}{ad}"

    def summary_lines(self, render: Render) -> list[str]:
        m = render.metadata
        return [f"photons emitted {m['photons_emitted']}, stored {m['photons_stored']}, distinct photons per pixel "
                f"{m['mean_photons_per_pixel']:.0f}, mean radius {m['mean_radius']:.4g}, kNN queries {m['knn_queries']}"]

    def estimate_rays(self, params: PhotonParams, num_pixels: int) -> float:
        return float(params.photons(num_pixels)) + float(num_pixels) * params.n

    def estimate_memory(self, params: PhotonParams, num_pixels: int) -> int:
        # ~100 B per stored photon (+ tree), ~40 B per kNN entry of a 2^16-ray chunk, outputs per pixel
        return 300 * params.photons(num_pixels) + 40 * params.k * (1 << 16) * 4 + 300 * num_pixels + (200 << 20)


def render_photon(scene: Scene, seed: int = 0, *, tracer: Tracer | None = None, progress: Progress | bool = False,
                  **params) -> Render:
    """:class:`PhotonMapping` as a function: ``render_photon(scene, seed=0, ppp=2, n=64)``."""
    method = PhotonMapping()
    return method.render(scene, tracer or Tracer(scene), seed, method.params(params),
                         as_progress(progress, "photon"))
