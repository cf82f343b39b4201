"""Pass 2 of two revisions of this code, alternated in one process: the paired speed comparison of README M13.

    python scripts/bench_revisions.py OLD [NEW] [--scenes cornell_box boxes_room] [--res 256] [--n 256]
                                      [--mp 4] [--pairs 8]

OLD and NEW are git revisions of this repository (NEW defaults to the working
tree as it is). Each revision's ``reuse_torch`` is exported with ``git archive``
into a temporary folder under a package name of its own, so both import side
by side. Per scene, each builds its own disks (pass 1 at M_p, seed 1), renders
pass 2 (``reconstruct``, N rays per pixel, seed 1) once to compile, and the two
images must agree bit for bit (else it stops, naming the scene: a speed change
must not change the answer). Then ``--pairs`` pairs of pass-2 renders run, the
order within a pair flipped every pair, so a drift of the machine's speed
falls on both alike.

Printed per pair: the wall and CPU times and their ratios new / old; per
scene: the median ratio and the mean of log(new / old) with its standard error
and z (README, Standards: a change is resolved at |z| >= 2), for the whole of
pass 2 and, from the same pairs, for each of its parts (``Reconstruction.timings``:
trace and shade, disk query + fold, bookkeeping; wall time). The machine's
speed swings by up to 1.5x within minutes here, which is why single runs, and
rates compared across runs, do not measure a change of a few per cent.
"""

from __future__ import annotations

import argparse
import importlib
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import numpy as np

from reuse_torch.stats import mean_se

REPO = Path(__file__).resolve().parents[1]


def export_revision(rev: str, into: Path) -> str:
    """Extract revision ``rev``'s package into ``into`` as a package of its own name; return that name."""
    sha = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--verify", f"{rev}^{{commit}}"],
                         capture_output=True, text=True)
    if sha.returncode != 0:
        sys.exit(f"bench_revisions: {rev!r} is not a revision of {REPO}: {sha.stderr.strip()}")
    name = f"reuse_rev_{sha.stdout.strip()[:10]}"
    if (into / name).exists():  # the same revision asked for twice
        return name
    tar, staging = into / f"{name}.tar", into / f"{name}.staging"
    subprocess.run(["git", "-C", str(REPO), "archive", "-o", str(tar), sha.stdout.strip(), "reuse_torch"], check=True)
    with tarfile.open(tar) as t:
        t.extractall(staging, filter="data")
    (staging / "reuse_torch").rename(into / name)  # its imports are relative, so the package runs under any name
    return name


def pass2_runner(package: str, scene_name: str, res: int, mp: int, n: int):
    """A function that renders pass 2 with ``package`` and returns (wall s, CPU s, image [P, 3], the wall s of each
    part, ``Reconstruction.timings``: trace and shade, disk query + fold, bookkeeping)."""
    m = lambda sub: importlib.import_module(package + sub)  # noqa: E731
    scene = m(".scene").get_scene(scene_name, res, res)
    tracer = m(".tracer").Tracer(scene)
    ilfr = m(".integrators.ilfr")
    samples = ilfr.sample_indirect(scene, tracer, np.where(ilfr.indirect_mask(scene, tracer), mp, 0), seed=1)
    disks = m(".reuse.disks").Disks.build(samples, scene.epsilon)

    def run():
        wall, cpu = time.perf_counter(), time.process_time()
        rec = ilfr.reconstruct(scene, tracer, disks, n, seed=1)
        parts = {part: spent[0] for part, spent in rec.timings.items()}
        return time.perf_counter() - wall, time.process_time() - cpu, rec.direct + rec.terms.indirect, parts

    return run


def log_ratio_summary(ratios: list[float]) -> str:
    """Median ratio, mean log ratio +- its standard error, and z (:func:`reuse_torch.stats.mean_se`)."""
    log = mean_se(np.log(ratios))
    return f"x{np.median(ratios):.3f} (mean log ratio {log.value:+.3f} +- {log.se:.3f}, z = {log.z:+.1f})"


def compare(runs: dict, labels: tuple[str, str], scene_name: str, pairs: int) -> None:
    old, new = labels
    a, b = runs[old](), runs[new]()
    if not np.array_equal(a[2], b[2]):
        sys.exit(f"bench_revisions: {scene_name}: the two revisions' pass-2 images differ")
    wall, cpu, part_wall = [], [], {part: [] for part in a[3] if part in b[3]}
    for i in range(pairs):
        t = {}
        for which in (old, new) if i % 2 == 0 else (new, old):
            spent = runs[which]()
            t[which] = spent[0], spent[1], spent[3]
        wall.append(t[new][0] / t[old][0])
        cpu.append(t[new][1] / t[old][1])
        for part, ratios in part_wall.items():
            ratios.append(t[new][2][part] / t[old][2][part])
        print(f"  pair {i}: old {t[old][0]:.2f} s wall, {t[old][1]:.2f} s CPU | new {t[new][0]:.2f} s, "
              f"{t[new][1]:.2f} s | new / old: wall x{wall[-1]:.3f}, CPU x{cpu[-1]:.3f}", flush=True)
    print(f"{scene_name}: wall {log_ratio_summary(wall)}; CPU {log_ratio_summary(cpu)}")
    for part, ratios in part_wall.items():  # the same pairs, part by part (wall)
        print(f"  {part}: wall {log_ratio_summary(ratios)}")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("old", help="git revision to compare against (e.g. HEAD~1)")
    ap.add_argument("new", nargs="?", default=None, help="git revision (default: the working tree)")
    ap.add_argument("--scenes", nargs="+", default=["cornell_box", "boxes_room"])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--n", type=int, default=256)
    ap.add_argument("--mp", type=int, default=4)
    ap.add_argument("--pairs", type=int, default=8)
    args = ap.parse_args(argv)
    if args.pairs < 2:
        ap.error("--pairs must be at least 2 (a standard error needs two)")
    with tempfile.TemporaryDirectory(prefix="bench_revisions_") as tmp:
        sys.path.insert(0, tmp)
        old = export_revision(args.old, Path(tmp))
        new = "reuse_torch" if args.new is None else export_revision(args.new, Path(tmp))
        print(f"old: {args.old} ({old}); new: {args.new or 'the working tree'} ({new})")
        for scene_name in args.scenes:
            runs = {p: pass2_runner(p, scene_name, args.res, args.mp, args.n) for p in (old, new)}
            compare(runs, (old, new), scene_name, args.pairs)


if __name__ == "__main__":
    main()
