"""What a report page holds (panels, their views and numbers, a table, plots, provenance) and its JSON form.

A builder (:mod:`reuse_torch.harness.page` for an experiment folder,
:mod:`reuse_torch.harness.compare` for a set of EXRs) fills a :class:`Page`;
:func:`page_document` turns it into the JSON the viewer reads
(``page/data.js``) and :func:`panel_blobs` the encoded float data of every
panel's views (``page/panel-<k>.js``). The document decides everything the
viewer shows: which panels, which views with which colour scales, the table's
cells (text and value) and its best cell per column, the conventions; the
viewer only draws, sorts and computes crop statistics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..metrics import FLIP_PPD, RELMSE_EPS, RELMSE_FORMULA
from .codec import encode_float32
from .maps import VIEWS, colormap_table, shared_scale

SCHEMA = 1
METRIC_TITLES = {"rmse": "RMSE", "relmse": "relMSE", "mse": "MSE", "ssim": "SSIM", "psnr": "PSNR (dB)",
                 "flip": "HDR-FLIP"}
#: metrics (by base name, before any ``_indirect``) where a larger value is better; the others: smaller
HIGHER_IS_BETTER = ("ssim", "psnr")


@dataclass
class Panel:
    """One image column of the viewer: the reference, a configuration point or an input EXR.

    ``views``: view key (:data:`~reuse_torch.report_page.maps.VIEWS`) -> float array,
    [H, W, 3] for RGB views, [H, W] for scalar ones. ``numbers``: what the caption
    lists, ``{"title", "text", "value"}``. ``files``: ``{"what", "path"}`` (relative to the page).
    """

    id: str
    label: str
    sublabel: str
    role: str  # "reference", "point" or "input"
    views: dict[str, np.ndarray]
    numbers: list[dict] = field(default_factory=list)
    files: list[dict] = field(default_factory=list)


@dataclass
class Column:
    key: str
    title: str
    kind: str = "text"  # "text" or "number"
    better: str | None = None  # "lower", "higher" or None (no best is marked)


@dataclass
class Page:
    """Everything on one report page."""

    kind: str  # "experiment" or "compare"
    title: str
    subtitle: str
    width: int
    height: int
    panels: list[Panel]
    columns: list[Column]
    rows: list[dict]  # column key -> {"text": str, "value": float | None, "se": ..., "n": ...}
    table_note: str = ""
    plots: list[dict] = field(default_factory=list)  # {"title", "path"}
    provenance: list[dict] = field(default_factory=list)  # {"title", "items": [[key, value]]} or {"title", "text"}
    conventions: list[str] = field(default_factory=list)


def metric_title(m: str) -> str:
    """``rmse_indirect`` -> ``RMSE (indirect)`` (the tables', the plots' and the page's column titles)."""
    base, _, layer = m.partition("_")
    return METRIC_TITLES.get(base, base) + (f" ({layer})" if layer else "")


def better_of(metric: str) -> str:
    """``"higher"`` for SSIM and PSNR (and their ``_indirect`` forms), ``"lower"`` for the others."""
    return "higher" if metric.partition("_")[0] in HIGHER_IS_BETTER else "lower"


def format_stat(mean: float, se: float, n: int, digits: int = 4) -> str:
    """``"0.1234 ± 0.0056"`` as in results.md; the mean alone for one value, ``"–"`` for none."""
    if n == 0 or not math.isfinite(mean):
        return "–"
    if n == 1 or not math.isfinite(se) or se == 0:
        return f"{mean:.{digits}g}"
    return f"{mean:.{digits}g} ± {se:.2g}"


def best_rows(columns: list[Column], rows: list[dict]) -> dict[str, list[int]]:
    """Per number column with a ``better`` direction: the indices of the rows holding its best value
    (ties all marked; rows without a finite value never)."""
    out: dict[str, list[int]] = {}
    for c in columns:
        if c.kind != "number" or c.better is None:
            continue
        vals = [(i, r.get(c.key, {}).get("value")) for i, r in enumerate(rows)]
        vals = [(i, v) for i, v in vals if v is not None and math.isfinite(v)]
        if not vals:
            continue
        best = (max if c.better == "higher" else min)(v for _, v in vals)
        out[c.key] = [i for i, v in vals if v == best]
    return out


def metric_conventions(metrics: list[str] | tuple[str, ...]) -> list[str]:
    """How the page's metrics and maps are defined (shown on the page; the README says the same)."""
    bases = {m.partition("_")[0] for m in metrics}
    out = [
        "x: an image, y: the reference, both linear RGB as stored in the EXRs (float32); means over all pixels "
        "and the three channels.",
        "RMSE = sqrt(mean((x - y)^2)); MSE = mean((x - y)^2).",
        f"relMSE = {RELMSE_FORMULA} (eps = {RELMSE_EPS:g}, so dark pixels do not dominate).",
    ]
    if bases & {"ssim", "psnr"}:
        out.append("SSIM and PSNR compare display values D(v) = sRGB(clamp(v, 0, 1)) (the PNG previews at "
                   "exposure 0): SSIM with an 11x11 Gaussian window (sigma 1.5, K1 = 0.01, K2 = 0.03, L = 1) per "
                   "channel, averaged; PSNR with peak 1. Radiance above 1 saturates there.")
    if "flip" in bases:
        out.append(f"FLIP: NVIDIA's HDR-FLIP on the linear radiance (negative values clamped to 0), exposures "
                   f"from the reference's luminance range, at {FLIP_PPD:.2f} pixels per degree (0.7 m from a "
                   f"0.7 m wide 3840-pixel monitor); the mean of the per-pixel error map, in [0, 1].")
    if any("_" in m for m in metrics):
        out.append("A metric with _indirect compares the indirect layers alone (the light the reuse methods "
                   "reconstruct).")
    out.append("Table: mean ± standard error over seeds, std(ddof=1)/sqrt(n); the best mean of each column is "
               "marked (a marked cell is not by itself a resolved difference: compare paired seeds).")
    return out


def _finite(v: Any) -> Any:
    """NaN/inf -> None, recursively, so the document is strict JSON."""
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_finite(x) for x in v]
    return v


def view_catalogue(page: Page) -> list[dict]:
    """The views any panel holds, in :data:`VIEWS` order, scalar ones with their shared scale."""
    out = []
    for key, spec in VIEWS.items():
        maps = [p.views[key] for p in page.panels if key in p.views]
        if not maps:
            continue
        entry = {"key": key, "title": spec.title, "kind": spec.kind, "description": spec.description}
        if spec.kind == "scalar":
            entry.update(colormap=spec.colormap, **shared_scale(spec, maps))
        out.append(entry)
    extra = {k for p in page.panels for k in p.views} - set(VIEWS)
    if extra:
        raise ValueError(f"page_document: unknown views {sorted(extra)} (known: {', '.join(VIEWS)})")
    return out


def page_document(page: Page) -> dict:
    """The JSON the viewer reads (``window.REUSE_PAGE``); the float data is in :func:`panel_blobs`."""
    views = view_catalogue(page)
    colormaps = sorted({v["colormap"] for v in views if v["kind"] == "scalar"})
    return _finite({
        "schema": SCHEMA, "kind": page.kind, "title": page.title, "subtitle": page.subtitle,
        "width": page.width, "height": page.height,
        "views": views, "colormaps": {name: colormap_table(name) for name in colormaps},
        "panels": [{"id": p.id, "label": p.label, "sublabel": p.sublabel, "role": p.role,
                    "views": [v["key"] for v in views if v["key"] in p.views], "numbers": p.numbers,
                    "files": p.files} for p in page.panels],
        "table": {"columns": [vars(c) for c in page.columns], "rows": page.rows,
                  "best": best_rows(page.columns, page.rows), "note": page.table_note},
        "plots": page.plots, "provenance": page.provenance, "conventions": page.conventions,
        "relmse_eps": RELMSE_EPS,
    })


def panel_blobs(page: Page, panel: Panel) -> dict:
    """``{view: {"shape": [H, W(, 3)], "data": base64}}`` of one panel (:func:`~.codec.encode_float32`)."""
    out = {}
    for key, a in panel.views.items():
        a = np.asarray(a)
        want = (page.height, page.width, 3) if VIEWS[key].kind == "rgb" else (page.height, page.width)
        if a.shape != want:
            raise ValueError(f"panel {panel.label!r}: view {key!r} has shape {a.shape}, expected {want}")
        out[key] = {"shape": list(a.shape), "data": encode_float32(a)}
    return out
