"""An experiment folder read back as per-seed evidence for claims (README, Method M12).

:func:`load_experiment` reads ``results.csv`` (one row per finished run) and
``report.json`` (points, reference file); per-seed images come from
``runs/<run_id>.exr`` on demand (they are not committed: an experiment must
have run here for image-based statistics, while the per-seed metrics of
``results.csv`` are always available).
"""

from __future__ import annotations

import csv
import json
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError


@dataclass
class PointEvidence:
    """One point of an experiment: its CSV rows by seed and lazy access to its per-seed images."""

    point_id: str
    exp_dir: Path
    rows: dict[int, dict]  # seed -> results.csv row
    _images: dict = field(default_factory=dict, repr=False)

    @property
    def row(self) -> dict:
        """The first row (the point's parameters: method, sampler, mp, ...)."""
        return self.rows[min(self.rows)]

    def metric(self, name: str) -> dict[int, float]:
        """{seed: value} of a results.csv column (rows without a value left out)."""
        return {s: float(r[name]) for s, r in self.rows.items() if r.get(name) not in (None, "")}

    def images(self, layer: str, seeds=None) -> np.ndarray:
        """[S, H, W, C] float64 per-seed ``layer`` images, seeds in increasing order (or those of ``seeds``)."""
        if seeds is not None:
            order = sorted(self.rows)
            return self.images(layer)[[order.index(s) for s in seeds]]
        if layer not in self._images:
            from ..io import read_exr

            stack = []
            for seed in sorted(self.rows):
                path = self.exp_dir / "runs" / f"{self.rows[seed]['run_id']}.exr"
                if not path.is_file():
                    raise FileNotFoundError(f"{path}: per-seed image missing (run the experiment here)")
                layers, _ = read_exr(path)
                if layer not in layers:
                    raise KeyError(f"{path}: no layer {layer!r}")
                stack.append(np.asarray(layers[layer], np.float64))
            self._images[layer] = np.stack(stack)
        return self._images[layer]

    def has_images(self) -> bool:
        return all((self.exp_dir / "runs" / f"{r['run_id']}.exr").is_file() for r in self.rows.values())


@dataclass
class ExperimentEvidence:
    """All points of one experiment folder and its reference."""

    exp_dir: Path
    points: dict[str, PointEvidence]
    report: dict

    def find(self, **want) -> PointEvidence:
        """The one point whose CSV row matches ``want`` (values compared as strings; '' for absent)."""
        hits = [p for p in self.points.values()
                if all(str(p.row.get(k, "")) == str(v) for k, v in want.items())]
        if len(hits) != 1:
            raise KeyError(f"{len(hits)} points of {self.exp_dir.name} match {want}")
        return hits[0]

    def reference(self) -> dict[str, np.ndarray] | None:
        """The reference's layers (float64), or None when its cached EXR is not here."""
        from ..io import read_exr

        rel = (self.report.get("reference") or {}).get("file")
        path = self.exp_dir / rel if rel else None
        if path is None or not path.is_file():
            return None
        layers, _ = read_exr(path)
        return {k: np.asarray(v, np.float64) for k, v in layers.items()}


def load_experiment(exp_dir: str | Path) -> ExperimentEvidence:
    """Read ``exp_dir``'s results.csv and report.json; rows with status != ok are left out."""
    exp_dir = Path(exp_dir)
    csv_path = exp_dir / "results.csv"
    if not csv_path.is_file():
        raise InputError(f"{csv_path}: no results table (run the experiment first)")
    rows: dict[str, dict[int, dict]] = defaultdict(dict)
    with open(csv_path, newline="") as f:
        for r in csv.DictReader(f):
            if r.get("status") == "ok":
                rows[r["point_id"]][int(r["seed"])] = r
    report_path = exp_dir / "report.json"
    report = json.loads(report_path.read_text(encoding="utf-8")) if report_path.is_file() else {}
    points = {pid: PointEvidence(pid, exp_dir, rs) for pid, rs in rows.items()}
    return ExperimentEvidence(exp_dir, points, report)
