"""Against an independent path tracer (Mitsuba 3, when importable): a YAML + OBJ scene, no bias beyond noise."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from reuse_torch.integrators.path import render_path
from reuse_torch.scene import load_scene
from reuse_torch.scene.geometry import box, ceiling_light, room

mitsuba = pytest.importorskip("mitsuba", reason="Mitsuba 3 is the independent reference: pip install -e '.[test]'")


@pytest.fixture
def mitsuba_threads():
    """Two Mitsuba render threads: its block size, hence its per-block random streams, depends on the thread count."""
    import drjit

    old = drjit.thread_count()
    drjit.set_thread_count(2)
    yield
    drjit.set_thread_count(old)


def write_scene(folder, res: int = 48) -> str:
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
        f"camera: {{origin: [0, 1.5, 1.9], target: [0, 1.2, -2], fov_y_deg: 60, width: {res}, height: {res}}}\n"
        "meshes:\n"
        "  - {file: walls.obj, albedo: [0.75, 0.75, 0.72]}\n"
        "  - {file: left.obj, albedo: [0.2, 0.3, 0.8]}\n"
        "  - {file: right.obj, albedo: [0.8, 0.6, 0.2]}\n"
        "  - {file: blocks.obj, albedo: [0.6, 0.6, 0.6]}\n"
        "  - {file: light.obj, albedo: [0, 0, 0], emission: [12, 11, 9]}\n"
    )
    return str(folder / "scene.yaml")


def agreement(img, var, a, b, k: int = 4) -> tuple[np.ndarray, np.ndarray, float]:
    """Our image ``img`` (per-pixel variance of the mean ``var``) against Mitsuba renders ``a``, ``b`` (two seeds).

    Mitsuba's pixel is m = (a + b) / 2 with variance estimated by (a - b)^2 / 4 (unbiased, 1 dof per pixel).
    Returns per channel the mean difference and its standard error, and the fraction of
    k x k block sums (per channel) with |z| > 4, z = (sum ours - sum m) / sqrt(sum var + sum (a - b)^2 / 4).
    """
    m, var_m = (a + b) / 2, (a - b) ** 2 / 4
    P, H, W = img.shape[0] * img.shape[1], img.shape[0] // k, img.shape[1] // k
    diff = (img - m).reshape(-1, 3).mean(0)
    se = np.sqrt((var + var_m).reshape(-1, 3).sum(0)) / P
    blocks = lambda x: x.reshape(H, k, W, k, 3).sum((1, 3))  # noqa: E731
    z = (blocks(img) - blocks(m)) / np.sqrt(blocks(var) + blocks(var_m))
    return diff, se, float(np.mean(np.abs(z) > 4))


def test_matches_mitsuba_small(tmp_path, mitsuba_threads):
    """32 x 32 at 512 spp against Mitsuba (scalar_rgb) at 2 x 1024 spp: same mean, 4 x 4 blocks within noise."""
    from reuse_torch.external import mitsuba as mts

    scene = load_scene(write_scene(tmp_path, 32))
    r = render_path(scene, 512, seed=4)
    img, var = r.image.numpy().astype(np.float64), r.layers["variance"].numpy().astype(np.float64)
    a, b = mts.render(scene, 1024, seed=1)[0], mts.render(scene, 1024, seed=2)[0]
    diff, se, outliers = agreement(img, var, a, b)
    mean = a.reshape(-1, 3).mean(0)
    assert np.all(np.abs(diff) < 4 * se + 1e-3 * mean), (diff / mean, se / mean)
    assert outliers < 0.02, outliers
    # the tolerances stay meaningful: each check rejects a 3% brighter image
    diff, se, outliers = agreement(1.03 * img, 1.03**2 * var, a, b)
    assert np.all(np.abs(diff) > 4 * se + 1e-3 * mean) and outliers > 0.2


@pytest.mark.slow
def test_matches_mitsuba_on_a_yaml_scene(tmp_path, mitsuba_threads):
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
