"""Tracer: hits equal trimesh's ray-triangle intersector; offsets avoid self-intersection."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh
from trimesh.ray.ray_triangle import RayMeshIntersector

from reuse_torch.camera import Camera
from reuse_torch.sampling import cosine_hemisphere
from reuse_torch.scene import Material, Scene
from reuse_torch.tracer import Tracer


def random_scene(seed: int, num_tri: int = 300, scale: float = 1.0) -> Scene:
    rs = np.random.default_rng(seed)
    centres = rs.uniform(-1, 1, (num_tri, 1, 3))
    tri = (centres + rs.normal(0, 0.25, (num_tri, 3, 3))) * scale
    cam = Camera((0.0, 0.0, -5.0 * scale), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0), 45.0, 8, 8)
    return Scene.from_meshes("random", [(tri, Material("m", (0.5, 0.5, 0.5), (1.0, 1.0, 1.0)))], cam)


@pytest.mark.parametrize("seed", [0, 1])
def test_hits_equal_trimesh(seed):
    scene = random_scene(seed)
    tracer = Tracer(scene)
    rs = np.random.default_rng(100 + seed)
    R = 4000
    o = rs.uniform(-2, 2, (R, 3))
    d = rs.normal(size=(R, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    hits = tracer.intersect(torch.from_numpy(o), torch.from_numpy(d))

    mesh = trimesh.Trimesh(scene.vertices.reshape(-1, 3), np.arange(3 * scene.num_triangles).reshape(-1, 3), process=False)
    ref = RayMeshIntersector(mesh)
    ref_tri = ref.intersects_first(o, d)
    ref_mask = ref_tri >= 0
    mask = hits.mask.numpy()
    # float32 (Embree) vs float64 (trimesh): allow disagreement only for grazing, near-edge rays
    assert np.mean(mask != ref_mask) < 0.002
    both = mask & ref_mask
    same = hits.prim.numpy()[both] == ref_tri[both]
    assert np.mean(same) > 0.995
    # distances: from trimesh's hit locations
    locs, ray_idx, tri_idx = ref.intersects_location(o, d, multiple_hits=False)
    t_ref = np.full(R, np.inf)
    t_ref[ray_idx] = np.einsum("ij,ij->i", locs - o[ray_idx], d[ray_idx])
    sel = both & (hits.prim.numpy() == ref_tri)
    assert np.allclose(hits.t.numpy()[sel], t_ref[sel], rtol=1e-4, atol=1e-5)
    # positions from barycentrics lie on the ray; normals are the face normals
    p = hits.position.numpy()[sel]
    assert np.allclose(p, o[sel] + hits.t.numpy()[sel, None] * d[sel], atol=1e-4)
    n = hits.normal.numpy()[sel]
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0)
    assert np.allclose(np.abs(np.einsum("ij,ij->i", n, mesh.face_normals[hits.prim.numpy()[sel]])), 1.0)
    assert np.all(hits.material.numpy()[~mask] == -1) and np.all(np.isinf(hits.t.numpy()[~mask]))


@pytest.mark.parametrize("scale", [1e-3, 1.0, 1e3])
def test_offset_rays_do_not_self_intersect(scale):
    """Rays leaving a hit point through its offset origin never re-hit the same triangle."""
    scene = random_scene(3, num_tri=50, scale=scale)
    tracer = Tracer(scene)
    rs = np.random.default_rng(7)
    R = 20000
    o = torch.from_numpy(rs.uniform(-2, 2, (R, 3)) * scale)
    d = torch.nn.functional.normalize(torch.from_numpy(rs.normal(size=(R, 3))), dim=1)
    h = tracer.intersect(o, d)
    m = h.mask
    n = torch.where(((h.normal * d).sum(1) < 0)[:, None], h.normal, -h.normal)[m]
    wi = cosine_hemisphere(torch.from_numpy(rs.uniform(size=(int(m.sum()), 2))), n)
    h2 = tracer.intersect(tracer.offset_origin(h.position[m], n, h.prim[m]), wi)
    assert (h2.prim == h.prim[m]).sum().item() == 0
    # shadow rays toward the far side of the own plane are blocked, along the normal they are not
    o = tracer.offset_origin(h.position[m], n, h.prim[m])
    assert not tracer.occluded(o, n, torch.full((len(n),), 1e-6 * scale)).any()


def test_threads_and_batches_give_identical_hits():
    scene = random_scene(4)
    rs = np.random.default_rng(1)
    o = torch.from_numpy(rs.uniform(-2, 2, (50000, 3)))
    d = torch.nn.functional.normalize(torch.from_numpy(rs.normal(size=(50000, 3))), dim=1)
    a = Tracer(scene, threads=1).intersect(o, d)
    b = Tracer(scene, threads=2, batch=7777).intersect(o, d)
    for f in ("mask", "t", "prim", "bary", "position"):
        assert torch.equal(getattr(a, f), getattr(b, f)), f
