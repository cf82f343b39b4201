"""Indirect light field reconstruction (ILFR) as sparse reuse matrices.

Lehtinen, Aila, Laine, Durand, "Reconstructing the indirect light field for
global illumination", ACM TOG 31(4), 2012, as specified in README, Method M6,
with the reconstruction written as I = direct + A psi / N_s (README, Method M2).

- Pass 1 (:func:`sample_indirect`): per pixel M_p jittered camera rays, one
  cosine-weighted secondary ray each; each secondary hit h becomes a disk
  (centre h, normal facing the origin o, value psi).
- Disks (:class:`reuse_torch.reuse.disks.Disks`): radii from 12 anisotropic
  neighbours, shrunk by the empty pass-1 segments, and a BVH over them.
- Pass 2 (:func:`reconstruct`, :mod:`.ilfr_pass2`): N jittered rays per
  pixel; direct light at the primary hit by NEE + BSDF sampling (power
  heuristic, the reconstruction ray doubling as the BSDF sample); one
  cosine-weighted ray against the disks, folded into the pixel terms in one
  fused pass per block (:mod:`reuse_torch.reuse.pixel_fold`).
- Recursive filtering (:func:`recursive_filter`, optional): psi_s <- direct_s
  + rho_s mean(L~ of 16 gather rays), Jacobi, ``passes`` times.

One deliberate difference from Method M6, step 3 of pass 1: psi_k excludes the
emission at h. Pass 2 estimates all direct light at the primary hit apart,
so a reconstruction ray that reached an emitter's disk would count that light
twice; leaving Le(h) out keeps I unbiased against the path-traced reference.
"""

from __future__ import annotations

import time
from typing import Annotated, Literal, Optional

import numpy as np
import torch
from pydantic import Field

from .. import rng
from ..reuse.disks import Disks
from ..reuse.samples import SAMPLE_FIELDS, IndirectSamples
from ..sampling import cosine_hemisphere
from ..scene.scene import Scene
from ..tracer import Hits, Tracer
from ..film import Render, image_layers, zero_nonfinite
from ..params import Count, NonNegative, Parameters
from ..progress import NO_PROGRESS, Progress, as_progress
from .base import Method, register_method
from .ilfr_pass2 import Reconstruction, SceneDiskQuery, query_in_scene, reconstruct  # noqa: F401 (re-exported)
from .path import path_radiance

SAMPLE_STRIDE = 1 << 24  # sample counter = pixel * stride + j: unique for j < 16 M per pixel


# --------------------------------------------------------------------------- pass 1
def indirect_mask(scene: Scene, tracer: Tracer, rays_per_axis: int = 2) -> np.ndarray:
    """[P] bool: pixels whose footprint sees a surface with non-zero albedo.

    The others (sky, black emitters) need no indirect samples. Probed with a
    stratified k x k grid of camera rays per pixel, so edge pixels partly
    covered by geometry count as covered.
    """
    cam = scene.camera
    k = rays_per_axis
    pix = torch.arange(cam.num_pixels).repeat_interleave(k * k)
    g = (torch.arange(k * k) % k, torch.arange(k * k) // k)
    jit = torch.stack([(g[0] + 0.5) / k, (g[1] + 0.5) / k], 1).repeat(cam.num_pixels, 1).to(torch.float64)
    hits = tracer.intersect(*cam.generate_rays(pix, jit))
    ok = hits.mask & (scene.albedo()[hits.prim.clamp_min(0)].amax(1) > 0)
    return ok.reshape(-1, k * k).any(1).numpy()


def _surface_frame(scene: Scene, hits: Hits, incoming: torch.Tensor):
    """(positions, normals facing the incoming rays, albedo) of valid hits."""
    n = torch.where(((hits.normal * incoming).sum(1) < 0)[:, None], hits.normal, -hits.normal)
    return hits.position, n, scene.albedo()[hits.prim.clamp_min(0)]


def sample_indirect(
    scene: Scene,
    tracer: Tracer,
    counts: np.ndarray,
    seed: int,
    tag: int = rng.PASS_INDIRECT,
    rr_depth: int = 5,
    psi_variance: bool = False,
    progress: Progress = NO_PROGRESS,
    samples_per_chunk: int = 1 << 17,
    drop_black: bool = True,
) -> IndirectSamples:
    """Pass 1: ``counts[p]`` indirect light samples from pixel p (README, Method M6, pass 1).

    psi_k is the path-traced radiance leaving h_k toward o_k (NEE + MIS and
    Russian roulette from vertex ``rr_depth``), emission at h excluded (see the
    module docstring). With ``psi_variance`` a second, independent sub-path b
    is traced to estimate Var[psi_k] = (a - b)^2 / 2; psi_k stays a, so the
    image does not depend on whether the variance was asked for (the second
    sub-path costs time, not quality).

    With ``drop_black`` a secondary ray that ends on a black surface (albedo
    0: psi = 0 exactly) makes no sample, as an escaped ray makes none; the
    scene-guided query supports rays onto black surfaces with L~ = 0, so such
    samples would only shrink other disks. Far black geometry then changes
    nothing (README, Method M0). The faithful disk query needs them to occlude
    (``drop_black=False``).
    """
    counts = np.asarray(counts, np.int64)
    P = scene.camera.num_pixels
    if counts.shape != (P,) or (counts < 0).any() or (counts >= SAMPLE_STRIDE).any():
        raise ValueError(f"counts must be [P={P}] integers in [0, {SAMPLE_STRIDE})")
    key = rng.stream_key(seed, tag)
    key2 = rng.stream_key(seed, tag, 1)
    pixel_all = np.repeat(np.arange(P), counts)
    j_all = np.arange(len(pixel_all)) - np.repeat(np.cumsum(counts) - counts, counts)
    parts, escaped, missed, nonfinite = [], 0, 0, 0
    starts = range(0, len(pixel_all), samples_per_chunk)
    for s0 in starts:
        pix = torch.from_numpy(pixel_all[s0 : s0 + samples_per_chunk])
        progress.update(len(pix))
        sid = pix * SAMPLE_STRIDE + torch.from_numpy(j_all[s0 : s0 + samples_per_chunk])
        o_cam, d_cam = scene.camera.generate_rays(pix, rng.uniform(key, sid, 0, 2))
        prim = tracer.intersect(o_cam, d_cam)
        x, n, rho_o = _surface_frame(scene, prim, d_cam)
        ok = prim.mask & (rho_o.amax(1) > 0)
        missed += int((~prim.mask).sum())
        idx = torch.nonzero(ok).flatten()
        x, n, rho_o, pix, sid, t_cam = x[idx], n[idx], rho_o[idx], pix[idx], sid[idx], prim.t[idx]
        d2 = cosine_hemisphere(rng.uniform(key, sid, 2, 2), n)
        o2 = tracer.offset_origin(x, n, prim.prim[idx])
        sec = tracer.intersect(o2, d2)
        stays = sec.mask & torch.from_numpy(scene.reflecting_faces()[sec.prim.clamp_min(0).numpy()]) if drop_black \
            else sec.mask
        escaped += int((~stays).sum())
        keep = torch.nonzero(stays).flatten()
        sec, o2, d2, x, n, rho_o, pix, sid, t_cam = (sec.select(keep), o2[keep], d2[keep], x[keep], n[keep],
                                                      rho_o[keep], pix[keep], sid[keep], t_cam[keep])
        h, n_h, rho_h = _surface_frame(scene, sec, d2)
        L = path_radiance(scene, tracer, o2, d2, key, sid, dim0=4, rr_depth=rr_depth, first_hits=sec)
        psi, psi_d, var = L.direct + L.indirect, L.direct, None
        ok, bad = zero_nonfinite(psi, psi_d)
        if psi_variance:
            L2 = path_radiance(scene, tracer, o2, d2, key2, sid, dim0=4, rr_depth=rr_depth, first_hits=sec)
            b = L2.direct + L2.indirect
            ok = ok & zero_nonfinite(b, L2.direct)[0]
            bad = int((~ok).sum())
            var = ((psi - b) ** 2 / 2).numpy()  # E[(a - b)^2] = 2 Var[a]; psi stays a, as without the estimate
        nonfinite += bad
        if bad:  # a NaN/Inf sample becomes a black one (and is counted), never a NaN image
            psi, psi_d = torch.where(ok[:, None], psi, 0.0), torch.where(ok[:, None], psi_d, 0.0)
            var = None if var is None else np.where(ok.numpy()[:, None], var, 0.0)
        parts.append(dict(centre=h.numpy(), normal=n_h.numpy(), origin=x.numpy(), psi=psi.numpy(),
                          psi_direct=psi_d.numpy(), rho_h=rho_h.numpy(), rho_o=rho_o.numpy(), normal_o=n.numpy(),
                          cam_dist=t_cam.numpy(), pixel=pix.numpy(), psi_var=var))
    empty = {k: np.zeros((0, 3)) for k in SAMPLE_FIELDS}
    empty.update(cam_dist=np.zeros(0), pixel=np.zeros(0, np.int64), psi_var=np.zeros((0, 3)) if psi_variance else None)
    parts = parts or [empty]
    cat = {k: (None if parts[0][k] is None else np.concatenate([p[k] for p in parts])) for k in SAMPLE_FIELDS}
    return IndirectSamples(**cat, rays=counts.copy(), escaped=escaped, primary_missed=missed, nonfinite=nonfinite)


def sample_variance(samples: IndirectSamples, k: int = 12) -> np.ndarray:
    """s_k^2 [M, 3], an estimate of Var[psi_k] for the variance split (README, Method M3).

    psi_k is random through its sub-path (given h_k) and through where h_k
    lands. The first part is the two-sub-path estimate ``psi_var``; the second
    is the spread of psi over the k nearest cached samples (the values psi
    takes at nearby landing points). Measured on the Cornell box (32 seeds),
    the sum predicts the empirical pixel variance within 3x on ~85 % of
    pixels; the sub-path part alone underestimates it ~5x.
    """
    from scipy.spatial import cKDTree

    if samples.psi_var is None:
        raise ValueError("pass 1 ran without psi_variance=True: no per-sample variance to build on")
    M = samples.num_samples
    if M < 2:
        return samples.psi_var.copy()
    _, nb = cKDTree(samples.centre).query(samples.centre, k=min(k, M))
    return samples.psi_var + np.var(samples.psi[nb], axis=1, ddof=1)


# --------------------------------------------------------------------------- recursive filtering
def recursive_filter(
    scene: Scene,
    tracer: Tracer,
    disks: Disks,
    seed: int,
    gather_rays: int = 16,
    passes: int = 1,
    query: str = "scene",
) -> np.ndarray:
    """Filtered psi [M, 3] (README, Method M6, recursive filtering): Jacobi updates
    psi_s <- direct_s + rho_s mean_{supported g} L~_g, with G gather rays per
    disk cast from h_s + eps n_s through the same disk query (a gather ray
    that leaves the scene counts, with L~ = 0, as in :func:`reconstruct`). The
    disk geometry (hence the reconstruction weights) is unchanged.
    """
    s = disks.samples
    M = s.num_samples
    if M == 0 or passes < 1:
        return s.psi.copy()
    key = rng.stream_key(seed, rng.PASS_GATHER)
    src = torch.arange(M).repeat_interleave(gather_rays)
    gid = src * gather_rays + torch.arange(gather_rays).repeat(M)
    nrm = torch.from_numpy(s.normal)[src]
    o = torch.from_numpy(s.centre)[src] + scene.epsilon * nrm
    d = cosine_hemisphere(rng.uniform(key, gid, 0, 2), nrm)
    q = query_in_scene(tracer, disks, o, d, scene.epsilon, query=query)
    rows, idx, wgt = np.repeat(np.arange(len(gid)), np.diff(q.ray_ptr)), q.disk_idx, q.weight
    sup = q.supported.reshape(M, gather_rays)
    n_sup = sup.sum(1)[:, None]
    psi = s.psi.copy()
    for _ in range(passes):
        contrib = wgt[:, None] * psi[idx]  # L~_g = sum_k u_{g,k} psi_k; unsupported and escaped rows are empty
        lt = np.stack([np.bincount(rows, contrib[:, c], minlength=len(gid)) for c in range(3)], 1)
        mean = (lt.reshape(M, gather_rays, 3) * sup[:, :, None]).sum(1) / np.maximum(n_sup, 1)
        psi = np.where(n_sup > 0, s.psi_direct + s.rho_h * mean, psi)  # Jacobi: all from the old psi
    return psi


# --------------------------------------------------------------------------- the method
class IlfrParams(Parameters):
    """Parameters of uniform ILFR (README, Method M6)."""

    mp: Count = Field(1, description="M_p, indirect light samples (disks) per pixel")
    n: Count = Field(512, description="N, reconstruction rays per pixel")
    rr_depth: Count = Field(5, description="first vertex of Russian roulette in the pass-1 sub-paths")
    recursive_passes: NonNegative = Field(0, description="recursive filtering passes over the disks, 0: off")
    gather_rays: Count = Field(16, description="gather rays per disk for recursive filtering")
    variance_maps: bool = Field(False, description="also write V, C (eq. 3 terms) and the predicted variance")
    r_max_factor: Optional[Annotated[float, Field(gt=0.0)]] = Field(
        None, description="clamp disk radii at this multiple of their median (an ablation), null: no clamp")
    query: Literal["scene", "disks"] = Field(
        "scene", description="pass-2 disk query: disks near each ray's scene hit (scene) or the disks alone (disks, "
                             "ilfr.md's faithful query; biased low, README M6.7)")


def ilfr_summary_lines(metadata: dict) -> list[str]:
    """The reuse counters of an ILFR render, for the CLI summary."""
    m = metadata
    return [f"indirect samples {m['indirect_samples']}, unsupported rays {m['unsupported_rays']} of "
            f"{m['reconstruction_rays']}, fallback pixels {m['fallback_pixels']}, "
            f"disk hits per ray {m['disk_hits_per_ray']:.1f}"]


@register_method
class Ilfr(Method):
    """Indirect light field reconstruction with uniform M_p samples per pixel."""

    name = "ilfr"
    summary = "indirect light field reconstruction (Lehtinen et al. 2012): disks reused by N rays per pixel"
    Params = IlfrParams
    rate_keys = ("mp", "n")
    preview = {"mp": 1, "n": 2, "gather_rays": 2}

    def render(self, scene: Scene, tracer: Tracer, seed: int, params: IlfrParams,
               progress: Progress = NO_PROGRESS, counts: np.ndarray | None = None) -> Render:
        """ILFR image with uniform M_p (or explicit per-pixel ``counts`` [P]) and N rays per pixel.

        Layers: image, direct, indirect, heuristic (H_p), support (N_s / N), and
        with ``variance_maps`` also V, C (the terms of eq. 3, divided by N_s^2)
        and predicted_variance = (V + C) / N_s^2, with s_k^2 from
        :func:`sample_variance`.
        """
        p = params
        cam = scene.camera
        t0 = time.perf_counter()
        needs = indirect_mask(scene, tracer)
        if counts is None:
            counts = np.where(needs, p.mp, 0)
        M, P = int(np.sum(counts)), cam.num_pixels
        progress.plan(("pass 1", M, 4.0), ("radii", M, 2.0), ("recursive filtering", M * p.gather_rays * p.recursive_passes),
                      ("reconstruction", P * p.n))
        progress.stage("pass 1")
        samples = sample_indirect(scene, tracer, counts, seed, rr_depth=p.rr_depth, psi_variance=p.variance_maps,
                                  drop_black=p.query == "scene",
                                  progress=progress)
        t1 = time.perf_counter()
        progress.stage("radii")
        median_r = None
        disks = Disks.build(samples, scene.epsilon)
        if p.r_max_factor is not None and samples.num_samples:
            median_r = float(np.median(disks.radii))
            disks = Disks.build(samples, scene.epsilon, r_max=p.r_max_factor * median_r)
        progress.update(M)
        t2 = time.perf_counter()
        progress.stage("recursive filtering")
        psi = (recursive_filter(scene, tracer, disks, seed, p.gather_rays, p.recursive_passes, p.query)
               if p.recursive_passes else samples.psi)
        progress.update(M * p.gather_rays * p.recursive_passes)
        s2 = sample_variance(samples) if p.variance_maps else None
        progress.stage("reconstruction")
        rec = reconstruct(scene, tracer, disks, p.n, seed, psi=psi, psi_var=s2, progress=progress, query=p.query)
        t3 = time.perf_counter()
        layers = image_layers(cam, image=rec.direct + rec.terms.indirect, direct=rec.direct,
                              indirect=rec.terms.indirect, heuristic=rec.terms.heuristic,
                              support=rec.supported_fraction(p.n))
        if p.variance_maps:
            ns2 = np.maximum(rec.n_support, 1)[:, None] ** 2
            layers.update(image_layers(cam, V=rec.terms.V / ns2, C=rec.terms.C / ns2,
                                       predicted_variance=rec.terms.predicted_variance(rec.n_support)))
        meta = {
            "method": "ilfr", "scene": scene.name, "seed": seed, "mp": p.mp, "n": p.n, "query": p.query, "width": cam.width,
            "height": cam.height, "indirect_samples": samples.num_samples, "pass1_rays": int(samples.rays.sum()),
            "samples_spent": int(samples.rays.sum()), "escaped": samples.escaped,
            "pixels_without_indirect": int((~needs).sum()), "recursive_passes": p.recursive_passes,
            "reconstruction_rays": rec.rays, "unsupported_rays": rec.unsupported_rays,
            "fallback_pixels": rec.fallback_pixels, "disk_hits_per_ray": rec.disk_hits / max(rec.rays, 1),
            "time_pass1_s": t1 - t0, "time_radii_s": t2 - t1, "time_pass2_s": rec.time_s,
            "time_s": t3 - t0, "nonfinite_samples": samples.nonfinite + rec.nonfinite,
            "r_max": median_r and p.r_max_factor * median_r,
        }
        return Render(layers, meta)

    def stem(self, params: IlfrParams) -> str:
        rf = f"_rf{params.recursive_passes}" if params.recursive_passes else ""
        return f"mp{params.mp}_n{params.n}{rf}"

    def summary_lines(self, render: Render) -> list[str]:
        return ilfr_summary_lines(render.metadata)

    def unused(self, params: IlfrParams) -> dict[str, str]:
        return {} if params.recursive_passes else {"gather_rays": "has no effect without recursive_passes >= 1"}

    def estimate_rays(self, params: IlfrParams, num_pixels: int) -> float:
        return float(num_pixels) * (params.mp * (1 + params.gather_rays * params.recursive_passes) + params.n)

    def estimate_memory(self, params: IlfrParams, num_pixels: int) -> int:
        return ilfr_memory(num_pixels * params.mp, num_pixels, params.gather_rays if params.recursive_passes else 0)


def ilfr_memory(disks: int, num_pixels: int, gather_rays: int = 0, matrix_rays: int = 0) -> int:
    """Coarse peak bytes of an ILFR render (see :mod:`reuse_torch.resources`).

    ~600 B per disk (samples, radii, BVH, KNN and shrink temporaries), ~300 B
    per recursive-filtering gather ray (all in flight at once), ~250 B per
    pixel of outputs, ~800 B per kept reuse-matrix row entry (``matrix_rays``
    per pixel, ~12 entries each), and ~400 MB of per-chunk buffers.
    """
    return (600 * disks + 300 * disks * gather_rays + 250 * num_pixels + 64 * 12 * num_pixels * matrix_rays
            + (400 << 20))


def render_ilfr(scene: Scene, seed: int = 0, *, tracer: Tracer | None = None, progress: Progress | bool = False,
                counts: np.ndarray | None = None, **params) -> Render:
    """:class:`Ilfr` as a function: ``render_ilfr(scene, seed=0, mp=4, n=64)``; keywords are :class:`IlfrParams`."""
    method = Ilfr()
    return method.render(scene, tracer or Tracer(scene), seed, method.params(params),
                         as_progress(progress, "ilfr"), counts=counts)
