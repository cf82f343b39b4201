"""The same scene in Mitsuba 3 (``pip install mitsuba``), as an independent reference.

Diffuse BSDFs are wrapped in ``twosided`` (ours shade both sides), area
emitters are one-sided along the face normal (as ours, unless the material is
two-sided, which Mitsuba cannot express: such scenes are refused), box pixel
filter, independent sampler, path integrator with the same max_depth and
rr_depth conventions (Mitsuba's are the ones this project adopted).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from ..scene.scene import Scene


def available() -> bool:
    try:
        import mitsuba  # noqa: F401
    except ImportError:
        return False
    return True


def _write_ply(path: Path, tri: np.ndarray) -> None:
    import trimesh

    v = tri.reshape(-1, 3)
    trimesh.Trimesh(v, np.arange(len(v)).reshape(-1, 3), process=False).export(path)


def scene_dict(scene: Scene, folder: Path, spp: int, max_depth: int = -1, rr_depth: int = 5) -> dict:
    """A Mitsuba scene dictionary for ``scene``; meshes are written as PLY files into ``folder``."""
    cam = scene.camera
    d: dict = {
        "type": "scene",
        "integrator": {"type": "path", "max_depth": int(max_depth), "rr_depth": int(rr_depth)},
        "sensor": {
            "type": "perspective",
            "fov": float(cam.fov_y_deg),
            "fov_axis": "y",
            "to_world": _look_at(cam),
            "film": {"type": "hdrfilm", "width": cam.width, "height": cam.height, "rfilter": {"type": "box"}, "pixel_format": "rgb"},
            "sampler": {"type": "independent", "sample_count": int(spp)},
        },
    }
    for i, mat in enumerate(scene.materials):
        tri = scene.vertices[scene.material == i]
        if len(tri) == 0:
            continue
        if mat.is_emitter and mat.two_sided:
            raise ValueError("Mitsuba area emitters are one-sided; two-sided emitters have no equivalent")
        path = folder / f"mesh_{i}.ply"
        _write_ply(path, tri)
        shape = {
            "type": "ply", "filename": str(path), "face_normals": True,
            "bsdf": {"type": "twosided", "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": list(mat.albedo)}}},
        }
        if mat.is_emitter:
            shape["emitter"] = {"type": "area", "radiance": {"type": "rgb", "value": list(mat.emission)}}
        d[f"shape_{i}"] = shape
    return d


def _look_at(cam):
    import mitsuba as mi

    return mi.ScalarTransform4f().look_at(origin=list(cam.origin), target=list(cam.target), up=list(cam.up))


def render(scene: Scene, spp: int, seed: int = 0, max_depth: int = -1, rr_depth: int = 5, variant: str = "scalar_rgb") -> tuple[np.ndarray, float]:
    """Render ``scene`` with Mitsuba's path tracer: (image [H, W, 3] float64, seconds of rendering)."""
    import mitsuba as mi

    mi.set_variant(variant)
    with tempfile.TemporaryDirectory() as tmp:
        ms = mi.load_dict(scene_dict(scene, Path(tmp), spp, max_depth, rr_depth))
        t0 = time.perf_counter()
        img = mi.render(ms, spp=spp, seed=seed)
        img = np.array(img, dtype=np.float64)
        elapsed = time.perf_counter() - t0
    return img[..., :3], elapsed
