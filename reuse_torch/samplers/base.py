"""Stage-1 data, the sampler interface and the sampler registry.

The two-stage adaptive scheme (README, Method M5): stage 1 renders at a
low rate and yields a :class:`Stage1`; a :class:`Sampler` maps it to a
non-negative per-pixel score [P]; :func:`~reuse_torch.samplers.allocation.allocate`
turns the scores into integer stage-2 counts summing exactly to the budget
(README, Method M7). Each sampler declares the Stage1 fields it reads in ``needs``,
so the pipeline computes only what :func:`requirements` asks for.

Conventions: P = width * height pixels, pixel index p = y * width + x (row
major, y down), every array numpy float64 unless stated, colours RGB with
luminance Y = 0.2126 R + 0.7152 G + 0.0722 B.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from ..errors import InputError
from ..film import pixel_sum
from ..params import Parameters, kind
from ..registry import Registry
from ..reuse.matrices import ReuseMatrices
from .allocation import allocate

# Shape of each array field: "P" per pixel, "S" per stage-1 sample, "M" per
# cached sample; a trailing "3" is an RGB (or xyz) channel axis.
FIELD_SHAPES: dict[str, tuple[str, ...]] = {
    "sample_pixel": ("S",), "sample_value": ("S", "3"),
    "mean": ("P", "3"), "var": ("P", "3"),
    "normal": ("P", "3"), "albedo": ("P", "3"), "depth": ("P",),
    "normal_var": ("P", "3"), "albedo_var": ("P", "3"), "depth_var": ("P",),
    "z_min": ("P",), "z_max": ("P",), "footprint": ("P",),
    "heuristic": ("P",), "psi_var": ("M", "3"), "psi": ("M", "3"),
    "oracle_variance": ("P",), "mask": ("P",),
}


@dataclass(frozen=True, eq=False)
class Stage1:
    """What stage 1 produced; every field but the size is optional (None = not computed).

    Per-pixel fields are [P, ...] (an [H, W, ...] image is accepted and
    flattened row-major); arrays are converted to float64 (``sample_pixel``
    int64, ``mask`` bool) and shape-checked on construction.

    - ``sample_pixel`` [S] int64, ``sample_value`` [S, 3]: each stage-1
      indirect sample's own estimate of its pixel's indirect radiance
      (rho_o psi_k); a pixel may own 0..many samples.
    - ``mean`` [P, 3]: the stage-1 pixel mean; ``var`` [P, 3]: the variance
      of that mean (not of one sample).
    - G-buffer ``normal`` [P, 3], ``albedo`` [P, 3], ``depth`` [P] (in [0, 1])
      and their variances over the pixel's samples ``normal_var``,
      ``albedo_var``, ``depth_var``.
    - AAF (README, Method M8): second-hit distances ``z_min``, ``z_max`` [P], pixel
      footprint ``footprint`` [P] (d = 2 t tan(fov/2) / H).
    - ILFR: ``matrices`` (stage-1 :class:`ReuseMatrices`), ``heuristic`` [P]
      (H_p if precomputed), ``psi`` [M, 3] and ``psi_var`` [M, 3] (cached
      sample values and per-sample variances s_k^2).
    - ``oracle_variance`` [P]: measured per-pixel variance of the final
      estimator over many seeds.
    - ``mask`` [P] bool: pixels that need indirect samples at all.
    """

    width: int
    height: int
    sample_pixel: np.ndarray | None = None
    sample_value: np.ndarray | None = None
    mean: np.ndarray | None = None
    var: np.ndarray | None = None
    normal: np.ndarray | None = None
    albedo: np.ndarray | None = None
    depth: np.ndarray | None = None
    normal_var: np.ndarray | None = None
    albedo_var: np.ndarray | None = None
    depth_var: np.ndarray | None = None
    z_min: np.ndarray | None = None
    z_max: np.ndarray | None = None
    footprint: np.ndarray | None = None
    matrices: ReuseMatrices | None = None
    heuristic: np.ndarray | None = None
    psi_var: np.ndarray | None = None
    psi: np.ndarray | None = None
    oracle_variance: np.ndarray | None = None
    mask: np.ndarray | None = None

    def __post_init__(self):
        if int(self.width) != self.width or int(self.height) != self.height or self.width < 1 or self.height < 1:
            raise ValueError(f"Stage1: width and height must be positive integers, got {self.width} x {self.height}")
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        sizes = {"P": self.num_pixels}
        for name, dims in FIELD_SHAPES.items():
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, self._checked(name, value, dims, sizes))
        if self.sample_pixel is not None and len(self.sample_pixel):
            if self.sample_pixel.min() < 0 or self.sample_pixel.max() >= self.num_pixels:
                raise ValueError(f"Stage1.sample_pixel: pixel indices must lie in [0, {self.num_pixels})")
        if self.matrices is not None:
            if self.matrices.num_pixels != self.num_pixels:
                raise ValueError(f"Stage1.matrices: {self.matrices.num_pixels} rows, expected P = {self.num_pixels}")
            if "M" in sizes and sizes["M"] != self.matrices.num_samples:
                raise ValueError(f"Stage1.psi/psi_var: {sizes['M']} cached samples, matrices have {self.matrices.num_samples}")

    def _checked(self, name: str, value: Any, dims: tuple[str, ...], sizes: dict[str, int]) -> np.ndarray:
        dtype = {"sample_pixel": np.int64, "mask": bool}.get(name, np.float64)
        a = np.asarray(value)
        if name == "sample_pixel" and a.size and not np.issubdtype(a.dtype, np.integer):
            raise ValueError(f"Stage1.sample_pixel: integer pixel indices expected, got dtype {a.dtype}")
        a = a.astype(dtype, copy=False)
        if dims[0] == "P" and a.ndim == len(dims) + 1 and a.shape[:2] == (self.height, self.width):
            a = a.reshape(self.num_pixels, *a.shape[2:])
        want = tuple(3 if d == "3" else sizes.setdefault(d, a.shape[0] if a.ndim else -1) for d in dims)
        if a.shape != want:
            shape = " x ".join(d if d != "P" else f"P={self.num_pixels}" for d in dims)
            raise ValueError(f"Stage1.{name}: shape {a.shape}, expected [{shape}] (got sizes {sizes})")
        return a

    @property
    def num_pixels(self) -> int:
        return self.width * self.height

    def as_image(self, a: np.ndarray) -> np.ndarray:
        """[P, ...] -> [H, W, ...] (row major)."""
        return np.asarray(a).reshape(self.height, self.width, *np.shape(a)[1:])

    def missing(self, names: Iterable[str]) -> list[str]:
        """The fields among ``names`` that are None, sorted."""
        return sorted(n for n in names if getattr(self, n) is None)

    def replace(self, **fields) -> "Stage1":
        """A copy with some fields replaced (validated again)."""
        return dataclasses.replace(self, **fields)


def pixel_moments(sample_pixel: np.ndarray, sample_value: np.ndarray, num_pixels: int
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-pixel (mean [P, C], variance of the mean [P, C], count [P] int64) of per-sample values [S, C] (or [S]).

    var = s^2 / n with the unbiased sample variance s^2 (two-pass: deviations
    from the pixel mean, no cancellation); 0 where n < 2 (unknown), mean 0 where n = 0.
    """
    idx = np.asarray(sample_pixel, np.int64)
    x = np.asarray(sample_value, np.float64)
    x2 = x.reshape(len(x), int(np.prod(x.shape[1:])))
    n = np.bincount(idx, minlength=num_pixels)
    mean = pixel_sum(idx, x2, num_pixels) / np.maximum(n, 1)[:, None]
    sq = pixel_sum(idx, (x2 - mean[idx]) ** 2, num_pixels)
    nn = n[:, None].astype(np.float64)
    var = np.divide(sq, nn * (nn - 1), out=np.zeros_like(sq), where=nn > 1)
    shape = (num_pixels,) + x.shape[1:]
    return mean.reshape(shape), var.reshape(shape), n


class Sampler:
    """A per-pixel score for the stage-2 budget (README, Method M7).

    Subclasses set ``name``, ``needs`` (the Stage1 fields read), optionally
    ``Params`` (a :class:`~reuse_torch.params.Parameters` model: names,
    types, defaults, bounds, descriptions) and implement :meth:`score`.
    Parameter values become attributes (``self.thresholds``, ...);
    ``self.params`` holds all of them, defaults filled.
    """

    name: ClassVar[str] = ""
    summary: ClassVar[str] = ""
    needs: ClassVar[frozenset[str]] = frozenset()
    Params: ClassVar[type[Parameters]] = Parameters

    def __init__(self, **params: Any):
        model = self.Params.parse(params, prefix="sampler", what=f"sampler '{self.name}'", noun="parameter")
        self.params = model.as_dict()
        for k, v in self.params.items():
            setattr(self, k, v)

    def check_inputs(self, stage1: Stage1) -> None:
        """ValueError naming every needed Stage1 field that is None."""
        missing = stage1.missing(self.needs)
        if missing:
            raise ValueError(f"sampler '{self.name}' needs Stage1 field(s) {missing}, which are None")

    @property
    def external_needs(self) -> dict[str, str]:
        """The needed fields no stage-1 render can compute (they must be given), with what they are."""
        return {f: EXTERNAL_FIELDS[f] for f in sorted(self.needs) if f in EXTERNAL_FIELDS}

    def score(self, stage1: Stage1) -> np.ndarray:
        """[P] float64, >= 0 (NaN allowed: allocation treats NaN as 0)."""
        raise NotImplementedError

    def __call__(self, stage1: Stage1) -> np.ndarray:
        """:meth:`check_inputs`, then :meth:`score` as a float64 [P] array."""
        self.check_inputs(stage1)
        s = np.asarray(self.score(stage1), np.float64)
        if s.shape != (stage1.num_pixels,):
            raise RuntimeError(f"sampler '{self.name}' returned shape {s.shape}, expected ({stage1.num_pixels},)")
        return s

    def counts(self, stage1: Stage1, budget: int, cap: int | np.ndarray | None = None,
               floor: int | np.ndarray = 0) -> np.ndarray:
        """Stage-2 counts [P] int64: :func:`allocate` of this sampler's scores within ``stage1.mask``."""
        return allocate(self(stage1), budget, cap=cap, floor=floor, mask=stage1.mask)

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.params.items())
        return f"{type(self).__name__}({args})"


#: Stage1 fields no stage-1 render computes: a sampler that needs one can run only where it is given
EXTERNAL_FIELDS = {"oracle_variance": "a measured per-pixel variance of the final estimator (e.g. from a many-seed "
                                      "run)"}


def requirements(samplers: Iterable[Sampler | type[Sampler]]) -> set[str]:
    """Union of the samplers' ``needs``: the Stage1 fields the pipeline must compute."""
    out: set[str] = set()
    for s in samplers:
        out |= set(s.needs)
    return out


#: every registered sampler by name (entry-point group ``reuse_torch.samplers``)
SAMPLERS: Registry[type[Sampler]] = Registry("sampler", "reuse_torch.samplers")


def _check_sampler(cls: type) -> None:
    if not (isinstance(cls, type) and issubclass(cls, Sampler)) or not cls.name:
        raise TypeError(f"register_sampler: {cls!r} is not a Sampler subclass with a name")
    if not (isinstance(cls.Params, type) and issubclass(cls.Params, Parameters)):
        raise TypeError(f"register_sampler: {cls.__name__}.Params must be a reuse_torch.params.Parameters subclass")
    unknown = sorted(set(cls.needs) - set(FIELD_SHAPES) - {"matrices"})
    if unknown:
        raise ValueError(f"register_sampler: sampler '{cls.name}' needs unknown Stage1 field(s) {unknown}")


#: class decorator: register a :class:`Sampler` subclass under its ``name`` (a taken name is an error)
register_sampler = SAMPLERS.decorator(lambda cls: cls.name, _check_sampler)


def get_sampler(spec: str | Mapping[str, Any] | Sampler) -> Sampler:
    """A sampler from a name (``"contrast"``), a spec ``{type: name, **params}``, or an instance (returned as is).

    Raises :class:`InputError` (field ``sampler``) for an unknown name, and
    one naming the parameter (``sampler.<key>``) for unknown or bad parameters.
    """
    if isinstance(spec, Sampler):
        return spec
    if isinstance(spec, str):
        name, params = spec, {}
    elif isinstance(spec, Mapping):
        params = dict(spec)
        if "type" not in params:
            raise InputError(None, "sampler.type", f"a sampler spec needs a 'type'; known: {', '.join(SAMPLERS)}")
        name = params.pop("type")
    else:
        raise InputError(None, "sampler", f"expected a sampler name or {{type: name, ...}}, got {kind(spec)}")
    return SAMPLERS.get_or_fail(name, "sampler")(**params)


@dataclass(frozen=True)
class SamplerChoice:
    """A sampler as a config or the CLI names it: its name, the parameters given, all parameters (defaults filled).

    Built by :meth:`of`, which validates the spec (the sampler is constructed once).
    """

    name: str
    params: dict = field(default_factory=dict)
    resolved: dict = field(default_factory=dict)

    @staticmethod
    def of(spec: "str | Mapping[str, Any] | SamplerChoice") -> "SamplerChoice":
        """Validate a sampler spec; :class:`InputError` at ``sampler`` / ``sampler.<key>`` if it is bad."""
        if isinstance(spec, SamplerChoice):
            return spec
        s = get_sampler(spec)
        given = {} if isinstance(spec, str) else {k: v for k, v in spec.items() if k != "type"}
        return SamplerChoice(s.name, _plain(given), _plain(s.params))

    @property
    def spec(self) -> str | dict:
        """What :func:`get_sampler` takes."""
        return self.name if not self.params else {"type": self.name, **self.params}

    def build(self) -> Sampler:
        return get_sampler(self.spec)

    @property
    def label(self) -> str:
        """``name`` or ``name[key=value;...]`` (the parameters given)."""
        if not self.params:
            return self.name
        items = ";".join(f"{k}={_compact(v)}" for k, v in sorted(self.params.items()))
        return f"{self.name}[{items}]"


def _compact(v: Any) -> str:
    if isinstance(v, (list, tuple)):
        return ",".join(_compact(x) for x in v)
    return f"{v:g}" if isinstance(v, float) else str(v)


def _plain(v: Any) -> Any:
    """JSON-like plain data (tuples and numpy arrays -> lists, numpy scalars -> python)."""
    if isinstance(v, Mapping):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if hasattr(v, "tolist"):
        return _plain(v.tolist())
    return v
