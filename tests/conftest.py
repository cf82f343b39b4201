"""Shared fixtures: small scenes and tracers, built once per test session."""

from __future__ import annotations

import numpy as np
import pytest

from reuse_torch import samplers
from reuse_torch.camera import Camera
from reuse_torch.scene import Material, Scene, builtin_scene
from reuse_torch.scene.geometry import room
from reuse_torch.tracer import Tracer


def furnace_scene(albedo: float, emission: tuple[float, float, float], res: int = 16) -> Scene:
    """A closed box, every wall of albedo ``albedo`` emitting ``emission`` inward.

    Radiance is Le / (1 - albedo) everywhere (the rendering equation with constant L).
    """
    walls = room((-1.0, -1.0, -1.0), (1.0, 1.0, 1.0))
    mat = Material("wall", (albedo,) * 3, emission)
    cam = Camera((0.1, 0.2, -0.3), (0.3, -0.1, 1.0), (0.0, 1.0, 0.0), 80.0, res, res)
    return Scene.from_meshes("furnace", [(tri, mat) for tri in walls.values()], cam)


@pytest.fixture(scope="session")
def cornell_small():
    scene = builtin_scene("cornell_box", 24, 24)
    return scene, Tracer(scene)


@pytest.fixture
def restore_samplers():
    """``reuse_torch.samplers.SAMPLERS`` as it was before the test, restored after it: toy samplers do not leak."""
    saved = dict(samplers.SAMPLERS)
    yield samplers.SAMPLERS
    samplers.SAMPLERS.clear()
    samplers.SAMPLERS.update(saved)
