"""Runs and their ids: every (configuration point, seed) of an experiment, named stably.

A run id is ``<method>-<sampler>-<rates>-<hash>-s<seed>`` (e.g.
``adaptive-covariance-m1=1_n1=16_mbar2=3_n2=32_pool-e83725ab61-s0``): readable
through the method's rate keys, unique through a hash of everything that
determines the run's images (the scene -- built-in name, or file stem and
content hash --, the resolution, the method, every parameter with defaults
filled, the sampler with all its parameters). The same run always gets the
same id, so a rerun finds its finished runs.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..integrators.base import get_method
from .config import Experiment, Point

RUNS_DIR = "runs"
REFERENCE_DIR = Path("cache") / "reference"


@dataclass(frozen=True)
class RunSpec:
    """One run: a configuration point rendered with one seed."""

    run_id: str
    point_id: str
    point: Point
    seed: int


def canonical(obj: Any) -> str:
    """Stable JSON text of ``obj`` (sorted keys, no spaces) for hashing."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str)


def slug(text: str) -> str:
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
    digest = hashlib.sha256(canonical(point_key(exp, p)).encode()).hexdigest()[:10]
    parts = [p.method] + ([slug(p.sampler.label)] if p.sampler else [])
    rates = "_".join(_rate_slug(k, p.params[k]) for k in get_method(p.method).rate_keys if k in p.params)
    return "-".join(parts + ([rates] if rates else []) + [digest])


def expand_runs(exp: Experiment) -> list[RunSpec]:
    """Every (point, seed) of the experiment: seeds in the given order, and for each seed the points in config order.

    Seed-major, so that a seed's points run next to each other: a drift in the
    machine's speed over a long sweep (other jobs, thermal state) then falls on
    every point alike instead of on the points run last, which matters to the
    paired time comparisons of serial sweeps (README, Method M12).
    """
    ids = [(p, point_id(exp, p)) for p in exp.points]
    return [RunSpec(f"{pid}-s{s}", pid, p, s) for s in exp.seeds for p, pid in ids]


def reference_id(exp: Experiment) -> str:
    """Cache key of the reference: scene, resolution, method, spp, seed (and non-default options)."""
    r = exp.reference
    w, h = exp.resolution
    m = get_method(r.method)
    defaults = m.Params()
    opts = r.params.as_dict()
    extra = "".join(f"_{_short(k)}{v}" for k, v in opts.items() if k != "spp" and v != getattr(defaults, k))
    return f"{slug(exp.scene_key)}_{w}x{h}_{r.method}_{opts['spp']}spp_s{r.seed}{extra}"


def _short(key: str) -> str:
    """The id abbreviation of a reference option (kept from the first release so cached references stay valid)."""
    return {"max_depth": "d", "rr_depth": "rr", "estimator": ""}.get(key, key)


def reference_path(exp: Experiment, out_root: str | os.PathLike) -> Path:
    """``<out>/cache/reference/<reference_id>.exr``."""
    return Path(out_root) / REFERENCE_DIR / f"{reference_id(exp)}.exr"


def run_paths(exp_dir: Path, run_id: str) -> tuple[Path, Path]:
    """(``runs/<run_id>.json``, ``runs/<run_id>.exr``)."""
    d = exp_dir / RUNS_DIR
    return d / f"{run_id}.json", d / f"{run_id}.exr"
