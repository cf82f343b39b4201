"""Rebuilding a results folder's report (tables, images, plots, report.json, index.html) from its run records.

``reuse-torch report DIR``: after an interrupted run (no report was written)
or to refresh a report, the experiment is loaded again from the config that
``DIR/report.json`` names, and :func:`~.report.write_report` reads the
finished runs in ``DIR/runs/``. A config whose experiment is not the
folder's (another name, other points: edited since the run) is refused, so
the rebuilt tables never mix two experiments.
"""

from __future__ import annotations

import os
from pathlib import Path

from ..errors import InputError
from .page import read_manifest
from .report import ReportFiles


def config_of(exp_dir: Path, manifest: dict) -> Path:
    """The config report.json names: as written (relative to the run's working directory), else relative to a
    folder above ``exp_dir`` (``results/local/<name>`` -> the repository holding ``results/``)."""
    name = manifest.get("config")
    if not name:
        raise InputError(exp_dir / "report.json", "config", "names no config; use --page-only")
    for cand in (Path(name), *(d / name for d in exp_dir.resolve().parents)):
        if cand.is_file():
            return cand
    raise InputError(exp_dir / "report.json", "config", f"the config {name} is not found (from here or from a "
                                                         f"folder above {exp_dir}); use --page-only")


def rebuild_report(exp_dir: str | os.PathLike) -> ReportFiles:
    """Load the folder's experiment again and write its report into ``exp_dir`` (its parent is the results root)."""
    from .config import load_config
    from .report import write_report
    from .runs import point_id

    exp_dir = Path(exp_dir)
    manifest = read_manifest(exp_dir)
    config = config_of(exp_dir, manifest)
    exp = load_config(config, quick=bool(manifest.get("quick")), allow_large=True)
    if exp.name != exp_dir.name:
        raise InputError(config, "name", f"gives the experiment {exp.name!r}, the folder is {exp_dir.name!r} "
                                         f"(renamed?); use --page-only to rebuild the page alone")
    if [point_id(exp, p) for p in exp.points] != [p["point_id"] for p in manifest["points"]]:
        raise InputError(config, "runs", f"the config's points differ from those in {exp_dir / 'report.json'} "
                                         f"(edited since the run?); rerun `reuse-torch run {config}` or use --page-only")
    return write_report(exp, exp_dir.parent)
