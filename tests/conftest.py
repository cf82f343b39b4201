"""Shared fixtures: small scenes and tracers, built once per test session."""

from __future__ import annotations

import numpy as np
import pytest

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
def registry_snapshot():
    """Methods and samplers registered during the test are unregistered after it."""
    from reuse_torch.integrators import METHODS
    from reuse_torch.samplers import SAMPLERS

    saved = [(reg, dict(reg._items)) for reg in (METHODS, SAMPLERS)]
    yield
    for reg, items in saved:
        reg._items.clear()
        reg._items.update(items)


@pytest.fixture(scope="session")
def tiny_quick(tmp_path_factory):
    """``configs/example_tiny.yaml --quick`` (16x16, 2 seeds, 4 points), run in-process, report and page written:
    (results root, experiment folder)."""
    from pathlib import Path

    from reuse_torch.harness import load_config, run_experiment, write_report

    out = tmp_path_factory.mktemp("tiny_quick")
    exp = load_config(Path(__file__).resolve().parent.parent / "configs" / "example_tiny.yaml",
                      quick=True).with_executor("serial")
    run_experiment(exp, out, progress=False)
    write_report(exp, out)
    return out, out / exp.name
