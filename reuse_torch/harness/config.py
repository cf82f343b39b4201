"""Experiment configs: a YAML file -> a validated, typed :class:`Experiment`.

One config describes one experiment on one scene: the methods and their
rates, the samplers, the seeds, the reference, the metrics and the executor.
Everything is checked before anything is rendered; every problem raises an
:class:`~reuse_torch.errors.InputError` naming the config file and the key
(``configs/x.yaml: runs[1].mbar2: must be >= 0, got -1``), and an unknown key
lists the allowed ones. A complete, commented example::

    name: tiny                     # optional, default: the file's stem; results go to <out>/<name>/
    scene: cornell_box             # required: a built-in scene (cornell_box, boxes_room, staircase)
                                   #   or a YAML scene file, relative to this config
    resolution: [32, 32]           # optional [width, height], default: the scene camera's
    seeds: 3                       # optional, default 1: n (seeds 0 .. n-1) or an explicit list [0, 5, 7]
    reference:                     # optional; rendered once, cached in <out>/cache/reference/
      method: path                 #   the path tracer (the only unbiased reference)
      spp: 1024                    #   default 1024
      seed: 1000                   #   default 1000; must not be one of the run seeds
      # max_depth: -1, rr_depth: 5, estimator: mis   (path tracer options, these defaults)
    metrics: [rmse, relmse]        # optional, default [rmse, relmse]; also: mse, and rmse_indirect,
                                   #   relmse_indirect, mse_indirect (on the indirect layer alone)
    executor:                      # optional, default {type: local, workers: <cores>}
      type: local                  #   local: a process pool, one torch thread per worker
      workers: 2                   #   dask: distributed; serial: in this process (debugging)
      # address: tcp://host:8786   #   dask only: a running scheduler; null: a LocalCluster of `workers`
    runs:                          # required: a list of groups; in a group every list value is swept
      - method: ilfr               #   (the Cartesian product of the lists, or `sweep: zip`)
        mp: [1, 4]                 #   ilfr: mp (M_p, 1), n (N, 512), recursive_passes (0),
        n: 64                      #         gather_rays (16), rr_depth (5), variance_maps (false)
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
import inspect
import itertools
import json
import math
import os
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from ..errors import InputError

#: keys of the top level of a config
TOP_KEYS = ("name", "scene", "resolution", "seeds", "reference", "metrics", "executor", "runs", "quick")
#: top-level keys a ``quick:`` section may override
QUICK_TOP_KEYS = ("seeds", "resolution", "reference", "executor", "metrics")
REFERENCE_KEYS = ("method", "spp", "seed", "max_depth", "rr_depth", "estimator")
EXECUTOR_KEYS = ("type", "workers", "address")
EXECUTOR_TYPES = ("local", "dask", "serial")
#: group keys that are not method parameters
GROUP_META_KEYS = ("method", "sweep")
SWEEPS = ("product", "zip")
METRIC_NAMES = ("rmse", "relmse", "mse", "rmse_indirect", "relmse_indirect", "mse_indirect")
DEFAULT_METRICS = ("rmse", "relmse")
DEFAULT_REFERENCE = {"method": "path", "spp": 1024, "seed": 1000, "max_depth": -1, "rr_depth": 5, "estimator": "mis"}
ESTIMATORS = ("mis", "bsdf", "light")
#: samplers the harness cannot feed (they need data from outside the experiment)
UNSUPPORTED_SAMPLERS = {"oracle": "needs Stage1.oracle_variance (a many-seed measurement), which the harness does not provide"}
NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


# --------------------------------------------------------------------------- checks
class _Checker:
    """Builds :class:`InputError` s located in one config file."""

    def __init__(self, source: Path):
        self.source = source

    def error(self, field: str, message: str) -> InputError:
        return InputError(str(self.source), field, message)

    def keys(self, doc: Any, allowed: tuple[str, ...] | list[str], field: str, where: str | None = None) -> dict:
        where = where or field or "the top level"
        if not isinstance(doc, Mapping):
            raise self.error(field or "<file>", f"expected a mapping of keys, got {_kind(doc)}")
        for k in doc:
            if not isinstance(k, str):
                raise self.error(field or "<file>", f"keys must be strings, got {k!r}")
            if k not in allowed:
                raise self.error(_join(field, k), f"unknown key '{k}' in {where}; allowed: {', '.join(allowed)}")
        return dict(doc)


def _join(field: str, key: str) -> str:
    return f"{field}.{key}" if field else key


def _kind(v: Any) -> str:
    if v is None:
        return "null"
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string", list: "a list",
            dict: "a mapping"}.get(type(v), type(v).__name__)


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


# value checkers: (checker, field, value) -> normalised value
Check = Callable[[_Checker, str, Any], Any]


def _int_at_least(lo: int) -> Check:
    def check(c: _Checker, f: str, v: Any) -> int:
        if not _is_int(v):
            raise c.error(f, f"expected an integer >= {lo}, got {_kind(v)} {v!r}")
        if v < lo:
            raise c.error(f, f"must be >= {lo}, got {v}")
        return int(v)
    return check


POS_INT = _int_at_least(1)
NONNEG_INT = _int_at_least(0)


def NONNEG_FLOAT(c: _Checker, f: str, v: Any) -> float:
    if not _is_number(v) or not math.isfinite(v):
        raise c.error(f, f"expected a finite number >= 0, got {_kind(v)} {v!r}")
    if v < 0:
        raise c.error(f, f"must be >= 0, got {v}")
    return float(v)


def BOOL(c: _Checker, f: str, v: Any) -> bool:
    if not isinstance(v, bool):
        raise c.error(f, f"expected true or false, got {_kind(v)} {v!r}")
    return v


def DEPTH(c: _Checker, f: str, v: Any) -> int:
    if not _is_int(v) or not (v == -1 or v >= 1):
        raise c.error(f, f"expected -1 (unbounded) or an integer >= 1, got {_kind(v)} {v!r}")
    return int(v)


def OPT_POS_INT(c: _Checker, f: str, v: Any) -> int | None:
    return None if v is None else POS_INT(c, f, v)


def _choice(options: tuple[str, ...]) -> Check:
    def check(c: _Checker, f: str, v: Any) -> str:
        if not isinstance(v, str) or v not in options:
            raise c.error(f, f"expected one of {', '.join(options)}, got {_kind(v)} {v!r}")
        return v
    return check


@dataclass(frozen=True)
class Param:
    """One method parameter: its check and its default."""

    check: Check
    default: Any
    doc: str = ""


#: the parameters of every method the harness knows, with their checks and defaults
METHOD_PARAMS: dict[str, dict[str, Param]] = {
    "path": {
        "spp": Param(POS_INT, 64, "samples per pixel"),
        "max_depth": Param(DEPTH, -1, "longest path in segments, -1 unbounded"),
        "rr_depth": Param(POS_INT, 5, "first vertex of Russian roulette"),
        "estimator": Param(_choice(ESTIMATORS), "mis", "direct light estimator"),
    },
    "ilfr": {
        "mp": Param(POS_INT, 1, "M_p, indirect samples per pixel"),
        "n": Param(POS_INT, 512, "N, reconstruction rays per pixel"),
        "rr_depth": Param(POS_INT, 5, "first vertex of Russian roulette"),
        "recursive_passes": Param(NONNEG_INT, 0, "recursive filtering passes"),
        "gather_rays": Param(POS_INT, 16, "gather rays per disk (recursive filtering)"),
        "variance_maps": Param(BOOL, False, "also the V, C and predicted variance layers"),
    },
    "adaptive": {
        "sampler": Param(None, "covariance", "sampler name or {type: name, ...}"),  # checked by _sampler
        "m1": Param(POS_INT, 1, "M_1, stage-1 samples per pixel"),
        "n1": Param(POS_INT, 16, "N_1, stage-1 reconstruction rays"),
        "mbar2": Param(NONNEG_FLOAT, 7.0, "Mbar_2, mean stage-2 samples per pixel"),
        "n2": Param(POS_INT, 512, "N_2, final reconstruction rays"),
        "pool": Param(BOOL, True, "pool stage-1 samples into the final image"),
        "rounds": Param(POS_INT, 1, "stage-2 rounds, rescoring between them"),
        "cap": Param(OPT_POS_INT, None, "most stage-2 samples per pixel, null: no cap"),
        "floor": Param(NONNEG_INT, 0, "fewest stage-2 samples per pixel"),
        "recursive_passes": Param(NONNEG_INT, 0, "recursive filtering passes"),
    },
}
#: the rate parameters always shown as CSV / table columns for a method
RATE_KEYS: dict[str, tuple[str, ...]] = {
    "path": ("spp",), "ilfr": ("mp", "n"), "adaptive": ("m1", "n1", "mbar2", "n2", "pool"),
}
#: column order of parameters in the CSV and tables (others follow, sorted)
PARAM_ORDER = ("spp", "mp", "n", "m1", "n1", "mbar2", "n2", "pool", "rounds", "cap", "floor", "recursive_passes",
               "gather_rays", "variance_maps", "max_depth", "rr_depth", "estimator")
#: arguments of a method's render function that the harness supplies itself
_HARNESS_ARGS = {"scene", "seed", "progress", "tracer", "counts", "oracle_variance"}


def method_params(method: str) -> dict[str, Param]:
    """The parameters of ``method``: the table above, else read off its render function's signature.

    A method registered in :data:`~reuse_torch.integrators.METHODS` by
    someone else gets its keyword arguments with defaults as parameters,
    type-checked against the type of the default.
    """
    if method in METHOD_PARAMS:
        return METHOD_PARAMS[method]
    from ..integrators import METHODS

    out: dict[str, Param] = {}
    for p in inspect.signature(METHODS[method]).parameters.values():
        if p.name in _HARNESS_ARGS or p.default is inspect.Parameter.empty or p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD):
            continue
        out[p.name] = Param(_like(p.default), p.default)
    return out


def _like(default: Any) -> Check:
    def check(c: _Checker, f: str, v: Any) -> Any:
        if default is None:
            ok = v is None or isinstance(v, (bool, int, float, str))
        elif isinstance(default, bool):
            ok = isinstance(v, bool)
        elif isinstance(default, int):
            ok = _is_int(v)
        elif isinstance(default, float):
            ok = _is_number(v)
        else:
            ok = isinstance(v, type(default))
        if not ok:
            raise c.error(f, f"expected {_kind(default)} like the default {default!r}, got {_kind(v)} {v!r}")
        return float(v) if isinstance(default, float) else v
    return check


# --------------------------------------------------------------------------- typed config
@dataclass(frozen=True)
class SamplerChoice:
    """A sampler of the adaptive method: its name, the parameters given and all parameters (defaults filled)."""

    name: str
    params: dict = field(default_factory=dict)
    resolved: dict = field(default_factory=dict)

    @property
    def spec(self) -> str | dict:
        """What :func:`~reuse_torch.samplers.get_sampler` takes."""
        return self.name if not self.params else {"type": self.name, **self.params}

    @property
    def label(self) -> str:
        """``name`` or ``name[key=value,...]`` (the parameters given)."""
        if not self.params:
            return self.name
        items = ";".join(f"{k}={_compact(v)}" for k, v in sorted(self.params.items()))
        return f"{self.name}[{items}]"


def _compact(v: Any) -> str:
    if isinstance(v, (list, tuple)):
        return ",".join(_compact(x) for x in v)
    return f"{v:g}" if isinstance(v, float) else str(v)


@dataclass(frozen=True)
class ReferenceSpec:
    """The reference image: method ``path`` at ``spp`` with ``seed`` (and path-tracer options)."""

    method: str = "path"
    spp: int = 1024
    seed: int = 1000
    max_depth: int = -1
    rr_depth: int = 5
    estimator: str = "mis"

    def options(self) -> dict:
        return {"spp": self.spp, "max_depth": self.max_depth, "rr_depth": self.rr_depth, "estimator": self.estimator}


@dataclass(frozen=True)
class ExecutorSpec:
    """Where runs execute: ``local`` (process pool), ``dask`` (distributed) or ``serial`` (this process)."""

    type: str = "local"
    workers: int = field(default_factory=lambda: os.cpu_count() or 1)
    address: str | None = None


@dataclass(frozen=True)
class Point:
    """One configuration point: a method with all its parameters (defaults filled) and, for adaptive, a sampler."""

    group: int
    method: str
    params: dict
    sampler: SamplerChoice | None = None
    explicit: tuple[str, ...] = ()  # parameters the config sets (rather than defaults)

    @property
    def label(self) -> str:
        return self.sampler.label if self.sampler else self.method


@dataclass(frozen=True)
class RunGroup:
    """One entry of ``runs:``: a method and its values, swept as a product or zipped."""

    index: int
    method: str
    sweep: str
    values: dict  # key -> list of values (a single value is a one-element list), defaults filled
    explicit: tuple[str, ...] = ()  # the keys the config sets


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
    document: dict = field(default_factory=dict)  # the YAML as loaded (quick overrides applied)

    @property
    def scene_spec(self) -> str:
        """What :func:`~reuse_torch.scene.get_scene` takes: a built-in name or an absolute file path."""
        return str(self.scene_path) if self.scene_path is not None else self.scene

    @property
    def param_columns(self) -> tuple[str, ...]:
        """Parameter columns of the CSV and tables: each method's rate keys and every key the config sets."""
        keys: set[str] = set()
        for p in self.points:
            keys |= set(RATE_KEYS.get(p.method, ())) | set(p.explicit)
        keys.discard("sampler")
        return tuple(k for k in PARAM_ORDER if k in keys) + tuple(sorted(keys - set(PARAM_ORDER)))

    def with_executor(self, type: str | None = None, workers: int | None = None) -> "Experiment":
        """A copy with the executor type and/or worker count replaced (CLI flags)."""
        import dataclasses

        ex = self.executor
        if type is not None and type != ex.type:
            ex = ExecutorSpec(type, ex.workers, None)
        if workers is not None:
            ex = ExecutorSpec(ex.type, workers, ex.address)
        return dataclasses.replace(self, executor=ex)


# --------------------------------------------------------------------------- loading
def load_config(path: str | os.PathLike, quick: bool = False) -> Experiment:
    """Read and validate an experiment config; with ``quick`` apply its ``quick:`` section.

    The scene is loaded (file and meshes checked), the samplers are built and
    the methods looked up, so a config that loads will not fail for its
    input later. The ``quick:`` section is validated either way.
    """
    path = Path(path)
    c = _Checker(path)
    if not path.exists():
        raise c.error("<file>", "config file not found")
    if not path.is_file():
        raise c.error("<file>", "not a file")
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as e:
        raise c.error("<file>", f"cannot read the config: {e}") from e
    except yaml.YAMLError as e:
        raise c.error("<file>", f"invalid YAML: {e}") from e
    if doc is None:
        raise c.error("<file>", "the config is empty")
    doc = c.keys(doc, TOP_KEYS, "")
    full = _experiment(c, doc, quick=False, origin={})
    quick_doc, origin = _quick_document(c, doc, full)
    fast = _experiment(c, quick_doc, quick=True, origin=origin)
    return fast if quick else full


def _quick_document(c: _Checker, doc: dict, full: Experiment) -> tuple[dict, dict]:
    """The config with its ``quick:`` overrides applied, and key -> "quick.<key>" for error messages."""
    q = doc.get("quick")
    if q is None:
        w, h = full.resolution
        q = {"seeds": list(full.seeds[:2]), "resolution": [max(8, w // 2), max(8, h // 2)]}
    allowed = list(QUICK_TOP_KEYS) + sorted({k for ps in METHOD_PARAMS.values() for k in ps})
    q = c.keys(q, tuple(allowed), "quick")
    out = copy.deepcopy({k: v for k, v in doc.items() if k != "quick"})
    origin: dict[str, str] = {}
    for k, v in q.items():
        origin[k] = f"quick.{k}"
        if k in ("reference", "executor"):
            base = out.get(k) or {}
            if not isinstance(base, Mapping):
                continue  # the full config's own check reports it
            c.keys(v, REFERENCE_KEYS if k == "reference" else EXECUTOR_KEYS, f"quick.{k}")
            out[k] = {**base, **v}
        elif k in QUICK_TOP_KEYS:
            out[k] = v
        else:  # a run parameter: every group whose method takes it
            used = False
            for g in out.get("runs") or []:
                if isinstance(g, Mapping) and g.get("method") in METHOD_PARAMS and k in METHOD_PARAMS[g["method"]]:
                    g[k] = v
                    used = True
            if not used:
                raise c.error(f"quick.{k}", f"no group of runs: has a method that takes '{k}'")
    return out, origin


def _experiment(c: _Checker, doc: dict, quick: bool, origin: dict) -> Experiment:
    from ..scene import get_scene

    where = lambda key: origin.get(key, key)  # noqa: E731  the field an error names
    name = doc.get("name", c.source.stem)
    if not isinstance(name, str) or not NAME_RE.match(name):
        raise c.error("name", f"expected a name of letters, digits, '_', '.', '-', got {_kind(name)} {name!r}")
    if quick:
        name = f"{name}_quick"

    if "scene" not in doc:
        raise c.error("scene", "required: a built-in scene name or a scene file (.yaml) relative to this config")
    scene = doc["scene"]
    if not isinstance(scene, str) or not scene:
        raise c.error("scene", f"expected a scene name or file path, got {_kind(scene)} {scene!r}")
    resolution = None
    if doc.get("resolution") is not None:
        r = doc["resolution"]
        if not (isinstance(r, list) and len(r) == 2):
            raise c.error(where("resolution"), f"expected [width, height], got {_kind(r)} {r!r}")
        resolution = (POS_INT(c, where("resolution") + "[0]", r[0]), POS_INT(c, where("resolution") + "[1]", r[1]))
    scene_path: Path | None = None
    if scene.lower().endswith((".yaml", ".yml")):
        scene_path = (c.source.parent / scene).resolve()
        if not scene_path.is_file():
            raise c.error("scene", f"scene file not found: {scene_path}")
        digest = _file_digest(scene_path)
        scene_key = f"{scene_path.stem}-{digest}"
        loaded = get_scene(scene_path, *(resolution or (None, None)))
    else:
        from ..scene import BUILTIN_SCENES

        if scene not in BUILTIN_SCENES:
            raise c.error("scene", f"unknown built-in scene '{scene}'; built-in scenes: {', '.join(sorted(BUILTIN_SCENES))}"
                                   " (a scene file must end in .yaml or .yml)")
        scene_key = scene
        loaded = get_scene(scene, *(resolution or (None, None)))
    resolution = (loaded.camera.width, loaded.camera.height)

    seeds = _seeds(c, doc.get("seeds", 1), where("seeds"))
    reference = _reference(c, doc.get("reference"), where("reference"))
    if reference.seed in seeds:
        raise c.error(_join(where("reference"), "seed"),
                      f"the reference seed {reference.seed} is also a run seed; the errors would be correlated")
    metrics = _metrics(c, doc.get("metrics", list(DEFAULT_METRICS)), where("metrics"))
    executor = _executor(c, doc.get("executor"), where("executor"))

    runs = doc.get("runs")
    if runs is None:
        raise c.error("runs", "required: a non-empty list of groups ({method: ..., <parameters>})")
    if not isinstance(runs, list) or not runs:
        raise c.error("runs", f"expected a non-empty list of groups, got {_kind(runs)} {runs!r}")
    groups = tuple(_group(c, g, i, origin) for i, g in enumerate(runs))
    points: list[Point] = []
    seen: dict[str, str] = {}
    for g in groups:
        for j, p in enumerate(_expand(c, g, origin)):
            key = json.dumps({"m": p.method, "p": p.params, "s": p.sampler and [p.sampler.name, p.sampler.resolved]},
                             sort_keys=True, default=str)
            here = f"runs[{g.index}]"
            if key in seen:
                raise c.error(here, f"point {j} of this group ({p.label}, {p.params}) repeats one of {seen[key]}")
            seen[key] = here
            points.append(p)
    return Experiment(name, c.source, scene, scene_path, scene_key, resolution, seeds, reference, metrics, executor,
                      groups, tuple(points), quick, doc)


def _file_digest(path: Path) -> str:
    import hashlib

    return hashlib.sha256(path.read_bytes()).hexdigest()[:8]


def _seeds(c: _Checker, v: Any, f: str) -> tuple[int, ...]:
    if _is_int(v):
        return tuple(range(POS_INT(c, f, v)))
    if isinstance(v, list) and v:
        seeds = tuple(NONNEG_INT(c, f"{f}[{i}]", s) for i, s in enumerate(v))
        if len(set(seeds)) != len(seeds):
            raise c.error(f, f"seeds must be distinct, got {list(seeds)}")
        return seeds
    raise c.error(f, f"expected a number of seeds n >= 1 or a non-empty list of seeds, got {_kind(v)} {v!r}")


def _reference(c: _Checker, v: Any, f: str) -> ReferenceSpec:
    from ..integrators import METHODS

    d = dict(DEFAULT_REFERENCE)
    if v is not None:
        d.update(c.keys(v, REFERENCE_KEYS, f))
    m = d["method"]
    if not isinstance(m, str) or m not in METHODS:
        raise c.error(_join(f, "method"), f"unknown method {m!r}; known: {', '.join(sorted(METHODS))}")
    if m != "path":
        raise c.error(_join(f, "method"), f"the reference must be the path tracer ('path'), the unbiased method; got '{m}'")
    return ReferenceSpec(
        "path", POS_INT(c, _join(f, "spp"), d["spp"]), NONNEG_INT(c, _join(f, "seed"), d["seed"]),
        DEPTH(c, _join(f, "max_depth"), d["max_depth"]), POS_INT(c, _join(f, "rr_depth"), d["rr_depth"]),
        _choice(ESTIMATORS)(c, _join(f, "estimator"), d["estimator"]),
    )


def _metrics(c: _Checker, v: Any, f: str) -> tuple[str, ...]:
    if not isinstance(v, list) or not v:
        raise c.error(f, f"expected a non-empty list of metrics ({', '.join(METRIC_NAMES)}), got {_kind(v)} {v!r}")
    out = tuple(_choice(METRIC_NAMES)(c, f"{f}[{i}]", m) for i, m in enumerate(v))
    if len(set(out)) != len(out):
        raise c.error(f, f"metrics are listed twice: {list(out)}")
    return out


def _executor(c: _Checker, v: Any, f: str) -> ExecutorSpec:
    d = c.keys(v, EXECUTOR_KEYS, f) if v is not None else {}
    t = _choice(EXECUTOR_TYPES)(c, _join(f, "type"), d.get("type", "local"))
    workers = POS_INT(c, _join(f, "workers"), d["workers"]) if d.get("workers") is not None else (os.cpu_count() or 1)
    address = d.get("address")
    if address is not None:
        if t != "dask":
            raise c.error(_join(f, "address"), f"a scheduler address is for type: dask, not {t}")
        if not isinstance(address, str) or not address:
            raise c.error(_join(f, "address"), f"expected a scheduler address like tcp://host:8786, got {_kind(address)} {address!r}")
    return ExecutorSpec(t, workers, address)


def _group(c: _Checker, g: Any, i: int, origin: dict) -> RunGroup:
    from ..integrators import METHODS

    f = f"runs[{i}]"
    if not isinstance(g, Mapping):
        raise c.error(f, f"expected a mapping {{method: ..., <parameters>}}, got {_kind(g)} {g!r}")
    method = g.get("method")
    if method is None:
        raise c.error(_join(f, "method"), f"required; known methods: {', '.join(sorted(METHODS))}")
    if not isinstance(method, str) or method not in METHODS:
        raise c.error(_join(f, "method"), f"unknown method {method!r}; known: {', '.join(sorted(METHODS))}")
    params = method_params(method)
    g = c.keys(g, tuple(GROUP_META_KEYS) + tuple(params), f, f"{f} (method {method})")
    sweep = _choice(SWEEPS)(c, _join(f, "sweep"), g.get("sweep", "product"))
    values: dict[str, list] = {}
    for key, spec in params.items():
        kf = origin.get(key) if key in origin else _join(f, key)
        if key not in g:
            values[key] = [spec.default] if key != "sampler" else [_sampler(c, kf, spec.default)]
            continue
        raw = g[key]
        if isinstance(raw, list):
            if not raw:
                raise c.error(kf, "an empty list sweeps nothing; give at least one value")
            items = [(f"{kf}[{j}]", x) for j, x in enumerate(raw)]
        else:
            items = [(kf, raw)]
        if key == "sampler":
            values[key] = [_sampler(c, ff, x) for ff, x in items]
        else:
            values[key] = [spec.check(c, ff, x) for ff, x in items]
    return RunGroup(i, method, sweep, values, tuple(k for k in params if k in g))


def _sampler(c: _Checker, f: str, v: Any) -> SamplerChoice:
    from ..samplers import SAMPLERS, get_sampler

    if isinstance(v, str):
        name, params = v, {}
    elif isinstance(v, Mapping):
        if "type" not in v:
            raise c.error(f, f"a sampler given as a mapping needs a 'type'; known samplers: {', '.join(sorted(SAMPLERS))}")
        params = {k: x for k, x in v.items() if k != "type"}
        name = v["type"]
        f = _join(f, "type") if not isinstance(name, str) or name not in SAMPLERS else f
    else:
        raise c.error(f, f"expected a sampler name or {{type: name, ...}}, got {_kind(v)} {v!r}")
    if not isinstance(name, str) or name not in SAMPLERS:
        raise c.error(f, f"unknown sampler {name!r}; known: {', '.join(sorted(SAMPLERS))}")
    if name in UNSUPPORTED_SAMPLERS:
        raise c.error(f, f"sampler '{name}' {UNSUPPORTED_SAMPLERS[name]}")
    try:
        s = get_sampler({"type": name, **params})
    except InputError as e:
        sub = (e.field or "").removeprefix("sampler")
        raise c.error(f + sub, e.message) from None
    return SamplerChoice(name, _plain(params), _plain(dict(s.params)))


def _plain(v: Any) -> Any:
    """JSON-like plain data (tuples and numpy arrays -> lists, numpy scalars -> python)."""
    if isinstance(v, Mapping):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if hasattr(v, "tolist"):
        return _plain(v.tolist())
    return v


def _expand(c: _Checker, g: RunGroup, origin: dict) -> list[Point]:
    explicit = g.explicit
    keys = list(g.values)
    if g.sweep == "zip":
        lengths = {k: len(g.values[k]) for k in keys if len(g.values[k]) > 1}
        if len(set(lengths.values())) > 1:
            raise c.error(f"runs[{g.index}].sweep", f"zip needs lists of one length, got {lengths}")
        n = max(lengths.values(), default=1)
        combos = [tuple(g.values[k][j if len(g.values[k]) > 1 else 0] for k in keys) for j in range(n)]
    else:
        combos = list(itertools.product(*(g.values[k] for k in keys)))
    out = []
    for combo in combos:
        d = dict(zip(keys, combo))
        sampler = d.pop("sampler", None)
        out.append(Point(g.index, g.method, d, sampler, explicit))
    return out
