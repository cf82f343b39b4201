"""Experiment configs: a YAML file -> a validated, typed :class:`Experiment`.

One config describes one experiment on one scene: the methods and their
rates, the samplers, the seeds, the reference, the metrics and the executor.
Everything is checked before anything is rendered; every problem raises an
:class:`~reuse_torch.errors.InputError` naming the config file and the key
(``configs/x.yaml: runs[1].mbar2: must be >= 0.0, got -1``), and an unknown key
lists the allowed ones. The top level, the reference and the executor are
pydantic models; a group of runs is validated by its method's own parameter
model (:class:`~reuse_torch.integrators.base.Method`), so a plugin method
needs no entry here. A complete, commented example::

    name: tiny                     # optional, default: the file's stem; results go to <out>/<name>/
    scene: cornell_box             # required: a built-in scene (cornell_box, boxes_room, staircase)
                                   #   or a YAML scene file, relative to this config
    resolution: [32, 32]           # optional [width, height], default: the scene camera's
    seeds: 3                       # optional, default 1: n (seeds 0 .. n-1) or an explicit list [0, 5, 7]
    plugins: []                    # optional: plugin files (relative to this config) or modules that
                                   #   register methods or samplers, e.g. [my_samplers.py]
    reference:                     # optional; rendered once, cached in <out>/cache/reference/
      method: path                 #   the path tracer (the only unbiased reference)
      seed: 1000                   #   default 1000; must not be one of the run seeds
      spp: 1024                    #   default 1024; also max_depth, rr_depth, estimator (path defaults)
    metrics: [rmse_indirect, rmse] # optional, default [rmse_indirect, relmse_indirect, rmse, relmse]: each of
                                   #   rmse, relmse, mse, ssim, psnr, flip on the image, or with _indirect on the
                                   #   indirect layer alone (what reuse methods differ in); plots show the first;
                                   #   rmse, relmse, mse also as <name>[_indirect]_contact: over the
                                   #   contact/corner pixels only (harness/masks.py)
    executor:                      # optional, default {type: local, workers: <cores>}
      type: local                  #   local: a process pool, one torch thread per worker
      workers: 2                   #   dask: distributed; serial: in this process (debugging)
      # address: tcp://host:8786   #   dask only: a running scheduler; null: a LocalCluster of `workers`
    runs:                          # required: a list of groups; in a group every list value is swept
      - method: ilfr               #   (the Cartesian product of the lists, or `sweep: zip`)
        mp: [1, 4]                 #   the method's parameters: `reuse-torch list methods`, or
        n: 64                      #   `reuse-torch render SCENE --method ilfr --help`
      - method: adaptive           #   two-stage adaptive ILFR
        sampler: [uniform, covariance]  # a name or {type: contrast, thresholds: [0.4, 0.3, 0.6]};
                                   #   samplers sharing the stage-1 settings share one stage 1 per seed
        m1: 1                      #   M_1 (1)      stage-1 samples per pixel
        n1: 16                     #   N_1 (16)     stage-1 reconstruction rays per pixel
        mbar2: 3                   #   Mbar_2 (7)   mean stage-2 samples per pixel, >= 0
        n2: 64                     #   N_2 (512)    final reconstruction rays per pixel
        pool: true                 #   (true)       pool the stage-1 samples into the final image
        # rounds: 1, cap: null, floor: 0, recursive_passes: 0
      - method: path               #   path: spp (64), max_depth (-1), rr_depth (5), estimator (mis)
        spp: [4, 16]
      - method: adaptive           # `sweep: zip` pairs the lists element by element
        sweep: zip                 #   (all lists of the group must have the same length)
        sampler: covariance
        m1: [1, 2, 3]
        mbar2: [7, 6, 5]
    quick:                         # optional: what `reuse-torch run CONFIG --quick` overrides
      seeds: 2                     #   top-level keys: seeds, resolution, reference, executor, metrics
      resolution: [16, 16]         #   (reference and executor are merged key by key)
      n: 16                        #   run keys (n, n2, mp, spp, ...) apply to every group
      n2: 32                       #   whose method takes them
      reference: {spp: 64}

Without a ``quick:`` section ``--quick`` keeps two seeds and halves the
resolution. A quick experiment is written to ``<out>/<name>_quick/``.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Optional

from pydantic import Field, field_validator, model_validator

from ..errors import InputError
from ..integrators.base import get_method, method_names
from ..params import Count, Parameters, field_path, kind
from .masks import MASKED_METRIC_NAMES
from .sweeps import Point, RunGroup, check_run_count, expand_group, parse_group

#: the smallest image side SSIM takes (its 11x11 window)
SSIM_MIN_SIDE = 11
#: top-level keys a ``quick:`` section may override
QUICK_TOP_KEYS = ("seeds", "resolution", "reference", "executor", "metrics")
#: image metrics by name (:data:`reuse_torch.metrics.IMAGE_METRICS`); ``<name>_indirect`` compares the indirect layers
METRIC_BASES = ("rmse", "relmse", "mse", "ssim", "psnr", "flip")
METRIC_NAMES = tuple(f"{m}{s}" for s in ("", "_indirect") for m in METRIC_BASES) + MASKED_METRIC_NAMES
#: the default: errors of the indirect layer (what reuse methods differ in) first, the full image beside them
DEFAULT_METRICS = ("rmse_indirect", "relmse_indirect", "rmse", "relmse")
NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,99}$")


# --------------------------------------------------------------------------- the document's models
def _seeds(v: Any) -> tuple[int, ...]:
    ok_int = isinstance(v, int) and not isinstance(v, bool)
    if ok_int and 1 <= v <= 1 << 16:
        return tuple(range(v))
    if isinstance(v, list) and v and all(isinstance(s, int) and not isinstance(s, bool) and 0 <= s < 1 << 62 for s in v):
        if len(set(v)) != len(v):
            raise ValueError(f"seeds must be distinct, got {v}")
        return tuple(v)
    raise ValueError(f"expected a number of seeds n in [1, 65536] or a non-empty list of distinct seeds >= 0, "
                     f"got {kind(v)}")


def _resolution(v: Any) -> tuple[int, int] | None:
    if v is None:
        return None
    if not (isinstance(v, list) and len(v) == 2):
        raise ValueError(f"expected [width, height], got {kind(v)}")
    for i, x in enumerate(v):
        if not (isinstance(x, int) and not isinstance(x, bool) and 1 <= x <= 1 << 14):
            raise ValueError(f"expected [width, height] of integers in [1, 16384], got {kind(v)} "
                             f"(item {i}: {kind(x)})")
    return tuple(v)


class ConfigFile(Parameters):
    """The top level of an experiment config (see the module docstring)."""

    name: Optional[str] = Field(None, description="the experiment's name (default: the file's stem)")
    scene: str = Field(min_length=1, description="a built-in scene name or a scene file (.yaml) relative to this "
                                                 "config")
    resolution: Optional[Any] = Field(None, description="[width, height]")
    seeds: Any = Field(1, description="a number of seeds n or a list of seeds")
    plugins: list[str] = Field([], description="plugin files or modules")
    reference: Optional[dict] = Field(None, description="the reference render")
    metrics: list[str] = Field(list(DEFAULT_METRICS), description="metric names")
    executor: Optional[dict] = Field(None, description="where the runs execute")
    runs: list[Any] = Field(min_length=1, description="a non-empty list of groups ({method: ..., <parameters>})")
    quick: Optional[dict] = Field(None, description="what --quick overrides")

    @field_validator("name")
    @classmethod
    def _name(cls, v):
        if v is not None and not NAME_RE.match(v):
            raise ValueError(f"expected 1-100 letters, digits, '_', '.', '-' (a file name), got {kind(v)}")
        return v

    @field_validator("resolution", mode="before")
    @classmethod
    def _res(cls, v):
        return _resolution(v)

    @field_validator("seeds", mode="before")
    @classmethod
    def _seeds(cls, v):
        return _seeds(v)

    @field_validator("metrics", mode="before")
    @classmethod
    def _metrics(cls, v):
        if not (isinstance(v, list) and v):
            raise ValueError(f"expected a non-empty list of metrics ({', '.join(METRIC_NAMES)}), got {kind(v)}")
        for m in v:
            if m not in METRIC_NAMES:
                raise ValueError(f"unknown metric {m!r}; known: {', '.join(METRIC_NAMES)}")
        if len(set(v)) != len(v):
            raise ValueError(f"metrics are listed twice: {v}")
        return v


class ExecutorSpec(Parameters):
    """Where runs execute: ``local`` (process pool), ``dask`` (distributed) or ``serial`` (this process)."""

    type: Literal["local", "dask", "serial"] = "local"
    workers: Count = Field(default_factory=lambda: os.cpu_count() or 1)
    address: Optional[str] = Field(None, min_length=1)

    @field_validator("workers", mode="before")
    @classmethod
    def _workers(cls, v):
        return os.cpu_count() or 1 if v is None else v

    @model_validator(mode="after")
    def _address(self):
        if self.address is not None and self.type != "dask":
            raise ValueError(f"a scheduler address is for type: dask, not {self.type}")
        return self


@dataclass(frozen=True)
class ReferenceSpec:
    """The reference image: a method (the path tracer), its seed and its parameters."""

    method: str = "path"
    seed: int = 1000
    params: Parameters | None = None

    @property
    def spp(self) -> int:
        return self.params.spp

    def options(self) -> dict:
        return self.params.as_dict()


REFERENCE_DEFAULTS = {"spp": 1024}


@dataclass(frozen=True)
class Experiment:
    """A validated experiment config."""

    name: str
    source: Path
    scene: str  # as written in the config
    scene_path: Path | None  # the resolved scene file, None for a built-in scene
    scene_key: str  # built-in name, or <stem>-<hash of the file> (cache and run-id key)
    resolution: tuple[int, int]  # (width, height)
    seeds: tuple[int, ...]
    reference: ReferenceSpec
    metrics: tuple[str, ...]
    executor: ExecutorSpec
    groups: tuple[RunGroup, ...]
    points: tuple[Point, ...]
    quick: bool = False
    plugins: tuple[str, ...] = ()  # resolved plugin files / modules (workers import them too)
    document: dict = field(default_factory=dict)  # the YAML as loaded (quick overrides applied)

    @property
    def scene_spec(self) -> str:
        """What :func:`~reuse_torch.scene.get_scene` takes: a built-in name or an absolute file path."""
        return str(self.scene_path) if self.scene_path is not None else self.scene

    @property
    def param_columns(self) -> tuple[str, ...]:
        """Parameter columns of the CSV and tables: each method's rate keys and every key the config sets,
        in the order the methods declare them (methods in config order)."""
        out: list[str] = []
        for p in self.points:
            m = get_method(p.method)
            wanted = set(m.rate_keys) | set(p.explicit)
            out += [k for k in m.Params.field_names() if k in wanted and k not in out and k in p.params]
        return tuple(out)

    @property
    def notes(self) -> tuple[str, ...]:
        """Things worth telling the user before running (not errors)."""
        cores = os.cpu_count() or 1
        out = []
        if self.executor.type != "serial" and self.executor.workers > cores:
            out.append(f"{self.source}: executor.workers: {self.executor.workers} workers on {cores} cores; every "
                       "worker computes single-threaded, so more workers than cores add memory, not speed")
        return tuple(out)

    def with_executor(self, type: str | None = None, workers: int | None = None) -> "Experiment":
        """A copy with the executor type and/or worker count replaced (CLI flags)."""
        ex = self.executor
        if type is not None and type != ex.type:
            ex = ExecutorSpec(type=type, workers=ex.workers)
        if workers is not None:
            ex = ExecutorSpec(type=ex.type, workers=workers, address=ex.address)
        return dataclasses.replace(self, executor=ex)


# --------------------------------------------------------------------------- loading
def load_config(path: str | os.PathLike, quick: bool = False, allow_large: bool = False) -> Experiment:
    """Read and validate an experiment config; with ``quick`` apply its ``quick:`` section.

    The plugins are imported, the scene is loaded once (file and meshes
    checked), the samplers are built and the methods looked up, so a config
    that loads will not fail for its input later. The ``quick:`` section is
    validated either way. Sweeps are counted before they are expanded: more
    than ``MAX_RUNS_UNCONFIRMED`` runs need ``allow_large`` (``--yes``), more
    than ``MAX_RUNS`` are refused; so is a point whose estimated memory, times
    the workers running at once, exceeds what is available (``allow_large``
    overrides).
    """
    from ..plugins import load_plugins

    path = Path(path)
    doc = read_document(path)
    top = _parse(ConfigFile, doc, path, "")
    plugins = tuple(load_plugins(top.plugins, path.parent, path, "plugins"))
    scene = _load_scene(path, top.scene, top.resolution)
    full = _experiment(path, doc, top, scene, plugins, quick=False, origin={},
                       confirmed=allow_large or quick)
    quick_doc, origin = _quick_document(path, doc, full)
    fast = _experiment(path, quick_doc, _parse(ConfigFile, quick_doc, path, ""), scene, plugins, quick=True,
                       origin=origin, confirmed=allow_large or not quick)
    exp = fast if quick else full
    check_resources(exp, allow_large)
    return exp


def check_resources(exp: Experiment, allow_large: bool = False) -> None:
    """:class:`InputError` if a point's memory estimate, times the workers running at once, exceeds what is free,
    or if a point would trace more than :data:`~reuse_torch.resources.MAX_RAYS` rays."""
    from ..resources import check_memory, check_work

    P = exp.resolution[0] * exp.resolution[1]
    workers = 1 if exp.executor.type == "serial" else exp.executor.workers
    for g, p in ((g, p) for g in exp.groups for p in exp.points if p.group == g.index):
        m = get_method(p.method)
        what = f"{p.label} at {exp.resolution[0]}x{exp.resolution[1]}"
        check_memory(m.estimate_memory(p.model, P), what, exp.source, f"runs[{g.index}]", allow=allow_large,
                     workers=workers)
        check_work(m.estimate_rays(p.model, P), what, exp.source, f"runs[{g.index}]", allow=allow_large)
    ref = exp.reference
    if ref.params is not None:
        check_work(get_method(ref.method).estimate_rays(ref.params, P), f"the reference at {ref.spp} spp",
                   exp.source, "reference.spp", allow=allow_large)


def read_document(path: Path) -> dict:
    """The config file's YAML mapping; :class:`InputError` for a missing, unreadable or invalid file."""
    from ..yamlio import load_yaml

    doc = load_yaml(path, what="config file")
    if doc is None:
        raise InputError(path, "<file>", "the config is empty")
    if not isinstance(doc, Mapping):
        raise InputError(path, "<file>", f"expected a mapping of keys, got {kind(doc)}")
    return dict(doc)


def _parse(model: type[Parameters], doc: Any, source: Path, prefix: str, what: str = "") -> Any:
    if not isinstance(doc, Mapping):
        raise InputError(source, prefix or "<file>", f"expected a mapping of keys, got {kind(doc)}")
    return model.parse(doc, source, prefix, what=what or prefix or "the top level")


def _load_scene(source: Path, spec: str, resolution: tuple[int, int] | None):
    """(scene, scene_path, scene_key): the scene loaded once, at the config's resolution."""
    from ..scene import BUILTIN_SCENES, get_scene

    w, h = resolution or (None, None)
    if spec.lower().endswith((".yaml", ".yml")):
        scene_path = (source.parent / spec).resolve()
        if not scene_path.is_file():
            raise InputError(source, "scene", f"scene file not found: {scene_path}")
        scene = get_scene(scene_path, w, h)
        h256 = hashlib.sha256()
        for f in scene.files:  # the scene file and every mesh: an edited mesh is another scene
            h256.update(Path(f).read_bytes())
        return scene, scene_path, f"{scene_path.stem}-{h256.hexdigest()[:8]}"
    if spec not in BUILTIN_SCENES:
        raise InputError(source, "scene", f"unknown built-in scene '{spec}'; built-in scenes: "
                                          f"{', '.join(sorted(BUILTIN_SCENES))} (a scene file must end in .yaml or .yml)")
    return get_scene(spec, w, h), None, spec


def _quick_document(source: Path, doc: dict, full: Experiment) -> tuple[dict, dict]:
    """The config with its ``quick:`` overrides applied, and key -> "quick.<key>" for error messages."""
    q = doc.get("quick")
    if q is None:
        w, h = full.resolution
        lo = SSIM_MIN_SIDE if any(m.split("_")[0] == "ssim" for m in full.metrics) else 8  # the implicit quick
        q = {"seeds": list(full.seeds[:2]), "resolution": [max(min(lo, w), w // 2), max(min(lo, h), h // 2)]}
    run_keys = sorted({k for name in method_names() for k in get_method(name).Params.field_names()})
    allowed = list(QUICK_TOP_KEYS) + run_keys
    if not isinstance(q, Mapping):
        raise InputError(source, "quick", f"expected a mapping of keys, got {kind(q)}")
    for k in q:
        if k not in allowed:
            raise InputError(source, f"quick.{k}", f"unknown key '{k}' in quick; allowed: {', '.join(allowed)}")
    out = copy.deepcopy({k: v for k, v in doc.items() if k != "quick"})
    origin: dict[str, str] = {}
    for k, v in q.items():
        origin[k] = f"quick.{k}"
        if k in ("reference", "executor"):
            base = out.get(k) or {}
            if not isinstance(v, Mapping):
                raise InputError(source, f"quick.{k}", f"expected a mapping of keys, got {kind(v)}")
            out[k] = {**base, **v} if isinstance(base, Mapping) else v
        elif k in QUICK_TOP_KEYS:
            out[k] = v
        else:  # a run parameter: every group whose method takes it
            used = False
            for g in out.get("runs") or []:
                if (isinstance(g, Mapping) and g.get("method") in method_names()
                        and k in get_method(g["method"]).Params.field_names()):
                    g[k] = v
                    used = True
            if not used:
                raise InputError(source, f"quick.{k}", f"no group of runs: has a method that takes '{k}'")
    return out, origin


def _experiment(source: Path, doc: dict, top: ConfigFile, scene_info, plugins: tuple[str, ...], quick: bool,
                origin: dict, confirmed: bool = False) -> Experiment:
    where = lambda key: origin.get(key, key)  # noqa: E731  the field an error names
    scene, scene_path, scene_key = scene_info
    name = top.name or source.stem
    if not NAME_RE.match(name):
        raise InputError(source, "name", f"the file's stem {name!r} is not a valid name; set name: explicitly")
    resolution = top.resolution or (scene.camera.width, scene.camera.height)
    small = [m for m in top.metrics if m.split("_")[0] == "ssim"]
    if small and min(resolution) < SSIM_MIN_SIDE:
        raise InputError(source, where("metrics"), f"{small[0]} needs images of at least 11x11 pixels (its window), "
                                                   f"the resolution is {resolution[0]}x{resolution[1]}")
    reference = _reference(source, top.reference, where("reference"))
    if reference.seed in top.seeds:
        raise InputError(source, field_path(where("reference"), ["seed"]),
                         f"the reference seed {reference.seed} is also a run seed; the errors would be correlated")
    executor = _parse(ExecutorSpec, top.executor or {}, source, where("executor"))
    groups = tuple(parse_group(source, g, i, origin) for i, g in enumerate(top.runs))
    check_run_count(source, groups, len(top.seeds), confirmed, "quick." if quick else "")
    points: list[Point] = []
    seen: dict[str, str] = {}
    for g in groups:
        for j, p in enumerate(expand_group(source, g)):
            key = json.dumps({"m": p.method, "p": p.params, "s": p.sampler and [p.sampler.name, p.sampler.resolved]},
                             sort_keys=True, default=str)
            here = f"runs[{g.index}]"
            if key in seen:
                raise InputError(source, here, f"point {j} of this group ({p.label}, {p.params}) repeats one of "
                                               f"{seen[key]}")
            seen[key] = here
            points.append(p)
    return Experiment(f"{name}_quick" if quick else name, source, top.scene, scene_path, scene_key, resolution,
                      top.seeds, reference, tuple(top.metrics), executor, groups, tuple(points), quick, plugins, doc)


def _reference(source: Path, v: dict | None, f: str) -> ReferenceSpec:
    """The reference: ``method`` (the path tracer) and ``seed``; the other keys are the method's parameters."""
    d = dict(v or {})
    method = d.pop("method", "path")
    if method != "path":
        raise InputError(source, field_path(f, ["method"]),
                         f"the reference must be the path tracer ('path'), the unbiased method; got {kind(method)}")
    seed = d.pop("seed", 1000)
    if not (isinstance(seed, int) and not isinstance(seed, bool) and 0 <= seed < 1 << 62):
        raise InputError(source, field_path(f, ["seed"]), f"expected an integer >= 0, got {kind(seed)}")
    m = get_method(method)
    allowed = ["method", "seed", *m.Params.field_names()]
    for k in d:
        if k not in allowed:
            raise InputError(source, field_path(f, [k]), f"unknown key '{k}' in {f}; allowed: {', '.join(allowed)}")
    params = m.Params.parse({**REFERENCE_DEFAULTS, **d}, source, f, what=f)
    return ReferenceSpec(method, seed, params)


