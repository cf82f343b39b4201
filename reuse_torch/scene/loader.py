"""YAML scene files: meshes (anything trimesh loads) with diffuse materials and a camera.

A complete example (``room.yaml``)::

    name: my_room              # optional, default: the file's stem ("room"); 1-64 letters, digits,
                               #   '_', '.', '-', not starting with '.' (it names output files)
    camera:
      origin: [0, 1, 4]        # required, 3 numbers: the eye
      target: [0, 1, 0]        # required, 3 numbers: a point the camera looks at
      up: [0, 1, 0]            # optional, default [0, 1, 0]; not parallel to target - origin
      fov_y_deg: 40            # required, vertical field of view in degrees, in (0, 180)
      width: 256               # optional, default 256 pixels (an integer in [1, 16384])
      height: 256              # optional, default 256 pixels (an integer in [1, 16384])
    meshes:                    # required, a non-empty list
      - file: room.obj         # required: OBJ, PLY, STL, GLB, ... (anything trimesh loads),
                               #   relative to this scene file (or absolute)
        albedo: [0.7, 0.7, 0.7]  # required, RGB diffuse reflectance, each in [0, 1]
        name: walls            # optional, default: the mesh file's stem
      - file: light.obj
        albedo: [0.0, 0.0, 0.0]
        emission: [10, 10, 10] # optional, default [0, 0, 0]: RGB emitted radiance, each in [0, 1.0e+6]
        two_sided: false       # optional, default false: emit along the face normal only

Conventions: right-handed world; image x to the right, y down, pixel (0, 0) at
the top left. Every mesh is a Lambertian surface; a mesh with emission > 0 is
an area light that emits on the side its face normals point to, i.e. the side
from which its triangles' vertices wind counter-clockwise (both sides with
``two_sided: true``). A file with several meshes (a GLB scene, an OBJ with
groups) is flattened into one mesh with its node transforms applied. Vertices
are taken as stored (no merging or clean-up); triangles of zero area are
dropped with a warning.

Values: numbers are YAML numbers, not strings (``"0.5"`` is an error, and so
are ``1e3`` and ``1.0e3``, which YAML 1.1 reads as strings: write ``1.0e+3``); ``true`` / ``false``
are not numbers and ``1`` is not ``true``; NaN and infinity are rejected; a key
given twice in one mapping is an error. The scene needs at least one emitter.
Emission is at most 1e6 per component (the float32 outputs hold squared
radiance); vertex and camera coordinates are within +-1e10, and the scene is
at least 1e-6 across and at least 1e-3 times its distance from the world
origin (Embree traces in float32: see :mod:`reuse_torch.scene.scene`).

Every problem (a missing file, an unknown key, a wrong type, an albedo above 1,
a mesh with NaN vertices, a degenerate camera, ...) raises
:class:`~reuse_torch.errors.SceneError`, whose message names the scene file and
the field, e.g.
``scenes/room.yaml: meshes[1].albedo: each component must be in [0, 1] (energy conservation), got [0.5, 1.2, 0.5]``;
with several problems, the first in file order is reported.

Loading the same scene file again is cheap: the triangles read from each mesh
file are kept in a small LRU cache (:data:`MESH_CACHE_ENTRIES` files, at most
:data:`MESH_CACHE_BYTES` bytes), keyed by the resolved path, modification time
and size of the file, so an edited mesh file is read anew.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from pydantic import AfterValidator, BeforeValidator, Field, ValidationError, ValidationInfo, field_validator

from ..camera import Camera, resolution_problem
from ..errors import InputError, SceneError
from ..params import Parameters, describe_error, field_path, kind, suggestion
from ..yamlio import load_yaml
from .scene import Material, Scene, albedo_problem, emission_problem, name_problem

DEFAULT_UP = (0.0, 1.0, 0.0)
DEFAULT_RESOLUTION = 256

#: the mesh-file cache holds the triangles of at most this many files ...
MESH_CACHE_ENTRIES = 32
#: ... and at most this many bytes of triangles (a larger file is read but not kept)
MESH_CACHE_BYTES = 1 << 30


# -- the schema -------------------------------------------------------------------------------
def _check(problem_of):
    """An after-validator raising ``problem_of(v)`` (a message, or None when ``v`` is fine)."""
    def check(v):
        problem = problem_of(v)
        if problem:
            raise ValueError(problem)
        return v
    return AfterValidator(check)


def _three(v: Any) -> Any:
    if not isinstance(v, (list, tuple)):
        raise ValueError(f"expected a list of 3 numbers, got {kind(v)}")
    if len(v) != 3:
        raise ValueError(f"expected exactly 3 numbers, got {len(v)}: {list(v)!r}")
    return tuple(v)


def _fov_problem(v: float) -> str | None:
    return None if 0.0 < v < 180.0 else f"must be in (0, 180) degrees, got {v:g}"


def _non_empty(what: str):
    return lambda v: None if v.strip() else f"expected {what}, got an empty string"


def _file_path(v: Any) -> Any:
    if not isinstance(v, str):
        raise ValueError(f"expected a file path (a string), got {kind(v)}")
    return v


def _mesh_list(v: Any) -> Any:
    if not isinstance(v, (list, tuple)):
        raise ValueError(f"must be a list of mesh entries, got {kind(v)}")
    if not v:
        raise ValueError("the scene has no meshes (empty list)")
    return tuple(v)


#: 3 finite numbers (components validated one by one: errors name ``field[i]``)
Vec3 = Annotated[tuple[float, float, float], BeforeValidator(_three)]
Albedo = Annotated[Vec3, _check(albedo_problem)]
Emission = Annotated[Vec3, _check(emission_problem)]
FovDeg = Annotated[float, _check(_fov_problem)]
Resolution = Annotated[int, _check(resolution_problem)]
SceneName = Annotated[str, _check(name_problem)]


class CameraSpec(Parameters):
    """The ``camera:`` mapping of a scene file."""

    origin: Vec3 = Field(description="the eye")
    target: Vec3 = Field(description="a point the camera looks at")
    up: Vec3 = Field(DEFAULT_UP, description="up direction, not parallel to target - origin")
    fov_y_deg: FovDeg = Field(description="vertical field of view in degrees, in (0, 180)")
    width: Resolution = Field(DEFAULT_RESOLUTION, description="image width in pixels")
    height: Resolution = Field(DEFAULT_RESOLUTION, description="image height in pixels")

    def camera(self, width: int | None = None, height: int | None = None) -> Camera:
        """The :class:`Camera`, with ``width`` / ``height`` (when given) overriding the file's."""
        cam = Camera(self.origin, self.target, self.up, self.fov_y_deg, self.width, self.height)
        if width is None and height is None:
            return cam
        return cam.with_resolution(cam.width if width is None else width, cam.height if height is None else height)


class MeshSpec(Parameters):
    """One entry of the ``meshes:`` list of a scene file."""

    file: Annotated[str, BeforeValidator(_file_path), _check(_non_empty("a mesh file path"))] = Field(
        description="mesh file, relative to the scene file (or absolute)")
    albedo: Albedo = Field(description="RGB diffuse reflectance, each in [0, 1]")
    emission: Emission = Field((0.0, 0.0, 0.0), description="RGB emitted radiance, each in [0, MAX_EMISSION]")
    two_sided: bool = Field(False, description="emit on both sides")
    name: Annotated[str, _check(_non_empty("a name"))] = Field(
        None, validate_default=False, description="material name (default: the file's stem)")

    @field_validator("file")
    @classmethod
    def _exists(cls, v: str, info: ValidationInfo) -> str:
        """With a ``base`` directory in the validation context, the file must exist there."""
        base = (info.context or {}).get("base")
        if base is not None:
            path = mesh_path(base, v)
            if not path.exists():
                raise ValueError(f"mesh file not found: {path}")
            if not path.is_file():
                raise ValueError(f"not a file: {path}")
        return v

    def material(self) -> Material:
        return Material(self.name if self.name is not None else Path(self.file).stem,
                        self.albedo, self.emission, self.two_sided)


class SceneFile(Parameters):
    """A scene file's document (format: this module's docstring)."""

    name: SceneName = Field(None, validate_default=False, description="scene name (default: the file's stem)")
    camera: CameraSpec
    meshes: Annotated[tuple[MeshSpec, ...], BeforeValidator(_mesh_list)]


def mesh_path(base: Path, file: str) -> Path:
    """Where a mesh entry's ``file`` points: relative to ``base`` (the scene file's folder) or absolute."""
    return base / Path(file).expanduser()


# -- loading ----------------------------------------------------------------------------------
def load_scene(path: str | Path, width: int | None = None, height: int | None = None) -> Scene:
    """Load a YAML scene file (format: this module's docstring).

    ``width`` / ``height``, when given, override the camera's resolution.
    Mesh paths resolve relative to the scene file. Raises :class:`SceneError`
    naming the file and the field for every invalid input.
    """
    src = str(path)
    path = Path(path)
    try:
        doc = load_yaml(path, src, what="scene file")
    except InputError as e:
        raise SceneError(e.source, e.field, e.message) from None
    if not isinstance(doc, dict):
        what = "the file is empty" if doc is None else f"got {kind(doc)}"
        raise SceneError(src, "<top level>", f"the top level must be a mapping with keys camera and meshes; {what}")
    base = path.resolve().parent
    try:
        spec = SceneFile.model_validate(doc, context={"base": base})
    except ValidationError as e:
        raise schema_error(e, doc, src) from None

    name = spec.name if spec.name is not None else path.stem
    problem = name_problem(name)
    if problem:
        raise SceneError(src, "name", f"the default name, the file's stem, is not a valid scene name: {problem}; "
                                      "set name: or rename the file")
    try:
        camera = spec.camera.camera(width, height)
    except SceneError as e:
        raise SceneError(src, e.field, e.message) from None
    fields = [f"meshes[{i}]" for i in range(len(spec.meshes))]
    paths = [mesh_path(base, m.file) for m in spec.meshes]
    meshes = [(read_mesh(p, src, f"{fld}.file"), m.material()) for p, m, fld in zip(paths, spec.meshes, fields)]
    files = (str(path.resolve()), *(str(p.resolve()) for p in paths))
    return Scene.from_meshes(name, meshes, camera, source=src, fields=fields, files=files)


# -- schema errors as SceneError --------------------------------------------------------------
def _model_at(loc: tuple) -> type[Parameters]:
    """The model that validates the mapping at ``loc``."""
    if loc[:1] == ("camera",):
        return CameraSpec
    if loc[:1] == ("meshes",) and len(loc) >= 2:
        return MeshSpec
    return SceneFile


def _position(doc: Any, loc: tuple) -> tuple[int, ...]:
    """Where ``loc`` is in the document, for ordering errors as they appear in the file.

    A missing key sorts after the keys its mapping has.
    """
    out, node = [], doc
    for part in loc:
        if isinstance(node, Mapping):
            keys = list(node)
            out.append(keys.index(part) if part in keys else len(keys))
            node = node.get(part)
        elif isinstance(node, (list, tuple)) and isinstance(part, int) and 0 <= part < len(node):
            out.append(part)
            node = node[part]
        else:
            break
    return tuple(out)


def schema_error(e: ValidationError, doc: Any, src: str) -> SceneError:
    """The first problem of ``e`` in file order as a :class:`SceneError` at its field (``meshes[1].albedo``)."""
    err = min(e.errors(include_url=False), key=lambda x: _position(doc, tuple(x["loc"])))
    loc, t, v = tuple(err["loc"]), err["type"], err.get("input")
    field = field_path("", loc)
    if t in ("extra_forbidden", "invalid_key", "missing"):
        key = loc[-1]
        allowed = sorted(_model_at(loc[:-1]).model_fields)
        if t == "missing":
            msg = f"missing required key {key!r}"
        elif t == "invalid_key":
            field = field_path("", loc[:-1]) or "<top level>"
            msg = f"unknown key {kind(v)}: keys are names; allowed keys: {', '.join(allowed)}"
        else:
            msg = f"unknown key {key!r}{suggestion(key, allowed)}; allowed keys: {', '.join(allowed)}"
    elif t in ("model_type", "model_attributes_type", "dict_type"):
        model = _model_at(loc)
        if model is MeshSpec:
            msg = f"each mesh entry must be a mapping with keys file and albedo, got {kind(v)}"
        else:
            msg = f"must be a mapping (keys: {', '.join(model.model_fields)}), got {kind(v)}"
    else:
        msg = describe_error(err, hints=True)
    return SceneError(src, field or "<top level>", msg)


# -- mesh files -------------------------------------------------------------------------------
class _MeshCache:
    """LRU of triangle arrays by (resolved path, mtime_ns, size); arrays are read-only."""

    def __init__(self, entries: int, nbytes: int):
        self.entries, self.nbytes = entries, nbytes
        self._data: OrderedDict[tuple, np.ndarray] = OrderedDict()
        self._lock = threading.Lock()
        self.hits = self.misses = 0

    def get(self, key: tuple) -> np.ndarray | None:
        with self._lock:
            tri = self._data.get(key)
            if tri is None:
                self.misses += 1
                return None
            self._data.move_to_end(key)
            self.hits += 1
            return tri

    def put(self, key: tuple, tri: np.ndarray) -> None:
        if tri.nbytes > self.nbytes:
            return
        tri.flags.writeable = False
        with self._lock:
            stale = [k for k in self._data if k[0] == key[0]]  # older versions of the same file
            for k in stale:
                del self._data[k]
            self._data[key] = tri
            while len(self._data) > self.entries or sum(a.nbytes for a in self._data.values()) > self.nbytes:
                self._data.popitem(last=False)

    def clear(self) -> None:
        with self._lock:
            self._data.clear()
            self.hits = self.misses = 0

    def __len__(self) -> int:
        return len(self._data)


MESH_CACHE = _MeshCache(MESH_CACHE_ENTRIES, MESH_CACHE_BYTES)


def read_mesh(path: Path, src: str, field: str) -> np.ndarray:
    """Triangles [F, 3, 3] float64 of every mesh in ``path``, transforms applied (read-only: cached).

    Served from :data:`MESH_CACHE` when the file (resolved path, mtime, size)
    was read before; raises :class:`SceneError` at ``src`` / ``field``.
    """
    if not path.exists():
        raise SceneError(src, field, f"mesh file not found: {path}")
    if not path.is_file():
        raise SceneError(src, field, f"not a file: {path}")
    try:
        st = path.stat()
        key = (str(path.resolve()), st.st_mtime_ns, st.st_size)
    except OSError as e:
        raise SceneError(src, field, f"cannot read mesh file {path}: {e.strerror or e}") from e
    tri = MESH_CACHE.get(key)
    if tri is None:
        tri = _read_triangles(path, src, field)
        MESH_CACHE.put(key, tri)
    return tri


def _read_triangles(path: Path, src: str, field: str) -> np.ndarray:
    import trimesh  # deferred: importing trimesh costs ~0.3 s

    try:
        mesh = trimesh.load(str(path), force="mesh", process=False)
        faces = np.asarray(mesh.faces, np.int64).reshape(-1, 3)
        vertices = np.asarray(mesh.vertices, np.float64).reshape(-1, 3)
        if len(faces) and (faces.min() < 0 or faces.max() >= len(vertices)):
            raise ValueError(f"face indices out of range (the file has {len(vertices)} vertices)")
        tri = vertices[faces]
    except Exception as e:  # noqa: BLE001  trimesh raises anything from ValueError to KeyError
        raise SceneError(src, field, f"cannot read mesh file {path}: {type(e).__name__}: {e}") from e
    if len(tri) == 0:
        raise SceneError(src, field, f"mesh file {path} contains no triangles")
    return np.ascontiguousarray(tri)
