"""Run records on disk: one JSON + one EXR per finished run, the cached reference, metrics against it.

A run is finished when ``runs/<run_id>.json`` says ``"status": "ok"`` and its
EXR exists; both are written atomically, the EXR first, so an interrupted
experiment never leaves a record without its image. A failed run is recorded
with its error and retried by the next rerun. Metrics are computed from the
stored (float32) images against the stored reference, so they can be
recomputed from the files exactly (:func:`refresh_metrics` does, when the
reference or the metric list changes).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..integrators.base import get_method
from .config import Experiment, Point
from .masks import MASK_LAYER, contact_mask, is_masked
from .runs import RunSpec, reference_id, reference_path, run_paths
from .tasks import TaskResult, _scene_and_tracer, error_text, jsonable


def samples_spent(p: Point, metadata: dict, exp: Experiment) -> int | None:
    """Samples the run spent, as its method counts them (camera paths, or indirect samples of all stages)."""
    return get_method(p.method).samples_spent(p.model, metadata, exp.resolution[0] * exp.resolution[1])


def compute_metrics(layers: dict, reference: dict, names: Iterable[str]) -> dict[str, float | None]:
    """``{name: metric(run layer, reference layer)}`` in float64 (full precision).

    ``rmse`` compares the ``image`` layers; ``rmse_indirect`` (likewise every
    metric with ``_indirect``) the ``indirect`` layers, the part the reuse
    methods reconstruct (direct light is estimated apart and not reused). A
    metric of a layer the run does not have (a plugin method without an
    indirect layer), or one the reference leaves undefined (FLIP of a black
    reference, :class:`~reuse_torch.metrics.UndefinedMetric`), is None: not
    applicable, not a failure. ``*_contact``
    metrics use the reference's contact mask (:mod:`.masks`).
    """
    from ..metrics import IMAGE_METRICS as fns
    from ..metrics import UndefinedMetric
    from .masks import masked_metric

    out: dict[str, float | None] = {}
    for n in names:
        if is_masked(n):  # <metric>[_indirect]_contact: over the reference's contact mask (harness/masks.py)
            out[n] = masked_metric(n, layers, reference)
            continue
        fn, _, part = n.partition("_")
        layer = part or "image"
        try:
            out[n] = float(fns[fn](layers[layer], reference[layer])) if layer in layers and layer in reference else None
        except UndefinedMetric:
            out[n] = None
    return out


def attach_masks(exp: Experiment, layers: dict) -> dict:
    """``layers`` with the contact mask (:mod:`.masks`) added when one of ``exp.metrics`` needs it."""
    if MASK_LAYER in layers or not any(is_masked(m) for m in exp.metrics):
        return layers
    scene, tracer = _scene_and_tracer(exp.scene_spec, exp.resolution[0], exp.resolution[1], 1)
    return {**layers, MASK_LAYER: contact_mask(scene, tracer)}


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
    """A finished run: its JSON says ok and its EXR reads back with the layers the record lists.

    A damaged EXR (truncated by a full disk, edited by hand) makes the run
    unfinished, so a rerun renders it again rather than failing on it.
    """
    from ..io import read_exr

    rec = load_record(exp_dir, run_id)
    exr = run_paths(exp_dir, run_id)[1]
    if rec is None or rec.get("status") != "ok" or not exr.is_file():
        return False
    try:
        layers, _ = read_exr(exr)
    except Exception:  # noqa: BLE001  (any failure to read is damage)
        return False
    return set(rec.get("layers") or []) <= set(layers)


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
    return Reference(reference_id(exp), path, attach_masks(exp, layers))


def write_reference(exp: Experiment, out_root: str | os.PathLike, res: TaskResult) -> Reference:
    """Store a rendered reference (EXR + PNG previews) in the cache."""
    from ..io import save_image
    from ..provenance import git_revision

    path = reference_path(exp, out_root)
    meta = {**res.metadata, "reference_id": reference_id(exp), "scene_key": exp.scene_key,
            "git_revision": git_revision()}
    save_image(path.with_suffix(""), res.layers, meta)
    layers = {k: np.asarray(v, np.float32) for k, v in res.layers.items()}
    return Reference(reference_id(exp), path, attach_masks(exp, layers))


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
                      "sampler": p.sampler.label if p.sampler else "", "params": jsonable(p.params),
                      "time_s": meta.get("time_s"), "git_revision": git_revision()}
            write_exr(exr_path, res.layers, header)
            if reference is not None:
                metrics = compute_metrics(res.layers, reference.layers, exp.metrics)
        except Exception as e:  # noqa: BLE001
            status, error, metrics = "failed", error_text(e), {}
    record = {
        "run_id": run.run_id, "point_id": run.point_id, "experiment": exp.name, "status": status, "error": error,
        "scene": exp.scene, "scene_key": exp.scene_key, "width": exp.resolution[0], "height": exp.resolution[1],
        "method": p.method, "sampler": p.sampler.label if p.sampler else "",
        "sampler_spec": p.sampler.spec if p.sampler else None, "seed": run.seed, "params": p.params,
        "samples_spent": samples_spent(p, meta, exp) if status == "ok" else None,
        "time_s": meta.get("time_s") if status == "ok" else None, "wall_s": meta.get("wall_s"),
        "metrics": metrics, "reference": reference.describe(exp_dir) if (reference and metrics) else None,
        "exr": exr_path.name if status == "ok" else None, "layers": sorted(res.layers) if status == "ok" else [],
        "metadata": meta, "git_revision": git_revision(),
    }
    atomic_write_json(json_path, jsonable(record))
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
            rec.update(status="failed", error=f"metrics: {error_text(e)}", metrics={}, reference=None)
        atomic_write_json(run_paths(exp_dir, r.run_id)[0], jsonable(rec))
        n += 1
    return n
