"""How well ILFR pass 2's trace kernel uses two threads, beside two control kernels, in one run.

    python scripts/bench_thread_scaling.py [--scene cornell_box] [--res 256] [--n 64] [--repeats 5]

Pass 2's trace-and-shade phase (camera ray, NEE, reconstruction ray: README,
Method M6, steps 1-3: the parallel trace kernel and the numpy steps of its
block) keeps both cores less busy than the disk query does (README, Method
M13). This bench tells the code's share from the machine's: the phase, over
every pixel with N rays each, and each control runs on 1 and on 2 threads,
alternated ``--repeats`` times. The table gives the median wall times, and
the medians over the runs of each run's 2-thread / 1-thread ratio of wall time
and of CPU time (all threads); 0.5 wall and 1.0 CPU is perfect scaling. The
controls:

- ``compute``: eight independent multiply-add chains per work item, no memory
  traffic: how the cores scale when nothing is shared;
- ``dependent loads``: each work item follows its own chain through a random
  cyclic permutation of 2^23 indices (64 MB), every load's address the value of
  the last, as a tree walk's are: how the cores scale when both wait on memory.

A CPU ratio above 1 means more CPU time for the same work: the threads slowed
each other down, or a thread spun while it waited (numba's OpenMP threads spin
for a while at the end of each parallel loop, and the trace phase's serial numpy
steps leave the second thread waiting), so it does not by itself tell the two apart.
"""

from __future__ import annotations

import argparse

import numba
import numpy as np

from reuse_torch import rng
from reuse_torch.integrators import ilfr_pass2
from reuse_torch.scene import get_scene
from reuse_torch.tracer import Tracer

from bench_ilfr import Timer  # scripts/ is on sys.path


@numba.njit(parallel=True, cache=True)
def compute_kernel(steps: int, out: np.ndarray) -> None:
    """out[b] = eight multiply-add chains of ``steps`` steps each, per work item b (no memory traffic)."""
    for b in numba.prange(out.shape[0]):
        a0 = a1 = a2 = a3 = a4 = a5 = a6 = a7 = 1.0 + b
        for _ in range(steps):
            a0, a1, a2, a3 = a0 * 0.9999999 + 1e-9, a1 * 0.9999998 + 1e-9, a2 * 0.9999997 + 1e-9, a3 * 0.9999996 + 1e-9
            a4, a5, a6, a7 = a4 * 0.9999995 + 1e-9, a5 * 0.9999994 + 1e-9, a6 * 0.9999993 + 1e-9, a7 * 0.9999992 + 1e-9
        out[b] = a0 + a1 + a2 + a3 + a4 + a5 + a6 + a7


@numba.njit(cache=True)
def _chase(perm: np.ndarray, j: int, steps: int) -> int:
    """Where the chain j -> perm[j] is after ``steps`` loads (j int64: numba types a prange index unsigned, and
    unsigned with signed makes float64)."""
    for _ in range(steps):
        j = perm[j]
    return j


@numba.njit(parallel=True, cache=True)
def dependent_load_kernel(perm: np.ndarray, steps: int, out: np.ndarray) -> None:
    """out[b] = where work item b's chain j -> perm[j], started at b, is after ``steps`` loads."""
    for b in numba.prange(out.shape[0]):
        out[b] = _chase(perm, np.int64(b), steps)


def cyclic_permutation(n: int, seed: int = 0) -> np.ndarray:
    """perm [n] int64: one cycle through all n indices, in a random order (each index points at the next)."""
    order = np.random.default_rng(seed).permutation(n)
    perm = np.empty(n, np.int64)
    perm[order] = np.roll(order, -1)
    return perm


def kernels(scene_name: str, res: int, n: int) -> dict:
    """{name: a function that runs the kernel once} for the trace kernel (every pixel, n rays each) and the controls."""
    scene = get_scene(scene_name, res, res)
    tracer = Tracer(scene)
    key = rng.stream_key(0, rng.PASS_RECONSTRUCT)
    P = scene.camera.num_pixels
    blocks = np.array_split(np.arange(P), max(1, P * n // ilfr_pass2.RAYS_PER_BLOCK))  # pass 2's block size
    perm, out, ends = cyclic_permutation(1 << 23), np.zeros(64), np.zeros(64, np.int64)

    workspace = ilfr_pass2._Workspace(max(len(b) for b in blocks) * n)  # as reconstruct: no fresh pages per block

    def trace():
        for pixels in blocks:
            ilfr_pass2._trace_block(scene, tracer, pixels, n, key, ilfr_pass2._Clock(), workspace=workspace)

    return {"trace and shade": trace, "compute": lambda: compute_kernel(3_000_000, out),
            "dependent loads": lambda: dependent_load_kernel(perm, 60_000, ends)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", default="cornell_box")
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--n", type=int, default=64, help="reconstruction rays per pixel")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    runs = kernels(args.scene, args.res, args.n)
    threads = numba.get_num_threads()
    times: dict = {}
    for fn in runs.values():  # compile and warm up
        fn()
    for _ in range(args.repeats):
        for name, fn in runs.items():
            for th in (1, threads):
                numba.set_num_threads(th)
                with Timer() as t:
                    fn()
                times.setdefault((name, th), []).append((t.wall, t.cpu))
    numba.set_num_threads(threads)
    print(f"{args.scene} {args.res}x{args.res}, N = {args.n}; medians of {args.repeats} alternated runs")
    print(f"| kernel | wall 1T s | wall {threads}T s | wall ratio | CPU ratio | wall ratios of the runs |")
    print("|---|---|---|---|---|---|")
    for name in runs:
        one, many = np.array(times[(name, 1)]), np.array(times[(name, threads)])
        ratio = many / one  # [repeats, (wall, CPU)]: each run against the 1-thread run next to it
        per_run = ", ".join(f"{r:.2f}" for r in ratio[:, 0])
        print(f"| {name} | {np.median(one[:, 0]):.2f} | {np.median(many[:, 0]):.2f} | {np.median(ratio[:, 0]):.2f} "
              f"| {np.median(ratio[:, 1]):.2f} | {per_run} |")


if __name__ == "__main__":
    main()
