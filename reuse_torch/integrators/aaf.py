"""Axis-aligned filtering of indirect light (AAF): the method ``aaf`` (README, Method M8).

Mehta, Wang, Ramamoorthi, Durand, "Axis-aligned filtering for interactive
physically-based diffuse indirect lighting", ACM TOG 32(4), 2013, and the
seed paper's fixed-window setting (Sect. 4.5, Fig. 7).

- Pass 1 (:func:`gbuffer`): one jittered camera ray per pixel; the primary
  hit, its normal, albedo and distance; direct light by the path tracer's
  NEE + MIS over ``direct_spp`` camera rays (never filtered); 16 stratified cosine probe rays giving
  z_min, z_max; the pixel footprint d.
- Window radius and paths per cached sample (:func:`mehta_radius`,
  :func:`mehta_paths`, eqs. M8.1 and M8.3), or fixed values.
- Cached samples (:func:`trace_cached`): ``counts[p]`` per pixel (fractional
  rates: :func:`dithered_counts`, exact totals), each the mean of its own
  S_p stratified cosine paths from the primary hit (eq. M8.2).
- The filter (:mod:`reuse_torch.reuse.aaf_filter`) on psi, times albedo, plus
  direct light (:func:`reconstruct`); the filter as reuse matrices W gives
  the window heuristic H_Omega (:func:`window_heuristic`).

The covariance-guided two-stage variant is :mod:`.aaf_adaptive`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Annotated, Literal, Optional

import numpy as np
import torch
from pydantic import Field

from .. import rng
from ..film import Render, image_layers, pixel_chunks, sum_samples, zero_nonfinite
from ..params import Count, Parameters
from ..progress import NO_PROGRESS, Progress, as_progress
from ..reuse.aaf_filter import R_MAX, FilterGeometry, filter_matrix, filter_separable, pick_table, tap_weights, \
    window_groups
from ..reuse.matrices import ReuseMatrices
from ..samplers.geometric import aaf_sample_count
from ..sampling import cosine_hemisphere
from ..scene.scene import Scene
from ..tracer import Tracer
from .base import Method, register_method
from .path import path_radiance

#: named constants (c, mu) of Mehta's sample count (README, Method M8)
PRESETS = {"cornell": (0.4, 1.0), "large": (0.2, 0.85)}
PROBE_RAYS = 4  # per axis: 4 x 4 stratified probe rays
PROBE_POLAR_SCALE = 0.95  # keeps probe rays away from grazing directions
PATH_BITS = 16  # path counter = ((pixel << 16) + sample) << 16 + path


class AafFilterParams(Parameters):
    """The filter and sampling parameters shared by ``aaf`` and ``aaf_adaptive`` (README, Method M8)."""

    preset: Literal["cornell", "large"] = Field("cornell", description="constants (c, mu): cornell (0.4, 1), "
                                                                         "large (0.2, 0.85)")
    c: Optional[Annotated[float, Field(gt=0.0, le=100.0)]] = Field(None, description="c of Mehta's sample count, "
                                                                                      "null: the preset's")
    mu: Optional[Annotated[float, Field(ge=0.1, le=1.0)]] = Field(None, description="mu in [0.7, 1], bandlimit "
                                                                                     "scale, null: the preset's")
    O: float = Field(2.8, gt=0.0, le=100.0, description="Omega_max, the diffuse bandlimit")
    radius: int = Field(5, ge=0, le=R_MAX, description="fixed window radius in pixels (mode fixed, and the "
                                                       "H_Omega window)")
    paths: Optional[Count] = Field(None, description="paths per cached sample, null: Mehta's S_c = ceil(sqrt(n_c))^2")
    z_floor: float = Field(0.05, gt=0.0, le=1.0,
                           description="z_min floor, as a fraction of the scene's length scale (README, Method M0)")
    rr_depth: Count = Field(5, description="first vertex of Russian roulette in the indirect paths")
    direct_spp: Count = Field(16, description="camera rays per pixel for the direct light (NEE + MIS, unfiltered)")

    def constants(self) -> tuple[float, float]:
        """(c, mu): the explicit values, else the preset's."""
        c, mu = PRESETS[self.preset]
        return (c if self.c is None else self.c), (mu if self.mu is None else self.mu)


class AafParams(AafFilterParams):
    """Parameters of AAF (README, Method M8)."""

    mode: Literal["mehta", "fixed"] = Field("mehta", description="mehta: per-pixel window radius (M8.3); "
                                                                 "fixed: radius for every pixel (the seed paper)")
    mp: float = Field(1.0, ge=1.0, le=64.0, description="cached samples per pixel (fractional: 1.5 gives half "
                                                        "the pixels 2, exact total)")
    heuristic_map: bool = Field(False, description="also write H_Omega over the radius window (the filter as "
                                                   "matrices: O(P R^2) memory)")


# --------------------------------------------------------------------------- pass 1
@dataclass
class GBuffer:
    """Pass-1 per-pixel data (numpy [P, ...]): hit (needs indirect light), position, face, normal (facing the
    camera), albedo, distance t, direct light D (emitted + once scattered), z_min, z_max, footprint d."""

    width: int
    height: int
    hit: np.ndarray
    position: np.ndarray
    face: np.ndarray  # [P] int64 triangle of the hit, -1: none
    normal: np.ndarray
    albedo: np.ndarray
    distance: np.ndarray
    direct: np.ndarray
    z_min: np.ndarray
    z_max: np.ndarray
    footprint: np.ndarray
    nonfinite: int = 0


def gbuffer(scene: Scene, tracer: Tracer, seed: int, z_floor: float = 0.05, direct_spp: int = 1) -> GBuffer:
    """Pass 1 (README, Method M8): one jittered camera ray per pixel, NEE + MIS direct light, 16 probe rays.

    The direct light D is the mean over ``direct_spp`` jittered camera rays
    (the first is the G-buffer's ray), each with the path tracer's NEE + MIS
    at its primary hit, on stream (seed, PASS_AAF, 1) at counter
    p * direct_spp + i (dims 0-1 jitter, 2.. the direct light). Probes:
    (seed, PASS_AAF, 2) at counter 16 p + j. z_min = max(z_floor diag, min t_j)
    and z_max = max t_j over probes that hit; where none hit, z_min = z_max = diag.
    """
    cam = scene.camera
    P, K = cam.num_pixels, direct_spp
    key = rng.stream_key(seed, rng.PASS_AAF, 1)
    light, bad = torch.zeros(P, 3, dtype=torch.float64), 0
    for pixels in pixel_chunks(P, K, 1 << 17):
        pix = pixels.repeat_interleave(K)
        sid = pix * K + torch.arange(K).repeat(len(pixels))
        o, d = cam.generate_rays(pix, rng.uniform(key, sid, 0, 2))
        L = path_radiance(scene, tracer, o, d, key, sid, dim0=2, max_depth=2, estimator="mis")
        v = L.emitted + L.direct
        ok, b = zero_nonfinite(v)
        bad += b
        light[pixels] = sum_samples(torch.where(ok[:, None], v, 0.0).reshape(len(pixels), K, 3)) / K
    pix = torch.arange(P)
    o, d = cam.generate_rays(pix, rng.uniform(key, pix * K, 0, 2))
    prim = tracer.intersect(o, d)
    n = torch.where(((prim.normal * d).sum(1) < 0)[:, None], prim.normal, -prim.normal)
    rho = torch.where(prim.mask[:, None], scene.albedo()[prim.prim.clamp_min(0)], 0.0)
    hit = prim.mask & (rho.amax(1) > 0)
    zmin, zmax = probe_distances(scene, tracer, prim.position, n, prim.prim, hit, seed, z_floor)
    t = torch.where(prim.mask, prim.t, 0.0)
    return GBuffer(cam.width, cam.height, hit.numpy(), prim.position.numpy(), prim.prim.numpy(), n.numpy(),
                   rho.numpy(), t.numpy(), light.numpy(), zmin, zmax, cam.pixel_footprint(t).numpy(), bad)


def probe_distances(scene: Scene, tracer: Tracer, x: torch.Tensor, n: torch.Tensor, face: torch.Tensor,
                    hit: torch.Tensor, seed: int,
                    z_floor: float) -> tuple[np.ndarray, np.ndarray]:
    """(z_min, z_max) [P] from 4 x 4 stratified cosine rays (polar number scaled by 0.95); 0 where no hit."""
    P = len(hit)
    k = PROBE_RAYS
    src = torch.nonzero(hit).flatten().repeat_interleave(k * k)
    j = torch.arange(k * k).repeat(int(hit.sum()))
    u = rng.uniform(rng.stream_key(seed, rng.PASS_AAF, 2), src * (k * k) + j, 0, 2)
    u = torch.stack([(j % k + u[:, 0]) / k * PROBE_POLAR_SCALE, (j // k + u[:, 1]) / k], 1)
    w = cosine_hemisphere(u, n[src])
    probe = tracer.intersect(tracer.offset_origin(x[src], n[src], face[src]), w)
    t = probe.t.numpy()
    m = probe.mask.numpy()
    s = src.numpy()
    zmin, zmax = np.full(P, np.inf), np.zeros(P)
    np.minimum.at(zmin, s[m], t[m])
    np.maximum.at(zmax, s[m], t[m])
    diag = scene.length_scale
    h = hit.numpy()
    none = h & ~np.isfinite(zmin)
    zmin = np.where(none, diag, np.maximum(zmin, z_floor * diag))
    zmax = np.where(none, diag, zmax)
    return np.where(h, zmin, 0.0), np.where(h, zmax, 0.0)


def mehta_paths(z_min: np.ndarray, z_max: np.ndarray, d: np.ndarray, c: float, mu: float, O: float) -> np.ndarray:
    """S_c [P] int64 = ceil(sqrt(n_c))^2 with n_c of (M8.1) clamped to [1, 100 mu]."""
    n = np.clip(aaf_sample_count(z_min, z_max, d, c, mu, O), 1.0, 100.0 * mu)
    return (np.ceil(np.sqrt(n) - 1e-12) ** 2).astype(np.int64)


def mehta_radius(z_min: np.ndarray, d: np.ndarray, mu: float, O: float) -> np.ndarray:
    """R_c [P] int64 = floor(clamp(2 z_min / (mu O d), 1, 50)) pixels (M8.3); 0 where z_min or d is not positive."""
    ok = (z_min > 0) & (d > 0)
    r = np.clip(2.0 * z_min / (mu * O * np.where(ok, d, 1.0)), 1.0, float(R_MAX))
    return np.where(ok, np.floor(r), 0).astype(np.int64)


def dithered_counts(mask: np.ndarray, width: int, rate: float) -> np.ndarray:
    """[P] int64 cached samples per pixel at a mean ``rate`` over the masked pixels.

    The total is exactly floor(rate) |mask| + round(frac(rate) |mask|), the same
    as the two-stage budget of M_1 = floor(rate), Mbar_2 = frac(rate).

    Every masked pixel gets floor(rate); the rest go one each to the masked
    pixels of lowest 8 x 8 Bayer threshold (ties: lower index), so a fraction
    such as 1.5 is spread evenly over the image (ordered dither).
    """
    P = len(mask)
    base = int(math.floor(rate))
    counts = np.where(mask, base, 0).astype(np.int64)
    extra = int(round((rate - base) * int(mask.sum())))  # as two_stage's budget: M_1 |mask| + round(Mbar_2 |mask|)
    if extra > 0:
        p = np.arange(P)
        thr = _bayer8()[(p // width) % 8, (p % width) % 8]
        cand = np.flatnonzero(mask)
        counts[cand[np.lexsort((cand, thr[cand]))[:extra]]] += 1
    return counts


def _bayer8() -> np.ndarray:
    b = np.array([[0, 2], [3, 1]])
    for _ in range(2):
        b = np.block([[4 * b, 4 * b + 2], [4 * b + 3, 4 * b + 1]])
    return b


# --------------------------------------------------------------------------- cached samples
@dataclass
class AafSamples:
    """Cached samples: pixel [M] int64, psi [M, 3] (mean of its paths' incident radiance), paths [M];
    ``rays`` [P] cached samples per pixel (the two-stage scheme's counts)."""

    pixel: np.ndarray
    psi: np.ndarray
    paths: np.ndarray
    rays: np.ndarray
    nonfinite: int = 0
    psi_var: None = None  # no per-sample variance estimate (two_stage reads it)

    @property
    def num_samples(self) -> int:
        return len(self.pixel)

    def pooled(self, other: "AafSamples") -> "AafSamples":
        """Both sets as one (a pixel's samples keep their order: these, then ``other``'s)."""
        return AafSamples(np.concatenate([self.pixel, other.pixel]), np.concatenate([self.psi, other.psi]),
                          np.concatenate([self.paths, other.paths]), self.rays + other.rays,
                          self.nonfinite + other.nonfinite)


def trace_cached(scene: Scene, tracer: Tracer, gb: GBuffer, counts: np.ndarray, paths: np.ndarray, seed: int,
                 tag: int = rng.PASS_INDIRECT, rr_depth: int = 5, progress: Progress = NO_PROGRESS,
                 paths_per_chunk: int = 1 << 17) -> AafSamples:
    """``counts[p]`` cached samples at pixel p's primary hit, each the mean of ``paths[p]`` paths (eq. M8.2).

    Path s of sample j uses k x k stratified cosine directions (k^2 = S;
    S not a square: unstratified) and the path tracer's
    radiance at the secondary hit (NEE + MIS, emission at that hit
    excluded, README Method M1), on stream (seed, ``tag``) at counter
    ((p << 16) + j) << 16 + s. Chunks hold whole samples, so sums do not depend on the chunking.
    """
    counts = np.asarray(counts, np.int64)
    P = len(counts)
    if (counts[~gb.hit] > 0).any():
        raise ValueError("cached samples asked for pixels without a primary hit")
    pixel = np.repeat(np.arange(P), counts)
    j = np.arange(len(pixel)) - np.repeat(np.cumsum(counts) - counts, counts)
    S = np.asarray(paths, np.int64)[pixel]
    if len(S) and (S.max() >= 1 << PATH_BITS or j.max() >= 1 << PATH_BITS):
        raise ValueError(f"at most {1 << PATH_BITS} cached samples per pixel and paths per sample")
    key = rng.stream_key(seed, tag)
    psi = np.zeros((len(pixel), 3))
    ends = np.cumsum(S)
    bad = 0
    s0 = 0
    while s0 < len(pixel):
        s1 = max(s0 + 1, int(np.searchsorted(ends, ends[s0] - S[s0] + paths_per_chunk, side="right")))
        psi[s0:s1], b = _sample_block(scene, tracer, gb, pixel[s0:s1], j[s0:s1], S[s0:s1], key, rr_depth)
        bad += b
        progress.update(int(S[s0:s1].sum()))
        s0 = s1
    return AafSamples(pixel, psi, S, counts.copy(), bad)


def _sample_block(scene, tracer, gb, pixel, j, S, key, rr_depth) -> tuple[np.ndarray, int]:
    """psi [B, 3] of B cached samples (pixel, index j, paths S each)."""
    owner = np.repeat(np.arange(len(pixel)), S)
    s = np.arange(len(owner)) - np.repeat(np.cumsum(S) - S, S)
    root = np.round(np.sqrt(S[owner])).astype(np.int64)
    k = np.where(root * root == S[owner], root, 1)  # k x k strata when S is a square, else plain random
    pix = pixel[owner]
    cid = torch.from_numpy(((pix << PATH_BITS) + j[owner]) << PATH_BITS | s)
    u = rng.uniform(key, cid, 0, 2)
    kt = torch.from_numpy(k).double()
    st = torch.from_numpy(s)
    u = torch.stack([((st % torch.from_numpy(k)) + u[:, 0]) / kt, ((st // torch.from_numpy(k)) + u[:, 1]) / kt], 1)
    n = torch.from_numpy(gb.normal[pix])
    d = cosine_hemisphere(u, n)
    o = tracer.offset_origin(torch.from_numpy(gb.position[pix]), n, gb.face[pix])
    L = path_radiance(scene, tracer, o, d, key, cid, dim0=2, rr_depth=rr_depth)
    v = L.direct + L.indirect
    ok, bad = zero_nonfinite(v)
    v = torch.where(ok[:, None], v, 0.0).numpy()
    out = np.stack([np.bincount(owner, v[:, c], minlength=len(pixel)) for c in range(3)], 1)
    return out / S[:, None], bad


# --------------------------------------------------------------------------- the filter
def filter_geometry(gb: GBuffer, radius: np.ndarray, mu: float, O: float) -> FilterGeometry:
    """The G-buffer and per-pixel radii [P] as the filter's input."""
    t = torch.from_numpy
    return FilterGeometry(gb.width, gb.height, t(gb.position), t(gb.normal), t(gb.hit), t(gb.z_min),
                          t(np.where(gb.hit, radius, 0).astype(np.int64)), mu, O)


@dataclass
class Filtered:
    """The filter applied: indirect [P, 3] (rho times filtered psi) and the weights that made it."""

    indirect: np.ndarray
    gh: torch.Tensor
    gv: torch.Tensor
    picks: torch.Tensor

    def matrices(self, gb: GBuffer, num_samples: int) -> ReuseMatrices:
        """The filter as reuse matrices W [P, M] (:func:`~reuse_torch.reuse.aaf_filter.filter_matrix`)."""
        return filter_matrix(torch.from_numpy(gb.albedo), self.gh, self.gv, self.picks, gb.width, num_samples)


def reconstruct(gb: GBuffer, samples: AafSamples, radius: np.ndarray, mu: float, O: float, seed: int) -> Filtered:
    """The indirect image rho_c out_c (M8.7) by the separable filter, picks on stream (seed, PASS_AAF)."""
    geom = filter_geometry(gb, radius, mu, O)
    gh, gv = tap_weights(geom, 0), tap_weights(geom, 1)
    picks = pick_table(samples.pixel, gb.width, gb.height, geom.r_max, rng.stream_key(seed, rng.PASS_AAF))
    out = filter_separable(torch.from_numpy(samples.psi), gh, gv, picks, gb.width)
    return Filtered((torch.from_numpy(gb.albedo) * out).numpy(), gh, gv, picks)


def window_heuristic(W: ReuseMatrices, width: int, height: int, radius: int) -> np.ndarray:
    """H_Omega(c) [P] over the (2R+1)^2 window of every pixel (eq. M8.10), by ``W.grouped_terms``."""
    ptr, members = window_groups(width, height, radius)
    return W.grouped_terms(ptr, members).heuristic


# --------------------------------------------------------------------------- the method
def aaf_layers(scene: Scene, gb: GBuffer, rec: Filtered, radius, samples: AafSamples, paths, **extra) -> dict:
    """The layers every AAF render writes: image, direct, indirect, window_radius, paths, allocation (+ ``extra``)."""
    return image_layers(scene.camera, image=gb.direct + rec.indirect, direct=gb.direct, indirect=rec.indirect,
                        window_radius=np.where(gb.hit, radius, 0), paths=np.where(gb.hit, paths, 0),
                        allocation=samples.rays, **extra)


@register_method
class Aaf(Method):
    """Axis-aligned filtering of indirect light: Mehta's per-pixel window, or the seed paper's fixed one."""

    name = "aaf"
    summary = "axis-aligned filtering of indirect light (Mehta et al. 2013): cached samples filtered in two 1-D passes"
    Params = AafParams
    rate_keys = ("mode", "mp", "radius", "paths")
    preview = {"paths": 1, "radius": 1, "direct_spp": 1}

    def render(self, scene: Scene, tracer: Tracer, seed: int, params: AafParams,
               progress: Progress = NO_PROGRESS) -> Render:
        """Layers: image, direct, indirect, window_radius, paths (S_c), allocation (cached samples per
        pixel), and with ``heuristic_map`` heuristic (H_Omega over the ``radius`` window)."""
        p = params
        c, mu = p.constants()
        t0 = time.perf_counter()
        gb = gbuffer(scene, tracer, seed, p.z_floor, p.direct_spp)
        radius = (mehta_radius(gb.z_min, gb.footprint, mu, p.O) if p.mode == "mehta"
                  else np.full(len(gb.hit), p.radius, np.int64))
        paths = (mehta_paths(gb.z_min, gb.z_max, gb.footprint, c, mu, p.O) if p.paths is None
                 else np.full(len(gb.hit), p.paths, np.int64))
        counts = dithered_counts(gb.hit, gb.width, p.mp)
        progress.plan(("sampling", int((counts * paths).sum())), ("filter", len(gb.hit))).stage("sampling")
        t1 = time.perf_counter()
        samples = trace_cached(scene, tracer, gb, counts, paths, seed, rr_depth=p.rr_depth, progress=progress)
        t2 = time.perf_counter()
        progress.stage("filter")
        rec = reconstruct(gb, samples, radius, mu, p.O, seed)
        t3 = time.perf_counter()
        progress.update(len(gb.hit))
        extra = {}
        if p.heuristic_map:
            extra["heuristic"] = window_heuristic(rec.matrices(gb, samples.num_samples), gb.width, gb.height, p.radius)
        layers = aaf_layers(scene, gb, rec, radius, samples, paths, **extra)
        meta = {
            "method": "aaf", "mode": p.mode, "scene": scene.name, "seed": seed, "mp": p.mp, "radius": p.radius,
            "width": gb.width, "height": gb.height, "cached_samples": samples.num_samples,
            "samples_spent": samples.num_samples, "paths_traced": int(samples.paths.sum()),
            "mean_window_radius": float(radius[gb.hit].mean()) if gb.hit.any() else 0.0,
            "time_pass1_s": t1 - t0, "time_sampling_s": t2 - t1, "time_filter_s": t3 - t2,
            "time_s": t3 - t0, "time_heuristic_s": time.perf_counter() - t3,
            "nonfinite_samples": gb.nonfinite + samples.nonfinite,
        }
        return Render(layers, meta)

    def stem(self, params: AafParams) -> str:
        r = f"r{params.radius}" if params.mode == "fixed" else "rmehta"
        s = "smehta" if params.paths is None else f"s{params.paths}"
        return f"{params.mode}_mp{params.mp:g}_{r}_{s}"

    def summary_lines(self, render: Render) -> list[str]:
        m = render.metadata
        return [f"cached samples {m['cached_samples']}, paths {m['paths_traced']}, "
                f"mean window radius {m['mean_window_radius']:.1f} px"]

    def estimate_rays(self, params: AafParams, num_pixels: int) -> float:
        return float(num_pixels) * (params.direct_spp + PROBE_RAYS**2 + params.mp * (params.paths or 64))

    def estimate_memory(self, params: AafParams, num_pixels: int) -> int:
        """~130 B per matrix entry (P (2R+1)^2 of them) for H_Omega, ~1 KB of taps per pixel, ~300 MB of chunks."""
        taps = (2 * params.radius + 1) ** 2 if params.heuristic_map else 0
        return 130 * num_pixels * taps + 1024 * num_pixels + (300 << 20)


def render_aaf(scene: Scene, seed: int = 0, *, tracer: Tracer | None = None, progress: Progress | bool = False,
               **params) -> Render:
    """:class:`Aaf` as a function: ``render_aaf(scene, seed=0, mode="fixed", radius=4, mp=1.5)``."""
    method = Aaf()
    return method.render(scene, tracer or Tracer(scene), seed, method.params(params), as_progress(progress, "aaf"))
