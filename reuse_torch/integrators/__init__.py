"""Rendering methods (integrators), one module each, registered by name.

``get_method("ilfr")`` returns the method; ``METHODS`` lists them all, including
plugins (:mod:`reuse_torch.integrators.base` explains how to write one).

- ``path`` (:mod:`.path`): the path-traced reference;
- ``ilfr`` (:mod:`.ilfr`): indirect light field reconstruction, uniform M_p;
- ``adaptive`` (:mod:`.adaptive`): two-stage adaptive ILFR driven by a sampler;
- ``aaf`` (:mod:`.aaf`): axis-aligned filtering of indirect light (Mehta's or a fixed window);
- ``aaf_adaptive`` (:mod:`.aaf_adaptive`): covariance-guided AAF on the same two-stage scheme.
- ``photon`` (:mod:`.photon`): photon mapping with final gathering (the seed paper's Fig. 8 baseline).
"""

from __future__ import annotations

from ..film import Render
from .aaf import Aaf, AafParams, render_aaf
from .aaf_adaptive import AafAdaptive, AafAdaptiveParams, render_aaf_adaptive
from .adaptive import Adaptive, AdaptiveParams, render_adaptive
from .base import METHODS, Method, get_method, method_names, register_method
from .ilfr import Ilfr, IlfrParams, render_ilfr
from .path import PathParams, PathTracer, render_path
from .photon import PhotonMapping, PhotonParams, render_photon

__all__ = [
    "METHODS", "Aaf", "AafAdaptive", "AafAdaptiveParams", "AafParams", "Adaptive", "AdaptiveParams", "Ilfr", "IlfrParams",
    "Method", "PathParams", "PathTracer", "PhotonMapping", "PhotonParams", "Render",
    "get_method", "method_names", "register_method", "render_aaf", "render_aaf_adaptive", "render_adaptive", "render_ilfr",
    "render_path", "render_photon",
]
