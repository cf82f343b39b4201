"""The scene: a triangle soup with diffuse materials, area emitters and a camera.

Materials are Lambertian with RGB ``albedo``; a material with non-zero
``emission`` is an area light emitting radiance ``emission`` on the side its
face normal points to (both sides when ``two_sided``).

Limits (checked by :meth:`Scene.from_meshes`, so built-in and file scenes alike):

- ``name``: 1-64 letters, digits, ``_``, ``.``, ``-``, not starting with ``.``
  (it becomes part of output file names: no path separators, no ``..``);
- ``albedo`` in [0, 1] per component (energy conservation); ``emission`` in
  [0, MAX_EMISSION] per component: the float32 outputs hold squared radiance
  (variances), which overflows for the outlier samples of brighter lights;
- coordinates of vertices and of the camera within +-MAX_COORDINATE, the
  scene at least MIN_EXTENT across and at least MIN_RELATIVE_EXTENT times its
  distance from the world origin: Embree intersects in float32 and its
  ray-triangle test multiplies three coordinates, so outside these bounds hits
  are lost (measured on the Cornell box, 9.6 across, scaled by s, with the
  per-hit ray offsets of :mod:`reuse_torch.shading`: path-traced and ILFR
  images are exact for 1e-8 <= s <= 1e11, 0.4 % dark at s = 1e-9, 40 % dark
  for 1e-13 <= s <= 1e-10 and 18 % at s = 1e12; translated by 1e4 its mean is
  off by 0.6 %, by 1e5 by 30 %). Radiance does not depend on the unit of
  length: scale or move such a scene instead. Inside these bounds images do
  not depend on the scale (bit for bit under powers of two) nor on far-away
  black geometry (``tests/test_scale.py``).
"""

from __future__ import annotations

import dataclasses
import math
import re
import warnings
from dataclasses import dataclass, field

import numpy as np
import torch

from ..camera import Camera
from ..color import luminance
from ..errors import SceneError

#: the largest |coordinate| of a vertex or of the camera (float32 ray tracing; see the module docstring)
MAX_COORDINATE = 1e10
#: the smallest scene: bounding-box diagonal
MIN_EXTENT = 1e-7
#: the smallest ratio of the scene's bounding-box diagonal to its largest |vertex coordinate|
MIN_RELATIVE_EXTENT = 1e-3
#: the largest emitted radiance per RGB component
MAX_EMISSION = 1e6
#: a scene name: it becomes part of output file names
NAME_RE = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9_.-]{0,63}")
NAME_RULE = "1-64 letters, digits, '_', '.', '-', not starting with '.'"


def name_problem(name) -> str | None:
    """Why ``name`` is not a valid scene name (see NAME_RE), or None."""
    if not isinstance(name, str):
        return f"expected a string, got {type(name).__name__} {name!r}"
    if NAME_RE.fullmatch(name):
        return None
    why = ("it is empty" if not name else "it is longer than 64 characters" if len(name) > 64
           else "it starts with '.'" if name.startswith(".")
           else f"it contains {next(c for c in name if not re.fullmatch(r'[A-Za-z0-9_.-]', c))!r}")
    return f"must be {NAME_RULE} (it names output files), got {name!r}: {why}"


def _rgb(v) -> list[float] | None:
    try:
        x = [float(c) for c in v]
    except (TypeError, ValueError):
        return None
    return x if len(x) == 3 else None


def albedo_problem(albedo) -> str | None:
    """Why ``albedo`` is not an RGB reflectance with each component in [0, 1], or None."""
    x = _rgb(albedo)
    if x is None:
        return f"expected 3 numbers, got {albedo!r}"
    if not all(0.0 <= a <= 1.0 for a in x):  # False for NaN too
        return f"each component must be in [0, 1] (energy conservation), got {x}"
    return None


def emission_problem(emission) -> str | None:
    """Why ``emission`` is not an RGB radiance with each component in [0, MAX_EMISSION], or None."""
    x = _rgb(emission)
    if x is None:
        return f"expected 3 numbers, got {emission!r}"
    if not all(math.isfinite(e) for e in x):
        return f"expected finite numbers, got {x}"
    if any(e < 0.0 for e in x):
        return f"each component must be >= 0, got {x}"
    if any(e > MAX_EMISSION for e in x):
        return (f"each component must be <= {MAX_EMISSION:.0e}, got {x}: the float32 outputs hold squared "
                "radiance (variances), which overflows to inf for the brightest samples of stronger lights; "
                "the image is linear in the emission, so scale it down")
    return None


@dataclass(frozen=True)
class Material:
    name: str
    albedo: tuple[float, float, float]
    emission: tuple[float, float, float] = (0.0, 0.0, 0.0)
    two_sided: bool = False

    @property
    def is_emitter(self) -> bool:
        return max(self.emission) > 0.0


@dataclass
class Scene:
    """Triangles and materials; build with :meth:`from_meshes`.

    vertices:  [F, 3, 3] float64 triangle corners (a soup: no shared index buffer)
    material:  [F] int64 material index per triangle
    materials: list of :class:`Material`
    """

    name: str
    vertices: np.ndarray
    material: np.ndarray
    materials: list[Material]
    camera: Camera
    source: str = "<builtin>"
    dropped_degenerate: int = 0
    #: the files the scene was read from, resolved: the scene file, then each mesh file (none for a built-in)
    files: tuple[str, ...] = ()
    _cache: dict = field(default_factory=dict, repr=False)

    # -- construction -----------------------------------------------------------------
    @staticmethod
    def from_meshes(
        name: str,
        meshes: list[tuple[np.ndarray, Material]],
        camera: Camera,
        source: str = "<builtin>",
        fields: list[str] | None = None,
        files: tuple[str, ...] = (),
    ) -> "Scene":
        """Assemble a scene from ``(triangles [F_i, 3, 3], material)`` pairs.

        Validates the name, the camera, every material and mesh (finite
        vertices within the limits of the module docstring, non-degenerate
        triangles), that there is an emitter and the scene's size, and raises
        :class:`SceneError` that names ``source`` and the offending field
        (``fields[i]``, default ``meshes[i]``). Degenerate triangles are
        dropped with a warning. ``files``: see :attr:`files`.
        """
        fields = fields or [f"meshes[{i}]" for i in range(len(meshes))]
        problem = name_problem(name)
        if problem:
            raise SceneError(source, "name", problem)
        camera.validate(source)
        for key in ("origin", "target"):
            big = float(np.max(np.abs(np.asarray(getattr(camera, key), np.float64))))
            if big > MAX_COORDINATE:
                raise SceneError(source, f"camera.{key}", _too_far(big))
        if not meshes:
            raise SceneError(source, "meshes", "the scene has no meshes")
        tris, mats, materials, dropped = [], [], [], 0
        for i, ((tri, mat), fld) in enumerate(zip(meshes, fields)):
            for key, check in (("albedo", albedo_problem), ("emission", emission_problem)):
                problem = check(getattr(mat, key))
                if problem:
                    raise SceneError(source, f"{fld}.{key}", problem)
            tri = np.asarray(tri, np.float64).reshape(-1, 3, 3)
            if not np.all(np.isfinite(tri)):
                raise SceneError(source, f"{fld}.vertices", "mesh has NaN or infinite vertex coordinates")
            if len(tri) and float(np.abs(tri).max()) > MAX_COORDINATE:
                raise SceneError(source, f"{fld}.vertices", _too_far(float(np.abs(tri).max())))
            keep = ~degenerate_mask(tri)
            if not np.all(keep):
                dropped += int((~keep).sum())
                warnings.warn(f"{source}: {fld}: dropped {int((~keep).sum())} degenerate triangle(s)", stacklevel=2)
            tri = tri[keep]
            if len(tri) == 0:
                raise SceneError(source, fld, "mesh has no non-degenerate triangles")
            tris.append(tri)
            mats.append(np.full(len(tri), i, np.int64))
            materials.append(mat)
        if not any(m.is_emitter for m in materials):
            raise SceneError(source, "emission", "the scene has no emitter (no mesh with emission > 0)")
        vertices = np.concatenate(tris)
        flat = vertices.reshape(-1, 3)
        extent = float(np.linalg.norm(flat.max(0) - flat.min(0)))
        far = float(np.abs(flat).max())
        if extent < MIN_EXTENT:
            raise SceneError(source, "meshes",
                             f"the scene is {extent:.3g} across (bounding-box diagonal), below the minimum of "
                             f"{MIN_EXTENT:g}: float32 ray tracing loses hits at that scale (the image goes dark); "
                             "scale the scene up (radiance does not depend on the unit of length)")
        if extent < MIN_RELATIVE_EXTENT * far:
            raise SceneError(source, "meshes",
                             f"the scene is {extent:.3g} across but reaches {far:.3g} from the world origin "
                             f"(ratio {extent / far:.2g}, below {MIN_RELATIVE_EXTENT:g}): float32 ray tracing "
                             "cannot resolve it there (light leaks, biased images); move the scene to the origin")
        return Scene(name, vertices, np.concatenate(mats), materials, camera, source, dropped, tuple(files))

    def with_resolution(self, width: int, height: int) -> "Scene":
        """The same scene seen at ``width`` x ``height`` pixels.

        Shares the triangle and material arrays with this scene (nothing is
        reloaded or copied) and starts from a copy of its cache of derived
        data (normals, areas, emitters, shading tables: functions of the
        triangles and materials only, never of the camera). Raises
        :class:`SceneError` at ``camera.width (override)`` / ``camera.height
        (override)`` for a size that is not a positive integer <= MAX_RESOLUTION.
        """
        try:
            camera = self.camera.with_resolution(width, height)
        except SceneError as e:
            raise SceneError(self.source, e.field, e.message) from None
        return dataclasses.replace(self, camera=camera, _cache=dict(self._cache))

    # -- derived data (cached, pure functions of the triangles) ---------------------
    def _cached(self, key, fn):
        if key not in self._cache:
            self._cache[key] = fn()
        return self._cache[key]

    @property
    def num_triangles(self) -> int:
        return len(self.vertices)

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        v = self.vertices.reshape(-1, 3)
        return v.min(0), v.max(0)

    @property
    def diagonal(self) -> float:
        lo, hi = self.bounds
        return float(np.linalg.norm(hi - lo))

    @property
    def length_scale(self) -> float:
        """The size of the scene's light transport: the bounding-box diagonal of its non-black triangles.

        Every length tolerance and every "fraction of the scene" parameter is
        relative to it (README, Method M0). Black triangles (albedo 0, no
        emission) only absorb light, so they are left out: adding far-away
        black geometry (a ground plane, a backdrop) changes no tolerance, and
        scaling the scene by s scales it by s.
        """
        def f():
            m = self.material
            lit = np.array([max(mat.albedo) > 0 or mat.is_emitter for mat in self.materials])[m]
            v = self.vertices[lit].reshape(-1, 3) if lit.any() else self.vertices.reshape(-1, 3)
            return float(np.linalg.norm(v.max(0) - v.min(0)))
        return self._cached("length_scale", f)

    @property
    def epsilon(self) -> float:
        """Scene-scaled epsilon (README, Method M0: 1e-3 x length_scale / 1.7)."""
        return 1e-3 * self.length_scale / 1.7

    def normals(self) -> torch.Tensor:
        """[F, 3] unit geometric normals n = normalize((v1 - v0) x (v2 - v0)), float64."""
        def f():
            v = self.vertices
            n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
            return torch.from_numpy(n / np.linalg.norm(n, axis=1, keepdims=True))
        return self._cached("normals", f)

    def reflecting_faces(self) -> np.ndarray:
        """[F] bool: the triangle reflects light (albedo > 0 in some channel); black ones only absorb (or emit)."""
        return self._cached("reflecting_faces", lambda: self.albedo().numpy().max(1) > 0)

    def emissive_faces(self) -> np.ndarray:
        """[F] bool: the triangle emits light (emission > 0 in some channel)."""
        return self._cached("emissive_faces", lambda: self.emission().numpy().max(1) > 0)

    def face_scale(self) -> torch.Tensor:
        """[F] magnitude of each triangle: its largest |vertex coordinate|, float64.

        The scale of Embree's float32 rounding error on hits of that triangle,
        hence of its ray-origin offsets (:func:`reuse_torch.shading.offset_coord`).
        """
        return self._cached("face_scale", lambda: torch.from_numpy(np.abs(self.vertices).max(axis=(1, 2))))

    def areas(self) -> torch.Tensor:
        """[F] triangle areas, float64."""
        def f():
            v = self.vertices
            return torch.from_numpy(0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1))
        return self._cached("areas", f)

    def albedo(self) -> torch.Tensor:
        """[F, 3] per-triangle albedo, float64."""
        return self._cached("albedo", lambda: self._per_face(lambda m: m.albedo))

    def emission(self) -> torch.Tensor:
        """[F, 3] per-triangle emitted radiance, float64."""
        return self._cached("emission", lambda: self._per_face(lambda m: m.emission))

    def two_sided(self) -> torch.Tensor:
        """[F] bool: the triangle emits on both sides."""
        return self._cached(
            "two_sided",
            lambda: torch.from_numpy(np.array([m.two_sided for m in self.materials], bool)[self.material]),
        )

    def _per_face(self, attr) -> torch.Tensor:
        table = np.array([attr(m) for m in self.materials], np.float64).reshape(-1, 3)
        return torch.from_numpy(table[self.material])

    def emitters(self) -> "Emitters":
        return self._cached("emitters", lambda: Emitters.build(self))

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_cache"] = {}  # tracer / tensors are rebuilt in each worker
        return state


@dataclass(frozen=True)
class Emitters:
    """Emissive triangles and the discrete pdf used to pick one for next-event estimation.

    Triangles are chosen in proportion to their power (area x luminance of the
    emission x sides), so the light pdf in area measure is
    p_A = P_i / sum_j P_j / area_i (pbrt-v4 section 12.6, power light sampler).
    """

    index: torch.Tensor  # [E] triangle ids of emitters
    cdf: torch.Tensor  # [E] float64 inclusive cdf of the selection probability
    pmf: torch.Tensor  # [E]
    pdf_area_per_face: torch.Tensor  # [F] pmf / area for emitters, 0 elsewhere
    vertices: torch.Tensor  # [E, 3, 3] the emitters' triangles (small tables: gathers stay in cache)
    normal: torch.Tensor  # [E, 3]
    emission: torch.Tensor  # [E, 3]
    two_sided: torch.Tensor  # [E] bool
    pdf_area: torch.Tensor  # [E] pmf / area

    @staticmethod
    def build(scene: Scene) -> "Emitters":
        le = scene.emission()
        lum = luminance(le).clamp_min(0)
        sides = 1.0 + scene.two_sided().to(torch.float64)
        power = lum * scene.areas() * sides
        index = torch.nonzero(power > 0).flatten()
        pmf = power[index] / power[index].sum()
        cdf = torch.cumsum(pmf, 0)
        cdf[-1] = 1.0
        pdf_area = torch.zeros(scene.num_triangles, dtype=torch.float64)
        pdf_area[index] = pmf / scene.areas()[index]
        verts = torch.from_numpy(scene.vertices)[index]
        return Emitters(index, cdf, pmf, pdf_area, verts, scene.normals()[index], le[index],
                        scene.two_sided()[index], pdf_area[index])


def _too_far(coordinate: float) -> str:
    return (f"a coordinate is {coordinate:.3g}, beyond the limit of +-{MAX_COORDINATE:.0e}: Embree traces in float32 "
            "and its ray-triangle test multiplies three coordinates, which overflows (hits are lost, the image goes "
            "dark); scale the scene down (radiance does not depend on the unit of length)")



def degenerate_mask(tri: np.ndarray, rel_tol: float = 1e-12) -> np.ndarray:
    """[F] True where a triangle has (numerically) zero area relative to its edge lengths."""
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    area2 = np.linalg.norm(np.cross(e1, e2), axis=1)
    edge2 = np.maximum(np.einsum("ij,ij->i", e1, e1), np.einsum("ij,ij->i", e2, e2))
    return ~(area2 > rel_tol * edge2) | ~np.isfinite(area2)
