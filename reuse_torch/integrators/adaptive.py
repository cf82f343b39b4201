"""Two-stage adaptive ILFR: the method ``adaptive`` (README, Method M5; the seed paper's section 3.4).

The scheme is :mod:`.two_stage`'s; this module is ILFR's side of it
(:class:`IlfrBackend`): stage-1 samples are pass-1 disks, the heuristic pass
is a reconstruction at N_1 rays (the reuse matrices H_p is computed from), a
sampler sees the :class:`Stage1` view :func:`build_stage1` makes, and the
final image rebuilds the disks on the pooled samples and reconstructs at N_2.

Only what the sampler needs is computed: a sampler that needs nothing
(``uniform``) skips the stage-1 reconstruction; reuse matrices, per-sample
variances and G-buffers are built only when a sampler's ``needs`` asks.
One stage-1 result serves every sampler of a comparison (:func:`run_stage1`
once, :func:`run_stage2` per sampler).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from pydantic import Field

from ..errors import InputError
from ..film import Render, image_layers, pixel_sum
from ..params import Count, NonNegative
from ..progress import NO_PROGRESS, Progress, as_progress
from ..reuse.disks import Disks
from ..reuse.samples import IndirectSamples
from ..samplers import Sampler, Stage1, get_sampler, pixel_moments, requirements
from ..scene.scene import Scene
from ..tracer import Tracer
from . import two_stage
from .base import Method, register_method
from .ilfr import (
    ilfr_memory, ilfr_summary_lines, indirect_mask, reconstruct, recursive_filter, sample_indirect, sample_variance,
)
from .two_stage import Stage1Result


class AdaptiveParams(two_stage.TwoStageParams):
    """Parameters of two-stage adaptive ILFR (README, Method M5; the seed paper's section 3.4)."""

    n1: Count = Field(16, description="N_1, stage-1 reconstruction rays per pixel (for samplers that need H_p)")
    n2: Count = Field(512, description="N_2, final reconstruction rays per pixel")
    recursive_passes: NonNegative = Field(0, description="recursive filtering passes before the final reconstruction")


#: Stage1 fields that need the stage-1 reconstruction pass (N_1 rays per pixel)
RECONSTRUCTION_FIELDS = frozenset({"matrices", "heuristic"})
#: Stage1 fields that need two sub-paths per sample (per-sample variance)
VARIANCE_FIELDS = frozenset({"psi_var"})


def ray_moments(pixel: np.ndarray, value: np.ndarray, rays: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel mean [P, 3] and variance of the mean [P, 3] over all ``rays`` [P] pass-1 rays of each pixel.

    Rays that made no sample (the primary or the secondary ray escaped)
    are zeros of the pixel's estimator, so they count: mean = sum / M_p, not sum / (samples with a disk).
    """
    P = len(rays)
    n = rays.astype(np.float64)[:, None]
    s1 = pixel_sum(pixel, value, P)
    mean = np.divide(s1, n, out=np.zeros_like(s1), where=n > 0)
    dev = pixel_sum(pixel, (value - mean[pixel]) ** 2, P)
    dev += (n - np.bincount(pixel, minlength=P)[:, None]) * mean**2  # the zero-valued rays
    var = np.divide(dev, n * (n - 1), out=np.zeros_like(dev), where=n > 1)
    return mean, var


def build_stage1(scene: Scene, samples: IndirectSamples, mask: np.ndarray, needs: set[str], rec=None,
                 oracle_variance: np.ndarray | None = None) -> Stage1:
    """The :class:`Stage1` view of ILFR stage-1 samples: only the fields in ``needs`` (cheap ones always)."""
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
        scale = float(d.max()) if d.size and d.max() > 0 else 1.0  # depth normalised to [0, 1]
        f["depth"], f["depth_var"] = d / scale, dv / scale**2
    if needs & {"z_min", "z_max", "footprint"}:
        f.update(second_hit_distances(scene, s, P))
    if rec is not None:
        f["heuristic"] = fallback_heuristic(rec.terms.heuristic, rec.fallback_mask, mask)
        f["matrices"] = rec.matrices
        f["psi"] = s.psi
    if "psi_var" in needs:
        f["psi_var"] = sample_variance(s)
        f["psi"] = s.psi
    if oracle_variance is not None:
        f["oracle_variance"] = oracle_variance
    return Stage1(cam.width, cam.height, **f)


def fallback_heuristic(heuristic: np.ndarray, fallback: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """H_p [P] with the fallback pixels scored as the most reused ones (README, Method M7, fallback pixels).

    A pixel none of whose N_1 rays found a disk falls back to its own pass-1
    samples (M6, step 6): its row has A^2 = B, so H_p = 0 and the covariance
    sampler would never give it a sample, although it is the pixel reuse
    could not reach at all (a gap, a contact). It gets the largest H_p of the
    masked pixels instead; ``fallback`` [P] bool, ``mask`` [P] bool.
    """
    fb = fallback & mask
    if not fb.any():
        return heuristic
    rest = heuristic[mask & ~fallback]
    top = float(rest.max()) if rest.size and rest.max() > 0 else 1.0
    return np.where(fb, top, heuristic)


def second_hit_distances(scene: Scene, s: IndirectSamples, P: int, floor_fraction: float = 0.05) -> dict:
    """z_min, z_max [P] from the pass-1 segment lengths |h - o| and the footprint d [P] (README, Method M8).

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
    zmin = np.where(has, np.maximum(zmin, floor_fraction * scene.length_scale), 0.0)
    footprint = scene.camera.pixel_footprint(torch.from_numpy(t)).numpy()
    return {"z_min": zmin, "z_max": zmax, "footprint": footprint}


@dataclass(frozen=True)
class IlfrBackend:
    """ILFR as a :class:`~reuse_torch.integrators.two_stage.ReuseBackend`: disks from pass-1 samples.

    The heuristic pass is a reconstruction at ``n1`` rays per pixel on the
    stage-1 disks (reuse matrices kept when a sampler reads them).
    """

    n1: int = 16
    heuristic_fields: frozenset = RECONSTRUCTION_FIELDS
    variance_fields: frozenset = VARIANCE_FIELDS

    def mask(self, scene: Scene, tracer: Tracer) -> np.ndarray:
        return indirect_mask(scene, tracer)

    def trace(self, scene, tracer, counts, seed, tag, variance, progress) -> IndirectSamples:
        return sample_indirect(scene, tracer, counts, seed, tag, psi_variance=variance, progress=progress)

    def heuristic_pass(self, scene, tracer, samples, seed, tag, needs, progress):
        return reconstruct(scene, tracer, Disks.build(samples, scene.epsilon), self.n1, seed,
                           keep_matrices="matrices" in needs, tag=tag, progress=progress)

    def stage1_view(self, scene, samples, mask, needs, heuristic, oracle_variance) -> Stage1:
        return build_stage1(scene, samples, mask, needs, heuristic, oracle_variance)


def run_stage1(scene: Scene, tracer: Tracer, needs: set[str], seed: int, m1: int = AdaptiveParams.default("m1"),
               n1: int = AdaptiveParams.default("n1"), oracle_variance: np.ndarray | None = None,
               progress: Progress = NO_PROGRESS) -> Stage1Result:
    """ILFR stage 1: M_1 samples per pixel (that needs indirect light) and, if needed, a reconstruction at N_1."""
    return two_stage.run_stage1(IlfrBackend(n1), scene, tracer, needs, seed, m1, oracle_variance, progress)


def run_stage2(
    scene: Scene,
    tracer: Tracer,
    stage1: Stage1Result,
    sampler: Sampler | str | dict,
    seed: int,
    progress: Progress = NO_PROGRESS,
    **params,
) -> Render:
    """ILFR stage 2 for one sampler: spend Mbar_2 x P samples by score (:func:`two_stage.run_stage2`),
    rebuild the disks on the final set, reconstruct at N_2.

    ``params``: the :class:`AdaptiveParams` fields of stage 2 (mbar2, n2, pool,
    rounds, n1 for rescoring, cap, floor, recursive_passes; m1 is stage 1's).
    Layers: image, direct, indirect, heuristic (final H_p), support, score
    (the first round's), allocation (indirect samples per pixel in the final
    set). Metadata: samples spent (stage 1 + stage 2, discarded ones
    included), time per stage, the rounds' budgets and how much rescoring moved the scores.
    """
    sampler = get_sampler(sampler) if not isinstance(sampler, Sampler) else sampler
    p = AdaptiveParams.parse(params, what="method adaptive")
    s2 = two_stage.run_stage2(IlfrBackend(p.n1), scene, tracer, stage1, sampler, seed, mbar2=p.mbar2, pool=p.pool,
                              rounds=p.rounds, cap=p.cap, floor=p.floor, progress=progress)
    final = s2.final
    t1 = time.perf_counter()
    progress.stage("radii")
    disks = Disks.build(final, scene.epsilon)
    progress.update(final.num_samples)
    psi = recursive_filter(scene, tracer, disks, seed, passes=p.recursive_passes) if p.recursive_passes else final.psi
    progress.stage("reconstruction")
    rec = reconstruct(scene, tracer, disks, p.n2, seed, psi=psi, progress=progress)
    t2 = time.perf_counter()
    cam = scene.camera
    layers = image_layers(
        cam, image=rec.direct + rec.terms.indirect, direct=rec.direct, indirect=rec.terms.indirect,
        heuristic=rec.terms.heuristic, support=rec.supported_fraction(p.n2),
        score=np.nan_to_num(s2.round_scores[0], nan=0.0, posinf=0.0, neginf=0.0), allocation=final.rays,
    )
    meta = {
        "method": "ilfr_adaptive", "sampler": sampler.name, "scene": scene.name, "seed": seed, "n2": p.n2,
        "mbar2": p.mbar2, "pool": p.pool, "rounds": p.rounds, "round_budgets": s2.round_budgets,
        "round_score_change": s2.score_changes, "allocation_modal_share": s2.modal_share,
        "allocation_modal_count": s2.modal_count, "width": cam.width, "height": cam.height,
        "samples_spent": s2.spent, "samples_used": int(final.rays.sum()), "indirect_samples": final.num_samples,
        "reconstruction_rays": rec.rays, "unsupported_rays": rec.unsupported_rays,
        "fallback_pixels": rec.fallback_pixels, "disk_hits_per_ray": rec.disk_hits / max(rec.rays, 1),
        **stage1.time_s, "stage2_sampling_s": s2.time_s, "final_render_s": t2 - t1,
        "time_s": sum(stage1.time_s.values()) + s2.time_s + (t2 - t1),
        "nonfinite_samples": final.nonfinite + rec.nonfinite,
    }
    return Render(layers, meta)


def _stage2_options(p: AdaptiveParams) -> dict:
    """The stage-2 part of ``p`` (everything but the sampler and M_1)."""
    return {k: v for k, v in p.as_dict().items() if k not in ("sampler", "m1")}


@register_method
class Adaptive(Method):
    """Two-stage adaptive ILFR: stage 1 scores pixels with a sampler, stage 2 spends the budget by score."""

    name = "adaptive"
    summary = "two-stage adaptive ILFR: a sampler's stage-1 scores allocate Mbar_2 x P extra samples"
    Params = AdaptiveParams
    rate_keys = ("m1", "n1", "mbar2", "n2", "pool")
    preview = {"m1": 1, "n1": 2, "mbar2": 1.0, "n2": 2, "rounds": 1, "cap": None, "floor": 0}

    def share_key(self, params: AdaptiveParams) -> tuple:
        """Samplers with the same M_1, N_1 and per-sample-variance need share one stage 1 per seed."""
        traced_variance = bool(set(params.sampler.build().needs) & VARIANCE_FIELDS)
        return (params.m1, params.n1, traced_variance)

    def check_inputs(self, params: AdaptiveParams) -> None:
        """A sampler that needs data no stage 1 computes (the oracle) cannot run from the CLI or a config."""
        ext = params.sampler.build().external_needs
        if ext:
            field, what = next(iter(ext.items()))
            raise InputError(None, "sampler", f"sampler '{params.sampler.name}' needs Stage1.{field} ({what}), "
                                              "which neither the CLI nor the harness provides")

    def render(self, scene: Scene, tracer: Tracer, seed: int, params: AdaptiveParams,
               progress: Progress = NO_PROGRESS, oracle_variance: np.ndarray | None = None) -> Render:
        s = params.sampler.build()
        self._plan(scene, [params], progress)
        st1 = run_stage1(scene, tracer, requirements([s]), seed, params.m1, params.n1, oracle_variance, progress)
        return run_stage2(scene, tracer, st1, s, seed, progress, **_stage2_options(params))

    def render_shared(self, scene: Scene, tracer: Tracer, seed: int, params: Sequence[AdaptiveParams],
                      progress: Progress = NO_PROGRESS) -> list[Render | Exception]:
        """Stage 1 once (the union of the samplers' needs; all params share M_1, N_1), stage 2 per params.

        Time charged to a run: stage 1 and its own stage 2, except that the
        stage-1 reconstruction at N_1 is charged only to samplers that need it;
        the uncharged total is ``time_s_shared``.
        """
        try:
            if len({(p.m1, p.n1) for p in params}) > 1:
                raise ValueError("render_shared: every params must have the same m1 and n1")
            samplers = [p.sampler.build() for p in params]
            needs = requirements(samplers)
            self._plan(scene, params, progress)
            t0 = time.perf_counter()
            st1 = run_stage1(scene, tracer, needs, seed, params[0].m1, params[0].n1, progress=progress)
        except Exception as e:  # noqa: BLE001  (every run of the group fails with it)
            return [RuntimeError(f"stage 1: {type(e).__name__}: {e}") for _ in params]
        stage1_wall = time.perf_counter() - t0
        out: list[Render | Exception] = []
        for p, s in zip(params, samplers):
            t1 = time.perf_counter()
            try:
                render = run_stage2(scene, tracer, st1, s, seed, progress, **_stage2_options(p))
            except Exception as e:  # noqa: BLE001
                out.append(e)
                continue
            meta = render.metadata
            charged = shared = float(meta["time_s"])
            if needs & RECONSTRUCTION_FIELDS and not set(s.needs) & RECONSTRUCTION_FIELDS:
                charged -= float(meta.get("stage1_heuristic_s", 0.0))
            meta.update(time_s=charged, time_s_shared=shared, m1=p.m1, n1=p.n1, stage1_samplers=len(params),
                        stage1_needs=sorted(needs), wall_s=stage1_wall + time.perf_counter() - t1)
            out.append(render)
        return out

    @staticmethod
    def _plan(scene: Scene, params: Sequence[AdaptiveParams], progress: Progress) -> None:
        P = scene.camera.num_pixels
        needs = requirements([p.sampler.build() for p in params])
        p0 = params[0]
        per_run = [(("stage 2", P * p.mbar2, 4.0), ("radii", P * (p.m1 + p.mbar2), 2.0), ("reconstruction", P * p.n2))
                   for p in params]
        progress.plan(("stage 1", P * p0.m1, 4.0), ("heuristic", P * p0.n1 if needs & RECONSTRUCTION_FIELDS else 0),
                      *(stage for run in per_run for stage in run))

    def unused(self, params: AdaptiveParams) -> dict[str, str]:
        if params.rounds > 1 or set(params.sampler.build().needs) & RECONSTRUCTION_FIELDS:
            return {}
        return {"n1": f"has no effect with the {params.sampler.label} sampler (it needs no stage-1 reconstruction) "
                      "and one round"}

    def estimate_rays(self, params: AdaptiveParams, num_pixels: int) -> float:
        return float(num_pixels) * ((params.m1 + params.mbar2) * (1 + 16 * params.recursive_passes)
                                    + params.n1 * params.rounds + params.n2)

    def estimate_memory(self, params: AdaptiveParams, num_pixels: int) -> int:
        needs = params.sampler.build().needs
        kept = params.n1 if "matrices" in needs else 0
        disks = int(num_pixels * (params.m1 + params.mbar2))
        return ilfr_memory(disks, num_pixels, 16 if params.recursive_passes else 0, matrix_rays=kept)

    def stem(self, params: AdaptiveParams) -> str:
        return f"{params.sampler.label}_m{params.m1}n{params.n1}_mbar{params.mbar2:g}_n{params.n2}"

    def summary_lines(self, render: Render) -> list[str]:
        return ilfr_summary_lines(render.metadata) + allocation_note(render.metadata)


def allocation_note(metadata: dict, threshold: float = 0.9) -> list[str]:
    """A warning line when the sampler's allocation was (nearly) uniform: its scores barely varied."""
    share = metadata.get("allocation_modal_share", 0.0)
    if share < threshold or metadata.get("sampler") == "uniform":
        return []
    return [f"note: the allocation is nearly uniform: {share:.1%} of the pixels got {metadata['allocation_modal_count']} "
            f"stage-2 samples (sampler '{metadata.get('sampler')}' scored them alike)"]


def render_adaptive(scene: Scene, sampler: str | dict = AdaptiveParams.default("sampler").spec, seed: int = 0, *,
                    tracer: Tracer | None = None, progress: Progress | bool = False,
                    oracle_variance: np.ndarray | None = None, **params) -> Render:
    """:class:`Adaptive` as a function: ``render_adaptive(scene, "covariance", seed=0, mbar2=3, n2=64)``.

    Keywords are :class:`AdaptiveParams` fields (defaults: the seed paper's covariance setting).
    """
    method = Adaptive()
    p = method.params(params, sampler=sampler)
    return method.render(scene, tracer or Tracer(scene), seed, p, as_progress(progress, "adaptive"), oracle_variance)
