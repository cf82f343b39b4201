#!/usr/bin/env python
"""AAF benchmark (README, Method M8): filter throughput, full-render time, path tracing at equal time.

    python scripts/bench_aaf.py [--scene boxes_room] [--sizes 128 256 512] [--radii 5 10] [--ref-spp 256]
                                [--render-sizes 128 256] [--matrix-max 128] [--threads N]

1. The filter alone on the scene's pass-1 G-buffer: the separable filter
   (tap weights, picks, two 1-D passes) and, at the smaller sizes, the
   filter as reuse matrices W plus H_Omega; taps/s = P (T_h + T_v) / time.
2. Full renders: AAF (fixed window, M_p = 1, 4 paths per cached sample) and
   the path tracer at (about) the same time, both against a path-traced
   reference at ``--ref-spp``: where AAF pays off. Measured side by side in
   one process; absolute times on a shared machine are noise, ratios less so.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from reuse_torch import rng
from reuse_torch.integrators import render_aaf, render_path
from reuse_torch.integrators.aaf import dithered_counts, filter_geometry, gbuffer, trace_cached, window_heuristic
from reuse_torch.reuse.aaf_filter import filter_matrix, filter_separable, pick_table, tap_weights
from reuse_torch.scene import builtin_scene
from reuse_torch.tracer import Tracer


def rmse(a, b) -> float:
    return float(np.sqrt(np.mean((np.asarray(a) - np.asarray(b)) ** 2)))


def bench_filter(scene, tracer, radius: int, with_matrix: bool) -> dict:
    """Seconds for the separable filter (and W + H_Omega) at a fixed ``radius``, best of 3."""
    import torch

    gb = gbuffer(scene, tracer, 0)
    samples = trace_cached(scene, tracer, gb, dithered_counts(gb.hit, gb.width, 1.0), np.ones(len(gb.hit), int), 0)
    geom = filter_geometry(gb, np.full(len(gb.hit), radius), 1.0, 2.8)
    psi = torch.from_numpy(samples.psi)
    best = np.inf
    for _ in range(3):
        t0 = time.perf_counter()
        gh, gv = tap_weights(geom, 0), tap_weights(geom, 1)
        picks = pick_table(samples.pixel, gb.width, gb.height, radius, rng.stream_key(0, rng.PASS_AAF))
        filter_separable(psi, gh, gv, picks, gb.width)
        best = min(best, time.perf_counter() - t0)
    out = {"P": len(gb.hit), "radius": radius, "filter_s": best, "taps_per_s": len(gb.hit) * 2 * (2 * radius + 1) / best}
    if with_matrix:
        t0 = time.perf_counter()
        W = filter_matrix(torch.from_numpy(gb.albedo), gh, gv, picks, gb.width, samples.num_samples)
        t1 = time.perf_counter()
        window_heuristic(W, gb.width, gb.height, radius)
        out.update(matrix_s=t1 - t0, heuristic_s=time.perf_counter() - t1, nnz=W.nnz)
    return out


def bench_render(scene, tracer, ref_spp: int) -> dict:
    """AAF and path tracing at about AAF's time, RMSE (full and indirect) against the reference."""
    ref = render_path(scene, ref_spp, seed=1000, tracer=tracer)
    render_aaf(scene, seed=0, tracer=tracer, mode="fixed", paths=1, radius=1, direct_spp=1)  # warm-up
    aaf = render_aaf(scene, seed=0, tracer=tracer, mode="fixed", radius=5, paths=4, direct_spp=4)
    t_aaf = aaf.metadata["time_s"]
    probe = render_path(scene, 2, seed=0, tracer=tracer)
    spp = max(1, int(round(2 * t_aaf / probe.metadata["time_s"])))
    path = render_path(scene, spp, seed=0, tracer=tracer)
    row = {"aaf_s": t_aaf, "path_spp": spp, "path_s": path.metadata["time_s"]}
    for name, r in (("aaf", aaf), ("path", path)):
        row[f"{name}_rmse"] = rmse(r.image, ref.image)
        row[f"{name}_rmse_indirect"] = rmse(r.layers["indirect"], ref.layers["indirect"])
    return row


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default="boxes_room")
    ap.add_argument("--sizes", type=int, nargs="+", default=[128, 256, 512])
    ap.add_argument("--radii", type=int, nargs="+", default=[5, 10])
    ap.add_argument("--ref-spp", type=int, default=256)
    ap.add_argument("--matrix-max", type=int, default=128, help="largest size at which W and H_Omega are timed "
                                                                  "(H_Omega costs O(P R^4))")
    ap.add_argument("--render-sizes", type=int, nargs="+", default=None, help="sizes of the full renders "
                                                                               "(default: --sizes)")
    ap.add_argument("--threads", type=int, default=None, help="torch and numba threads (default: all cores)")
    ap.add_argument("--no-render", action="store_true", help="the filter only")
    args = ap.parse_args()
    if args.threads:
        import numba
        import torch

        torch.set_num_threads(args.threads)
        numba.set_num_threads(args.threads)
    print("| size | R | separable filter (s) | taps/s | W (s) | H_Omega (s) | nnz(W) |\n|---|---|---|---|---|---|---|")
    for size in args.sizes:
        scene = builtin_scene(args.scene, size, size)
        tracer = Tracer(scene)
        for r in args.radii:
            b = bench_filter(scene, tracer, r, size <= args.matrix_max)
            print(f"| {size} | {r} | {b['filter_s']:.3f} | {b['taps_per_s']:.3g} | {b.get('matrix_s', float('nan')):.2f} "
                  f"| {b.get('heuristic_s', float('nan')):.2f} | {b.get('nnz', '-')} |", flush=True)
    if args.no_render:
        return 0
    print("\n| size | AAF time (s) | AAF RMSE / indirect | path spp at equal time | path time (s) | path RMSE / indirect |\n"
          "|---|---|---|---|---|---|")
    for size in args.render_sizes or args.sizes:
        scene = builtin_scene(args.scene, size, size)
        r = bench_render(scene, Tracer(scene), args.ref_spp)
        print(f"| {size} | {r['aaf_s']:.2f} | {r['aaf_rmse']:.4f} / {r['aaf_rmse_indirect']:.4f} | {r['path_spp']} | "
              f"{r['path_s']:.2f} | {r['path_rmse']:.4f} / {r['path_rmse_indirect']:.4f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
