"""YAML scene files: meshes (anything trimesh loads) with diffuse materials and a camera.

A complete example (``room.yaml``)::

    name: my_room              # optional, default: the file's stem ("room")
    camera:
      origin: [0, 1, 4]        # required, 3 numbers: the eye
      target: [0, 1, 0]        # required, 3 numbers: a point the camera looks at
      up: [0, 1, 0]            # optional, default [0, 1, 0]; not parallel to target - origin
      fov_y_deg: 40            # required, vertical field of view in degrees, in (0, 180)
      width: 256               # optional, default 256 pixels (positive integer)
      height: 256              # optional, default 256 pixels (positive integer)
    meshes:                    # required, a non-empty list
      - file: room.obj         # required: OBJ, PLY, STL, GLB, ... (anything trimesh loads),
                               #   relative to this scene file (or absolute)
        albedo: [0.7, 0.7, 0.7]  # required, RGB diffuse reflectance, each in [0, 1]
        name: walls            # optional, default: the mesh file's stem
      - file: light.obj
        albedo: [0.0, 0.0, 0.0]
        emission: [10, 10, 10] # optional, default [0, 0, 0]: RGB emitted radiance, each >= 0
        two_sided: false       # optional, default false: emit along the face normal only

Conventions: right-handed world; image x to the right, y down, pixel (0, 0) at
the top left. Every mesh is a Lambertian surface; a mesh with emission > 0 is
an area light that emits on the side its face normals point to, i.e. the side
from which its triangles' vertices wind counter-clockwise (both sides with
``two_sided: true``). A file with several meshes (a GLB scene, an OBJ with
groups) is flattened into one mesh with its node transforms applied. Vertices
are taken as stored (no merging or clean-up); triangles of zero area are
dropped with a warning.

The scene needs at least one emitter. Every problem (a missing file, an unknown
key, a wrong type, an albedo above 1, a mesh with NaN vertices, a degenerate
camera, ...) raises :class:`~reuse_torch.errors.SceneError`, whose message names
the scene file and the field, e.g.
``scenes/room.yaml: meshes[1].albedo: each component must be in [0, 1], got [0.5, 1.2, 0.5]``.
"""

from __future__ import annotations

import difflib
import math
import re
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ..camera import Camera
from ..errors import SceneError
from .scene import Material, Scene

TOP_KEYS = {"name": False, "camera": True, "meshes": True}  # key -> required
CAMERA_KEYS = {"origin": True, "target": True, "up": False, "fov_y_deg": True, "width": False, "height": False}
MESH_KEYS = {"file": True, "albedo": True, "emission": False, "two_sided": False, "name": False}

DEFAULT_UP = (0.0, 1.0, 0.0)
DEFAULT_RESOLUTION = 256


def load_scene(path: str | Path, width: int | None = None, height: int | None = None) -> Scene:
    """Load a YAML scene file (format: this module's docstring).

    ``width`` / ``height``, when given, override the camera's resolution.
    Mesh paths resolve relative to the scene file. Raises :class:`SceneError`
    naming the file and the field for every invalid input.
    """
    src = str(path)
    doc = _read_yaml(Path(path), src)
    _check_keys(doc, TOP_KEYS, "", src)

    name = doc.get("name", Path(path).stem)
    if not isinstance(name, str) or not name:
        raise SceneError(src, "name", f"must be a non-empty string, got {name!r}")

    camera = _camera(doc["camera"], src, width, height)

    meshes_doc = doc["meshes"]
    if not isinstance(meshes_doc, list):
        raise SceneError(src, "meshes", f"must be a list of mesh entries, got {_kind(meshes_doc)}")
    if not meshes_doc:
        raise SceneError(src, "meshes", "the scene has no meshes (empty list)")
    base = Path(path).resolve().parent
    meshes = [_mesh(entry, f"meshes[{i}]", base, src) for i, entry in enumerate(meshes_doc)]
    fields = [f"meshes[{i}]" for i in range(len(meshes))]
    return Scene.from_meshes(name, meshes, camera, source=src, fields=fields)


# -- file and structure -----------------------------------------------------------------
def _read_yaml(path: Path, src: str) -> dict:
    if not path.exists():
        raise SceneError(src, "<file>", "scene file not found")
    if not path.is_file():
        raise SceneError(src, "<file>", "not a file")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise SceneError(src, "<file>", f"cannot read the scene file: {e}") from e
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None) or getattr(e, "context_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark is not None else "<yaml>"
        problem = getattr(e, "problem", None) or str(e)
        raise SceneError(src, where, f"invalid YAML: {problem}") from e
    if not isinstance(doc, dict):
        what = "the file is empty" if doc is None else f"got {_kind(doc)}"
        raise SceneError(src, "<top level>", f"the top level must be a mapping with keys camera and meshes; {what}")
    return doc


def _check_keys(d: dict, spec: dict[str, bool], prefix: str, src: str) -> None:
    allowed = ", ".join(sorted(spec))
    for key in d:
        if not isinstance(key, str) or key not in spec:
            close = [k for k in spec if str(key).lower().startswith(k) or k.startswith(str(key).lower())]
            close = close or difflib.get_close_matches(str(key), list(spec), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise SceneError(src, f"{prefix}{key}", f"unknown key {key!r}{hint}; allowed keys: {allowed}")
    for key, required in spec.items():
        if required and key not in d:
            raise SceneError(src, f"{prefix}{key}", f"missing required key {key!r}")


def _kind(v: Any) -> str:
    if v is None:
        return "nothing (null)"
    return {dict: "a mapping", list: "a list", str: f"the string {v!r}", bool: f"the boolean {v!r}"}.get(
        type(v), f"{type(v).__name__} {v!r}"
    )


# -- typed values -------------------------------------------------------------------------
def _number(v: Any, src: str, field: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        hint = ""
        if isinstance(v, str) and re.fullmatch(r"\s*[-+]?\d+[eE][-+]?\d+\s*", v):
            hint = " (YAML reads exponents without a decimal point as strings: write 1.0e3, not 1e3)"
        elif isinstance(v, str):
            try:
                float(v)
                hint = " (remove the quotes)"
            except ValueError:
                pass
        raise SceneError(src, field, f"expected a number, got {_kind(v)}{hint}")
    x = float(v)
    if not math.isfinite(x):
        raise SceneError(src, field, f"expected a finite number, got {v!r}")
    return x


def _vec3(v: Any, src: str, field: str) -> tuple[float, float, float]:
    if not isinstance(v, (list, tuple)):
        raise SceneError(src, field, f"expected a list of 3 numbers, got {_kind(v)}")
    if len(v) != 3:
        raise SceneError(src, field, f"expected exactly 3 numbers, got {len(v)}: {v!r}")
    return tuple(_number(x, src, f"{field}[{i}]") for i, x in enumerate(v))  # type: ignore[return-value]


def _resolution(v: Any, src: str, field: str) -> int:
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)):
        raise SceneError(src, field, f"expected a positive integer, got {_kind(v)}")
    if v < 1:
        raise SceneError(src, field, f"expected a positive integer, got {v}")
    return int(v)


# -- camera and meshes --------------------------------------------------------------------
def _camera(d: Any, src: str, width: int | None, height: int | None) -> Camera:
    if not isinstance(d, dict):
        raise SceneError(src, "camera", f"must be a mapping, got {_kind(d)}")
    _check_keys(d, CAMERA_KEYS, "camera.", src)
    origin = _vec3(d["origin"], src, "camera.origin")
    target = _vec3(d["target"], src, "camera.target")
    up = _vec3(d["up"], src, "camera.up") if "up" in d else DEFAULT_UP
    fov = _number(d["fov_y_deg"], src, "camera.fov_y_deg")
    res = {}
    for key, override in (("width", width), ("height", height)):
        if override is not None:
            res[key] = _resolution(override, src, f"camera.{key} (override)")
        elif key in d:
            res[key] = _resolution(d[key], src, f"camera.{key}")
        else:
            res[key] = DEFAULT_RESOLUTION
    return Camera(origin, target, up, fov, res["width"], res["height"]).validate(src)


def _mesh(d: Any, fld: str, base: Path, src: str) -> tuple[np.ndarray, Material]:
    if not isinstance(d, dict):
        raise SceneError(src, fld, f"each mesh entry must be a mapping with keys file and albedo, got {_kind(d)}")
    _check_keys(d, MESH_KEYS, f"{fld}.", src)

    albedo = _vec3(d["albedo"], src, f"{fld}.albedo")
    if not all(0.0 <= a <= 1.0 for a in albedo):
        raise SceneError(src, f"{fld}.albedo", f"each component must be in [0, 1] (energy conservation), got {list(albedo)}")
    emission = _vec3(d["emission"], src, f"{fld}.emission") if "emission" in d else (0.0, 0.0, 0.0)
    if any(e < 0.0 for e in emission):
        raise SceneError(src, f"{fld}.emission", f"each component must be >= 0, got {list(emission)}")
    two_sided = d.get("two_sided", False)
    if not isinstance(two_sided, bool):
        raise SceneError(src, f"{fld}.two_sided", f"expected true or false, got {_kind(two_sided)}")

    file = d["file"]
    if not isinstance(file, str) or not file.strip():
        raise SceneError(src, f"{fld}.file", f"expected a file path (string), got {_kind(file)}")
    name = d.get("name", Path(file).stem)
    if not isinstance(name, str) or not name:
        raise SceneError(src, f"{fld}.name", f"must be a non-empty string, got {_kind(name)}")

    tri = _read_mesh(base / Path(file).expanduser(), src, f"{fld}.file")
    return tri, Material(name, albedo, emission, two_sided)


def _read_mesh(path: Path, src: str, field: str) -> np.ndarray:
    """Triangles [F, 3, 3] float64 of every mesh in ``path``, transforms applied."""
    import trimesh  # deferred: importing trimesh costs ~0.3 s

    if not path.exists():
        raise SceneError(src, field, f"mesh file not found: {path}")
    if not path.is_file():
        raise SceneError(src, field, f"not a file: {path}")
    try:
        mesh = trimesh.load(str(path), force="mesh", process=False)
        faces = np.asarray(mesh.faces, np.int64).reshape(-1, 3)
        vertices = np.asarray(mesh.vertices, np.float64).reshape(-1, 3)
        if len(faces) and (faces.min() < 0 or faces.max() >= len(vertices)):
            raise ValueError(f"face indices out of range (the file has {len(vertices)} vertices)")
        tri = vertices[faces]
    except SceneError:
        raise
    except Exception as e:  # noqa: BLE001  trimesh raises anything from ValueError to KeyError
        raise SceneError(src, field, f"cannot read mesh file {path}: {type(e).__name__}: {e}") from e
    if len(tri) == 0:
        raise SceneError(src, field, f"mesh file {path} contains no triangles")
    return tri
