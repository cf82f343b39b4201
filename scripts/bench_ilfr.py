#!/usr/bin/env python
"""ILFR throughput: the parts of a reconstruction ray beside raw Embree, peak memory, and scaling.

Everything is measured in one run, on one machine state (README, Method M13):

1. raw Embree (embreex, both threads) closest-hit and occlusion rays/s on
   random rays inside the scene;
2. per scene (default: the Cornell box and ``boxes_room`` at 256x256,
   M_p = 4, N = 512): pass 1, radii, pass 2 and the heuristic pass (M_1 = 1,
   N_1 = 16, mask + pass 1 + radii + reconstruction) timed; pass 2 in
   reconstruction rays/s and as a fraction of raw Embree; the parts of one
   reconstruction ray (``Reconstruction.timings``) in ns per ray per core,
   i.e. wall time x cores / rays;
3. ``--memory``: peak resident memory of a full ILFR render at 512x512,
   N = 512 (run in a fresh process, so earlier renders do not count);
4. ``--scaling``: pass-2 time against P x N, P from 64x64 to 512x512 at
   N = 64 and N from 64 to 1024 at 128x128, as ns per ray per core (linear
   scaling: a flat column).

    python scripts/bench_ilfr.py [--scenes cornell_box boxes_room] [--res 256] [--n 512] [--mp 4]
                                 [--memory] [--scaling] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time

import numpy as np
import torch

from reuse_torch.integrators.ilfr import indirect_mask, reconstruct, render_ilfr, sample_indirect
from reuse_torch.integrators.ilfr_pass2 import TIMED_PARTS
from reuse_torch.reuse.disks import Disks
from reuse_torch.scene import get_scene
from reuse_torch.tracer import Tracer

CORES = 2


def random_rays(scene, rays: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """float32 origins uniform in the scene's box and unit directions [rays, 3]."""
    lo, hi = scene.bounds
    rs = np.random.default_rng(seed)
    o = rs.uniform(lo + 0.05 * (hi - lo), hi - 0.05 * (hi - lo), (rays, 3)).astype(np.float32)
    d = rs.normal(size=(rays, 3)).astype(np.float32)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return o, d


def embree_rates(tracer: Tracer, scene, rays: int = 1 << 21) -> tuple[float, float]:
    """Raw embreex (closest hit, occlusion) rays/s on the tracer's threads, float32 arrays ready."""
    o, d = random_rays(scene, rays)
    dist = np.full(rays, 0.5 * scene.diagonal, np.float32)
    closest = lambda s: tracer._embree.run(o[s], d[s], output=1)  # noqa: E731
    occluded = lambda s: tracer._embree.run(o[s], d[s], dists=dist[s], query="OCCLUDED")  # noqa: E731
    rates = []
    for fn in (closest, occluded):
        tracer._map(fn, rays)  # warm
        t0 = time.perf_counter()
        tracer._map(fn, rays)
        rates.append(rays / (time.perf_counter() - t0))
    return rates[0], rates[1]


def peak_rss_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2


def scene_row(name: str, res: int, mp: int, n: int) -> dict:
    """Pass 1, radii, pass 2 (with its parts) and the heuristic pass on one scene."""
    scene = get_scene(name, res, res)
    tracer = Tracer(scene)
    closest, occl = embree_rates(tracer, scene)
    t0 = time.perf_counter()
    counts = np.where(indirect_mask(scene, tracer), mp, 0)
    samples = sample_indirect(scene, tracer, counts, seed=1)
    t1 = time.perf_counter()
    disks = Disks.build(samples, scene.epsilon)
    t2 = time.perf_counter()
    rec = reconstruct(scene, tracer, disks, n, seed=1)
    heur = render_ilfr(scene, mp=1, n=16, seed=2, tracer=tracer).metadata
    rays = rec.rays
    return {
        "scene": name, "res": res, "mp": mp, "n": n, "embree_closest_Mrays_s": closest / 1e6,
        "embree_occluded_Mrays_s": occl / 1e6, "pass1_s": t1 - t0, "pass1_Mrays_s": int(counts.sum()) / (t1 - t0) / 1e6,
        "radii_s": t2 - t1, "pass2_s": rec.time_s, "recon_Mrays_s": rays / rec.time_s / 1e6,
        "disk_hits_per_ray": rec.disk_hits / rays, "heuristic_pass_s": heur["time_s"],
        "parts_ns_per_ray_core": {k: v * 1e9 * CORES / rays for k, v in rec.timings.items()},
        "embree_ns_per_ray_core": {"closest hit": 1e9 * CORES / closest, "occlusion": 1e9 * CORES / occl},
    }


def print_rows(rows: list[dict]) -> None:
    """The parts table (ns per reconstruction ray per core) and the per-scene summary."""
    names = [r["scene"] for r in rows]
    print(f"\n{'part (ns / ray / core)':28s}" + "".join(f"{s:>14s}" for s in names))
    for part in TIMED_PARTS:
        print(f"{part:28s}" + "".join(f"{r['parts_ns_per_ray_core'][part]:14.0f}" for r in rows))
    print(f"{'total pass 2':28s}" + "".join(f"{1e3 * CORES / r['recon_Mrays_s']:14.0f}" for r in rows))
    print(f"{'raw Embree closest hit':28s}" + "".join(f"{r['embree_ns_per_ray_core']['closest hit']:14.0f}" for r in rows))
    print(f"{'raw Embree occlusion':28s}" + "".join(f"{r['embree_ns_per_ray_core']['occlusion']:14.0f}" for r in rows))
    for r in rows:
        print(f"{r['scene']} {r['res']}x{r['res']} M_p={r['mp']} N={r['n']}: pass 2 {r['pass2_s']:.1f} s = "
              f"{r['recon_Mrays_s']:.2f} M rays/s ({r['recon_Mrays_s'] / r['embree_closest_Mrays_s']:.1%} of raw Embree "
              f"closest hit {r['embree_closest_Mrays_s']:.2f} M rays/s); pass 1 {r['pass1_s']:.1f} s "
              f"({r['pass1_Mrays_s']:.2f} M samples/s), radii {r['radii_s']:.1f} s; {r['disk_hits_per_ray']:.1f} disk hits/ray; "
              f"heuristic pass (M1=1, N1=16) {r['heuristic_pass_s']:.2f} s")


def memory_row(res: int, mp: int, n: int) -> dict:
    """A full ILFR render at res x res in this process: time and peak RSS."""
    scene = get_scene("cornell_box", res, res)
    t0 = time.perf_counter()
    m = render_ilfr(scene, mp=mp, n=n, seed=1).metadata
    return {"res": res, "mp": mp, "n": n, "time_s": time.perf_counter() - t0, "pass2_s": m["time_pass2_s"],
            "recon_Mrays_s": m["reconstruction_rays"] / m["time_pass2_s"] / 1e6, "peak_rss_GB": peak_rss_gb()}


def scaling_rows(mp: int, scene_name: str = "cornell_box") -> list[dict]:
    """Pass-2 time over P x N: P = 64^2 .. 512^2 at N = 64, and N = 64 .. 1024 at 128^2."""
    grid = [(r, 64) for r in (64, 128, 256, 512)] + [(128, n) for n in (128, 256, 512, 1024)]
    rows = []
    for res, n in grid:
        scene = get_scene(scene_name, res, res)
        tracer = Tracer(scene)
        samples = sample_indirect(scene, tracer, np.where(indirect_mask(scene, tracer), mp, 0), seed=1)
        rec = reconstruct(scene, tracer, Disks.build(samples, scene.epsilon), n, seed=1)
        rows.append({"res": res, "n": n, "rays": rec.rays, "pass2_s": rec.time_s,
                     "ns_per_ray_core": rec.time_s * 1e9 * CORES / rec.rays})
        print(f"  {res:4d}x{res:<4d} N={n:5d}: P x N = {rec.rays:11d} rays, pass 2 {rec.time_s:7.2f} s, "
              f"{rows[-1]['ns_per_ray_core']:6.0f} ns/ray/core", flush=True)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", nargs="+", default=["cornell_box", "boxes_room"])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--n", type=int, default=512)
    ap.add_argument("--mp", type=int, default=4)
    ap.add_argument("--memory", action="store_true", help="peak memory of a 512x512, N = 512 render (subprocess)")
    ap.add_argument("--scaling", action="store_true", help="pass-2 time against P x N")
    ap.add_argument("--memory-child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    if args.memory_child:
        print(json.dumps(memory_row(512, args.mp, 512)))
        return
    warm = get_scene("cornell_box", 16, 16)
    render_ilfr(warm, mp=1, n=4, tracer=Tracer(warm))  # numba caches
    out = {"renders": [scene_row(s, args.res, args.mp, args.n) for s in args.scenes]}
    print_rows(out["renders"])
    if args.memory:
        child = subprocess.run([sys.executable, __file__, "--memory-child", "--mp", str(args.mp)],
                               capture_output=True, text=True, check=True)
        out["memory"] = mem = json.loads(child.stdout.strip().splitlines()[-1])
        print(f"\n512x512 M_p={mem['mp']} N={mem['n']} (Cornell box, full render, fresh process): "
              f"{mem['time_s']:.1f} s, pass 2 {mem['recon_Mrays_s']:.2f} M rays/s, peak RSS {mem['peak_rss_GB']:.2f} GB")
    if args.scaling:
        print(f"\nscaling of pass 2 (Cornell box, M_p={args.mp}):")
        out["scaling"] = scaling_rows(args.mp)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2)


if __name__ == "__main__":
    torch.set_num_threads(CORES)
    main()
