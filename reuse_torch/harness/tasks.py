"""Tasks: the plain-data unit a worker executes, and :func:`execute_task`, the same pure function on every executor.

One task renders the runs of one method and one seed that can share work:
runs whose :meth:`Method.share_key` agree (e.g. adaptive samplers with the
same stage-1 settings) go into one task, rendered by
:meth:`Method.render_shared`; every other run is a task of its own. The
worker holds no state but a per-process scene/tracer cache and the record of
which kernels it has warmed up.
"""

from __future__ import annotations

import functools
import math
import os
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..integrators.base import Method, get_method
from .config import Experiment
from .runs import RunSpec, canonical, reference_id


@dataclass(frozen=True)
class TaskRun:
    """One run inside a task: its id and the method's parameters (all of them, plain data)."""

    run_id: str
    params: dict


@dataclass(frozen=True)
class Task:
    """What a worker needs to render some runs: plain, picklable data."""

    scene: str  # built-in name or absolute scene file path
    width: int
    height: int
    method: str
    seed: int
    runs: tuple[TaskRun, ...]
    plugins: tuple[str, ...] = ()  # plugin files / modules the worker imports first


@dataclass
class TaskResult:
    """One run's outcome: layers (float32 [H, W, 3] / [H, W]) and metadata, or the error."""

    run_id: str
    status: str  # "ok" | "failed"
    error: str | None = None
    layers: dict = field(default_factory=dict)
    metadata: dict = field(default_factory=dict)


def build_tasks(exp: Experiment, runs: Iterable[RunSpec]) -> list[Task]:
    """Tasks for ``runs`` in run order; runs of one seed whose methods' share keys agree form one task."""
    base = dict(scene=exp.scene_spec, width=exp.resolution[0], height=exp.resolution[1], plugins=exp.plugins)
    groups: dict[tuple, list[RunSpec]] = {}
    for i, r in enumerate(runs):
        key = get_method(r.point.method).share_key(r.point.model)
        groups.setdefault((r.point.method, r.seed, ("own", i) if key is None else key), []).append(r)
    return [Task(method=method, seed=seed, runs=tuple(TaskRun(r.run_id, r.point.model.as_dict()) for r in group),
                 **base) for (method, seed, _), group in groups.items()]


def reference_task(exp: Experiment) -> Task:
    """The task that renders the reference."""
    r = exp.reference
    return Task(exp.scene_spec, exp.resolution[0], exp.resolution[1], r.method, r.seed,
                (TaskRun(reference_id(exp), r.params.as_dict()),), exp.plugins)


def _scene_and_tracer(scene: str, width: int, height: int, threads: int):
    """The scene at ``width`` x ``height`` and its tracer; meshes and the Embree scene are built once per process."""
    s, tracer = _loaded(scene, threads)
    return s.with_resolution(width, height), tracer


@functools.lru_cache(maxsize=4)
def _loaded(scene: str, threads: int):
    """The scene as loaded and its tracer (Embree scenes do not pickle; the tracer never reads the camera)."""
    from ..scene import get_scene
    from ..tracer import Tracer

    s = get_scene(Path(scene) if scene.lower().endswith((".yaml", ".yml")) else scene)
    return s, Tracer(s, threads=threads)


_WARMED: set[str] = set()


def warm_up(method: Method, params: list) -> None:
    """Render a tiny built-in scene once per process with the same kernels before anything is timed.

    The first call of the numba kernels in a process loads (or compiles)
    them, ~1 s that would otherwise be charged to whichever run came first.
    Results do not depend on it: every render is a pure function of its inputs.
    """
    previews = [method.preview_params(p) for p in params]
    key = canonical([method.name, [p.as_dict() for p in previews]])
    if key in _WARMED:
        return
    _WARMED.add(key)
    scene, tracer = _scene_and_tracer("cornell_box", 8, 8, _trace_threads())
    method.render_shared(scene, tracer, 0, previews)  # failures are the runs' own to report


def _trace_threads() -> int:
    return max(1, int(os.environ.get("REUSE_TORCH_TRACE_THREADS", "1")))


def error_text(e: BaseException) -> str:
    return f"{type(e).__name__}: {e}"


def jsonable(v: Any) -> Any:
    """Metadata -> JSON-safe data (numpy scalars to python, NaN/Inf to None, objects to str)."""
    if isinstance(v, dict):
        return {str(k): jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [jsonable(x) for x in v]
    if hasattr(v, "item") and np.ndim(v) == 0:
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if v is None or isinstance(v, (bool, int, float, str)):
        return v
    return str(v)


def _result(run_id: str, render) -> TaskResult:
    """A finished render -> TaskResult; NaN/Inf pixels in any layer make it a failure."""
    layers = {}
    for name, t in render.layers.items():
        a = t.detach().cpu().numpy() if hasattr(t, "detach") else np.asarray(t)
        bad = int((~np.isfinite(a)).sum())
        if bad:
            return TaskResult(run_id, "failed", f"layer '{name}' has {bad} non-finite values (NaN/Inf)",
                              metadata=jsonable(dict(render.metadata)))
        layers[name] = a.astype(np.float32)
    return TaskResult(run_id, "ok", None, layers, jsonable(dict(render.metadata)))


def execute_task(task: Task) -> list[TaskResult]:
    """Render the runs of ``task``; exceptions become failed results, so one bad run never takes the others down."""
    from ..plugins import load_plugins

    try:
        load_plugins(task.plugins)
        scene, tracer = _scene_and_tracer(task.scene, task.width, task.height, _trace_threads())
        method = get_method(task.method)
        params = [method.params(r.params) for r in task.runs]
        warm_up(method, params)
    except Exception as e:  # noqa: BLE001  (recorded, not raised)
        return [TaskResult(r.run_id, "failed", error_text(e)) for r in task.runs]
    t0 = time.perf_counter()
    renders = method.render_shared(scene, tracer, task.seed, params)
    wall = (time.perf_counter() - t0) / max(len(renders), 1)
    out = []
    for r, render in zip(task.runs, renders):
        if isinstance(render, BaseException):
            out.append(TaskResult(r.run_id, "failed", error_text(render), metadata={"wall_s": wall}))
        else:
            render.metadata.setdefault("wall_s", wall)
            out.append(_result(r.run_id, render))
    return out
