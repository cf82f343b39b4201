"""Benchmark of the ILFR pass-2 disk query (README, Method M13: the query's measured speed).

Prints rays/s of the numba BVH query on a synthetic Cornell-like room, and
its speed-up over the brute-force oracle measured in the same run on a small
subset.

    .venv/bin/python scripts/bench_disk_query.py [num_disks] [num_rays]

The room and the oracle are the tests' own (tests/synthetic.py,
tests/oracles.py): the benchmark times exactly the inputs the tests check,
and neither belongs in the library.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository root, for tests/

from reuse_torch.reuse.bvh import build_disk_bvh  # noqa: E402
from reuse_torch.reuse.disk_query import query_disks  # noqa: E402
from reuse_torch.reuse.radii import compute_radii  # noqa: E402
from tests.oracles import query_disks_bruteforce  # noqa: E402
from tests.synthetic import cornell_like_points, cornell_like_samples, cosine_directions  # noqa: E402

#: the hit threshold of a unit room, as a scene of diagonal 1.7 would scale it
EPS = 1e-3 * math.sqrt(3.0) / 1.7


def cornell_like_rays(num_rays: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Reconstruction rays in the room: origins on the visible walls [R, 3], cosine directions [R, 3]."""
    rng = np.random.default_rng(seed + 1)
    x, nx = cornell_like_points(num_rays, rng, EPS)
    return x, cosine_directions(nx, rng)


def benchmark_query(num_disks: int = 65536, num_rays: int = 1 << 20, seed: int = 0) -> dict:
    """Time the pass-2 query on the Cornell-like room; prints and returns rays/s and counters."""
    h, n, o = cornell_like_samples(num_disks, seed)
    t0 = time.perf_counter()
    radii = compute_radii(h, n, o, EPS)
    t_radii = time.perf_counter() - t0
    t0 = time.perf_counter()
    bvh = build_disk_bvh(h, n, radii)
    t_build = time.perf_counter() - t0
    x, w = cornell_like_rays(num_rays, seed)
    query_disks(bvh, x[:1024], w[:1024], EPS)  # warm the numba cache
    t0 = time.perf_counter()
    res = query_disks(bvh, x, w, EPS)
    t_query = time.perf_counter() - t0
    stats = {
        "num_disks": num_disks, "num_rays": num_rays,
        "rays_per_s": num_rays / t_query,
        "radii_s": t_radii, "build_s": t_build, "query_s": t_query,
        "hits_per_ray": res.total_hits / num_rays,
        "culled_per_ray": float(res.num_culled.mean()),
        "entries_per_ray": len(res.weight) / num_rays,
        "unsupported_frac": res.num_unsupported / num_rays,
        "retried": res.num_retried,
    }
    print(" ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in stats.items()))
    return stats


def speedup_over_bruteforce(num_disks: int, num_rays: int = 200, seed: int = 0) -> float:
    """Ratio of per-ray times, brute force / BVH, on the same rays (results checked equal)."""
    h, n, o = cornell_like_samples(num_disks, seed)
    radii = compute_radii(h, n, o, EPS)
    bvh = build_disk_bvh(h, n, radii)
    x, w = cornell_like_rays(num_rays, seed)
    query_disks(bvh, x, w, EPS)
    t0 = time.perf_counter()
    fast = query_disks(bvh, x, w, EPS)
    t_fast = time.perf_counter() - t0
    t0 = time.perf_counter()
    slow = query_disks_bruteforce(h, n, radii, x, w, EPS)
    t_slow = time.perf_counter() - t0
    assert np.array_equal(fast.ray_ptr, slow.ray_ptr) and np.array_equal(fast.disk_idx, slow.disk_idx)
    return t_slow / t_fast


if __name__ == "__main__":
    num_disks = int(sys.argv[1]) if len(sys.argv) > 1 else 65536
    num_rays = int(sys.argv[2]) if len(sys.argv) > 2 else 1 << 20
    benchmark_query(num_disks, num_rays)
    print(f"speed-up over brute force ({num_disks} disks, 200 rays): {speedup_over_bruteforce(num_disks):.0f}x")
