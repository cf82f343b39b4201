"""The two-stage adaptive scheme for ILFR (method.md, section 5; the seed paper's section 3.4).

Stage 1 (heuristic computation): M_1 indirect samples per pixel, a cheap
reconstruction at N_1 rays; a sampler maps the result (:class:`Stage1`) to
per-pixel scores. Stage 2 (final rendering): a budget M_2 = Mbar_2 x P of new
samples (P: the pixels that see a non-black surface, the only ones that need
indirect light) is allocated by score (:func:`allocate`), traced, pooled with the
stage-1 samples or not (the paper's fair comparisons need both), radii are
recomputed on the final set, and the image is reconstructed at N_2.

Only what the sampler needs is computed: a sampler that needs nothing
(``uniform``) skips the stage-1 reconstruction; reuse matrices, per-sample
variances and G-buffers are built only when a sampler's ``needs`` asks.
One stage-1 result serves every sampler of a comparison (:func:`run_stage1`
once, :func:`run_stage2` per sampler).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch

from . import rng
from .errors import InputError
from .integrators.ilfr import (
    Disks, IndirectSamples, indirect_mask, reconstruct, recursive_filter, sample_indirect, sample_variance,
)
from .integrators.path import Render, image_layers
from .samplers import Sampler, Stage1, allocate, get_sampler, pixel_moments, requirements
from .scene.scene import Scene
from .tracer import Tracer

#: Stage1 fields that need the stage-1 reconstruction pass (N_1 rays per pixel)
RECONSTRUCTION_FIELDS = {"matrices", "heuristic"}
#: Stage1 fields that need two sub-paths per sample (per-sample variance)
VARIANCE_FIELDS = {"psi_var"}


@dataclass
class Stage1Result:
    """Stage-1 samples and the :class:`Stage1` view samplers score, plus timings."""

    samples: IndirectSamples
    stage1: Stage1
    counts: np.ndarray  # [P] samples per pixel
    mask: np.ndarray  # [P] pixels that need indirect light
    time_s: dict = field(default_factory=dict)


def ray_moments(pixel: np.ndarray, value: np.ndarray, rays: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel mean [P, 3] and variance of the mean [P, 3] over all ``rays`` [P] pass-1 rays of each pixel.

    Rays that made no sample (the primary or the secondary ray escaped)
    are zeros of the pixel's estimator, so they count: mean = sum / M_p, not sum / (samples with a disk).
    """
    P = len(rays)
    n = rays.astype(np.float64)[:, None]
    s1 = np.stack([np.bincount(pixel, value[:, c], minlength=P) for c in range(3)], 1)
    mean = np.divide(s1, n, out=np.zeros_like(s1), where=n > 0)
    dev = np.stack([np.bincount(pixel, (value[:, c] - mean[pixel, c]) ** 2, minlength=P) for c in range(3)], 1)
    dev += (n - np.bincount(pixel, minlength=P)[:, None]) * mean**2  # the zero-valued rays
    var = np.divide(dev, n * (n - 1), out=np.zeros_like(dev), where=n > 1)
    return mean, var


def build_stage1(scene: Scene, samples: IndirectSamples, mask: np.ndarray, needs: set[str], rec=None,
                 oracle_variance: np.ndarray | None = None) -> Stage1:
    """The :class:`Stage1` view of stage-1 samples: only the fields in ``needs`` (cheap ones always)."""
    cam = scene.camera
    P = cam.num_pixels
    s = samples
    value = s.rho_o * s.psi  # each sample's own estimate of its pixel's indirect radiance
    mean, var = ray_moments(s.pixel, value, s.rays)
    f: dict = dict(sample_pixel=s.pixel, sample_value=value, mean=mean, var=var, mask=mask)
    if needs & {"normal", "albedo", "depth", "normal_var", "albedo_var", "depth_var"}:
        for name, v in (("normal", s.normal_o), ("albedo", s.rho_o)):
            f[name], f[name + "_var"], _ = pixel_moments(s.pixel, v, P)
        d, dv, _ = pixel_moments(s.pixel, s.cam_dist, P)
        scale = max(float(d.max()), 1e-300)
        f["depth"], f["depth_var"] = d / scale, dv / scale**2
    if needs & {"z_min", "z_max", "footprint"}:
        f.update(second_hit_distances(scene, s, P))
    if rec is not None:
        f["heuristic"] = rec.terms.heuristic
        f["matrices"] = rec.matrices
        f["psi"] = s.psi
    if "psi_var" in needs:
        f["psi_var"] = sample_variance(s)
        f["psi"] = s.psi
    if oracle_variance is not None:
        f["oracle_variance"] = oracle_variance
    return Stage1(cam.width, cam.height, **f)


def second_hit_distances(scene: Scene, s: IndirectSamples, P: int, floor_fraction: float = 0.05) -> dict:
    """z_min, z_max [P] from the pass-1 segment lengths |h - o| and the footprint d [P] (aaf.md).

    z_min = max(z_floor, min_k |h_k - o_k|) with z_floor = 5 % of the scene
    size; pixels without samples get z_min = z_max = 0 (the geometric score skips them).
    """
    dist = np.linalg.norm(s.centre - s.origin, axis=1)
    zmin = np.full(P, np.inf)
    np.minimum.at(zmin, s.pixel, dist)
    zmax = np.zeros(P)
    np.maximum.at(zmax, s.pixel, dist)
    t, _, _ = pixel_moments(s.pixel, s.cam_dist, P)
    has = np.isfinite(zmin)
    zmin = np.where(has, np.maximum(zmin, floor_fraction * scene.diagonal), 0.0)
    footprint = scene.camera.pixel_footprint(torch.from_numpy(t)).numpy()
    return {"z_min": zmin, "z_max": zmax, "footprint": footprint}


def run_stage1(
    scene: Scene,
    tracer: Tracer,
    needs: set[str],
    seed: int,
    m1: int = 1,
    n1: int = 16,
    oracle_variance: np.ndarray | None = None,
    progress: bool = False,
) -> Stage1Result:
    """Stage 1: M_1 samples per pixel (that needs indirect light) and, if needed, a reconstruction at N_1."""
    if "oracle_variance" in needs and oracle_variance is None:
        raise InputError(None, "sampler", "the oracle sampler needs a measured per-pixel variance map "
                         "(oracle_variance, e.g. from a many-seed run); none was given")
    t0 = time.perf_counter()
    mask = indirect_mask(scene, tracer)
    counts = np.where(mask, m1, 0).astype(np.int64)
    samples = sample_indirect(scene, tracer, counts, seed, rng.PASS_INDIRECT,
                              psi_variance=bool(needs & VARIANCE_FIELDS), progress=progress)
    t1 = time.perf_counter()
    rec = None
    if needs & RECONSTRUCTION_FIELDS:
        disks = Disks.build(samples, scene.epsilon)
        rec = reconstruct(scene, tracer, disks, n1, seed, keep_matrices="matrices" in needs, tag=rng.PASS_HEURISTIC,
                          progress=progress)
    st = build_stage1(scene, samples, mask, set(needs), rec, oracle_variance)
    t2 = time.perf_counter()
    return Stage1Result(samples, st, counts, mask, {"stage1_sampling_s": t1 - t0, "stage1_heuristic_s": t2 - t1})


def run_stage2(
    scene: Scene,
    tracer: Tracer,
    stage1: Stage1Result,
    sampler: Sampler | str | dict,
    seed: int,
    mbar2: float = 7.0,
    n2: int = 512,
    pool: bool = True,
    rounds: int = 1,
    n1: int = 16,
    cap: int | None = None,
    floor: int = 0,
    recursive_passes: int = 0,
    progress: bool = False,
) -> Render:
    """Stage 2 for one sampler: allocate Mbar_2 x P samples by score (in ``rounds`` rounds,
    rescoring between them), trace them, pool or discard stage 1, rebuild the disks, reconstruct at N_2.

    Layers: image, direct, indirect, heuristic (final H_p), support, score
    (the first round's), allocation (indirect samples per pixel in the final
    set). Metadata: samples spent (stage 1 + stage 2, discarded ones
    included), time per stage.
    """
    sampler = get_sampler(sampler) if not isinstance(sampler, Sampler) else sampler
    t0 = time.perf_counter()
    mask = stage1.mask
    budget_total = int(round(mbar2 * int(mask.sum())))
    per_round = [budget_total // rounds + (1 if r < budget_total % rounds else 0) for r in range(rounds)]
    st, first_scores = stage1.stage1, None
    final = stage1.samples if pool else None
    spent = stage1.samples.rays.sum()
    for r, budget in enumerate(per_round):
        scores = sampler(st)  # checks that stage 1 has what the sampler needs
        first_scores = scores if first_scores is None else first_scores
        counts = allocate(scores, budget, cap=cap, floor=floor, mask=mask)
        new = sample_indirect(scene, tracer, counts, seed, rng.PASS_STAGE2 + 16 * r,
                              psi_variance=stage1.samples.psi_var is not None, progress=progress)
        spent += new.rays.sum()
        final = new if final is None else final.pooled(new)
        if r + 1 < rounds:  # rescore on everything traced so far
            needs = requirements([sampler])
            rec = None
            if needs & RECONSTRUCTION_FIELDS:
                rec = reconstruct(scene, tracer, Disks.build(final, scene.epsilon), n1, seed,
                                  keep_matrices="matrices" in needs, tag=rng.PASS_HEURISTIC + 16 * (r + 1))
            st = build_stage1(scene, final, mask, needs, rec, stage1.stage1.oracle_variance)
    t1 = time.perf_counter()
    disks = Disks.build(final, scene.epsilon)
    psi = recursive_filter(scene, tracer, disks, seed, passes=recursive_passes) if recursive_passes else final.psi
    rec = reconstruct(scene, tracer, disks, n2, seed, psi=psi, progress=progress)
    t2 = time.perf_counter()
    cam = scene.camera
    layers = image_layers(
        cam, image=rec.direct + rec.terms.indirect, direct=rec.direct, indirect=rec.terms.indirect,
        heuristic=rec.terms.heuristic, support=rec.supported_fraction(n2),
        score=np.nan_to_num(first_scores, nan=0.0, posinf=0.0, neginf=0.0), allocation=final.rays,
    )
    meta = {
        "method": "ilfr_adaptive", "sampler": sampler.name, "scene": scene.name, "seed": seed, "n2": n2,
        "mbar2": mbar2, "pool": pool, "rounds": rounds, "width": cam.width, "height": cam.height,
        "samples_spent": int(spent), "samples_used": int(final.rays.sum()), "indirect_samples": final.num_samples,
        "reconstruction_rays": rec.rays, "unsupported_rays": rec.unsupported_rays,
        "fallback_pixels": rec.fallback_pixels, "disk_hits_per_ray": rec.disk_hits / max(rec.rays, 1),
        **stage1.time_s, "stage2_sampling_s": t1 - t0, "final_render_s": t2 - t1,
        "time_s": sum(stage1.time_s.values()) + (t2 - t0), "nonfinite_samples": final.nonfinite + rec.nonfinite,
    }
    return Render(layers, meta)


def render_adaptive(
    scene: Scene,
    sampler: str | dict = "covariance",
    seed: int = 0,
    m1: int = 1,
    n1: int = 16,
    mbar2: float = 7.0,
    n2: int = 512,
    pool: bool = True,
    rounds: int = 1,
    recursive_passes: int = 0,
    oracle_variance: np.ndarray | None = None,
    tracer: Tracer | None = None,
    progress: bool = False,
) -> Render:
    """Two-stage adaptive ILFR with one sampler (defaults: the seed paper's covariance setting)."""
    tracer = tracer or Tracer(scene)
    s = get_sampler(sampler)
    st1 = run_stage1(scene, tracer, requirements([s]), seed, m1, n1, oracle_variance, progress)
    return run_stage2(scene, tracer, st1, s, seed, mbar2, n2, pool, rounds, n1, recursive_passes=recursive_passes,
                      progress=progress)
