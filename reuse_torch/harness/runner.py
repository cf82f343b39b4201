"""Experiment execution: config points x seeds -> runs -> tasks -> run records on disk.

- :func:`expand_runs`: every (point, seed) of an :class:`Experiment` becomes a
  :class:`RunSpec` with a stable id ``<method>-<sampler>-<rates>-<hash>-s<seed>``
  (e.g. ``adaptive-covariance-m1=1_n1=16_mbar2=3_n2=32_pool-e83725ab61-s0``);
  the hash covers the scene (built-in name, or file stem and content hash),
  the resolution, the method, every parameter (defaults included) and the
  sampler with all its parameters, so the same run always gets the same id.
- :func:`build_tasks`: pending runs -> :class:`Task` s, the plain-data unit a
  worker executes with :func:`execute_task` (a pure function: no files, no
  global state but a per-process scene/tracer cache). One task per run,
  except for the adaptive method: all samplers of one seed that share the
  stage-1 settings (M_1, N_1, and whether per-sample variances are traced)
  are one task that runs stage 1 once and stage 2 per sampler.
- :func:`run_experiment`: skips finished runs, renders (or loads) the cached
  reference, runs the tasks on the executor and writes each run as it
  arrives: ``runs/<run_id>.exr`` (its layers) then ``runs/<run_id>.json``
  (params, metrics, samples spent, time, status, error), both atomically. A
  run is finished when its JSON says ``"status": "ok"`` and its EXR exists;
  failed runs (an exception, NaN/Inf pixels, a crashed worker) are recorded
  with ``"status": "failed"`` and the error, and retried by the next rerun.

Metrics are computed from the stored (float32) images against the stored
reference, so they can be recomputed from the files exactly. Time charged to
an adaptive run: stage 1 + its stage 2, where the stage-1 reconstruction at
N_1 is charged only to samplers that need it (a shared stage 1 computes it
once for all); the uncharged total is kept as ``time_s_shared``.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import os
import re
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from .config import RATE_KEYS, Experiment, Point

RUNS_DIR = "runs"
REFERENCE_DIR = Path("cache") / "reference"
#: metric name -> function(estimate, reference) -> float
METRIC_FUNCTIONS: dict[str, Callable] = {}


def _metric_functions() -> dict[str, Callable]:
    if not METRIC_FUNCTIONS:
        from .. import metrics

        METRIC_FUNCTIONS.update(rmse=metrics.rmse, relmse=metrics.relmse, mse=metrics.mse)
    return METRIC_FUNCTIONS


# --------------------------------------------------------------------------- runs and ids
@dataclass(frozen=True)
class RunSpec:
    """One run: a configuration point rendered with one seed."""

    run_id: str
    point_id: str
    point: Point
    seed: int


def _canonical(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str)


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._=]+", "-", text).strip("-")


def _rate_slug(key: str, v: Any) -> str:
    if isinstance(v, bool):
        return key if v else f"no{key}"
    return f"{key}={v:g}" if isinstance(v, float) else f"{key}={v}"


def point_key(exp: Experiment, p: Point) -> dict:
    """Everything that determines a point's images (the seed aside)."""
    return {
        "scene": exp.scene_key, "resolution": list(exp.resolution), "method": p.method, "params": p.params,
        "sampler": None if p.sampler is None else {"type": p.sampler.name, **p.sampler.resolved},
    }


def point_id(exp: Experiment, p: Point) -> str:
    """``<method>[-<sampler>]-<key>=<value>_...-<hash10>``: readable, and unique through the hash."""
    digest = hashlib.sha256(_canonical(point_key(exp, p)).encode()).hexdigest()[:10]
    parts = [p.method] + ([_slug(p.sampler.label)] if p.sampler else [])
    rates = "_".join(_rate_slug(k, p.params[k]) for k in RATE_KEYS.get(p.method, ()) if k in p.params)
    return "-".join(parts + ([rates] if rates else []) + [digest])


def expand_runs(exp: Experiment) -> list[RunSpec]:
    """Every (point, seed) of the experiment, points in config order, seeds in the given order."""
    out = []
    for p in exp.points:
        pid = point_id(exp, p)
        out += [RunSpec(f"{pid}-s{s}", pid, p, s) for s in exp.seeds]
    return out


def reference_id(exp: Experiment) -> str:
    """Cache key of the reference: scene, resolution, method, spp, seed (and non-default options)."""
    r = exp.reference
    w, h = exp.resolution
    extra = "".join(f"_{k}{v}" for k, v, d in (("d", r.max_depth, -1), ("rr", r.rr_depth, 5), ("", r.estimator, "mis"))
                    if v != d)
    return f"{_slug(exp.scene_key)}_{w}x{h}_{r.method}_{r.spp}spp_s{r.seed}{extra}"


def reference_path(exp: Experiment, out_root: str | os.PathLike) -> Path:
    """``<out>/cache/reference/<reference_id>.exr``."""
    return Path(out_root) / REFERENCE_DIR / f"{reference_id(exp)}.exr"


# --------------------------------------------------------------------------- tasks (plain data)
@dataclass(frozen=True)
class TaskRun:
    """One run inside a task: its id, the method's keyword options and (adaptive) the sampler spec."""

    run_id: str
    options: dict
    sampler: str | dict | None = None


@dataclass(frozen=True)
class Task:
    """What a worker needs to render some runs: plain, picklable data."""

    scene: str  # built-in name or absolute scene file path
    width: int
    height: int
    method: str
    seed: int
    runs: tuple[TaskRun, ...]
    stage1: dict | None = None  # adaptive: {"m1": .., "n1": ..} shared by the runs


@dataclass
class TaskResult:
    """One run's outcome: layers (float32 [H, W, 3] / [H, W]) and metadata, or the error."""

    run_id: str
    status: str  # "ok" | "failed"
    error: str | None = None
    layers: dict = field(default_factory=dict)
    metadata: dict = field(default_factory=dict)


def _stage1_group_key(p: Point, seed: int) -> tuple:
    from ..adaptive import VARIANCE_FIELDS
    from ..samplers import get_sampler

    traced_variance = bool(set(get_sampler(p.sampler.spec).needs) & VARIANCE_FIELDS)
    return (seed, p.params["m1"], p.params["n1"], traced_variance)


def build_tasks(exp: Experiment, runs: Iterable[RunSpec]) -> list[Task]:
    """Tasks for ``runs``, in run order; adaptive runs sharing a stage 1 (same seed, M_1, N_1) in one task."""
    base = dict(scene=exp.scene_spec, width=exp.resolution[0], height=exp.resolution[1])
    tasks: list[Task] = []
    shared: dict[tuple, list[RunSpec]] = {}
    for r in runs:
        if r.point.method == "adaptive":
            shared.setdefault(_stage1_group_key(r.point, r.seed), []).append(r)
        else:
            tasks.append(Task(method=r.point.method, seed=r.seed, runs=(TaskRun(r.run_id, dict(r.point.params)),), **base))
    for (seed, m1, n1, _), group in shared.items():
        trs = tuple(TaskRun(r.run_id, {k: v for k, v in r.point.params.items() if k not in ("m1", "n1")},
                            r.point.sampler.spec) for r in group)
        tasks.append(Task(method="adaptive", seed=seed, runs=trs, stage1={"m1": m1, "n1": n1}, **base))
    return tasks


def reference_task(exp: Experiment) -> Task:
    """The task that renders the reference."""
    r = exp.reference
    return Task(exp.scene_spec, exp.resolution[0], exp.resolution[1], r.method, r.seed,
                (TaskRun(reference_id(exp), r.options()),))


# --------------------------------------------------------------------------- the task function
@functools.lru_cache(maxsize=4)
def _scene_and_tracer(scene: str, width: int, height: int, threads: int):
    """The scene and its tracer, built once per process (Embree scenes do not pickle)."""
    from ..scene import get_scene
    from ..tracer import Tracer

    s = get_scene(Path(scene) if scene.lower().endswith((".yaml", ".yml")) else scene, width, height)
    return s, Tracer(s, threads=threads)


@functools.lru_cache(maxsize=None)
def _warm_up(method: str, needs: frozenset = frozenset()) -> None:
    """Render a tiny built-in scene once per process and method before anything is timed.

    The first call of the numba kernels in a process loads (or compiles) them,
    ~1 s that would otherwise be charged to whichever run came first. Results
    do not depend on it: every render is a pure function of its inputs.
    """
    from ..integrators import METHODS

    scene, tracer = _scene_and_tracer("cornell_box", 8, 8, _trace_threads())
    try:
        if method == "path":
            METHODS["path"](scene, spp=1, seed=0, tracer=tracer)
        elif method == "ilfr":
            METHODS["ilfr"](scene, mp=1, n=2, seed=0, tracer=tracer)
        elif method == "adaptive":
            from ..adaptive import run_stage1, run_stage2

            st1 = run_stage1(scene, tracer, set(needs), 0, 1, 2)
            run_stage2(scene, tracer, st1, "uniform", 0, mbar2=1.0, n2=2, n1=2)
    except Exception:  # noqa: BLE001  (a warm-up never fails a run; the run reports its own errors)
        pass


def _trace_threads() -> int:
    return max(1, int(os.environ.get("REUSE_TORCH_TRACE_THREADS", "1")))


def _error(e: BaseException) -> str:
    return f"{type(e).__name__}: {e}"


def _jsonable(v: Any) -> Any:
    """Metadata -> JSON-safe data (numpy scalars to python, NaN/Inf to None, objects to str)."""
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if hasattr(v, "item") and np.ndim(v) == 0:
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if v is None or isinstance(v, (bool, int, float, str)):
        return v
    return str(v)


def _result(run_id: str, render, extra: dict | None = None) -> TaskResult:
    """A finished render -> TaskResult; NaN/Inf pixels in any layer make it a failure."""
    layers = {}
    for name, t in render.layers.items():
        a = t.detach().cpu().numpy() if hasattr(t, "detach") else np.asarray(t)
        bad = int((~np.isfinite(a)).sum())
        if bad:
            return TaskResult(run_id, "failed", f"layer '{name}' has {bad} non-finite values (NaN/Inf)",
                              metadata=_jsonable(dict(render.metadata)))
        layers[name] = a.astype(np.float32)
    return TaskResult(run_id, "ok", None, layers, _jsonable({**render.metadata, **(extra or {})}))


def execute_task(task: Task) -> list[TaskResult]:
    """Render the runs of ``task`` (the same pure function on every executor).

    Exceptions are caught per run and returned as failed results, so one bad
    run never takes the others down.
    """
    try:
        scene, tracer = _scene_and_tracer(task.scene, task.width, task.height, _trace_threads())
    except Exception as e:  # noqa: BLE001  (recorded, not raised)
        return [TaskResult(r.run_id, "failed", _error(e)) for r in task.runs]
    if task.method == "adaptive":
        return _execute_adaptive(task, scene, tracer)
    from ..integrators import METHODS

    _warm_up(task.method)
    out = []
    for r in task.runs:
        t0 = time.perf_counter()
        try:
            render = METHODS[task.method](scene, seed=task.seed, progress=False, tracer=tracer, **r.options)
            out.append(_result(r.run_id, render, {"wall_s": time.perf_counter() - t0}))
        except Exception as e:  # noqa: BLE001
            out.append(TaskResult(r.run_id, "failed", _error(e), metadata={"wall_s": time.perf_counter() - t0}))
    return out


def _execute_adaptive(task: Task, scene, tracer) -> list[TaskResult]:
    """Stage 1 once (the union of the samplers' needs), then stage 2 per run."""
    from ..adaptive import RECONSTRUCTION_FIELDS, run_stage1, run_stage2
    from ..samplers import get_sampler, requirements

    m1, n1 = task.stage1["m1"], task.stage1["n1"]
    try:
        samplers = [get_sampler(r.sampler) for r in task.runs]
        needs = requirements(samplers)
        _warm_up("adaptive", frozenset(needs))
        t0 = time.perf_counter()
        st1 = run_stage1(scene, tracer, needs, task.seed, m1, n1)
    except Exception as e:  # noqa: BLE001
        return [TaskResult(r.run_id, "failed", f"stage 1: {_error(e)}") for r in task.runs]
    stage1_wall = time.perf_counter() - t0
    out = []
    for r, s in zip(task.runs, samplers):
        t1 = time.perf_counter()
        try:
            render = run_stage2(scene, tracer, st1, s, task.seed, n1=n1, **r.options)
            meta = render.metadata
            shared = float(meta["time_s"])
            charged = shared
            if needs & RECONSTRUCTION_FIELDS and not set(s.needs) & RECONSTRUCTION_FIELDS:
                charged -= float(meta.get("stage1_heuristic_s", 0.0))
            extra = {"time_s": charged, "time_s_shared": shared, "m1": m1, "n1": n1,
                     "stage1_samplers": len(task.runs), "stage1_needs": sorted(needs),
                     "wall_s": stage1_wall + time.perf_counter() - t1}
            out.append(_result(r.run_id, render, extra))
        except Exception as e:  # noqa: BLE001
            out.append(TaskResult(r.run_id, "failed", _error(e)))
    return out


def samples_spent(method: str, params: dict, metadata: dict, width: int, height: int) -> int | None:
    """Samples a run spent: camera paths (path), pass-1 indirect samples (ilfr), stage 1 + 2 samples (adaptive)."""
    if "samples_spent" in metadata:
        return int(metadata["samples_spent"])
    if method == "path":
        return width * height * int(params["spp"])
    if "pass1_rays" in metadata:
        return int(metadata["pass1_rays"])
    return None


# --------------------------------------------------------------------------- records on disk
def compute_metrics(layers: dict, reference: dict, names: Iterable[str]) -> dict[str, float]:
    """``{name: metric(run layer, reference layer)}`` in float64 (full precision).

    ``rmse`` compares the ``image`` layers; ``rmse_indirect`` (likewise
    ``relmse_indirect``, ``mse_indirect``) the ``indirect`` layers, the part
    the reuse methods reconstruct (direct light is estimated apart and not reused).
    """
    fns = _metric_functions()
    out = {}
    for n in names:
        fn, _, part = n.partition("_")
        layer = part or "image"
        out[n] = float(fns[fn](layers[layer], reference[layer]))
    return out


def run_paths(exp_dir: Path, run_id: str) -> tuple[Path, Path]:
    """(``runs/<run_id>.json``, ``runs/<run_id>.exr``)."""
    d = exp_dir / RUNS_DIR
    return d / f"{run_id}.json", d / f"{run_id}.exr"


def load_record(exp_dir: Path, run_id: str) -> dict | None:
    """The run's JSON record, or None if missing or unreadable (a crash never leaves half a file,
    but a file damaged otherwise counts as not finished)."""
    path, _ = run_paths(exp_dir, run_id)
    try:
        rec = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return rec if isinstance(rec, dict) and rec.get("run_id") == run_id else None


def is_finished(exp_dir: Path, run_id: str) -> bool:
    """A finished run: its JSON says ok and its EXR exists."""
    rec = load_record(exp_dir, run_id)
    return rec is not None and rec.get("status") == "ok" and run_paths(exp_dir, run_id)[1].is_file()


@dataclass
class Reference:
    """The reference layers (float32, as stored: image, direct, indirect, ...) and where they live."""

    id: str
    path: Path
    layers: dict

    @property
    def image(self) -> np.ndarray:
        return self.layers["image"]

    def describe(self, exp_dir: Path) -> dict:
        return {"id": self.id, "file": os.path.relpath(self.path, exp_dir)}


def load_reference(exp: Experiment, out_root: str | os.PathLike) -> Reference | None:
    """The cached reference, if present and made for this scene, resolution and settings."""
    from ..io import read_exr

    path = reference_path(exp, out_root)
    if not path.is_file():
        return None
    try:
        layers, meta = read_exr(path)
    except Exception:  # noqa: BLE001  (a damaged cache file is re-rendered)
        return None
    if meta.get("reference_id") != reference_id(exp) or "image" not in layers:
        return None
    if layers["image"].shape[:2] != (exp.resolution[1], exp.resolution[0]):
        return None
    return Reference(reference_id(exp), path, layers)


def write_reference(exp: Experiment, out_root: str | os.PathLike, res: TaskResult) -> Reference:
    """Store a rendered reference (EXR + PNG previews) in the cache."""
    from ..io import save_image
    from ..provenance import git_revision

    path = reference_path(exp, out_root)
    meta = {**res.metadata, "reference_id": reference_id(exp), "scene_key": exp.scene_key,
            "git_revision": git_revision()}
    save_image(path.with_suffix(""), res.layers, meta)
    return Reference(reference_id(exp), path, {k: np.asarray(v, np.float32) for k, v in res.layers.items()})


def write_run(exp: Experiment, exp_dir: Path, run: RunSpec, res: TaskResult, reference: Reference | None) -> dict:
    """Write one run: EXR (if it rendered) then the JSON record, both atomically; return the record."""
    from ..io import atomic_write_json, write_exr
    from ..provenance import git_revision

    p = run.point
    json_path, exr_path = run_paths(exp_dir, run.run_id)
    status, error = res.status, res.error
    meta = res.metadata
    metrics: dict = {}
    if status == "ok":
        try:
            header = {"run_id": run.run_id, "experiment": exp.name, "method": p.method, "seed": run.seed,
                      "sampler": p.sampler.label if p.sampler else "", "params": p.params,
                      "time_s": meta.get("time_s"), "git_revision": git_revision()}
            write_exr(exr_path, res.layers, header)
            if reference is not None:
                metrics = compute_metrics(res.layers, reference.layers, exp.metrics)
        except Exception as e:  # noqa: BLE001
            status, error, metrics = "failed", _error(e), {}
    record = {
        "run_id": run.run_id, "point_id": run.point_id, "experiment": exp.name, "status": status, "error": error,
        "scene": exp.scene, "scene_key": exp.scene_key, "width": exp.resolution[0], "height": exp.resolution[1],
        "method": p.method, "sampler": p.sampler.label if p.sampler else "",
        "sampler_spec": p.sampler.spec if p.sampler else None, "seed": run.seed, "params": p.params,
        "samples_spent": samples_spent(p.method, p.params, meta, *exp.resolution) if status == "ok" else None,
        "time_s": meta.get("time_s") if status == "ok" else None, "wall_s": meta.get("wall_s"),
        "metrics": metrics, "reference": reference.describe(exp_dir) if (reference and metrics) else None,
        "exr": exr_path.name if status == "ok" else None, "layers": sorted(res.layers) if status == "ok" else [],
        "metadata": meta, "git_revision": git_revision(),
    }
    atomic_write_json(json_path, _jsonable(record))
    return record


def refresh_metrics(exp: Experiment, exp_dir: Path, runs: Iterable[RunSpec], reference: Reference) -> int:
    """Recompute the metrics of finished runs made against another reference (or other metrics), from
    their stored EXRs; return how many records were rewritten."""
    from ..io import atomic_write_json, read_exr

    n = 0
    want = reference.describe(exp_dir)
    for r in runs:
        rec = load_record(exp_dir, r.run_id)
        if rec is None or rec.get("status") != "ok":
            continue
        if rec.get("reference") == want and set(rec.get("metrics") or {}) == set(exp.metrics):
            continue
        _, exr = run_paths(exp_dir, r.run_id)
        try:
            layers, _ = read_exr(exr)
            rec["metrics"] = compute_metrics(layers, reference.layers, exp.metrics)
            rec["reference"] = want
        except Exception as e:  # noqa: BLE001
            rec.update(status="failed", error=f"metrics: {_error(e)}", metrics={}, reference=None)
        atomic_write_json(run_paths(exp_dir, r.run_id)[0], _jsonable(rec))
        n += 1
    return n


# --------------------------------------------------------------------------- the experiment
@dataclass
class RunSummary:
    """What :func:`run_experiment` did."""

    experiment: str
    directory: Path
    total: int
    skipped: int
    rendered: int
    failed: int
    reference: Reference | None
    reference_error: str | None
    time_s: float
    failures: list[tuple[str, str]] = field(default_factory=list)  # (run_id, error)


def run_experiment(
    exp: Experiment,
    out_root: str | os.PathLike = "results",
    *,
    progress: bool = True,
    on_record: Callable[[dict], None] | None = None,
) -> RunSummary:
    """Run every unfinished run of ``exp`` on its executor; write runs into ``<out_root>/<name>/runs/``.

    ``on_record`` is called with each run record right after it is written
    (an observer, e.g. for tests that interrupt an experiment). Ctrl-C stops
    the executor and raises :class:`KeyboardInterrupt`; what was written stays.
    """
    from tqdm import tqdm

    from .executors import make_executor

    t0 = time.perf_counter()
    out_root = Path(out_root)
    exp_dir = out_root / exp.name
    (exp_dir / RUNS_DIR).mkdir(parents=True, exist_ok=True)
    runs = expand_runs(exp)
    by_id = {r.run_id: r for r in runs}
    finished = {r.run_id for r in runs if is_finished(exp_dir, r.run_id)}
    pending = [r for r in runs if r.run_id not in finished]
    reference = load_reference(exp, out_root)
    ref_task = reference_task(exp) if reference is None else None
    tasks = ([ref_task] if ref_task else []) + build_tasks(exp, pending)
    summary = RunSummary(exp.name, exp_dir, len(runs), len(finished), 0, 0, reference, None, 0.0)
    if tasks:
        bar = tqdm(total=len(runs), initial=len(finished), desc=exp.name, unit="run", disable=not progress)
        try:
            with make_executor(exp.executor, len(tasks)) as ex:
                for task, outcome in ex.map_unordered(execute_task, tasks):
                    if isinstance(outcome, BaseException):  # the worker itself failed
                        outcome = [TaskResult(r.run_id, "failed", f"worker: {_error(outcome)}") for r in task.runs]
                    if task is ref_task:
                        res = outcome[0]
                        if res.status == "ok":
                            summary.reference = write_reference(exp, out_root, res)
                        else:
                            summary.reference_error = res.error
                        continue
                    for res in outcome:
                        rec = write_run(exp, exp_dir, by_id[res.run_id], res, summary.reference)
                        summary.rendered += 1
                        if rec["status"] != "ok":
                            summary.failed += 1
                            summary.failures.append((rec["run_id"], rec["error"]))
                        bar.update(1)
                        if on_record is not None:
                            on_record(rec)
        except InputError as e:  # the executor's (e.g. an unreachable scheduler): locate it in the config
            raise InputError(e.source or exp.source, e.field, e.message) from e
        finally:
            bar.close()
    if summary.reference is not None:
        refresh_metrics(exp, exp_dir, runs, summary.reference)
    summary.time_s = time.perf_counter() - t0
    return summary
