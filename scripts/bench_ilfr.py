#!/usr/bin/env python
"""ILFR reconstruction throughput, peak memory, and the cost of the heuristic pass.

On the built-in Cornell box at 256x256: full renders at M_p = 1 and 8 with
N = 512, reporting reconstruction rays per second (pass 2), the ratio to raw
Embree closest-hit throughput measured in the same run on the same machine
state, peak resident memory, and the time of a heuristic pass (M_1 = 1,
N_1 = 16) as a fraction of the final render. Then the product
I_indirect = A psi / N_s on the reuse matrices of one reconstruction
(M_p = the first --mp, N = --product-n), timed both ways side by side: the
fused numba kernel (ReuseMatrices.apply, which also forms H_p in the same
pass) and torch sparse CSR (ReuseMatrices.apply_torch, one torch.mv per channel).

    python scripts/bench_ilfr.py [--res 256] [--n 512] [--mp 1 8] [--product-n 64]
"""

from __future__ import annotations

import argparse
import json
import resource
import time

import numpy as np
import torch

from reuse_torch.integrators.ilfr import reconstruct, render_ilfr, sample_indirect
from reuse_torch.reuse.disks import Disks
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


def product_timings(scene, tracer: Tracer, mp: int, n: int, repeats: int = 5) -> dict:
    """Median seconds of I = A psi / N_s on one reconstruction's matrices: fused numba kernel vs torch sparse CSR."""
    samples = sample_indirect(scene, tracer, np.full(scene.camera.num_pixels, mp), seed=3)
    mats = reconstruct(scene, tracer, Disks.build(samples, scene.epsilon), n, 3, keep_matrices=True).matrices
    psi = samples.psi

    def median_s(f) -> float:
        f()  # warm (numba compile, torch kernels)
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            f()
            times.append(time.perf_counter() - t0)
        return float(np.median(times))

    t0 = time.perf_counter()
    A = mats.channel_csr()
    build_s = time.perf_counter() - t0
    fused, sparse = mats.apply(psi), mats.apply_torch(psi, A).numpy()
    return {
        "product_mp": mp, "product_n": n, "nnz": mats.nnz, "nnz_per_pixel": mats.nnz / mats.num_pixels,
        "fused_s": median_s(lambda: mats.apply(psi)), "torch_sparse_s": median_s(lambda: mats.apply_torch(psi, A)),
        "torch_csr_build_s": build_s,
        "max_rel_diff": float(np.max(np.abs(sparse - fused) / np.maximum(np.abs(fused), 1e-300))),
    }


def peak_rss_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default="cornell_box")
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--n", type=int, default=512)
    ap.add_argument("--mp", type=int, nargs="+", default=[1, 8])
    ap.add_argument("--product-n", type=int, default=64, help="N of the reconstruction whose matrices are multiplied")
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
    prod = product_timings(scene, tracer, args.mp[0], args.product_n)
    print(f"I = A psi / N_s (M_p={prod['product_mp']}, N={prod['product_n']}, {prod['nnz']} entries, "
          f"{prod['nnz_per_pixel']:.0f} per pixel): fused numba kernel {prod['fused_s'] * 1e3:.1f} ms | "
          f"torch sparse CSR {prod['torch_sparse_s'] * 1e3:.1f} ms "
          f"(+ {prod['torch_csr_build_s'] * 1e3:.1f} ms to build A_c once); max relative difference "
          f"{prod['max_rel_diff']:.1e}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"renders": rows, "product": prod}, f, indent=2)


if __name__ == "__main__":
    torch.set_num_threads(2)
    main()
