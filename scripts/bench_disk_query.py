"""Benchmark of the ILFR pass-2 disk query (design.md, "Measured on this kind of machine").

Prints rays/s of the numba BVH query on a Cornell-like room, and its speed-up
over the brute-force reference measured in the same run on a small subset.

    .venv/bin/python scripts/bench_disk_query.py [num_disks] [num_rays]
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np

from reuse_torch.reuse.disk_query import (
    benchmark_query,
    build_disk_bvh,
    cornell_like_points,
    cornell_like_samples,
    cosine_directions,
    query_disks,
    query_disks_bruteforce,
)
from reuse_torch.reuse.disks import compute_radii


def speedup_over_bruteforce(num_disks: int, num_rays: int = 200, seed: int = 0) -> float:
    """Ratio of per-ray times, brute force / BVH, on the same rays (results checked equal)."""
    eps = 1e-3 * math.sqrt(3.0) / 1.7
    h, n, o = cornell_like_samples(num_disks, seed)
    radii = compute_radii(h, n, o, eps)
    bvh = build_disk_bvh(h, n, radii)
    rng = np.random.default_rng(seed + 1)
    x, nx = cornell_like_points(num_rays, rng, eps)
    w = cosine_directions(nx, rng)
    query_disks(bvh, x, w, eps)
    t0 = time.perf_counter()
    fast = query_disks(bvh, x, w, eps)
    t_fast = time.perf_counter() - t0
    t0 = time.perf_counter()
    slow = query_disks_bruteforce(h, n, radii, x, w, eps)
    t_slow = time.perf_counter() - t0
    assert np.array_equal(fast.ray_ptr, slow.ray_ptr) and np.array_equal(fast.disk_idx, slow.disk_idx)
    return t_slow / t_fast


if __name__ == "__main__":
    num_disks = int(sys.argv[1]) if len(sys.argv) > 1 else 65536
    num_rays = int(sys.argv[2]) if len(sys.argv) > 2 else 1 << 20
    benchmark_query(num_disks, num_rays)
    print(f"speed-up over brute force ({num_disks} disks, 200 rays): {speedup_over_bruteforce(num_disks):.0f}x")
