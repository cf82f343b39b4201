#!/usr/bin/env python
"""Tracer wrapper throughput versus raw embreex ``run()`` on the same rays, side by side.

Both sides trace the same random rays (a Cornell-box path-tracing-like mix:
origins inside the box, random directions) against the same Embree scene.
The raw side uses the same thread split the wrapper uses, so the ratio
measures the wrapper's overhead (tensor conversion, hit records), not the
threading. Prints the ratio; the goal is overhead <= 20 %.

    python scripts/bench_tracer.py [--rays 2000000] [--repeats 5]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from reuse_torch.scene import builtin_scene
from reuse_torch.tracer import Tracer


def best_of(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rays", type=int, default=2_000_000)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()

    scene = builtin_scene("cornell_box")
    tracer = Tracer(scene)
    lo, hi = scene.bounds
    rs = np.random.default_rng(0)
    o = torch.from_numpy(rs.uniform(lo + 0.05, hi - 0.05, (args.rays, 3)))
    d = torch.nn.functional.normalize(torch.from_numpy(rs.normal(size=(args.rays, 3))), dim=1)
    o32, d32 = o.numpy().astype(np.float32), d.numpy().astype(np.float32)
    tmax = torch.full((args.rays,), 1.0, dtype=torch.float64)
    t32 = tmax.numpy().astype(np.float32)

    def raw(tr: Tracer, **kw):
        """embreex run() over the wrapper's own thread split: the overhead baseline."""
        return lambda: tr._map(lambda s: tr._embree.run(o32[s], d32[s], **{k: (v[s] if isinstance(v, np.ndarray) else v) for k, v in kw.items()}), len(o32))

    rows = [
        ("closest hit", raw(tracer, output=1), lambda: tracer.intersect(o, d)),
        ("occlusion", raw(tracer, dists=t32, query="OCCLUDED"), lambda: tracer.occluded(o, d, tmax)),
    ]
    print(f"{args.rays:,} rays, Cornell box, {tracer.threads} tracing threads, best of {args.repeats}")
    print(f"{'query':<12} {'raw Mrays/s':>12} {'wrapper Mrays/s':>16} {'overhead':>9}")
    for name, raw_fn, wrapped in rows:
        t_raw, t_wrap = best_of(raw_fn, args.repeats), best_of(wrapped, args.repeats)
        print(f"{name:<12} {args.rays / t_raw / 1e6:>12.2f} {args.rays / t_wrap / 1e6:>16.2f} {t_wrap / t_raw - 1:>8.1%}")
    single = Tracer(scene, threads=1)
    t1 = best_of(raw(single, output=1), args.repeats)
    t2 = best_of(rows[0][1], args.repeats)
    print(f"threading: {t1 / t2:.2f}x over one thread (raw closest hit)")


if __name__ == "__main__":
    main()
