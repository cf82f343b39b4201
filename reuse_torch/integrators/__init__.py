"""Integrators (rendering methods), looked up by name.

Each entry maps a method name to a function ``render(scene, *, seed, progress, **options) -> Render``.
"""

from __future__ import annotations

from typing import Callable

from .ilfr import render_ilfr
from .path import Render, render_path

METHODS: dict[str, Callable[..., Render]] = {"path": render_path, "ilfr": render_ilfr}


def register_method(name: str):
    def deco(fn):
        METHODS[name] = fn
        return fn
    return deco


def _render_adaptive(*args, **kwargs) -> Render:
    from ..adaptive import render_adaptive  # the samplers import the integrators: resolve late

    return render_adaptive(*args, **kwargs)


METHODS["adaptive"] = _render_adaptive

__all__ = ["METHODS", "Render", "register_method", "render_ilfr", "render_path"]
