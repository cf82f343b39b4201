"""The example scene files in configs/scenes/: they load, render, are what the script writes, and are small."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from reuse_torch.integrators.path import render_path
from reuse_torch.scene import load_scene

from .script_loader import load_script

ROOT = Path(__file__).resolve().parents[1]
SCENES_DIR = ROOT / "configs" / "scenes"
SCENES = sorted(SCENES_DIR.glob("*.yaml"))


def _script():
    return load_script("make_example_scenes")


def test_the_examples_are_there():
    assert {p.stem for p in SCENES} >= {"room", "contact_light", "indirect_room"}


@pytest.fixture(scope="module", params=SCENES, ids=lambda p: p.stem)
def rendered(request):
    scene = load_scene(request.param, 16, 16)
    return scene, render_path(scene, spp=2, seed=0)


def test_renders_finite_non_black_and_plausible(rendered):
    scene, r = rendered
    img = r.image
    assert img.shape == (16, 16, 3) and bool(torch.isfinite(img).all())
    assert r.metadata["nonfinite_samples"] == 0
    lit = (img.sum(-1) > 0).double().mean().item()
    assert lit > 0.9, f"{scene.name}: {1 - lit:.0%} of the pixels are black"
    # closed rooms of diffuse walls lit by one light of radiance ~10-60: mean pixel radiance ~0.1-0.5
    assert 0.02 < img.mean().item() < 2.0, img.mean().item()
    # the geometry fills the image: every camera ray hits a surface, none escapes
    from reuse_torch.tracer import Tracer

    cam = scene.camera
    o, d = cam.generate_rays(torch.arange(cam.num_pixels), torch.full((cam.num_pixels, 2), 0.5, dtype=torch.float64))
    assert bool(Tracer(scene, threads=1).intersect(o, d).mask.all())


def test_room_has_the_described_parts():
    s = load_scene(SCENES_DIR / "room.yaml")
    names = [m.name for m in s.materials]
    assert {"walls", "red_wall", "blue_wall", "tall_box", "short_box", "light"} <= set(names)
    red, blue = s.materials[names.index("red_wall")].albedo, s.materials[names.index("blue_wall")].albedo
    assert red[0] > 3 * red[2] and blue[2] > 3 * blue[0]
    files = {p.suffix for p in (SCENES_DIR / "meshes").iterdir()}
    assert files == {".obj", ".ply"}
    assert (s.camera.width, s.camera.height) == (256, 256)


def _mesh(scene, name):
    i = [m.name for m in scene.materials].index(name)
    return scene.vertices[scene.material == i].reshape(-1, 3)


def test_contact_light_touches_the_wall_and_the_column():
    s = load_scene(SCENES_DIR / "contact_light.yaml")
    light, column, walls = _mesh(s, "light"), _mesh(s, "column"), _mesh(s, "walls")
    back_wall_z = walls[:, 2].max()
    assert light[:, 2].max() == back_wall_z  # the light's edge lies in the back wall's plane
    assert column[:, 0].min() == light[:, 0].max()  # the column's side face contains the light's edge
    assert column[:, 1].max() == walls[:, 1].max()  # the column reaches the ceiling ...
    assert light[:, 1].min() > walls[:, 1].max() - 0.01  # ... and the light hangs just under it
    n = s.normals()[s.emitters().index].numpy()
    np.testing.assert_allclose(n, np.tile([0.0, -1.0, 0.0], (len(n), 1)))


def test_indirect_room_is_lit_only_indirectly():
    scene = load_scene(SCENES_DIR / "indirect_room.yaml", 24, 24)
    r = render_path(scene, spp=4, seed=1)
    assert torch.count_nonzero(r.layers["direct"]) == 0  # no emitter seen, none lights a visible point directly
    assert r.layers["indirect"].mean().item() > 0.02
    n = scene.normals()[scene.emitters().index].numpy()
    np.testing.assert_allclose(n, np.tile([0.0, 1.0, 0.0], (len(n), 1)))  # the light faces the ceiling


def test_files_are_what_the_script_writes(tmp_path):
    written = _script().main(tmp_path)
    made = {p.relative_to(tmp_path) for p in written}
    shipped = {p.relative_to(SCENES_DIR) for p in SCENES_DIR.rglob("*") if p.is_file()}
    assert made == shipped
    for rel in made:
        assert (tmp_path / rel).read_bytes() == (SCENES_DIR / rel).read_bytes(), rel
    assert sum((SCENES_DIR / rel).stat().st_size for rel in made) < 200_000
