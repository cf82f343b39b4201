"""An experiment's interactive page, ``<out>/<name>/index.html``, built from its results folder alone.

Data flow (every number from the files :mod:`.report` wrote, nothing re-rendered)::

    report.json         -> title, points (order, runs), reference file, metrics, plots, config, versions, machine
    results.csv         -> the table: per point, mean ± standard error over its finished seeds of
                           samples_spent, time_s and every metric (the same numbers as results.md)
    images/<point>.exr  -> the point's views: mean image, variance over seeds, statistic maps; with the
                           reference: the relMSE map over seeds and the |error| map of the mean
    runs/<run>.exr      -> "one render": the point's first finished seed
    reference EXR       -> the reference panel (report.json's reference.file, in <out>/cache/reference/)

:func:`experiment_page` returns the :class:`~reuse_torch.report_page.Page`,
:func:`write_experiment_page` writes it (``reuse-torch run`` does after the
tables, ``reuse-torch report DIR`` on an existing folder).
"""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..report_page import Column, Page, Panel, format_stat, metric_conventions, write_page
from ..report_page.maps import STAT_LAYERS, abs_map, channel_mean, relmse_map
from ..report_page.model import better_of, metric_title

#: CSV columns that are neither parameters nor numbers
_TEXT_COLUMNS = ("experiment", "scene", "method", "sampler", "seed")
_TAIL_COLUMNS = ("status", "error", "run_id", "point_id")


def read_manifest(exp_dir: Path) -> dict:
    """``report.json`` of a results folder; :class:`InputError` naming it if missing or unreadable."""
    path = exp_dir / "report.json"
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(path, None, "no report.json: not the folder of an experiment written by "
                                     "`reuse-torch run` (or its report was never written)") from None
    except (OSError, ValueError) as e:
        raise InputError(path, None, f"cannot read: {type(e).__name__}: {e}") from None
    for key in ("experiment", "points", "metrics", "resolution", "csv_columns"):
        if key not in doc:
            raise InputError(path, key, "missing (a report.json of another version?)")
    return doc


def read_rows(exp_dir: Path) -> list[dict]:
    """``results.csv`` as a list of row dicts (strings, as written)."""
    path = exp_dir / "results.csv"
    try:
        with open(path, newline="", encoding="utf-8") as f:
            return list(csv.DictReader(f))
    except OSError as e:
        raise InputError(path, None, f"cannot read: {e.strerror or e}") from None


def _number(text: str | None) -> float | None:
    return None if text in (None, "") else float(text)


def stat(rows: list[dict], col: str) -> dict:
    """``{"text", "value", "se", "n"}``: mean ± standard error of ``col`` over the rows that have it."""
    from ..metrics import mean_and_stderr

    vals = [v for v in (_number(r.get(col)) for r in rows) if v is not None]
    if not vals:
        return {"text": "–", "value": None, "se": None, "n": 0}
    m, se = mean_and_stderr(vals)
    return {"text": format_stat(m, se, len(vals), 6 if col == "samples_spent" else 3 if col == "time_s" else 4),
            "value": m, "se": se, "n": len(vals)}


def param_columns(manifest: dict) -> list[str]:
    """The rate/parameter columns of results.csv: between ``seed`` and ``samples_spent``."""
    cols = manifest["csv_columns"]
    return cols[cols.index("seed") + 1:cols.index("samples_spent")]


def table(manifest: dict, by_point: dict[str, list[dict]]) -> tuple[list[Column], list[dict]]:
    """Columns and one row per point (report.json order) from results.csv's rows."""
    params = param_columns(manifest)
    columns = [Column("method", "method"), Column("sampler", "sampler"), *(Column(k, k) for k in params),
               Column("seeds", "seeds"), Column("samples_spent", "samples spent", "number"),
               Column("time_s", "time (s)", "number", "lower"),
               *(Column(m, metric_title(m), "number", better_of(m)) for m in manifest["metrics"])]
    out = []
    for p in manifest["points"]:
        rows = by_point.get(p["point_id"], [])
        if not rows:
            continue
        ok = [r for r in rows if r["status"] == "ok"]
        first = rows[0]
        row = {c: {"text": first.get(c, ""), "value": None} for c in ("method", "sampler", *params)}
        row["seeds"] = {"text": f"{len(ok)}" if len(ok) == len(rows) else f"{len(ok)}/{len(rows)}",
                        "value": float(len(ok))}
        for c in ("samples_spent", "time_s", *manifest["metrics"]):
            row[c] = stat(ok, c)
        row["point_id"] = {"text": p["point_id"], "value": None}
        out.append(row)
    return columns, out


def _read(path: Path) -> tuple[dict, dict]:
    from ..io import read_exr

    try:
        return read_exr(path)
    except Exception as e:  # noqa: BLE001  (a damaged file is named, not a traceback)
        raise InputError(path, None, f"cannot read the EXR: {type(e).__name__}: {e}") from None


def point_views(layers: dict, meta: dict, seed_image: np.ndarray | None, reference: dict | None,
                indirect: bool) -> dict[str, np.ndarray]:
    """The views of a point from its ``images/<point>.exr`` layers (:mod:`~reuse_torch.report_page.maps`)."""
    mean = layers["image"]
    n = int(meta.get("n_seeds") or 1)
    views: dict[str, np.ndarray] = {"image": mean}
    if seed_image is not None:
        views["seed"] = seed_image
    if indirect and "indirect" in layers:
        views["indirect"] = layers["indirect"]
    if reference is not None:
        views["relmse"] = relmse_map(mean, reference["image"], layers.get("variance"), n)
        if indirect and "indirect" in layers and "indirect" in reference:
            views["relmse_indirect"] = relmse_map(layers["indirect"], reference["indirect"],
                                                  layers.get("indirect_variance"), n)
        views["abs"] = abs_map(mean, reference["image"])
    for name in STAT_LAYERS:
        if name in layers and (indirect or name != "indirect_variance"):
            views[name] = channel_mean(layers[name])
    return views


def _point_panel(exp_dir: Path, manifest: dict, p: dict, rows: list[dict], trow: dict, reference: dict | None,
                 k: int) -> Panel | None:
    pid = p["point_id"]
    exr = exp_dir / "images" / f"{pid}.exr"
    ok = sorted((r for r in rows if r["status"] == "ok"), key=lambda r: int(r["seed"]))
    if not ok or not exr.is_file():
        return None
    layers, meta = _read(exr)
    first = exp_dir / "runs" / f"{ok[0]['run_id']}.exr"
    seed_image = _read(first)[0]["image"] if first.is_file() else None
    indirect = any(m.endswith("_indirect") for m in manifest["metrics"])
    views = point_views(layers, meta, seed_image, reference, indirect)
    label = f"{p['method']}: {trow['sampler']['text']}" if trow["sampler"]["text"] else p["method"]
    rates = ", ".join(f"{c}={trow[c]['text']}" for c in param_columns(manifest) if trow[c]["text"])
    numbers = [{"title": metric_title(m), "text": trow[m]["text"], "value": trow[m]["value"], "key": m}
               for m in manifest["metrics"]]
    numbers += [{"title": "samples spent", "text": trow["samples_spent"]["text"], "key": "samples_spent",
                 "value": trow["samples_spent"]["value"]},
                {"title": "time (s)", "text": trow["time_s"]["text"], "value": trow["time_s"]["value"],
                 "key": "time_s"},
                {"title": "seeds", "text": trow["seeds"]["text"] + (f" (one render: seed {ok[0]['seed']})"
                                                                    if seed_image is not None else ""),
                 "value": trow["seeds"]["value"], "key": "seeds"}]
    files = [{"what": f"mean over {len(ok)} seeds, variance, maps", "path": os.path.relpath(exr, exp_dir)}]
    files += [{"what": f"seed {r['seed']}", "path": f"runs/{r['run_id']}.exr"} for r in ok]
    return Panel(f"p{k}", label, rates, "point", views, numbers, files)


def _reference(exp_dir: Path, manifest: dict) -> tuple[dict | None, Path | None]:
    rel = (manifest.get("reference") or {}).get("file")
    if not rel or not (exp_dir / rel).is_file():
        return None, None
    return _read(exp_dir / rel)[0], exp_dir / rel


def _provenance(manifest: dict) -> list[dict]:
    import yaml

    ref = manifest.get("reference") or {}
    scene = manifest.get("scene") or {}
    runs = manifest.get("runs") or {}
    w, h = manifest["resolution"]
    experiment = [
        ["experiment", manifest["experiment"]], ["config", manifest.get("config")],
        ["quick", manifest.get("quick")], ["scene", f"{scene.get('spec')} (key {scene.get('key')})"],
        ["resolution", f"{w}x{h}"], ["seeds", ", ".join(map(str, manifest.get("seeds") or []))],
        ["reference", f"{ref.get('method')}, {ref.get('spp')} spp, seed {ref.get('seed')} ({ref.get('id')})"],
        ["metrics", ", ".join(manifest["metrics"])],
        ["executor", json.dumps(manifest.get("executor"))],
        ["runs", ", ".join(f"{k} {v}" for k, v in runs.items())],
    ]
    env = [[k, str(v)] for k, v in (manifest.get("environment") or {}).items()]
    config = yaml.safe_dump(manifest.get("config_document") or {}, sort_keys=False, default_flow_style=None)
    return [{"title": "Experiment", "items": experiment}, {"title": "Versions, git revision, machine", "items": env},
            {"title": "Config (quick overrides applied)" if manifest.get("quick") else "Config", "text": config}]


def experiment_page(exp_dir: str | os.PathLike) -> Page:
    """The :class:`Page` of a results folder (module docstring for where each part comes from)."""
    exp_dir = Path(exp_dir)
    manifest = read_manifest(exp_dir)
    rows = read_rows(exp_dir)
    by_point: dict[str, list[dict]] = {}
    for r in rows:
        by_point.setdefault(r["point_id"], []).append(r)
    columns, trows = table(manifest, by_point)
    reference, ref_path = _reference(exp_dir, manifest)
    w, h = manifest["resolution"]
    panels = []
    if reference is not None:
        ref = manifest["reference"]
        views = {"image": reference["image"]}
        if any(m.endswith("_indirect") for m in manifest["metrics"]) and "indirect" in reference:
            views["indirect"] = reference["indirect"]
        panels.append(Panel("ref", "reference", f"{ref.get('method')}, {ref.get('spp')} spp, seed {ref.get('seed')}",
                            "reference", views, [],
                            [{"what": "reference", "path": os.path.relpath(ref_path, exp_dir)}]))
    trow_of = {r["point_id"]["text"]: r for r in trows}
    for p in manifest["points"]:
        if p["point_id"] in trow_of:
            panel = _point_panel(exp_dir, manifest, p, by_point[p["point_id"]], trow_of[p["point_id"]],
                                 reference, len(panels))
            if panel is not None:
                panels.append(panel)
    plots = [{"title": Path(f).stem.replace("_", " "), "path": f}
             for f in (manifest.get("files") or {}).get("plots", []) if (exp_dir / f).is_file()]
    seeds = manifest.get("seeds") or []
    subtitle = (f"scene {(manifest.get('scene') or {}).get('spec')} at {w}x{h}; {len(seeds)} seed"
                f"{'s' * (len(seeds) != 1)}; " + ("no reference (the error views are missing)" if reference is None
                                                  else f"reference: {panels[0].sublabel}"))
    note = ("Mean ± standard error over the seeds that finished; every number from results.csv. "
            "Click a header to sort.")
    return Page("experiment", manifest["experiment"], subtitle, w, h, panels, columns, trows, note, plots,
                _provenance(manifest), metric_conventions(manifest["metrics"]))


def write_experiment_page(exp_dir: str | os.PathLike) -> Path:
    """Write ``<exp_dir>/index.html`` (and ``page/``) from the folder's files; return its path."""
    return write_page(experiment_page(exp_dir), exp_dir)
