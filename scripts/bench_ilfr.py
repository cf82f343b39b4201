#!/usr/bin/env python
"""ILFR throughput: the parts of a reconstruction ray beside raw Embree, peak memory, and scaling.

Everything is measured in one run, on one machine state (README, Method M13):

1. raw Embree (embreex, both threads) closest-hit and occlusion rays/s on
   random rays inside the scene, before and after each scene's pass 2, and a
   burst of raw closest hits after every block of pass 2 (:class:`EmbreeBetweenBlocks`,
   its time taken out of pass 2's): pass 2's cost in raw closest hits per ray
   against the bursts' mean (the reference measured side by side with pass 2, so a
   change of the machine's speed during the run moves both; before and after
   alone it drifted by up to 17 % within one run) and the rate that cost gives at the
   issue's reference of 0.2 us per closest hit per core (goal: 1.5 M rays/s);
2. per scene (default: the Cornell box and ``boxes_room`` at 256x256,
   M_p = 4, N = 512): pass 1, radii, pass 2 and the heuristic pass (M_1 = 1,
   N_1 = 16, mask + pass 1 + radii + reconstruction) timed; pass 2 in
   reconstruction rays/s and as a fraction of raw Embree; the parts of one
   reconstruction ray (``Reconstruction.timings``) in ns per ray per core,
   i.e. wall time x cores / rays, with the fused trace kernel's share split
   into its steps (camera ray and primary hit, shading at x, NEE shadow ray,
   scene ray, BSDF-sampled light) by timing it stopped after each step;
   and the disk query two ways side by side: pass 2 at N / 4 with the native
   kernels (the 4-wide AVX walk and query steps 2-5 in C) and with their numba
   twins, alternated twice (images checked equal), as the ratio of their CPU times;
3. ``--memory``: peak resident memory of a full ILFR render at 512x512,
   N = ``--memory-n`` (512; run in a fresh process, so earlier renders do not count);
4. ``--scaling``: pass-2 time against P x N, P from 64x64 to 512x512 at
   N = 64 and N from 64 to 1024 at 128x128, as ns per ray per core (linear
   scaling: a flat column), the grid timed twice in turn, fastest counts.

    python scripts/bench_ilfr.py [--scenes cornell_box boxes_room] [--res 256] [--n 512] [--mp 4]
                                 [--memory] [--scaling] [--json out.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import resource
import subprocess
import sys
import time

import numpy as np
import torch

from reuse_torch import native, rng
from reuse_torch.integrators import ilfr_pass2, pass2_kernel
from reuse_torch.integrators.ilfr import indirect_mask, reconstruct, render_ilfr, sample_indirect
from reuse_torch.reuse.bvh import without_native_walk
from reuse_torch.reuse.disks import Disks
from reuse_torch.reuse.wide_bvh import WALK_FN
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


class Timer:
    """Wall and process CPU seconds (all threads) of a ``with`` block: ``.wall``, ``.cpu``."""

    def __enter__(self):
        self.t = (time.perf_counter(), time.process_time())
        return self

    def __exit__(self, *exc):
        self.wall, self.cpu = time.perf_counter() - self.t[0], time.process_time() - self.t[1]


def embree_rates(tracer: Tracer, scene, rays: int = 1 << 21) -> dict:
    """Raw embreex closest-hit and occlusion costs on the tracer's threads, float32 arrays ready.

    Returns {query: (wall ns x cores / ray, CPU ns / ray)}.
    """
    o, d = random_rays(scene, rays)
    dist = np.full(rays, 0.5 * scene.diagonal, np.float32)
    closest = lambda s: tracer._embree.run(o[s], d[s], output=1)  # noqa: E731
    occluded = lambda s: tracer._embree.run(o[s], d[s], dists=dist[s], query="OCCLUDED")  # noqa: E731
    out = {}
    for name, fn in (("closest hit", closest), ("occlusion", occluded)):
        tracer._map(fn, rays)  # warm
        with Timer() as t:
            tracer._map(fn, rays)
        out[name] = (t.wall * 1e9 * CORES / rays, t.cpu * 1e9 / rays)
    return out


class EmbreeBetweenBlocks:
    """A ``progress`` for :func:`reconstruct` that times a burst of ``rays`` raw closest hits after every block.

    Pass 2 reports each finished block to its progress; here that runs the
    burst (random rays in the scene, both threads, as :func:`embree_rates`), so
    the raw Embree rate is sampled through the whole of pass 2 on the machine
    state pass 2 ran in. ``wall``, ``cpu``: the bursts' seconds (to take out of
    pass 2's time and its bookkeeping part), ``hits``: their rays.
    """

    def __init__(self, tracer: Tracer, scene, rays: int = 1 << 18):
        o, d = random_rays(scene, rays, seed=1)
        self._burst = lambda s: tracer._embree.run(o[s], d[s], output=1)
        self._map, self._rays = tracer._map, rays
        self._map(self._burst, rays)  # warm
        self.wall = self.cpu = 0.0
        self.hits = 0

    def update(self, work: float) -> None:
        with Timer() as t:
            self._map(self._burst, self._rays)
        self.wall, self.cpu, self.hits = self.wall + t.wall, self.cpu + t.cpu, self.hits + self._rays

    def closest_ns(self) -> tuple[float, float]:
        """The bursts' raw closest hit: (wall ns x cores, CPU ns) per ray."""
        return self.wall * 1e9 * CORES / self.hits, self.cpu * 1e9 / self.hits


#: issue 9's reference cost of one raw Embree closest hit, wall ns per core, and its pass-2 goal, M rays/s on 2 cores
REFERENCE_CLOSEST_NS, GOAL_M_RAYS = 200.0, 1.5


def closest_hits_per_ray(pass2_ns: float, closest_ns: tuple[float, ...]) -> float:
    """Pass 2's cost in raw closest hits: its wall ns per ray per core over the mean raw closest hit's (same units),
    the raw rate measured around pass 2 (before and after), so a machine that changes speed meanwhile moves both."""
    return pass2_ns / float(np.mean(closest_ns))


def rate_at_reference(hits_per_ray: float, closest_ns: float = REFERENCE_CLOSEST_NS, cores: int = CORES) -> float:
    """M rays/s on ``cores`` cores of a pass 2 that costs ``hits_per_ray`` raw closest hits of ``closest_ns`` each."""
    return cores / (hits_per_ray * closest_ns * 1e-9) / 1e6


#: the steps of :mod:`reuse_torch.integrators.pass2_kernel`, in order
TRACE_STEPS = ("camera ray + primary hit", "shading at x", "NEE shadow ray", "scene ray", "BSDF-sampled light")


def trace_step_costs(scene, tracer, n: int, rays: int = 1 << 18, reps: int = 3) -> dict:
    """CPU ns per ray of each step of the fused pass-2 trace kernel: {step: ns}.

    The kernel runs on ``rays`` rays of pixels spread evenly over the image,
    stopped after step 1, 2, ..., 5 (its ``steps`` argument), the five
    variants alternated ``reps`` times (fastest of each counts); a step's
    cost is the difference to the variant before it.
    """
    P = scene.camera.num_pixels
    pixels = np.arange(0, P, max(1, P // max(1, rays // n)))
    key = rng.stream_key(1, rng.PASS_RECONSTRUCT)
    best = np.full(pass2_kernel.ALL_STEPS + 1, np.inf)
    best[0] = 0.0
    workspace = ilfr_pass2._Workspace(len(pixels) * n)  # as in reconstruct: no fresh pages in the timed runs
    for _ in range(reps):
        for k in range(1, pass2_kernel.ALL_STEPS + 1):
            c0 = time.process_time()
            ilfr_pass2._trace_block(scene, tracer, pixels, n, key, ilfr_pass2._Clock(), steps=k, workspace=workspace)
            best[k] = min(best[k], time.process_time() - c0)
    ns = np.diff(best) * 1e9 / (len(pixels) * n)
    return dict(zip(TRACE_STEPS, ns.tolist()))


def peak_rss_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2


def walk_ab(scene, tracer, disks: Disks, n: int, reps: int = 2) -> dict:
    """Pass 2 with the native disk query kernels and with their numba twins, alternated: CPU s of each (fastest) and
    the ratios.

    Both must give the same image (README, Method M13); ``native`` is False
    when the native walk did not build here (then there is nothing to compare).
    """
    if disks.bvh.walk[WALK_FN] == 0:
        return {"native": False}
    twin = dataclasses.replace(disks, bvh=without_native_walk(disks.bvh))
    cpu = {"native": [], "numba": []}
    part = {"native": [], "numba": []}
    images = {}
    for _ in range(reps):
        for key, d in (("native", disks), ("numba", twin)):
            with Timer() as t:
                rec = reconstruct(scene, tracer, d, n, seed=1)
            cpu[key].append(t.cpu)
            part[key].append(rec.timings["disk query + fold"][1])
            images[key] = rec.terms.indirect
    if not np.array_equal(images["native"], images["numba"]):
        raise AssertionError("the native and the numba disk walk gave different images")
    best = {k: min(v) for k, v in cpu.items()}
    best_part = {k: min(v) for k, v in part.items()}
    return {"native": True, "n": n, "pass2_cpu_s": best, "query_fold_cpu_s": best_part,
            "pass2_ratio": best["native"] / best["numba"], "query_fold_ratio": best_part["native"] / best_part["numba"]}


def scene_row(name: str, res: int, mp: int, n: int) -> dict:
    """Pass 1, radii, pass 2 (with its parts) and the heuristic pass on one scene.

    Costs are per ray per core two ways: wall time x cores (this run, on a
    machine maybe shared) and process CPU time (all threads), which a busy
    machine inflates less; rays/s "on 2 cores" is 2 / (CPU s per ray).
    """
    scene = get_scene(name, res, res)
    tracer = Tracer(scene)
    embree = embree_rates(tracer, scene)
    with Timer() as t1:
        counts = np.where(indirect_mask(scene, tracer), mp, 0)
        samples = sample_indirect(scene, tracer, counts, seed=1)
    with Timer() as t2:
        disks = Disks.build(samples, scene.epsilon)
    between = EmbreeBetweenBlocks(tracer, scene)
    with Timer() as t3:
        rec = reconstruct(scene, tracer, disks, n, seed=1, progress=between)
    t3.wall, t3.cpu = t3.wall - between.wall, t3.cpu - between.cpu  # pass 2 alone
    rec.timings["bookkeeping"] = (rec.timings["bookkeeping"][0] - between.wall,
                                  rec.timings["bookkeeping"][1] - between.cpu)
    embree_after = embree_rates(tracer, scene)  # the raw rate on both sides of pass 2
    with Timer() as th:
        render_ilfr(scene, mp=1, n=16, seed=2, tracer=tracer)
    rays, M = rec.rays, int(counts.sum())
    parts = {k: (v[0] * 1e9 * CORES / rays, v[1] * 1e9 / rays) for k, v in getattr(rec, "timings", {}).items()}
    return {
        "scene": name, "res": res, "mp": mp, "n": n, "rays": rays, "embree_ns": embree, "parts_ns": parts,
        "embree_after_ns": embree_after,
        "embree_between_ns": between.closest_ns(),
        "closest_hits_per_ray": closest_hits_per_ray(t3.wall * 1e9 * CORES / rays, (between.closest_ns()[0],)),
        "closest_hits_per_ray_around": closest_hits_per_ray(t3.wall * 1e9 * CORES / rays, (
            embree["closest hit"][0], embree_after["closest hit"][0])),
        "trace_steps_cpu_ns": trace_step_costs(scene, tracer, n),
        "pass2_ns": (t3.wall * 1e9 * CORES / rays, t3.cpu * 1e9 / rays),
        "pass2_s": t3.wall, "recon_Mrays_s_wall": rays / t3.wall / 1e6, "recon_Mrays_s_cpu": CORES * rays / t3.cpu / 1e6,
        "pass1_s": t1.wall, "pass1_Msamples_s_cpu": CORES * M / t1.cpu / 1e6, "radii_s": t2.wall,
        "radii_Mdisks_s_cpu": CORES * M / t2.cpu / 1e6, "heuristic_s": th.wall,
        "heuristic_cpu_s": th.cpu, "disk_hits_per_ray": rec.disk_hits / rays,
        "walk_ab": walk_ab(scene, tracer, disks, max(1, n // 4)),
    }


def print_rows(rows: list[dict]) -> None:
    """The parts table (ns per reconstruction ray per core: wall x cores | CPU) and the per-scene summary."""
    print(f"\n{'ns / ray / core (wall x 2 | CPU)':34s}" + "".join(f"{r['scene']:>20s}" for r in rows))
    cell = lambda v: f"{v[0]:11.0f} |{v[1]:7.0f}"  # noqa: E731
    for part in rows[0]["parts_ns"]:
        print(f"{part:34s}" + "".join(cell(r["parts_ns"][part]) for r in rows))
    print(f"{'total pass 2':34s}" + "".join(cell(r["pass2_ns"]) for r in rows))
    print(f"{'  trace and shade, by step (CPU)':34s}")
    for step in TRACE_STEPS:
        print(f"{'    ' + step:34s}" + "".join(f"{'':11s} |{r['trace_steps_cpu_ns'][step]:7.0f}" for r in rows))
    for q in ("closest hit", "occlusion"):
        print(f"{'raw Embree ' + q:34s}" + "".join(cell(r["embree_ns"][q]) for r in rows))
    for r in rows:
        closest = r["embree_ns"]["closest hit"][1]
        print(f"{r['scene']} {r['res']}x{r['res']} M_p={r['mp']} N={r['n']}: pass 2 {r['pass2_s']:.1f} s wall = "
              f"{r['recon_Mrays_s_wall']:.2f} M rays/s wall, {r['recon_Mrays_s_cpu']:.2f} M rays/s on 2 cores by CPU time "
              f"({closest / r['pass2_ns'][1]:.1%} of raw Embree closest hit); pass 1 {r['pass1_s']:.1f} s "
              f"({r['pass1_Msamples_s_cpu']:.2f} M samples/s by CPU), radii {r['radii_s']:.1f} s "
              f"({r['radii_Mdisks_s_cpu']:.2f} M disks/s by CPU); {r['disk_hits_per_ray']:.1f} disk hits/ray; "
              f"heuristic pass (M1=1, N1=16) {r['heuristic_s']:.1f} s wall, {r['heuristic_cpu_s']:.1f} s CPU")
        before, after, hits = r["embree_ns"]["closest hit"][0], r["embree_after_ns"]["closest hit"][0], \
            r["closest_hits_per_ray"]
        print(f"  pass 2 = {hits:.2f} raw closest hits per ray (wall per core; a raw closest hit "
              f"{r['embree_between_ns'][0]:.0f} ns between pass 2's blocks, {before:.0f} ns before pass 2, "
              f"{after:.0f} ns after, {r['closest_hits_per_ray_around']:.2f} hits per ray against those two); "
              f"at the issue's reference of {REFERENCE_CLOSEST_NS:.0f} ns per closest hit per core: "
              f"{rate_at_reference(hits):.2f} M rays/s (goal {GOAL_M_RAYS})")
        ab = r["walk_ab"]
        if not ab["native"]:
            print(f"  disk walk: the numba walk (the native one did not build here, or {native.ENV_SWITCH}=0)")
            continue
        print(f"  disk query, side by side at N={ab['n']} (fastest of 2 each, same image): native (4-wide AVX walk, "
              f"steps 2-5 in C) / numba twins "
              f"= x{ab['pass2_ratio']:.2f} pass-2 CPU ({ab['pass2_cpu_s']['native']:.1f} / "
              f"{ab['pass2_cpu_s']['numba']:.1f} s), x{ab['query_fold_ratio']:.2f} disk query + fold CPU")


def memory_row(res: int, mp: int, n: int) -> dict:
    """A full ILFR render at res x res in this process: time and peak RSS."""
    scene = get_scene("cornell_box", res, res)
    with Timer() as t:
        m = render_ilfr(scene, mp=mp, n=n, seed=1).metadata
    return {"res": res, "mp": mp, "n": n, "time_s": t.wall, "cpu_s": t.cpu, "pass2_s": m["time_pass2_s"],
            "peak_rss_GB": peak_rss_gb()}


def scaling_rows(mp: int, scene_name: str = "cornell_box", repeats: int = 2) -> list[dict]:
    """Pass-2 time over P x N: P = 64^2 .. 512^2 at N = 64, and N = 64 .. 1024 at 128^2.

    Every point's disks are built first; then the whole grid is timed
    ``repeats`` times in turn and each point keeps its fastest run, so that a
    slow phase of the machine does not fall on one part of the grid.
    """
    grid = [(r, 64) for r in (64, 128, 256, 512)] + [(128, n) for n in (128, 256, 512, 1024)]
    points = []
    for res, n in grid:
        scene = get_scene(scene_name, res, res)
        tracer = Tracer(scene)
        samples = sample_indirect(scene, tracer, np.where(indirect_mask(scene, tracer), mp, 0), seed=1)
        points.append((res, n, scene, tracer, Disks.build(samples, scene.epsilon)))
    best = [(np.inf, np.inf, 0)] * len(points)
    for _ in range(repeats):
        for i, (res, n, scene, tracer, disks) in enumerate(points):
            with Timer() as t:
                rec = reconstruct(scene, tracer, disks, n, seed=1)
            best[i] = min(best[i], (t.cpu, t.wall, rec.rays))
    rows = []
    for (res, n, *_), (cpu, wall, rays) in zip(points, best):
        rows.append({"res": res, "n": n, "rays": rays, "pass2_s": wall, "pass2_cpu_s": cpu,
                     "cpu_ns_per_ray": cpu * 1e9 / rays, "peak_rss_GB": peak_rss_gb()})
        print(f"  {res:4d}x{res:<4d} N={n:5d}: P x N = {rays:10d} rays, pass 2 {wall:7.2f} s wall, "
              f"{cpu:7.2f} s CPU = {rows[-1]['cpu_ns_per_ray']:5.0f} CPU ns/ray (fastest of {repeats})", flush=True)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", nargs="+", default=["cornell_box", "boxes_room"])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--n", type=int, default=512)
    ap.add_argument("--mp", type=int, default=4)
    ap.add_argument("--memory", action="store_true", help="peak memory of a 512x512 render (subprocess)")
    ap.add_argument("--memory-n", type=int, default=512, help="N of the memory render (pass 2 runs in blocks "
                                                               "of 512 k rays, so its memory barely depends on N)")
    ap.add_argument("--scaling", action="store_true", help="pass-2 time against P x N")
    ap.add_argument("--memory-child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    if args.memory_child:
        print(json.dumps(memory_row(512, args.mp, args.memory_n)))
        return
    warm = get_scene("cornell_box", 16, 16)
    render_ilfr(warm, mp=1, n=4, tracer=Tracer(warm))  # numba caches
    out = {"renders": [scene_row(s, args.res, args.mp, args.n) for s in args.scenes]}
    print_rows(out["renders"])
    if args.memory:
        child = subprocess.run([sys.executable, __file__, "--memory-child", "--mp", str(args.mp),
                                "--memory-n", str(args.memory_n)],
                               capture_output=True, text=True, check=True)
        out["memory"] = mem = json.loads(child.stdout.strip().splitlines()[-1])
        print(f"\n512x512 M_p={mem['mp']} N={mem['n']} (Cornell box, full render, fresh process): "
              f"{mem['time_s']:.1f} s wall ({mem['cpu_s']:.1f} s CPU), peak RSS {mem['peak_rss_GB']:.2f} GB")
    if args.scaling:
        print(f"\nscaling of pass 2 (Cornell box, M_p={args.mp}):")
        out["scaling"] = scaling_rows(args.mp)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2)


if __name__ == "__main__":
    torch.set_num_threads(CORES)
    main()
