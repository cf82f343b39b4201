#!/usr/bin/env python
"""Time against error: path tracer, ILFR uniform, ILFR covariance-adaptive and Mitsuba 3, per scene.

Every method renders each scene (default: the built-in ``indirect_room``,
where every visible pixel is lit indirectly, and the Cornell box) at a few
budgets in this process, on all of the machine's cores, interleaved (each
method's smallest budget, then the next), so that the machine's drift
over minutes does not fall on one method. With ``--repeats K`` the whole
interleaved sequence runs K times and each point keeps its fastest time
(``time_max_s``: its slowest); a repeat must reproduce the first image's
errors exactly (same seeds), or the script stops. RMSE of the full
image and of the indirect layer is measured against a high-spp path-traced
reference, rendered as two halves with different seeds: their difference
estimates the reference's own noise, which is subtracted from each MSE
(``rmse`` = sqrt(max(0, MSE - noise)); ``rmse_raw`` keeps the plain value).
The reference is cached under ``--ref-cache`` (git-ignored), so a rerun after
a change to the reuse methods only renders the methods.

The verdict per scene: the time the covariance-adaptive ILFR needs to reach
the path tracer's RMSE at its largest spp, interpolated on its log-log
curve (extrapolated past its last point at the Monte Carlo rate RMSE ~ t^-1/2),
divided by the path tracer's time; the goal is <= 0.5.

    python scripts/bench_time_vs_error.py            # 256x256, ref 1024 spp: ~10 min on 2 cores
    python scripts/bench_time_vs_error.py --repeats 2  # every point twice, the fastest counts: ~20 min
    python scripts/bench_time_vs_error.py --quick    # 64x64: ~1-2 min
    python scripts/bench_time_vs_error.py --scenes indirect_room --spp 16 64 --n 32 128 --no-mitsuba
"""

from __future__ import annotations

import argparse
import csv
import io
import math
import sys
import time
from itertools import zip_longest
from pathlib import Path

import numpy as np

from reuse_torch.external import mitsuba as mts
from reuse_torch.integrators.adaptive import render_adaptive
from reuse_torch.integrators.ilfr import render_ilfr
from reuse_torch.integrators.path import render_path
from reuse_torch.io import atomic_path, atomic_write_text
from reuse_torch.scene import get_scene
from reuse_torch.tracer import Tracer

FULL = {"res": 256, "ref_spp": 1024, "spp": [16, 64, 256], "n": [32, 128, 512]}
QUICK = {"res": 64, "ref_spp": 256, "spp": [4, 16, 64], "n": [8, 32, 128]}
PT, UNIFORM, ADAPTIVE, MITSUBA = METHODS = ("path tracer", "ILFR uniform", "ILFR covariance-adaptive", "Mitsuba 3 (scalar_rgb)")


def parse(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", nargs="+", default=["indirect_room", "cornell_box"])
    ap.add_argument("--quick", action="store_true", help=f"small sizes: {QUICK}")
    ap.add_argument("--res", type=int, help=f"image side (default {FULL['res']}, quick {QUICK['res']})")
    ap.add_argument("--ref-spp", type=int, help="reference spp, rendered as two halves (default 1024, quick 256)")
    ap.add_argument("--spp", type=int, nargs="+", help="path tracer / Mitsuba budgets (default 16 64 256)")
    ap.add_argument("--n", type=int, nargs="+", help="ILFR reconstruction rays N per pixel (default 32 128 512)")
    ap.add_argument("--mp", type=int, default=4, help="ILFR uniform: M_p indirect samples per pixel")
    ap.add_argument("--m1", type=int, default=1, help="adaptive: M_1 stage-1 samples per pixel")
    ap.add_argument("--mbar2", type=float, default=3.0, help="adaptive: Mbar_2 mean stage-2 samples per pixel")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=1, help="run every point K times, keep the fastest (>= 1)")
    ap.add_argument("--no-mitsuba", action="store_true", help="leave Mitsuba out even when it is importable")
    ap.add_argument("--settle", type=float, default=2.0, help="seconds to wait after each Mitsuba render")
    ap.add_argument("--out", default="results/time_vs_error")
    ap.add_argument("--ref-cache", default="results/local/time_vs_error", help="where references are cached")
    ap.add_argument("--replot", action="store_true", help="only redraw the plot from --out's time_vs_error.csv")
    args = ap.parse_args(argv)
    size = QUICK if args.quick else FULL
    for k in ("res", "ref_spp", "spp", "n"):
        if getattr(args, k) is None:
            setattr(args, k, size[k])
    if args.ref_spp < 2:
        ap.error("--ref-spp must be >= 2 (two halves)")
    if args.repeats < 1:
        ap.error("--repeats must be >= 1")
    return args


def reference(scene, tracer, spp: int, cache: Path) -> dict[str, np.ndarray]:
    """Reference layers ``image``, ``indirect`` (mean of two halves) and each layer's noise MSE."""
    path = cache / f"ref_{scene.name}_{scene.camera.width}x{scene.camera.height}_{spp}spp.npz"
    if path.exists():
        with np.load(path) as z:
            return dict(z)
    halves = [render_path(scene, spp // 2, seed=10_000 + i, tracer=tracer) for i in range(2)]
    out = {}
    for layer in ("image", "indirect"):
        a, b = (h.layers[layer].numpy() for h in halves)
        out[layer] = (a + b) / 2
        out[f"{layer}_noise"] = np.array(np.mean((a - b) ** 2) / 4)  # MSE of the mean of two halves
    cache.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, **out)
    return out


def errors(img: np.ndarray, ind: np.ndarray | None, ref: dict) -> dict:
    row = {}
    for layer, x in (("image", img), ("indirect", ind)):
        key = "rmse" if layer == "image" else "rmse_indirect"
        if x is None:
            row[key] = row[f"{key}_raw"] = float("nan")
            continue
        mse = float(np.mean((np.asarray(x, np.float64) - ref[layer]) ** 2))
        row[key] = math.sqrt(max(0.0, mse - float(ref[f"{layer}_noise"])))
        row[f"{key}_raw"] = math.sqrt(mse)
    return row


def run_scene(name: str, args, log) -> list[dict]:
    scene = get_scene(name, args.res, args.res)
    tracer = Tracer(scene)
    small = get_scene(name, 8, 8)  # warm the numba caches (compilation is not rendering time)
    render_path(small, 1), render_ilfr(small, mp=1, n=2), render_adaptive(small, "covariance", m1=1, mbar2=1, n2=2)
    t0 = time.perf_counter()
    ref = reference(scene, tracer, args.ref_spp, Path(args.ref_cache))
    log(f"{name}: reference {args.ref_spp} spp ready ({time.perf_counter() - t0:.1f} s)")
    pt = [(PT, s, f"{s} spp", lambda s=s: render_path(scene, s, seed=args.seed, tracer=tracer)) for s in args.spp]
    uniform = [(UNIFORM, n, f"M_p = {args.mp}, N = {n}",
                lambda n=n: render_ilfr(scene, seed=args.seed, mp=args.mp, n=n, tracer=tracer)) for n in args.n]
    adaptive = [(ADAPTIVE, n, f"M_1 = {args.m1} + Mbar_2 = {args.mbar2:g}, N = {n}",
                 lambda n=n: render_adaptive(scene, "covariance", seed=args.seed, m1=args.m1, mbar2=args.mbar2, n2=n,
                                             tracer=tracer)) for n in args.n]
    # interleaved (budget i of every method, then budget i + 1): the machine's drift over minutes falls on all methods
    # alike instead of on whichever ran in a slow phase; the rows are reported grouped by method
    runs = [r for group in zip_longest(pt, uniform, adaptive) for r in group if r is not None]
    if not args.no_mitsuba and mts.available():
        runs += [(MITSUBA, s, f"{s} spp", lambda s=s: mts.render(scene, s, seed=args.seed + s)) for s in args.spp]
    points: dict = {}
    for _ in range(args.repeats):
        for method, rate, budget, fn in runs:
            try:
                t, err = _measure(fn, method, ref, args.settle)
            except ValueError as e:  # a scene Mitsuba cannot express (two-sided emitters): drop its runs
                if method != MITSUBA:
                    raise
                log(f"{name}: Mitsuba skipped: {e}")
                runs = [r for r in runs if r[0] != MITSUBA]
                break
            row = _keep_fastest(points, {"scene": name, "method": method, "rate": rate, "budget": budget,
                                         "time_s": t, "time_max_s": t, **err})
            log(_fmt({**row, "time_s": t}))
    return sorted(points.values(), key=lambda row: (METHODS.index(row["method"]), row["rate"]))


def _measure(fn, method: str, ref: dict, settle: float) -> tuple[float, dict]:
    """(time s, errors) of one render ``fn``: ours return a Render, Mitsuba an (image, time) pair."""
    if method == MITSUBA:
        img, t = fn()
        time.sleep(settle)  # Mitsuba's pool threads spin for a while after a render
        return float(t), errors(img, None, ref)
    r = fn()
    return float(r.metadata["time_s"]), errors(r.image.numpy(), r.layers["indirect"].numpy(), ref)


def _keep_fastest(points: dict, row: dict) -> dict:
    """Merge a repeat into ``points`` [(scene, method, rate) -> row]: fastest and slowest time; same errors or stop."""
    key = (row["scene"], row["method"], row["rate"])
    old = points.setdefault(key, row)
    if old is not row:
        if (old["rmse"], old["rmse_indirect"]) != (row["rmse"], row["rmse_indirect"]) and row["method"] != MITSUBA:
            raise SystemExit(f"{key}: a repeat changed the image (RMSE {old['rmse']} -> {row['rmse']}): not reproducible")
        old["time_s"], old["time_max_s"] = min(old["time_s"], row["time_s"]), max(old["time_max_s"], row["time_s"])
    return old


def _fmt(row: dict) -> str:
    return (f"{row['scene']:>14} | {row['method']:<26} | {row['budget']:<28} | {row['time_s']:8.2f} s | "
            f"RMSE {row['rmse']:.5f} | indirect {row['rmse_indirect']:.5f}")


def time_to_reach(points: list[dict], target: float, key: str) -> float:
    """Time at which the curve (time, error) of ``points`` reaches error ``target`` (log-log interpolation;
    past its best point, at the Monte Carlo rate error ~ t^-1/2). NaN without points."""
    pts = sorted(((p["time_s"], p[key]) for p in points if p[key] > 0 and math.isfinite(p[key])), key=lambda q: q[0])
    if not pts:
        return float("nan")
    if target >= pts[0][1]:
        return pts[0][0] * (pts[0][1] / target) ** 2 if target > pts[0][1] else pts[0][0]
    for (t0, e0), (t1, e1) in zip(pts, pts[1:]):
        if e1 <= target <= e0 and e1 < e0:
            a = math.log(e0 / target) / math.log(e0 / e1)
            return math.exp(math.log(t0) + a * math.log(t1 / t0))
    t_last, e_last = min(pts, key=lambda q: q[1])
    return t_last * (e_last / target) ** 2


def verdicts(rows: list[dict]) -> list[str]:
    lines = []
    for scene in dict.fromkeys(r["scene"] for r in rows):
        pt = [r for r in rows if r["scene"] == scene and r["method"] == PT]
        ad = [r for r in rows if r["scene"] == scene and r["method"] == ADAPTIVE]
        if not pt or not ad:
            continue
        best = max(pt, key=lambda r: r["rate"])  # the largest spp
        for key, what in (("rmse", "full-image"), ("rmse_indirect", "indirect")):
            t = time_to_reach(ad, best[key], key)
            ratio = t / best["time_s"]
            verdict = "goal met" if ratio <= 0.5 else f"goal missed by {ratio / 0.5:.2f}x"
            lines.append(f"- {scene}, {what} RMSE: the path tracer reaches {best[key]:.5f} at {best['budget']} in "
                         f"{best['time_s']:.1f} s; covariance-adaptive ILFR needs {t:.1f} s, {ratio:.2f}x its time "
                         f"(goal <= 0.5x: {verdict}).")
    return lines


def table(rows: list[dict]) -> str:
    out = ["| scene | method | budget | time (s), fastest | slowest | RMSE | RMSE indirect |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        ind = "-" if not math.isfinite(r["rmse_indirect"]) else f"{r['rmse_indirect']:.5f}"
        out.append(f"| {r['scene']} | {r['method']} | {r['budget']} | {r['time_s']:.2f} | {r.get('time_max_s', r['time_s']):.2f} "
                   f"| {r['rmse']:.5f} | {ind} |")
    return "\n".join(out)


def plot(rows: list[dict], path: Path, title: str) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    scenes = list(dict.fromkeys(r["scene"] for r in rows))
    fig = Figure(figsize=(10, 4.4 * len(scenes)), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    for i, scene in enumerate(scenes):
        for j, (key, what) in enumerate((("rmse", "full image"), ("rmse_indirect", "indirect layer"))):
            ax = fig.add_subplot(len(scenes), 2, 2 * i + j + 1)
            for method in dict.fromkeys(r["method"] for r in rows):
                pts = [r for r in rows if r["scene"] == scene and r["method"] == method and r[key] > 0
                       and math.isfinite(r[key])]
                if pts:
                    ax.plot([p["time_s"] for p in pts], [p[key] for p in pts], "o-", label=method)
            ax.set_xscale("log")
            ax.set_yscale("log")
            for axis in (ax.xaxis, ax.yaxis):  # ticks at 1, 2, 5 x 10^k in plain numbers (log minor labels overlap)
                axis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
                axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
                axis.set_minor_formatter(NullFormatter())
            ax.set_xlabel("render time (s)")
            ax.set_ylabel(f"RMSE, {what}")
            ax.set_title(f"{scene}: {what}", fontsize=10)
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize=7)
    fig.suptitle(title, fontsize=10)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", bbox_inches="tight")


def main(argv=None) -> int:
    args = parse(argv)
    out = Path(args.out)
    if args.replot:
        with open(out / "time_vs_error.csv", newline="") as f:
            rows = [{k: (v if k in ("scene", "method", "budget") else float(v)) for k, v in r.items()} for r in csv.DictReader(f)]
        title = (out / "time_vs_error.md").read_text().split("` (", 1)[1].split(")\n", 1)[0]
        plot(rows, out / "time_vs_error.png", title)
        return 0
    rows = []
    for name in args.scenes:
        rows += run_scene(name, args, lambda s: print(s, flush=True))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]))
    w.writeheader()
    w.writerows(rows)
    atomic_write_text(out / "time_vs_error.csv", buf.getvalue())
    settings = (f"{args.res}x{args.res}, reference: path tracer {args.ref_spp} spp (two halves, noise subtracted), "
                f"seed {args.seed}, ILFR uniform M_p = {args.mp}, adaptive M_1 = {args.m1} + Mbar_2 = {args.mbar2:g}"
                + (f", fastest of {args.repeats} interleaved runs" if args.repeats > 1 else ""))
    lines = verdicts(rows)
    cmd = "python scripts/bench_time_vs_error.py " + " ".join(sys.argv[1:] if argv is None else argv)
    atomic_write_text(out / "time_vs_error.md", f"`{cmd.strip()}` ({settings})\n\n{table(rows)}\n\n" + "\n".join(lines) + "\n")
    plot(rows, out / "time_vs_error.png", settings)
    print("\n".join(lines))
    print(f"wrote {out / 'time_vs_error.csv'}, .md and .png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
