"""Covariance-guided AAF: the method ``aaf_adaptive`` (README, Method M8; the seed paper's Sect. 4.5, Fig. 7).

The two-stage scheme is :mod:`.two_stage`'s, the same code path as adaptive
ILFR; this module is AAF's side of it (:class:`AafBackend`): a cached sample
is the mean of S_c paths from the pixel's pass-1 primary hit
(:func:`.aaf.trace_cached`), the heuristic pass builds the filter as reuse
matrices W on the stage-1 samples and sums its rows over the (2R+1)^2
window of every pixel (H_Omega, eq. M8.10), and the final image filters the
pooled samples with the same window and weights, each (pixel, tap) pair
picking one of the tap pixel's cached samples at random.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Optional

import numpy as np
from pydantic import Field, model_validator

from ..film import Render
from ..params import Rate
from ..progress import NO_PROGRESS, Progress, as_progress
from ..samplers import Sampler, Stage1, requirements
from ..scene.scene import Scene
from ..tracer import Tracer
from . import two_stage
from .aaf import AafFilterParams, AafSamples, GBuffer, aaf_layers, gbuffer, mehta_paths, reconstruct, trace_cached, \
    window_heuristic
from .adaptive import allocation_note, ray_moments
from .base import Method, register_method


class AafAdaptiveParams(AafFilterParams, two_stage.TwoStageParams):
    """Parameters of covariance-guided AAF (README, Method M8): the filter's, and the two stages'."""

    mbar2: Rate = Field(0.5, description="Mbar_2, mean stage-2 cached samples per pixel (the budget is Mbar_2 x P)")

    @model_validator(mode="after")
    def _every_pixel_sampled(self):
        if not self.pool and self.mbar2 < 1:
            raise ValueError(f"pool: false needs mbar2 >= 1 (got {self.mbar2:g}): every pixel needs a sample")
        return self


#: Stage1 fields that need the heuristic pass (the filter as matrices, H_Omega)
HEURISTIC_FIELDS = frozenset({"matrices", "heuristic"})


@dataclass
class AafBackend:
    """AAF as a :class:`~reuse_torch.integrators.two_stage.ReuseBackend` for one (scene, seed).

    The pass-1 G-buffer (primary hits, direct light, probe distances) is
    traced once, on first use, and shared by both stages; its jittered
    primary rays depend on ``seed``.
    """

    seed: int
    params: AafFilterParams
    heuristic_fields: frozenset = HEURISTIC_FIELDS
    variance_fields: frozenset = frozenset({"psi_var"})
    _gb: Optional[GBuffer] = field(default=None, repr=False)

    def gbuffer(self, scene: Scene, tracer: Tracer) -> GBuffer:
        if self._gb is None:
            self._gb = gbuffer(scene, tracer, self.seed, self.params.z_floor, self.params.direct_spp)
        return self._gb

    def radius(self, gb: GBuffer) -> np.ndarray:
        return np.full(len(gb.hit), self.params.radius, np.int64)

    def paths(self, gb: GBuffer) -> np.ndarray:
        c, mu = self.params.constants()
        if self.params.paths is not None:
            return np.full(len(gb.hit), self.params.paths, np.int64)
        return mehta_paths(gb.z_min, gb.z_max, gb.footprint, c, mu, self.params.O)

    def mask(self, scene: Scene, tracer: Tracer) -> np.ndarray:
        return self.gbuffer(scene, tracer).hit

    def trace(self, scene, tracer, counts, seed, tag, variance, progress) -> AafSamples:
        gb = self.gbuffer(scene, tracer)
        return trace_cached(scene, tracer, gb, counts, self.paths(gb), seed, tag, self.params.rr_depth, progress)

    def heuristic_pass(self, scene, tracer, samples: AafSamples, seed, tag, needs, progress):
        """(W, H_Omega [P]): the filter on these samples as reuse matrices, and its window heuristic."""
        gb = self.gbuffer(scene, tracer)
        _, mu = self.params.constants()
        W = reconstruct(gb, samples, self.radius(gb), mu, self.params.O, seed).matrices(gb, samples.num_samples)
        return W, window_heuristic(W, gb.width, gb.height, self.params.radius)

    def stage1_view(self, scene, samples: AafSamples, mask, needs, heuristic, oracle_variance) -> Stage1:
        gb = self._gb
        value = gb.albedo[samples.pixel] * samples.psi  # each sample's own estimate of its pixel's indirect light
        mean, var = ray_moments(samples.pixel, value, samples.rays)
        t = gb.distance
        zero = np.zeros_like(gb.normal)
        f = dict(sample_pixel=samples.pixel, sample_value=value, mean=mean, var=var, mask=mask,
                 normal=gb.normal, albedo=gb.albedo, depth=t / (t.max() if t.max() > 0 else 1.0),
                 normal_var=zero, albedo_var=zero, depth_var=np.zeros_like(t),
                 z_min=gb.z_min, z_max=gb.z_max, footprint=gb.footprint, psi=samples.psi)
        if heuristic is not None:
            f["matrices"], f["heuristic"] = heuristic
        if oracle_variance is not None:
            f["oracle_variance"] = oracle_variance
        return Stage1(gb.width, gb.height, **f)


def run_stage2(scene: Scene, tracer: Tracer, backend: AafBackend, stage1: two_stage.Stage1Result, sampler: Sampler,
               seed: int, p: AafAdaptiveParams, progress: Progress = NO_PROGRESS) -> Render:
    """Stage 2 (:func:`two_stage.run_stage2`) and the final filter of the pooled samples."""
    s2 = two_stage.run_stage2(backend, scene, tracer, stage1, sampler, seed, mbar2=p.mbar2, pool=p.pool,
                              rounds=p.rounds, cap=p.cap, floor=p.floor, progress=progress)
    t1 = time.perf_counter()
    gb = backend.gbuffer(scene, tracer)
    _, mu = p.constants()
    radius = backend.radius(gb)
    rec = reconstruct(gb, s2.final, radius, mu, p.O, seed)
    t2 = time.perf_counter()
    H = stage1.stage1.heuristic if stage1.stage1.heuristic is not None else np.zeros(len(gb.hit))
    score = np.nan_to_num(s2.round_scores[0], nan=0.0, posinf=0.0, neginf=0.0)
    layers = aaf_layers(scene, gb, rec, radius, s2.final, backend.paths(gb), heuristic=H, score=score)
    meta = {
        "method": "aaf_adaptive", "sampler": sampler.name, "scene": scene.name, "seed": seed, "radius": p.radius,
        "m1": p.m1, "mbar2": p.mbar2, "pool": p.pool,
        "rounds": p.rounds, "round_budgets": s2.round_budgets, "round_score_change": s2.score_changes,
        "allocation_modal_share": s2.modal_share, "allocation_modal_count": s2.modal_count,
        "width": gb.width, "height": gb.height, "samples_spent": s2.spent, "cached_samples": s2.final.num_samples,
        "paths_traced": int(s2.final.paths.sum()), **stage1.time_s, "stage2_sampling_s": s2.time_s,
        "final_filter_s": t2 - t1, "time_s": sum(stage1.time_s.values()) + s2.time_s + (t2 - t1),
        "nonfinite_samples": gb.nonfinite + s2.final.nonfinite,
    }
    return Render(layers, meta)


@register_method
class AafAdaptive(Method):
    """Covariance-guided AAF: stage-1 H_Omega (or another sampler) allocates Mbar_2 x P extra cached samples."""

    name = "aaf_adaptive"
    summary = "covariance-guided AAF (seed paper Sect. 4.5): a sampler's stage-1 scores allocate extra cached samples"
    Params = AafAdaptiveParams
    rate_keys = ("m1", "mbar2", "radius", "paths")
    preview = {"paths": 1, "radius": 1, "direct_spp": 1, "mbar2": 1.0, "rounds": 1, "cap": None, "floor": 0}

    def render(self, scene: Scene, tracer: Tracer, seed: int, params: AafAdaptiveParams,
               progress: Progress = NO_PROGRESS) -> Render:
        """Layers: those of ``aaf`` plus heuristic (stage-1 H_Omega) and score (the first round's)."""
        s = params.sampler.build()
        backend = AafBackend(seed, params)
        st1 = two_stage.run_stage1(backend, scene, tracer, requirements([s]), seed, params.m1,
                                   progress=progress)
        return run_stage2(scene, tracer, backend, st1, s, seed, params, progress)

    def stem(self, params: AafAdaptiveParams) -> str:
        s = "smehta" if params.paths is None else f"s{params.paths}"
        return f"{params.sampler.label}_m{params.m1}_mbar{params.mbar2:g}_r{params.radius}_{s}"

    def summary_lines(self, render: Render) -> list[str]:
        m = render.metadata
        return [f"cached samples {m['cached_samples']}, paths {m['paths_traced']}"] + allocation_note(m)

    def estimate_rays(self, params: AafAdaptiveParams, num_pixels: int) -> float:
        return float(num_pixels) * (params.direct_spp + 16 + (params.m1 + params.mbar2) * (params.paths or 64))

    def estimate_memory(self, params: AafAdaptiveParams, num_pixels: int) -> int:
        return 130 * num_pixels * (2 * params.radius + 1) ** 2 + 1024 * num_pixels + (300 << 20)


def render_aaf_adaptive(scene: Scene, sampler: str | dict = "covariance", seed: int = 0, *,
                        tracer: Tracer | None = None, progress: Progress | bool = False, **params) -> Render:
    """:class:`AafAdaptive` as a function: ``render_aaf_adaptive(scene, "covariance", seed=0, mbar2=0.5)``."""
    method = AafAdaptive()
    p = method.params(params, sampler=sampler)
    return method.render(scene, tracer or Tracer(scene), seed, p, as_progress(progress, "aaf_adaptive"))
