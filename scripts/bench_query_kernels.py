"""Two builds of the native disk query on one captured pass-2 block, alternated in one process (README, Method M13).

    python scripts/bench_query_kernels.py OLD [NEW] [--scenes cornell_box boxes_room] [--res 256] [--n 512]
                                          [--mp 4] [--block 1] [--reps 30]

OLD and NEW name a version of ``reuse/native/disk_walk.c``: a path to a C
file, or a git revision of this repository (its ``disk_walk.c``); NEW defaults
to the package's own source. Per scene, pass 1 (M_p, seed 1) and pass 2 (N
rays per pixel, seed 1) run until pass 2 folds block ``--block`` (0-based; the
last one if there are fewer), whose rays, bands and coherent order are kept.
Then the block's query (:func:`reuse_torch.reuse.pixel_fold.query_rays`, both
threads) runs ``--reps`` times with each build's kernels, the order flipped
every time, so a drift of the machine's speed falls on both alike. Every run's
rows (entries, weights, counts, hits per ray) must equal the first OLD run's
bit for bit, else the script stops naming the scene: a speed change must not
change the answer.

Printed per scene: the mean time of each build and the ratio NEW / OLD as the
median, the mean log ratio +- its standard error and z (a change is resolved
at |z| >= 2). This is the instrument behind the "captured block" figures of
README M13 and results/README.md; a whole pass 2 is what
``scripts/bench_revisions.py`` pairs.
"""

from __future__ import annotations

import argparse
import ctypes
import inspect
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from reuse_torch import native
from reuse_torch.integrators import ilfr, ilfr_pass2
from reuse_torch.reuse import pixel_fold
from reuse_torch.reuse.disks import Disks
from reuse_torch.reuse.wide_bvh import WALK_FN, WALK_LEAVES_FN, WALK_QUERY_FN, WALK_SCAN_FN
from reuse_torch.scene import get_scene
from reuse_torch.stats import mean_se
from reuse_torch.tracer import Tracer

REPO = Path(__file__).resolve().parents[1]
SOURCE = native.SOURCE_DIR / "disk_walk.c"
#: the walk record's kernel slots and the C symbols that fill them
KERNELS = {WALK_FN: "disk_walk4", WALK_QUERY_FN: "disk_query4", WALK_LEAVES_FN: "disk_leaves",
           WALK_SCAN_FN: "disk_query4_scan"}
_FOLD_PARAMETERS = inspect.signature(pixel_fold.fold_kernel).parameters


def kernel_source(spec: str, into: Path) -> Path:
    """``spec`` as a C file: itself if it is a file, else ``disk_walk.c`` at git revision ``spec``."""
    if Path(spec).is_file():
        return Path(spec)
    rel = SOURCE.relative_to(REPO).as_posix()
    shown = subprocess.run(["git", "-C", str(REPO), "show", f"{spec}:{rel}"], capture_output=True, text=True)
    if shown.returncode != 0:
        sys.exit(f"bench_query_kernels: {spec!r} is neither a C file nor a git revision holding {rel}: "
                 f"{shown.stderr.strip()}")
    out = into / f"disk_walk_{len(list(into.iterdir()))}.c"
    out.write_text(shown.stdout)
    return out


def build(source: Path) -> tuple[ctypes.CDLL, np.ndarray]:
    """``source`` compiled as the package compiles its own (:func:`reuse_torch.native.compile_source`): the library
    (kept alive by the caller) and its kernels' addresses in the order of :data:`KERNELS`."""
    try:
        lib = ctypes.CDLL(str(native.compile_source(source)))
    except (OSError, RuntimeError, subprocess.SubprocessError) as e:
        sys.exit(f"bench_query_kernels: {source} does not build: {e}")
    return lib, np.array([ctypes.cast(getattr(lib, s), ctypes.c_void_p).value for s in KERNELS.values()], np.int64)


class _Captured(Exception):
    """Raised from inside pass 2 once the wanted block is kept: the rest of pass 2 is not needed."""


def capture_block(scene_name: str, res: int, mp: int, n: int, block: int) -> dict:
    """fold_kernel's arguments (by name) for pass-2 block ``block`` of the scene (the last block if fewer)."""
    scene = get_scene(scene_name, res, res)
    tracer = Tracer(scene)
    samples = ilfr.sample_indirect(scene, tracer, np.where(ilfr.indirect_mask(scene, tracer), mp, 0), seed=1)
    disks = Disks.build(samples, scene.epsilon)
    kept, calls, fold = {}, [0], ilfr_pass2.fold_kernel

    def keep(*args):
        kept.clear()
        kept.update({k: v.copy() if isinstance(v, np.ndarray) else v for k, v in zip(_FOLD_PARAMETERS, args)})
        calls[0] += 1
        if calls[0] > block:
            raise _Captured
        return fold(*args)

    ilfr_pass2.fold_kernel = keep
    try:
        ilfr.reconstruct(scene, tracer, disks, n, seed=1)
    except _Captured:
        pass
    finally:
        ilfr_pass2.fold_kernel = fold
    if not kept or not kept["has_disks"]:
        sys.exit(f"bench_query_kernels: {scene_name}: pass 2 folded no block with disks")
    return kept


def compare(scene_name: str, b: dict, kernels: dict, reps: int) -> None:
    """The block's query with each build's kernels, alternated ``reps`` times; rows checked against OLD's first."""
    order = pixel_fold.block_order(b["orig"], b["dirs"], b["band"], b["cast"], b["ray_hits"], b["threads"],
                                   b["order_box"])
    rows = [b["ent_disk"], b["ent_w"], b["ent_n"], b["ray_hits"]]
    walk, slots = b["bvh"].walk, list(KERNELS)

    def run(which: str) -> float:
        walk[slots] = kernels[which]
        for r in rows:
            r[:] = 0
        t = time.perf_counter()
        pixel_fold.query_rays(b["bvh"], b["orig"], b["dirs"], b["band"], order, *rows, b["threads"])
        return time.perf_counter() - t

    run("old")
    reference = [r.copy() for r in rows]
    times = {"old": [], "new": []}
    for i in range(reps + 1):  # the first round warms both builds and is not counted
        for which in ("old", "new") if i % 2 == 0 else ("new", "old"):
            spent = run(which)
            if not all(np.array_equal(r, ref) for r, ref in zip(rows, reference)):
                sys.exit(f"bench_query_kernels: {scene_name}: the {which} build's rows differ from the old build's")
            if i > 0:
                times[which].append(spent)
    ratios = np.array(times["new"]) / np.array(times["old"])
    log = mean_se(np.log(ratios))
    print(f"{scene_name}: {int(b['cast'].sum())} rays queried; old {np.mean(times['old']) * 1e3:.1f} ms, "
          f"new {np.mean(times['new']) * 1e3:.1f} ms; new / old x{np.median(ratios):.3f} "
          f"(mean log ratio {log.value:+.4f} +- {log.se:.4f}, z = {log.z:+.1f}, {reps} alternations); rows equal",
          flush=True)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("old", help="a C file or a git revision (its reuse/native/disk_walk.c)")
    ap.add_argument("new", nargs="?", default=str(SOURCE), help="a C file or a git revision (default: the package's)")
    ap.add_argument("--scenes", nargs="+", default=["cornell_box", "boxes_room"])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--n", type=int, default=512)
    ap.add_argument("--mp", type=int, default=4)
    ap.add_argument("--block", type=int, default=1, help="which pass-2 block to capture, 0-based (default 1)")
    ap.add_argument("--reps", type=int, default=30)
    args = ap.parse_args(argv)
    if args.reps < 2 or args.block < 0 or min(args.res, args.n, args.mp) < 1:
        ap.error("--reps must be >= 2, --block >= 0, and --res, --n, --mp >= 1")
    with tempfile.TemporaryDirectory() as tmp:
        into = Path(tmp)
        libs, kernels = [], {}
        for which, spec in (("old", args.old), ("new", args.new)):
            lib, kernels[which] = build(kernel_source(spec, into))
            libs.append(lib)  # the kernels run from these libraries: keep them loaded
        print(f"old: {args.old}; new: {args.new}", flush=True)
        for scene_name in args.scenes:
            compare(scene_name, capture_block(scene_name, args.res, args.mp, args.n, args.block), kernels, args.reps)


if __name__ == "__main__":
    main()
