"""Samplers of the two-stage adaptive scheme: stage-1 result -> per-pixel scores -> stage-2 counts.

README, Methods M5 and M7. Look a sampler up by name or by a
config spec ``{type: name, **params}``::

    sampler = get_sampler({"type": "contrast", "thresholds": [0.4, 0.3, 0.6]})
    needed = requirements([sampler])            # Stage1 fields to compute
    counts = sampler.counts(stage1, budget)     # = allocate(sampler(stage1), budget, mask=stage1.mask)

A new sampler is one module with a :class:`Sampler` subclass decorated by
``@register_sampler`` (inside the package: plus one import line here; outside:
a plugin file or an entry point, see :mod:`reuse_torch.registry`).
"""

from __future__ import annotations

from ..color import LUMA, luminance
from .allocation import allocate, largest_remainder, water_fill
from .base import (
    EXTERNAL_FIELDS,
    FIELD_SHAPES,
    SAMPLERS,
    Sampler,
    SamplerChoice,
    Stage1,
    get_sampler,
    pixel_moments,
    register_sampler,
    requirements,
)
from .contrast import ContrastSampler
from .covariance import CovarianceSampler
from .covariance_var import CovarianceVarSampler
from .entropy import EntropySampler
from .geometric import GeometricSampler, aaf_sample_count
from .oracle import OracleSampler
from .relvar import RelVarSampler
from .sure import SureSampler
from .uniform import UniformSampler

__all__ = [
    "EXTERNAL_FIELDS", "FIELD_SHAPES", "LUMA", "SAMPLERS", "Sampler", "SamplerChoice", "Stage1", "allocate", "get_sampler", "largest_remainder",
    "luminance", "pixel_moments", "register_sampler", "requirements", "water_fill", "aaf_sample_count",
    "ContrastSampler", "CovarianceSampler", "CovarianceVarSampler", "EntropySampler", "GeometricSampler",
    "OracleSampler", "RelVarSampler", "SureSampler", "UniformSampler",
]
