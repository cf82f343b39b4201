"""The two-stage adaptive scheme, generic over the reuse method (README, Method M5; the seed paper's Sect. 3.4).

Stage 1 (heuristic computation): M_1 cached samples per pixel that needs
indirect light and, only if the sampler needs it, a cheap heuristic pass (for
ILFR a reconstruction at N_1 rays, for AAF the filter weights); a sampler maps
the result (a :class:`~reuse_torch.samplers.Stage1`) to per-pixel scores.
Stage 2 (final rendering): a budget M_2 = round(Mbar_2 x P') of new samples
(P': the pixels that need indirect light) is allocated by score
(:func:`~reuse_torch.samplers.allocate`, exact totals), in ``rounds`` rounds
that rescore on everything traced so far, traced, pooled with the stage-1
samples or not (the paper's fair comparisons need both), and the final image
is reconstructed from them.

What is specific to a reuse method -- how cached samples are traced and
pooled, what the heuristic pass is, what a sampler sees, how the final image
is made -- is a :class:`ReuseBackend`; ILFR's lives in
:mod:`reuse_torch.integrators.adaptive`, AAF's in :mod:`reuse_torch.integrators.aaf`.
The scheme itself (stage 1, the budget, the rounds, the allocation, the
accounting of samples spent) is this module, once.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, ClassVar, Optional, Protocol

import numpy as np
from pydantic import ConfigDict, Field, field_validator, model_validator

from .. import rng
from ..errors import InputError
from ..params import Count, NonNegative, Parameters, Rate
from ..progress import NO_PROGRESS, Progress
from ..samplers import Sampler, SamplerChoice, Stage1, allocate, requirements


class TwoStageParams(Parameters):
    """The scheme's own parameters, shared by every method built on it (ILFR's ``adaptive``, ``aaf_adaptive``)."""

    model_config = ConfigDict(arbitrary_types_allowed=True)

    sampler: SamplerChoice = Field(SamplerChoice.of("covariance"),
                                   description="sampler: a name or {type: name, <parameters>}")
    m1: Count = Field(1, description="M_1, stage-1 cached (indirect) samples per pixel")
    mbar2: Rate = Field(7.0, description="Mbar_2, mean stage-2 samples per pixel (the budget is Mbar_2 x P)")
    pool: bool = Field(True, description="pool the stage-1 samples into the final image")
    rounds: int = Field(1, ge=1, le=64, description="stage-2 rounds, rescoring between them (at most 64)")
    cap: Optional[Count] = Field(None, description="most stage-2 samples a pixel may get, null: no cap")
    floor: NonNegative = Field(0, description="fewest stage-2 samples every pixel gets")

    #: the order of tables, CSV columns and flags: each stage's sample count beside its rays per pixel
    LEADING_FIELDS: ClassVar[tuple[str, ...]] = ("sampler", "m1", "n1", "mbar2", "n2")

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """The parameter names: :data:`LEADING_FIELDS` (those the method has) first, then declaration order."""
        names = tuple(cls.model_fields)
        lead = tuple(n for n in cls.LEADING_FIELDS if n in names)
        return lead + tuple(n for n in names if n not in lead)

    @field_validator("sampler", mode="before")
    @classmethod
    def _sampler(cls, v):
        return SamplerChoice.of(v)

    @model_validator(mode="after")
    def _feasible(self):
        """The budget Mbar_2 P must fit between the floors and the caps of every round."""
        if self.cap is not None and self.cap < self.floor:
            raise ValueError(f"cap ({self.cap}) must be >= floor ({self.floor})")
        if self.floor * self.rounds > self.mbar2:
            raise ValueError(f"floor ({self.floor}) x rounds ({self.rounds}) exceeds mbar2 ({self.mbar2:g}): "
                             "the budget cannot give every pixel its floor in every round")
        if self.cap is not None and self.cap * self.rounds < self.mbar2:
            raise ValueError(f"cap ({self.cap}) x rounds ({self.rounds}) is below mbar2 ({self.mbar2:g}): "
                             "the budget does not fit under the caps")
        return self


class CachedSamples(Protocol):
    """What the scheme reads of a backend's cached samples: per-pixel counts and pooling."""

    rays: np.ndarray  # [P] int64: samples spawned per pixel (escaped ones included)

    @property
    def num_samples(self) -> int: ...

    def pooled(self, other: "CachedSamples") -> "CachedSamples": ...


class ReuseBackend(Protocol):
    """The reuse-method side of the scheme (see the module docstring)."""

    #: Stage1 fields only the heuristic pass provides (a sampler needing none of them skips the pass)
    heuristic_fields: frozenset[str]
    #: Stage1 fields that need a per-sample variance estimate traced with the samples
    variance_fields: frozenset[str]

    def mask(self, scene, tracer) -> np.ndarray:
        """[P] bool: pixels that need indirect samples (the others get none, and are not in the budget)."""

    def trace(self, scene, tracer, counts: np.ndarray, seed: int, tag: int, variance: bool,
              progress: Progress) -> CachedSamples:
        """``counts[p]`` [P] new cached samples from pixel p, on the stream family (seed, ``tag``)."""

    def heuristic_pass(self, scene, tracer, samples: CachedSamples, seed: int, tag: int, needs: set[str],
                       progress: Progress) -> Any:
        """What the heuristic fields need (e.g. ILFR's stage-1 reconstruction), on stream (seed, ``tag``)."""

    def stage1_view(self, scene, samples: CachedSamples, mask: np.ndarray, needs: set[str], heuristic: Any,
                    oracle_variance: np.ndarray | None) -> Stage1:
        """The :class:`Stage1` a sampler scores: the fields in ``needs`` (cheap ones always)."""


#: stream tags of stage 2's rounds and of the rescoring passes (round r: base + 16 r)
STAGE2_TAG, HEURISTIC_TAG = rng.PASS_STAGE2, rng.PASS_HEURISTIC


@dataclass
class Stage1Result:
    """Stage-1 samples and the :class:`Stage1` view samplers score, plus timings."""

    samples: CachedSamples
    stage1: Stage1
    counts: np.ndarray  # [P] samples per pixel
    mask: np.ndarray  # [P] pixels that need indirect light
    time_s: dict = field(default_factory=dict)


@dataclass
class Stage2Samples:
    """What stage 2 traced: the final sample set and its accounting."""

    final: CachedSamples  # stage 2's samples, pooled with stage 1's if asked
    spent: int  # samples traced in both stages (discarded stage-1 ones included)
    round_budgets: list[int]
    round_scores: list[np.ndarray]  # [P] per round; the first is stage 1's
    time_s: float = 0.0
    #: share of the pixels in the budget that got the most common count in the first round (1.0: uniform)
    modal_share: float = 0.0
    modal_count: int = 0

    @property
    def score_changes(self) -> list[float]:
        return [score_change(a, b) for a, b in zip(self.round_scores, self.round_scores[1:])]


def run_stage1(backend: ReuseBackend, scene, tracer, needs: set[str], seed: int, m1: int,
               oracle_variance: np.ndarray | None = None, progress: Progress = NO_PROGRESS) -> Stage1Result:
    """Stage 1: M_1 samples per pixel (that needs indirect light) and, if a sampler needs it, the heuristic pass."""
    if "oracle_variance" in needs and oracle_variance is None:
        raise InputError(None, "sampler", "the oracle sampler needs a measured per-pixel variance map "
                         "(oracle_variance, e.g. from a many-seed run); none was given")
    t0 = time.perf_counter()
    mask = backend.mask(scene, tracer)
    counts = np.where(mask, m1, 0).astype(np.int64)
    progress.stage("stage 1")
    samples = backend.trace(scene, tracer, counts, seed, rng.PASS_INDIRECT, bool(needs & backend.variance_fields),
                            progress)
    t1 = time.perf_counter()
    heuristic = None
    if needs & backend.heuristic_fields:
        progress.stage("heuristic")
        heuristic = backend.heuristic_pass(scene, tracer, samples, seed, HEURISTIC_TAG, set(needs), progress)
    st = backend.stage1_view(scene, samples, mask, set(needs), heuristic, oracle_variance)
    t2 = time.perf_counter()
    return Stage1Result(samples, st, counts, mask, {"stage1_sampling_s": t1 - t0, "stage1_heuristic_s": t2 - t1})


def round_budgets(mbar2: float, masked_pixels: int, rounds: int) -> list[int]:
    """M_2 = round(Mbar_2 P') split into ``rounds`` as evenly as possible (the first rounds get the remainder)."""
    total = int(round(mbar2 * masked_pixels))
    return [total // rounds + (1 if r < total % rounds else 0) for r in range(rounds)]


def run_stage2(backend: ReuseBackend, scene, tracer, stage1: Stage1Result, sampler: Sampler, seed: int, *,
               mbar2: float, pool: bool = True, rounds: int = 1, cap: int | None = None, floor: int = 0,
               oracle_variance: np.ndarray | None = None, progress: Progress = NO_PROGRESS) -> Stage2Samples:
    """Stage 2: allocate the budget by score in ``rounds`` (rescoring on all samples so far), trace, pool.

    Every round has its own stream family; the allocation's counts sum exactly
    to each round's budget (:func:`round_budgets`).
    """
    t0 = time.perf_counter()
    mask = stage1.mask
    budgets = round_budgets(mbar2, int(mask.sum()), rounds)
    st, scores_seen = stage1.stage1, []
    final = stage1.samples if pool else None
    spent = int(stage1.samples.rays.sum())
    needs = requirements([sampler])
    modal = (0.0, 0)
    progress.stage("stage 2")
    for r, budget in enumerate(budgets):
        scores = sampler(st)  # checks that the view has what the sampler needs
        scores_seen.append(scores)
        counts = allocate(scores, budget, cap=cap, floor=floor, mask=mask)
        if r == 0 and mask.any():
            hist = np.bincount(counts[mask])
            modal = (float(hist.max() / mask.sum()), int(hist.argmax()))
        new = backend.trace(scene, tracer, counts, seed, STAGE2_TAG + 16 * r, _has_variance(stage1.samples), progress)
        spent += int(new.rays.sum())
        final = new if final is None else final.pooled(new)
        if r + 1 < rounds:  # rescore on everything traced so far
            heuristic = None
            if needs & backend.heuristic_fields:
                heuristic = backend.heuristic_pass(scene, tracer, final, seed, HEURISTIC_TAG + 16 * (r + 1), needs,
                                                   progress)
            st = backend.stage1_view(scene, final, mask, needs, heuristic,
                                     oracle_variance if oracle_variance is not None else stage1.stage1.oracle_variance)
    return Stage2Samples(final, spent, budgets, scores_seen, time.perf_counter() - t0, *modal)


def _has_variance(samples) -> bool:
    """Pooled sample sets must agree on carrying a per-sample variance estimate."""
    return getattr(samples, "psi_var", None) is not None


def score_change(a: np.ndarray, b: np.ndarray) -> float:
    """How much a rescoring changed the scores: sum |a' - b'| / 2 of the two scores normalised to sum 1 (0..1)."""
    a, b = (np.nan_to_num(np.maximum(x, 0.0), nan=0.0, posinf=0.0) for x in (a, b))
    sa, sb = a.sum(), b.sum()
    if sa <= 0 or sb <= 0:
        return 0.0 if sa == sb else 1.0
    return float(np.abs(a / sa - b / sb).sum() / 2)
