#!/usr/bin/env python
"""Photon mapping throughput against raw Embree, and its time against error beside the path tracer and ILFR.

On the built-in Cornell box: photons traced per second (ray segments of the
photon paths), kNN estimates per second (scipy cKDTree queries with the
weights), final-gather rays per second (whole gather rays: camera ray,
direct light, gather ray, NEE and the estimate at y), each as a ratio to raw
Embree closest-hit rays/s measured in the same run. Then RMSE of the
indirect image and of the full image against a path-traced reference, at
several budgets of the path tracer, uniform ILFR (M_p = 4), adaptive ILFR
(1 + 3) and photon mapping (ppp 1, 2, 8), all timed in this process; writes
a CSV and a plot under ``--out``.

    python scripts/bench_photon.py [--res 64] [--ref-spp 4096] [--out results/bench_photon]
"""

from __future__ import annotations

import argparse
import csv
import io
from pathlib import Path

from reuse_torch.integrators.adaptive import render_adaptive
from reuse_torch.integrators.ilfr import render_ilfr
from reuse_torch.integrators.path import render_path
from reuse_torch.integrators.photon import render_photon
from reuse_torch.io import atomic_path, atomic_write_text
from reuse_torch.metrics import rmse
from reuse_torch.scene import get_scene
from reuse_torch.tracer import Tracer

from bench_ilfr import embree_rays_per_s  # the same raw-Embree measurement (scripts/ is on sys.path)


def throughput(scene, tracer: Tracer, ppp: float, n: int) -> dict:
    embree = embree_rays_per_s(tracer, scene)
    m = render_photon(scene, seed=1, tracer=tracer, ppp=ppp, n=n).metadata
    return {
        "ppp": ppp, "n": n, "embree_Mrays_s": embree / 1e6,
        "photon_Msegments_s": m["photon_segments"] / m["time_photons_s"] / 1e6,
        "knn_Mestimates_s": m["knn_queries"] / m["time_knn_s"] / 1e6,
        "gather_Mrays_s": m["gather_rays_total"] / m["time_gather_s"] / 1e6,
        "photons_stored": m["photons_stored"], "time_s": m["time_s"],
    }


def time_vs_error(scene, tracer: Tracer, ref) -> list[dict]:
    budgets = {
        "path tracer": [(f"{s} spp", lambda s=s: render_path(scene, s, seed=0, tracer=tracer)) for s in (16, 64, 256)],
        "ILFR uniform (M_p = 4)": [(f"N = {n}", lambda n=n: render_ilfr(scene, mp=4, n=n, seed=0, tracer=tracer))
                                   for n in (32, 128, 512)],
        "ILFR covariance-adaptive (1 + 3)": [
            (f"N = {n}", lambda n=n: render_adaptive(scene, "covariance", seed=0, m1=1, mbar2=3, n2=n, tracer=tracer))
            for n in (32, 128, 512)],
        "photon mapping (N = 512)": [(f"ppp = {p}", lambda p=p: render_photon(scene, seed=0, tracer=tracer, ppp=p,
                                                                               n=512)) for p in (1, 2, 8)],
    }
    rows = []
    for method, points in budgets.items():
        for label, fn in points:
            r = fn()
            rows.append({"method": method, "budget": label, "time_s": r.metadata["time_s"],
                         "rmse": rmse(r.image, ref.image), "rmse_indirect": rmse(r.layers["indirect"],
                                                                                 ref.layers["indirect"])})
            print(f"{method:34s} {label:10s} {rows[-1]['time_s']:7.1f} s  RMSE {rows[-1]['rmse']:.4f}  "
                  f"indirect {rows[-1]['rmse_indirect']:.4f}")
    return rows


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, key in zip(axes, ("rmse_indirect", "rmse")):
        for method in dict.fromkeys(r["method"] for r in rows):
            rs = [r for r in rows if r["method"] == method]
            ax.loglog([r["time_s"] for r in rs], [r[key] for r in rs], "o-", label=method)
        ax.set_xlabel("time (s)")
        ax.set_ylabel(key)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default="cornell_box")
    ap.add_argument("--res", type=int, default=64)
    ap.add_argument("--ref-spp", type=int, default=4096)
    ap.add_argument("--out", default="results/bench_photon")
    args = ap.parse_args()
    scene = get_scene(args.scene, args.res, args.res)
    tracer = Tracer(scene)
    render_photon(scene, tracer=tracer, ppp=0.5, n=2)  # warm the numba caches
    render_ilfr(scene, mp=1, n=2, tracer=tracer)
    for ppp in (1.0, 8.0):
        t = throughput(scene, tracer, ppp, 512)
        e = t["embree_Mrays_s"]
        print(f"ppp={ppp:g}, N=512: photon segments {t['photon_Msegments_s']:.2f} M/s ({t['photon_Msegments_s'] / e:.1%}"
              f" of raw Embree {e:.2f} M rays/s), kNN estimates {t['knn_Mestimates_s']:.2f} M/s "
              f"({t['knn_Mestimates_s'] / e:.1%}), final-gather rays {t['gather_Mrays_s']:.3f} M/s "
              f"({t['gather_Mrays_s'] / e:.1%}); {t['photons_stored']} photons stored, render {t['time_s']:.1f} s")
    ref = render_path(scene, args.ref_spp, seed=10_000, tracer=tracer)
    rows = time_vs_error(scene, tracer, ref)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]))
    w.writeheader()
    w.writerows(rows)
    atomic_write_text(out / "time_vs_error.csv", buf.getvalue())
    plot(rows, out / "time_vs_error.png")
    print(f"wrote {out / 'time_vs_error.csv'} and {out / 'time_vs_error.png'}")


if __name__ == "__main__":
    main()
