"""Radiance does not depend on the unit of length nor on far-away black geometry, for every method.

Ray offsets are bounded per hit (the hit triangle's own magnitude,
:func:`reuse_torch.shading.offset_coord`) and every length tolerance is a
fraction of the scene's length scale, which leaves black triangles out
(:attr:`reuse_torch.scene.scene.Scene.length_scale`). So:

- scaling a scene by a power of two gives the same image bit for bit (float
  arithmetic scales exactly), and by 1e-6 or 1e6 the same image up to float32
  rounding of the vertices;
- adding a black plane far away, which can only absorb rays that would have
  escaped, gives the same image bit for bit.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from reuse_torch.errors import SceneError
from reuse_torch.integrators.base import get_method, method_names
from reuse_torch.scene import Material, Scene, builtin_scene
from reuse_torch.tracer import Tracer

BLACK = Material("black", (0.0, 0.0, 0.0))


def _meshes(scene: Scene) -> list:
    return [(scene.vertices[scene.material == i], m) for i, m in enumerate(scene.materials)
            if (scene.material == i).any()]


def scaled(scene: Scene, s: float) -> Scene:
    """``scene`` with every vertex and the camera scaled by s about the world origin."""
    c = scene.camera
    cam = dataclasses.replace(c, origin=tuple(np.multiply(c.origin, s)), target=tuple(np.multiply(c.target, s)))
    return Scene.from_meshes(scene.name, [(t * s, m) for t, m in _meshes(scene)], cam)


def with_black_plane(scene: Scene, half_size: float, below: float) -> Scene:
    """``scene`` plus a black square of half-size ``half_size``, ``below`` under its lowest point (y up)."""
    y = float(scene.vertices[..., 1].min()) - below
    h = half_size
    v = np.array([[-h, y, -h], [h, y, -h], [h, y, h], [-h, y, h]])
    plane = np.stack([v[[0, 1, 2]], v[[0, 2, 3]]])
    return Scene.from_meshes(scene.name, _meshes(scene) + [(plane, BLACK)], scene.camera)


def _render(method: str, scene: Scene):
    m = get_method(method)
    return m.render(scene, Tracer(scene), 0, m.preview_params(m.params()))


@pytest.fixture(scope="module")
def box() -> Scene:
    return builtin_scene("cornell_box", 12, 12)  # open at the front: rays escape toward the plane


@pytest.fixture(scope="module")
def reference(box) -> dict:
    return {name: _render(name, box) for name in method_names()}


@pytest.mark.parametrize("method", method_names())
@pytest.mark.parametrize("s", [2.0**-20, 2.0**20])
def test_power_of_two_scale_gives_the_same_image_bit_for_bit(method, s, box, reference):
    r = _render(method, scaled(box, s))
    for name, layer in reference[method].layers.items():
        if name in ("image", "direct", "indirect"):
            assert np.array_equal(r.layers[name].numpy(), layer.numpy()), name


@pytest.mark.parametrize("method", method_names())
@pytest.mark.parametrize("s", [1e-6, 1e6])
def test_decimal_scale_changes_the_image_by_rounding_only(method, s, box, reference):
    ref = reference[method]
    r = _render(method, scaled(box, s))
    for name in ("image", "indirect"):
        a, b = r.layers[name].numpy(), ref.layers[name].numpy()
        assert np.isfinite(a).all()
        # float32 vertices round differently at another scale: a path may part from its twin at an edge
        assert abs(a.mean() - b.mean()) <= 1e-3 * b.mean(), name
        assert np.mean(np.abs(a - b) > 1e-3 * (np.abs(b) + b.mean())) < 0.03, name


@pytest.mark.parametrize("method", method_names())
@pytest.mark.parametrize("half_size, below", [(1e4, 100.0), (1e6, 1e3)])
def test_far_black_plane_changes_nothing(method, half_size, below, box, reference):
    scene = with_black_plane(box, half_size, below)
    assert scene.length_scale == box.length_scale and scene.epsilon == box.epsilon
    r = _render(method, scene)
    for name in ("image", "direct", "indirect"):
        if name in r.layers:
            assert np.array_equal(r.layers[name].numpy(), reference[method].layers[name].numpy()), name


def test_offsets_follow_the_hit_triangle_not_the_scene():
    """A huge plane far below leaves the offsets of the small box's hits as they were."""
    box = builtin_scene("cornell_box", 4, 4)
    big = Scene.from_meshes(box.name, _meshes(box) + [(with_black_plane(box, 1e6, 1e3).vertices[-2:],
                                                      Material("grey", (0.5, 0.5, 0.5)))], box.camera)
    assert np.array_equal(big.face_scale().numpy()[: box.num_triangles], box.face_scale().numpy())
    assert big.length_scale > 1e5 * box.length_scale  # a grey plane is part of the light transport


@pytest.mark.parametrize("s", [1e-9, 1e12])
def test_scales_float32_cannot_trace_are_refused_with_the_field(s):
    with pytest.raises(SceneError, match="meshes|vertices|camera"):
        scaled(builtin_scene("cornell_box", 4, 4), s)
