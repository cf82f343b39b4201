"""Aggregation of an experiment's run records into tables, images, plots and a manifest.

Everything here is derived from ``runs/<run_id>.json`` and ``runs/<run_id>.exr``
(the source of truth), so rerunning it gives the same tables:

- ``results.csv``: long format, one row per run, sorted by run id; columns
  experiment, scene, method, sampler, seed, the rate parameters, samples_spent,
  time_s, the metrics, status, error, run_id, point_id. Numbers at full
  precision (Python's shortest round-trip ``repr``).
- ``results.md``: one row per configuration point, mean ± standard error over
  the seeds that finished; the relMSE formula under the table.
- ``images/<point_id>.exr`` (+ PNG per layer): the per-pixel mean image over
  seeds (``image``), its per-pixel variance over seeds (``variance``, float64
  Welford accumulation, unbiased, 2+ seeds) and the mean of the heuristic,
  allocation, score, support and predicted-variance layers where the runs
  have them.
- ``plots/rmse_vs_time.png``, ``plots/rmse_vs_samples.png`` (one curve per
  method/sampler, error bars: standard errors) and ``plots/variance_maps.png``
  (the variance maps side by side on one log colour scale).
- ``report.json``: the config, the reference, the points, run counts, the
  files, versions, git revision and machine.
- ``index.html`` (+ ``page/``): the interactive page, built from the files
  above by :mod:`.page`.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..report_page.model import METRIC_TITLES, metric_title  # noqa: F401  (the tables' and the page's titles)
from .config import Experiment, Point
from .records import load_record, load_reference
from .runs import RunSpec, expand_runs, reference_id, run_paths

#: layers averaged over seeds into the per-point images (besides the image and its variance)
MEAN_LAYERS = ("heuristic", "allocation", "score", "support", "predicted_variance", "V", "C")
MAX_VARIANCE_PANELS = 24


@dataclass
class PointStats:
    """A configuration point's runs and their mean ± standard error over seeds."""

    point: Point
    point_id: str
    runs: list[RunSpec]
    records: list[dict]  # the finished (status ok) records, in seed order
    failed: int
    missing: int
    stats: dict = field(default_factory=dict)  # column -> (mean, stderr, n)

    @property
    def n_ok(self) -> int:
        return len(self.records)


# --------------------------------------------------------------------------- records and the CSV
def load_records(exp: Experiment, exp_dir: Path) -> list[tuple[RunSpec, dict | None]]:
    """Each run of the experiment with its record (None if it has none)."""
    return [(r, load_record(exp_dir, r.run_id)) for r in expand_runs(exp)]


def csv_columns(exp: Experiment) -> list[str]:
    return (["experiment", "scene", "method", "sampler", "seed", *exp.param_columns, "samples_spent", "time_s",
             *exp.metrics, "status", "error", "run_id", "point_id"])


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return " ".join(str(v).split()) if isinstance(v, str) else str(v)


def csv_rows(exp: Experiment, records: list[tuple[RunSpec, dict | None]]) -> list[dict]:
    """One row per run (missing runs included, status ``missing``), sorted by run id."""
    rows = []
    for run, rec in sorted(records, key=lambda x: x[0].run_id):
        p = run.point
        row = {"experiment": exp.name, "scene": exp.scene, "method": p.method,
               "sampler": p.sampler.label if p.sampler else "", "seed": run.seed,
               **{k: p.params.get(k) for k in exp.param_columns}, "run_id": run.run_id, "point_id": run.point_id}
        if rec is None:
            row.update(status="missing", error="no record (not run yet, or interrupted)")
        else:
            metrics = rec.get("metrics") or {}
            row.update(samples_spent=rec.get("samples_spent"), time_s=rec.get("time_s"), status=rec.get("status"),
                       error=rec.get("error"), **{m: metrics.get(m) for m in exp.metrics})
        rows.append(row)
    return rows


def render_csv(exp: Experiment, rows: list[dict]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    cols = csv_columns(exp)
    w.writerow(cols)
    for row in rows:
        w.writerow([_cell(row.get(c)) for c in cols])
    return buf.getvalue()


# --------------------------------------------------------------------------- statistics and the table
def _mean_se(values: list[float]) -> tuple[float, float, int]:
    from ..metrics import mean_and_stderr

    values = [v for v in values if v is not None]
    if not values:
        return math.nan, math.nan, 0
    m, se = mean_and_stderr(values)
    return m, se, len(values)


def point_stats(exp: Experiment, records: list[tuple[RunSpec, dict | None]]) -> list[PointStats]:
    """Per point (config order): mean ± standard error over the finished seeds of samples, time, metrics."""
    by_point: dict[str, PointStats] = {}
    for run, rec in records:
        ps = by_point.setdefault(run.point_id, PointStats(run.point, run.point_id, [], [], 0, 0))
        ps.runs.append(run)
        if rec is None:
            ps.missing += 1
        elif rec.get("status") == "ok":
            ps.records.append(rec)
        else:
            ps.failed += 1
    for ps in by_point.values():
        for col in ("samples_spent", "time_s"):
            ps.stats[col] = _mean_se([r.get(col) for r in ps.records])
        for m in exp.metrics:
            ps.stats[m] = _mean_se([(r.get("metrics") or {}).get(m) for r in ps.records])
    return list(by_point.values())


def _pm(stat: tuple[float, float, int], digits: int = 4) -> str:
    m, se, n = stat
    if n == 0 or not math.isfinite(m):
        return "–"
    if n == 1 or not math.isfinite(se) or se == 0:
        return f"{m:.{digits}g}"
    return f"{m:.{digits}g} ± {se:.2g}"


def _param_cell(p: Point, key: str) -> str:
    if key not in p.params:
        return ""
    v = p.params[key]
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:g}"
    return "" if v is None else str(v)


def render_markdown(exp: Experiment, stats: list[PointStats], failures: list[dict]) -> str:
    from ..metrics import RELMSE_FORMULA

    r = exp.reference
    seeds = exp.seeds
    w, h = exp.resolution
    lines = [
        f"# {exp.name}", "",
        f"Scene `{exp.scene}` at {w}x{h}; {len(seeds)} seed{'s' * (len(seeds) != 1)} "
        f"({', '.join(map(str, seeds)) if len(seeds) <= 8 else f'{seeds[0]} .. {seeds[-1]}'}); "
        f"reference: `{r.method}` at {r.spp} spp, seed {r.seed}.", "",
    ]
    cols = ["method", "sampler", *exp.param_columns, "seeds", "samples spent", "time (s)",
            *(metric_title(m) for m in exp.metrics)]
    lines.append("| " + " | ".join(cols) + " |")
    lines.append("|" + "|".join("---" if i < 2 + len(exp.param_columns) else "---:" for i in range(len(cols))) + "|")
    for ps in stats:
        p = ps.point
        n_total = len(ps.runs)
        cells = [p.method, p.sampler.label if p.sampler else "", *(_param_cell(p, k) for k in exp.param_columns),
                 f"{ps.n_ok}" if ps.n_ok == n_total else f"{ps.n_ok}/{n_total}",
                 _pm(ps.stats["samples_spent"], 6), _pm(ps.stats["time_s"], 3),
                 *(_pm(ps.stats[m]) for m in exp.metrics)]
        lines.append("| " + " | ".join(cells) + " |")
    lines += [
        "",
        "Mean ± standard error over seeds (std(ddof=1)/sqrt(n)); every number comes from `results.csv`.",
        f"RMSE = sqrt(mean((x - y)^2)) and relMSE = {RELMSE_FORMULA}, over all pixels and RGB channels, "
        "x the run's image, y the reference (both as stored, float32 EXR).",
        "Samples spent: camera paths (path), pass-1 indirect samples (ilfr), stage-1 + stage-2 indirect samples "
        "(adaptive). Time: the renderer's own time per run; a shared stage 1 is charged in full, except its N_1 "
        "reconstruction, charged only to samplers that need it.",
    ]
    if failures:
        lines += ["", "## Failed runs", ""]
        lines += [f"- `{f['run_id']}`: {' '.join(str(f.get('error')).split())}" for f in failures]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- images over seeds
def aggregate_images(exp: Experiment, exp_dir: Path, ps: PointStats) -> tuple[dict[str, np.ndarray], dict]:
    """Mean image, per-pixel variance over seeds and mean statistic layers of one point (float64)."""
    from ..io import read_exr
    from ..metrics import RunningMoments

    moments: dict[str, RunningMoments] = {}
    seeds = []
    for rec in ps.records:
        layers, _ = read_exr(run_paths(exp_dir, rec["run_id"])[1])
        seeds.append(rec["seed"])
        for name in ("image", "indirect", *MEAN_LAYERS):
            if name in layers:
                moments.setdefault(name, RunningMoments()).add(layers[name])
    out: dict[str, np.ndarray] = {}
    for name, var_name in (("image", "variance"), ("indirect", "indirect_variance")):
        if name in moments and moments[name].count == len(ps.records):
            out[name] = np.asarray(moments[name].mean)  # the indirect mean: the page's indirect views
            if moments[name].count >= 2:
                out[var_name] = np.asarray(moments[name].variance(ddof=1))
    for name in MEAN_LAYERS:  # only layers every finished run has
        if name in moments and moments[name].count == len(ps.records):
            out[name] = np.asarray(moments[name].mean)
    meta = {"experiment": exp.name, "point_id": ps.point_id, "method": ps.point.method,
            "sampler": ps.point.sampler.label if ps.point.sampler else "", "params": ps.point.params,
            "seeds": seeds, "n_seeds": len(seeds), "variance": "unbiased per-pixel variance over seeds (ddof=1)"}
    return out, meta


# --------------------------------------------------------------------------- plots
def _figure(width: float, height: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=120)
    FigureCanvasAgg(fig)
    return fig


def _save_figure(fig, path: Path) -> Path:
    from ..io import atomic_path

    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", bbox_inches="tight")
    return path


def _curve_label(p: Point) -> str:
    return f"{p.method}: {p.sampler.label}" if p.sampler else p.method


def plot_error(exp: Experiment, stats: list[PointStats], x: str, metrics: list[str], path: Path) -> Path:
    """Each of ``metrics`` against ``x`` (time_s or samples_spent), one panel per metric side by side,
    one curve per method/sampler, standard-error bars in both directions."""
    fig = _figure(6.0 * len(metrics), 4.2)
    xname = {"time_s": "render time per run (s)", "samples_spent": "samples spent per run"}[x]
    for i, metric in enumerate(metrics):
        ax = fig.add_subplot(1, len(metrics), i + 1)
        curves: dict[str, list[PointStats]] = {}
        for ps in stats:
            if ps.n_ok and math.isfinite(ps.stats[metric][0]) and math.isfinite(ps.stats[x][0]):
                curves.setdefault(_curve_label(ps.point), []).append(ps)
        xs_all = []
        for label, pts in curves.items():
            pts = sorted(pts, key=lambda s: s.stats[x][0])
            xv = np.array([s.stats[x][0] for s in pts])
            yv = np.array([s.stats[metric][0] for s in pts])
            xe = np.nan_to_num(np.array([s.stats[x][1] for s in pts]))
            ye = np.nan_to_num(np.array([s.stats[metric][1] for s in pts]))
            ax.errorbar(xv, yv, xerr=xe, yerr=ye, marker="o", capsize=3, label=label)
            xs_all += list(xv)
        ax.set_xlabel(xname)
        ax.set_ylabel(f"{metric_title(metric)} (mean ± s.e. over seeds)")
        ax.set_title(f"{exp.name}: {metric_title(metric)} vs {xname.split(' per')[0]}", fontsize=9)
        if xs_all and min(xs_all) > 0 and max(xs_all) / min(xs_all) > 20:
            ax.set_xscale("log")
        ax.grid(True, alpha=0.3)
        if curves:
            ax.legend(fontsize=7)
    return _save_figure(fig, path)


def plotted_metrics(exp: Experiment) -> list[str]:
    """The config's first metric, and full-image RMSE beside it when that is asked for too."""
    first = exp.metrics[0]
    return [first] + (["rmse"] if first != "rmse" and "rmse" in exp.metrics else [])


def plot_variance_maps(exp: Experiment, maps: list[tuple[str, np.ndarray]], path: Path) -> Path:
    """Per-pixel variance over seeds (channel mean), side by side on one log colour scale."""
    from matplotlib.colors import LogNorm

    maps = maps[:MAX_VARIANCE_PANELS]
    n = max(len(maps), 1)
    cols = min(n, 4)
    rows = -(-n // cols)
    fig = _figure(3.0 * cols + 0.8, 3.0 * rows + 0.4)
    lum = [(label, v.mean(axis=2) if v.ndim == 3 else v) for label, v in maps]
    positive = np.concatenate([v[v > 0].ravel() for _, v in lum]) if lum else np.array([])
    if positive.size:
        vmax = float(np.percentile(positive, 99.5))
        vmin = max(float(positive.min()), vmax * 1e-4)
        norm = LogNorm(vmin=vmin, vmax=max(vmax, vmin * 10))
    else:
        norm = None
    im = None
    for i, (label, v) in enumerate(lum):
        ax = fig.add_subplot(rows, cols, i + 1)
        im = ax.imshow(np.where(v > 0, v, np.nan) if norm else v, cmap="magma", norm=norm, interpolation="nearest")
        ax.set_title(label, fontsize=7)
        ax.set_xticks([])
        ax.set_yticks([])
    if not lum:
        ax = fig.add_subplot(1, 1, 1)
        ax.text(0.5, 0.5, "no variance maps (fewer than 2 finished seeds per point)", ha="center", va="center")
        ax.set_axis_off()
    elif im is not None:
        fig.colorbar(im, ax=fig.axes, shrink=0.8, label="per-pixel variance over seeds (mean of RGB)")
    fig.suptitle(f"{exp.name}: variance over {len(exp.seeds)} seeds")
    return _save_figure(fig, path)


def _point_title(exp: Experiment, p: Point) -> str:
    rates = [f"{k}={_param_cell(p, k)}" for k in exp.param_columns if k in p.params]
    lines = [", ".join(rates[i:i + 3]) for i in range(0, len(rates), 3)]
    return "\n".join([_curve_label(p), *lines])


# --------------------------------------------------------------------------- the report
@dataclass
class ReportFiles:
    csv: Path
    markdown: Path
    manifest: Path
    images: list[Path]
    plots: list[Path]
    ok: int
    failed: int
    missing: int
    page: Path | None = None  # index.html, the interactive page (harness/page.py)


def write_report(exp: Experiment, out_root: str | os.PathLike = "results/local") -> ReportFiles:
    """Write the CSV, Markdown table, per-point images, plots and report.json of ``exp`` from its run records."""
    from ..io import atomic_write_json, atomic_write_text, save_image
    from ..metrics import RELMSE_FORMULA
    from ..provenance import environment

    out_root = Path(out_root)
    exp_dir = out_root / exp.name
    records = load_records(exp, exp_dir)
    rows = csv_rows(exp, records)
    csv_path = atomic_write_text(exp_dir / "results.csv", render_csv(exp, rows))
    stats = point_stats(exp, records)
    failures = [rec for _, rec in sorted(records, key=lambda x: x[0].run_id) if rec and rec.get("status") != "ok"]
    md_path = atomic_write_text(exp_dir / "results.md", render_markdown(exp, stats, failures))

    images, var_maps = [], []
    for ps in stats:
        if not ps.n_ok:
            continue
        layers, meta = aggregate_images(exp, exp_dir, ps)
        written = save_image(exp_dir / "images" / ps.point_id, layers, meta)
        images += written
        # the variance of what the methods reconstruct (direct light is estimated apart, not reused)
        key = "indirect_variance" if "indirect_variance" in layers else "variance"
        if key in layers:
            var_maps.append((_point_title(exp, ps.point), layers[key]))
    shown = plotted_metrics(exp)
    metric = shown[0]
    plots = [
        plot_error(exp, stats, "time_s", shown, exp_dir / "plots" / f"{metric}_vs_time.png"),
        plot_error(exp, stats, "samples_spent", shown, exp_dir / "plots" / f"{metric}_vs_samples.png"),
        plot_variance_maps(exp, var_maps, exp_dir / "plots" / "variance_maps.png"),
    ]
    n_ok = sum(ps.n_ok for ps in stats)
    n_failed = sum(ps.failed for ps in stats)
    n_missing = sum(ps.missing for ps in stats)
    ref = load_reference(exp, out_root)
    rel = lambda p: os.path.relpath(p, exp_dir)  # noqa: E731
    manifest = {
        "experiment": exp.name,
        "config": str(exp.source),
        "config_document": json.loads(json.dumps(exp.document, default=str)),
        "quick": exp.quick,
        "scene": {"spec": exp.scene, "key": exp.scene_key, "file": str(exp.scene_path) if exp.scene_path else None},
        "resolution": list(exp.resolution),
        "seeds": list(exp.seeds),
        "reference": {"method": exp.reference.method, **exp.reference.options(), "seed": exp.reference.seed,
                      "id": reference_id(exp), "file": rel(ref.path) if ref else None},
        "metrics": list(exp.metrics),
        "relmse_formula": RELMSE_FORMULA,
        "executor": {"type": exp.executor.type, "workers": exp.executor.workers, "address": exp.executor.address},
        "points": [{"point_id": ps.point_id, "method": ps.point.method,
                    "sampler": ps.point.sampler.spec if ps.point.sampler else None, "params": ps.point.params,
                    "runs": [r.run_id for r in ps.runs]} for ps in stats],
        "runs": {"total": len(records), "ok": n_ok, "failed": n_failed, "missing": n_missing},
        "files": {"csv": rel(csv_path), "markdown": rel(md_path), "runs": "runs/", "page": "index.html",
                  "images": [rel(p) for p in images if str(p).endswith(".exr")], "plots": [rel(p) for p in plots]},
        "csv_columns": csv_columns(exp),
        "environment": environment(),
    }
    manifest_path = atomic_write_json(exp_dir / "report.json", manifest)
    from .page import write_experiment_page  # the page reads what was just written (report.json, CSV, images)

    page = write_experiment_page(exp_dir)
    return ReportFiles(csv_path, md_path, manifest_path, images, plots, n_ok, n_failed, n_missing, page)
