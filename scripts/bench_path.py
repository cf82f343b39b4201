#!/usr/bin/env python
"""Path tracer time to a fixed RMSE versus Mitsuba 3 (scalar_rgb), same scene, same max depth.

Both renderers trace the built-in Cornell box (or --scene) at 256x256. A
high-spp Mitsuba image is the reference. Each renderer then renders at a few
spp; for Monte Carlo, RMSE^2 x time is constant, so time to a target RMSE is
t x (RMSE / target)^2, and the ratio of the two is independent of the target.
Also prints the bias of the mean radiance against the reference (the
acceptance criterion: at the level of noise, and under 1 %).

    pip install mitsuba && python scripts/bench_path.py [--ref-spp 1024] [--spp 16 64]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from reuse_torch.external import mitsuba as mts
from reuse_torch.integrators.path import render_path
from reuse_torch.metrics import rmse
from reuse_torch.scene import get_scene
from reuse_torch.tracer import Tracer


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default="cornell_box")
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--ref-spp", type=int, default=1024)
    ap.add_argument("--spp", type=int, nargs="+", default=[16, 64])
    ap.add_argument("--max-depth", type=int, default=-1)
    ap.add_argument("--settle", type=float, default=3.0, help="seconds to wait after each Mitsuba render")
    ap.add_argument("--repeats", type=int, default=3, help="alternate the renderers this often; keep the fastest time")
    ap.add_argument("--json", default=None, help="also write the figures to this JSON file")
    ap.add_argument("--ref-cache", default="results/local/bench_path", help="folder caching the reference (git-ignored)")
    args = ap.parse_args()
    if not mts.available():
        print("mitsuba is not importable (pip install mitsuba); nothing to compare against")
        return 0

    scene = get_scene(args.scene, args.res, args.res)
    cached = Path(args.ref_cache) / f"ref_{args.scene}_{args.res}_{args.ref_spp}spp_d{args.max_depth}.npy"
    if cached.exists():
        ref = np.load(cached)
        print(f"reference: Mitsuba {args.ref_spp} spp from {cached}")
    else:
        ref, t_ref = mts.render(scene, args.ref_spp, seed=12345, max_depth=args.max_depth)
        print(f"reference: Mitsuba {args.ref_spp} spp in {t_ref:.1f} s")
        cached.parent.mkdir(parents=True, exist_ok=True)
        np.save(cached, ref)
    tracer = Tracer(scene)
    render_path(scene, 1, tracer=tracer)  # warm numba caches
    rows = []
    for spp in args.spp:
        t_m, t_o = [], []
        for _ in range(args.repeats):  # alternate, so neither side always runs after the other's threads
            img_m, t = mts.render(scene, spp, seed=spp, max_depth=args.max_depth)
            t_m.append(t)
            time.sleep(args.settle)  # Mitsuba's pool threads spin for a while after a render
            r = render_path(scene, spp, seed=spp, max_depth=args.max_depth, tracer=tracer)
            t_o.append(r.metadata["time_s"])
        img_o, t_m, t_o = r.image.numpy(), min(t_m), min(t_o)
        e_m, e_o = rmse(img_m, ref), rmse(img_o, ref)
        # relative bias of the mean radiance, with its standard error from the variance layer
        P = img_o.shape[0] * img_o.shape[1]
        se = np.sqrt(r.layers["variance"].numpy().reshape(-1, 3).sum(0)) / P
        bias = img_o.reshape(-1, 3).mean(0) / ref.reshape(-1, 3).mean(0) - 1
        row = {
            "spp": spp, "mitsuba_s": t_m, "ours_s": t_o, "mitsuba_rmse": e_m, "ours_rmse": e_o,
            "time_to_rmse_ratio": (t_o * e_o**2) / (t_m * e_m**2),
            "mean_bias_rgb": bias.tolist(), "mean_bias_stderr_rgb": (se / ref.reshape(-1, 3).mean(0)).tolist(),
            "mitsuba_Mpaths_s": spp * P / t_m / 1e6, "ours_Mpaths_s": spp * P / t_o / 1e6,
        }
        rows.append(row)
        print(f"spp {spp:5d}: Mitsuba {t_m:6.2f} s RMSE {e_m:.5f} | ours {t_o:6.2f} s RMSE {e_o:.5f} | "
              f"time to equal RMSE: ours / Mitsuba = {row['time_to_rmse_ratio']:.2f}x | "
              f"mean bias {np.round(100 * bias, 2)} % (+- {np.round(100 * se / ref.reshape(-1, 3).mean(0), 2)} %)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"scene": args.scene, "res": args.res, "ref_spp": args.ref_spp, "rows": rows}, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
