"""Degenerate scenes render cleanly with every method and sampler: nothing needs indirect light."""

from __future__ import annotations

import numpy as np
import pytest

from reuse_torch.camera import Camera
from reuse_torch.integrators import render_adaptive, render_ilfr, render_path
from reuse_torch.scene import Material, Scene
from reuse_torch.scene.geometry import quad

SAMPLERS = ("uniform", "covariance", "contrast", "entropy", "sure", "geometric", "covariance_var", "relvar")
LIGHT = quad((-1, -1, 0), (1, -1, 0), (1, 1, 0), (-1, 1, 0), facing=(0, 0, -5))


def lone_emitter(target, fov=40.0) -> Scene:
    """A single emitting quad in a void, seen from z = -5 looking at ``target``."""
    cam = Camera((0, 0, -5), target, (0, 1, 0), fov, 8, 8)
    return Scene.from_meshes("void", [(LIGHT, Material("light", (0, 0, 0), (5, 5, 5)))], cam)


CASES = {
    "every pixel sees the emitter": lone_emitter((0, 0, 0), fov=10.0),
    "emitter in a void, partly seen": lone_emitter((0, 0, 0), fov=40.0),
    "every camera ray escapes": lone_emitter((0, 0, -10)),
}


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("sampler", SAMPLERS)
def test_adaptive_renders_zero_indirect_with_zero_scores(case, sampler):
    r = render_adaptive(CASES[case], sampler, seed=0, m1=1, mbar2=2, n1=4, n2=4)
    for name, layer in r.layers.items():
        assert np.isfinite(layer.numpy()).all(), name
    assert r.layers["indirect"].abs().max() == 0 and r.layers["allocation"].sum() == 0
    assert r.metadata["samples_spent"] == 0
    if sampler != "uniform":  # uniform scores 1 everywhere by definition; the others see no signal
        assert r.layers["score"].abs().max() == 0


@pytest.mark.parametrize("case", CASES)
def test_ilfr_and_path_render_the_emission_alone(case):
    scene = CASES[case]
    p, i = render_path(scene, 4, seed=0), render_ilfr(scene, seed=0, mp=2, n=4)
    assert i.layers["indirect"].abs().max() == 0 and p.layers["indirect"].abs().max() == 0
    # whatever the camera sees of the emitter is emitted light, the same in both methods (box filter coverage aside)
    seen = p.image.numpy().mean()
    assert (seen > 0) == (case != "every camera ray escapes")
    assert np.isfinite(i.image.numpy()).all() and abs(i.image.numpy().mean() - seen) <= 0.2 * seen + 1e-12
