#!/usr/bin/env python
"""ILFR reconstruction throughput, peak memory, and the cost of the heuristic pass.

On the built-in Cornell box at 256x256: full renders at M_p = 1 and 8 with
N = 512, reporting reconstruction rays per second (pass 2), the ratio to raw
Embree closest-hit throughput measured in the same run on the same machine
state, peak resident memory, and the time of a heuristic pass (M_1 = 1,
N_1 = 16) as a fraction of the final render.

    python scripts/bench_ilfr.py [--res 256] [--n 512] [--mp 1 8]
"""

from __future__ import annotations

import argparse
import json
import resource
import time

import numpy as np
import torch

from reuse_torch.integrators.ilfr import render_ilfr
from reuse_torch.scene import get_scene
from reuse_torch.tracer import Tracer


def embree_rays_per_s(tracer: Tracer, scene, rays: int = 2_000_000) -> float:
    """Raw embreex closest-hit rays/s on cosine-like rays from random points in the scene, both threads."""
    lo, hi = scene.bounds
    rs = np.random.default_rng(0)
    o = rs.uniform(lo + 0.05, hi - 0.05, (rays, 3)).astype(np.float32)
    d = rs.normal(size=(rays, 3)).astype(np.float32)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    tracer._map(lambda s: tracer._embree.run(o[s], d[s], output=1), rays)
    t0 = time.perf_counter()
    tracer._map(lambda s: tracer._embree.run(o[s], d[s], output=1), rays)
    return rays / (time.perf_counter() - t0)


def peak_rss_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default="cornell_box")
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--n", type=int, default=512)
    ap.add_argument("--mp", type=int, nargs="+", default=[1, 8])
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    scene = get_scene(args.scene, args.res, args.res)
    tracer = Tracer(scene)
    render_ilfr(scene, mp=1, n=4, tracer=tracer)  # warm numba caches
    rows = []
    for mp in args.mp:
        embree = embree_rays_per_s(tracer, scene)
        r = render_ilfr(scene, mp=mp, n=args.n, seed=1, tracer=tracer)
        m = r.metadata
        h = render_ilfr(scene, mp=1, n=16, seed=2, tracer=tracer).metadata
        row = {
            "mp": mp, "n": args.n, "rays": m["reconstruction_rays"], "pass2_s": m["time_pass2_s"],
            "pass1_s": m["time_pass1_s"], "radii_s": m["time_radii_s"], "total_s": m["time_s"],
            "recon_Mrays_s": m["reconstruction_rays"] / m["time_pass2_s"] / 1e6, "embree_Mrays_s": embree / 1e6,
            "disk_hits_per_ray": m["disk_hits_per_ray"], "peak_rss_GB": peak_rss_gb(),
            "heuristic_pass_s": h["time_s"], "heuristic_fraction": h["time_s"] / m["time_s"],
        }
        rows.append(row)
        print(f"M_p={mp} N={args.n}: pass 2 {row['pass2_s']:.1f} s = {row['recon_Mrays_s']:.2f} M rays/s "
              f"({row['recon_Mrays_s'] / row['embree_Mrays_s']:.1%} of raw Embree {row['embree_Mrays_s']:.1f} M rays/s); "
              f"pass 1 {row['pass1_s']:.1f} s, radii {row['radii_s']:.1f} s, total {row['total_s']:.1f} s; "
              f"{row['disk_hits_per_ray']:.1f} disk hits/ray; peak RSS {row['peak_rss_GB']:.2f} GB; "
              f"heuristic pass (M1=1, N1=16) {row['heuristic_pass_s']:.2f} s = {row['heuristic_fraction']:.1%} of the render")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)


if __name__ == "__main__":
    torch.set_num_threads(2)
    main()
