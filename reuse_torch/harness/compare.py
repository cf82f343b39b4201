"""``reuse-torch compare A.exr B.exr ... --reference REF.exr --out DIR``: any EXRs, the experiment page's views.

The inputs may come from this project (a run's ``runs/<id>.exr``, a point's
``images/<id>.exr``, ``reuse-torch render``) or from another renderer
(Mitsuba, pbrt, ...). Of each EXR the ``image`` layer is compared, or, when
it has none, the main RGB layer (channels ``R``, ``G``, ``B``; an alpha
channel is dropped). ``*_indirect`` metrics need an ``indirect`` layer in
every input and in the reference. Statistic layers an input has
(``variance``, ``heuristic``, ``allocation``, ...) become views too.

Writes ``DIR/index.html`` (+ ``DIR/page/``) and ``DIR/metrics.csv`` (one row
per input, full precision). Every problem with an input -- missing,
unreadable, no RGB layer, another size than the reference, NaN/Inf pixels --
is an :class:`~reuse_torch.errors.InputError` naming the file.
"""

from __future__ import annotations

import csv
import io
import os
import shlex
import sys
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..report_page import Column, Page, Panel, metric_conventions, write_page
from ..report_page.maps import STAT_LAYERS, abs_map, channel_mean, relmse_map
from ..report_page.model import better_of, metric_title

DEFAULT_METRICS = ("rmse", "relmse", "ssim", "flip")
SSIM_MIN_SIZE = 11  # the SSIM window


def read_rgb(path: str | os.PathLike, what: str) -> tuple[dict[str, np.ndarray], str, dict]:
    """(layers, the compared layer's name, metadata) of an EXR; ``layers["image"]`` is its [H, W, 3] image."""
    from ..io import read_exr

    p = Path(path)
    if not p.is_file():
        raise InputError(p, what, "no such file" if not p.exists() else "not a file")
    try:
        layers, meta = read_exr(p)
    except Exception as e:  # noqa: BLE001  (whatever the library says, the file is the user's)
        raise InputError(p, what, f"cannot read the EXR: {type(e).__name__}: {e}") from None
    name = "image" if "image" in layers else "rgb"
    img = layers.get(name)
    if img is None or img.ndim != 3 or img.shape[2] not in (3, 4):
        raise InputError(p, what, f"no RGB 'image' layer and no main R, G, B channels; layers: {sorted(layers)}")
    out = dict(layers)
    out["image"] = np.ascontiguousarray(img[..., :3])
    for layer, a in out.items():
        if layer == "image" or layer == "indirect" or layer in STAT_LAYERS:
            bad = int((~np.isfinite(a)).sum())
            if bad:
                raise InputError(p, f"{what} (layer {layer!r})", f"{bad} non-finite values (NaN/Inf)")
    return out, name, meta


def check_metrics(names: list[str], shape: tuple[int, ...], explicit: bool) -> tuple[list[str], list[str]]:
    """(the metrics to compute, notes): unknown names are an error; SSIM on images under 11 pixels is an
    error when asked for, dropped with a note from the defaults."""
    from ..metrics import IMAGE_METRICS

    out, notes = [], []
    for m in names:
        base, _, layer = m.partition("_")
        if base not in IMAGE_METRICS or layer not in ("", "indirect"):
            raise InputError(None, "--metrics", f"unknown metric {m!r}; known: {', '.join(IMAGE_METRICS)} "
                                                f"(and each with _indirect)")
        if base == "ssim" and min(shape[:2]) < SSIM_MIN_SIZE:
            if explicit:
                raise InputError(None, "--metrics", f"{m} needs images of at least 11x11 pixels, these are "
                                                    f"{shape[1]}x{shape[0]}")
            notes.append(f"{m} left out: the images are smaller than its 11x11 window")
            continue
        out.append(m)
    return out, notes


def _metric_values(name: str, layers: dict, ref: dict, path: Path, ref_path: Path) -> float:
    from ..metrics import IMAGE_METRICS

    base, _, part = name.partition("_")
    layer = part or "image"
    for p, d in ((path, layers), (ref_path, ref)):
        if layer not in d:
            raise InputError(p, "--metrics", f"{name} needs an {layer!r} layer; the EXR has {sorted(d)}")
    try:
        return float(IMAGE_METRICS[base](layers[layer], ref[layer]))
    except ValueError as e:  # e.g. FLIP of a black reference
        raise InputError(ref_path, "--metrics", f"{name}: {e}") from None


def _labels(paths: list[Path]) -> list[str]:
    """File stems, or parent/stem where stems repeat."""
    stems = [p.stem for p in paths]
    return [f"{p.parent.name}/{p.stem}" if stems.count(p.stem) > 1 else p.stem for p in paths]


def compare_page(inputs: list[str | os.PathLike], reference: str | os.PathLike, out_dir: str | os.PathLike,
                 metrics: list[str] | None = None, title: str | None = None) -> tuple[Page, list[dict], list[str]]:
    """The comparison page, the metric rows (``{"label", "file", <metric>: value}``) and notes."""
    from ..provenance import environment

    out_dir = Path(out_dir)
    ref_path = Path(reference)
    ref, ref_layer, ref_meta = read_rgb(ref_path, "--reference")
    h, w = ref["image"].shape[:2]
    paths = [Path(p) for p in inputs]
    loaded = []
    for p in paths:
        layers, layer, meta = read_rgb(p, "input")
        if layers["image"].shape[:2] != (h, w):
            hh, ww = layers["image"].shape[:2]
            raise InputError(p, "input", f"is {ww}x{hh}, the reference {ref_path} is {w}x{h}")
        loaded.append((p, layers, layer, meta))
    names, notes = check_metrics(list(metrics or DEFAULT_METRICS), (h, w), metrics is not None)
    rel = lambda p: os.path.relpath(Path(p).resolve(), out_dir.resolve())  # noqa: E731
    panels = [Panel("ref", "reference", ref_path.name, "reference", {"image": ref["image"]}, [],
                    [{"what": f"reference (layer {ref_layer!r})", "path": rel(ref_path)}])]
    rows, trows = [], []
    for k, ((p, layers, layer, meta), label) in enumerate(zip(loaded, _labels(paths))):
        values = {m: _metric_values(m, layers, ref, p, ref_path) for m in names}
        rows.append({"label": label, "file": str(p), **values})
        trows.append({"input": {"text": label, "value": None}, "file": {"text": str(p), "value": None},
                      **{m: {"text": f"{v:.5g}", "value": v, "se": None, "n": 1} for m, v in values.items()}})
        views = {"image": layers["image"], "relmse": relmse_map(layers["image"], ref["image"]),
                 "abs": abs_map(layers["image"], ref["image"])}
        views.update({s: channel_mean(layers[s]) for s in STAT_LAYERS if s in layers and layers[s].ndim in (2, 3)})
        about = ", ".join(f"{key} {meta[key]}" for key in ("method", "spp", "seed") if key in meta)
        panels.append(Panel(f"p{k}", label, about, "input", views,
                            [{"title": metric_title(m), "text": f"{v:.5g}", "value": v, "key": m}
                             for m, v in values.items()],
                            [{"what": f"input (layer {layer!r})", "path": rel(p)}]))
    columns = [Column("input", "input"), Column("file", "file"),
               *(Column(m, metric_title(m), "number", better_of(m)) for m in names)]
    command = "reuse-torch " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[1:2] == ["compare"] else ""
    prov = [{"title": "Comparison", "items": [["reference", str(ref_path.resolve())],
                                              *[[f"input {i + 1}", str(p.resolve())] for i, p in enumerate(paths)],
                                              ["metrics", ", ".join(names)], ["command", command or "(library call)"],
                                              *[["note", n] for n in notes]]},
            {"title": "Versions, git revision, machine", "items": [[k, str(v)] for k, v in environment().items()]}]
    page = Page("compare", title or f"{', '.join(_labels(paths))} against {ref_path.stem}",
                f"{len(paths)} image{'s' * (len(paths) != 1)} at {w}x{h} against the reference {ref_path.name}",
                w, h, panels, columns, trows, "One value per input (no seeds: no standard errors). "
                "Every number is in metrics.csv beside this page. Click a header to sort.", [], prov,
                metric_conventions(names))
    return page, rows, notes


def metrics_csv(rows: list[dict], names: list[str]) -> str:
    """``label,file,<metrics>`` one row per input, floats at full precision (``repr``)."""
    buf = io.StringIO()
    wr = csv.writer(buf, lineterminator="\n")
    wr.writerow(["label", "file", *names])
    for r in rows:
        wr.writerow([r["label"], r["file"], *(repr(r[m]) for m in names)])
    return buf.getvalue()


def write_compare(inputs: list[str | os.PathLike], reference: str | os.PathLike, out_dir: str | os.PathLike,
                  metrics: list[str] | None = None, title: str | None = None) -> tuple[Path, Path, list[dict], list[str]]:
    """Write ``out_dir/index.html`` (+ ``page/``) and ``out_dir/metrics.csv``; return (page, csv, rows, notes)."""
    from ..io import atomic_write_text

    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError(None, "--out", f"{out_dir} is not a directory")
    page, rows, notes = compare_page(inputs, reference, out_dir, metrics, title)
    out_dir.mkdir(parents=True, exist_ok=True)
    names = [c.key for c in page.columns if c.kind == "number"]
    csv_path = atomic_write_text(out_dir / "metrics.csv", metrics_csv(rows, names))
    return write_page(page, out_dir), csv_path, rows, notes
