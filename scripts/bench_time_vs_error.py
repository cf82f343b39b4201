#!/usr/bin/env python
"""Time against error: path tracer, uniform ILFR, covariance-adaptive ILFR (and Mitsuba 3 when importable).

Every method renders the same scene at several budgets in this process (all
of the machine's cores, as a user would run it); RMSE is measured against a
high-spp path-traced reference rendered first. Writes one plot and a CSV
under ``--out`` (default results/time_vs_error/).

    python scripts/bench_time_vs_error.py [--scene cornell_box] [--res 64] [--ref-spp 4096]
"""

from __future__ import annotations

import argparse
import csv
import io
from pathlib import Path

from reuse_torch.integrators.adaptive import render_adaptive
from reuse_torch.external import mitsuba as mts
from reuse_torch.integrators.ilfr import render_ilfr
from reuse_torch.integrators.path import render_path
from reuse_torch.io import atomic_path, atomic_write_text
from reuse_torch.metrics import rmse
from reuse_torch.scene import get_scene
from reuse_torch.tracer import Tracer


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default="cornell_box")
    ap.add_argument("--res", type=int, default=64)
    ap.add_argument("--ref-spp", type=int, default=4096)
    ap.add_argument("--out", default="results/time_vs_error")
    args = ap.parse_args()
    scene = get_scene(args.scene, args.res, args.res)
    tracer = Tracer(scene)
    render_ilfr(scene, mp=1, n=2, tracer=tracer)  # warm the numba caches
    ref = render_path(scene, args.ref_spp, seed=10_000, tracer=tracer).image.numpy()
    budgets = {
        "path tracer": [(f"{s} spp", lambda s=s, k=0: render_path(scene, s, seed=k, tracer=tracer)) for s in (16, 64, 256)],
        "ILFR uniform (M_p = 4)": [(f"N = {n}", lambda n=n, k=0: render_ilfr(scene, mp=4, n=n, seed=k, tracer=tracer)) for n in (32, 128, 512)],
        "ILFR covariance-adaptive (1 + 3)": [(f"N = {n}", lambda n=n, k=0: render_adaptive(scene, "covariance", seed=k, m1=1, mbar2=3, n2=n, tracer=tracer))
                                             for n in (32, 128, 512)],
    }
    rows = []
    for method, points in budgets.items():
        for label, fn in points:
            r = fn()
            rows.append({"method": method, "budget": label, "time_s": r.metadata["time_s"], "rmse": rmse(r.image, ref)})
            print(rows[-1])
    if mts.available():
        for s in (16, 64, 256):
            img, t = mts.render(scene, s, seed=s)
            rows.append({"method": "Mitsuba 3 path (scalar_rgb)", "budget": f"{s} spp", "time_s": t, "rmse": rmse(img, ref)})
            print(rows[-1])
    out = Path(args.out)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]))
    w.writeheader()
    w.writerows(rows)
    atomic_write_text(out / "time_vs_error.csv", buf.getvalue())

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6, 4.2), dpi=120)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    for method in dict.fromkeys(r["method"] for r in rows):
        pts = [r for r in rows if r["method"] == method]
        ax.plot([p["time_s"] for p in pts], [p["rmse"] for p in pts], "o-", label=method)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("render time (s, 2 cores)")
    ax.set_ylabel(f"RMSE vs path tracer @ {args.ref_spp} spp")
    ax.set_title(f"{scene.name} {args.res}x{args.res}: time against error")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    with atomic_path(out / "time_vs_error.png") as tmp:
        fig.savefig(tmp, format="png", bbox_inches="tight")
    print(f"wrote {out / 'time_vs_error.png'}")


if __name__ == "__main__":
    main()
