"""Against an independent path tracer (Mitsuba 3, when importable): a YAML + OBJ scene, no bias beyond noise."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from reuse_torch.integrators.path import render_path
from reuse_torch.scene import load_scene
from reuse_torch.scene.geometry import box, ceiling_light, room

mitsuba = pytest.importorskip("mitsuba")


def write_scene(folder) -> str:
    w = room((-2, 0, -2), (2, 3, 2))
    meshes = {
        "walls": np.concatenate([w["floor"], w["ceiling"], w["back"], w["front"]]), "left": w["left"], "right": w["right"],
        "blocks": np.concatenate([box((-0.6, 0.5, 0.3), (1, 1, 1), 25), box((0.8, 0.9, -0.4), (0.7, 1.8, 0.7), -15)]),
        "light": ceiling_light(0, 0, 1.0, 1.0, 2.98),
    }
    for name, tri in meshes.items():
        v = tri.reshape(-1, 3)
        trimesh.Trimesh(v, np.arange(len(v)).reshape(-1, 3), process=False).export(folder / f"{name}.obj")
    (folder / "scene.yaml").write_text(
        "camera: {origin: [0, 1.5, 1.9], target: [0, 1.2, -2], fov_y_deg: 60, width: 48, height: 48}\n"
        "meshes:\n"
        "  - {file: walls.obj, albedo: [0.75, 0.75, 0.72]}\n"
        "  - {file: left.obj, albedo: [0.2, 0.3, 0.8]}\n"
        "  - {file: right.obj, albedo: [0.8, 0.6, 0.2]}\n"
        "  - {file: blocks.obj, albedo: [0.6, 0.6, 0.6]}\n"
        "  - {file: light.obj, albedo: [0, 0, 0], emission: [12, 11, 9]}\n"
    )
    return str(folder / "scene.yaml")


@pytest.mark.slow
def test_matches_mitsuba_on_a_yaml_scene(tmp_path):
    from reuse_torch.external import mitsuba as mts

    scene = load_scene(write_scene(tmp_path))
    ref, _ = mts.render(scene, 4096, seed=3)
    r = render_path(scene, 1024, seed=4)
    img, var = r.image.numpy(), r.layers["variance"].numpy()
    P = img.shape[0] * img.shape[1]
    bias = img.reshape(-1, 3).mean(0) / ref.reshape(-1, 3).mean(0) - 1
    se = np.sqrt(var.reshape(-1, 3).sum(0)) / P / ref.reshape(-1, 3).mean(0)
    assert np.all(np.abs(bias) < 0.01) and np.all(np.abs(bias) < 4 * se + 1e-3), (bias, se)
    # per 4x4 block: differences at the level of our noise (the reference has 4x the samples)
    k = 4
    blocks = lambda x: x.reshape(12, k, 12, k, 3).mean((1, 3))  # noqa: E731
    z = (blocks(img) - blocks(ref)) / np.sqrt(blocks(var) / k**2 * 1.25)
    assert np.mean(np.abs(z) > 4) < 0.02
