#!/usr/bin/env python
"""Issue 9, item 5, paired: the path tracer at its budget and covariance-adaptive ILFR at one N, alternated.

``bench_time_vs_error.py`` times each point once or twice and interpolates
the time to reach the path tracer's error; on a machine whose speed drifts
between minutes, the ratio of two such times moves by more than the goal's
margin. Here the two renders run in pairs, one right after the other, many
times in one process; each pair gives one ratio (adaptive time / path-tracer
time), and the ratios' mean comes with its standard error and z against the
goal:

    .venv/bin/python scripts/bench_time_vs_error_paired.py --n 73 --pairs 16

Choose ``--n`` so that the adaptive render's RMSE is at or below the path
tracer's (the script prints both and says when it is not; from the committed
time-vs-error table, N = 73 on ``indirect_room``). The reference is the one
``bench_time_vs_error.py`` caches (two halves, noise subtracted).
"""

from __future__ import annotations

import argparse
import importlib.util
import math
from pathlib import Path

import numpy as np

from reuse_torch.integrators.adaptive import render_adaptive
from reuse_torch.integrators.path import render_path
from reuse_torch.scene import get_scene
from reuse_torch.tracer import Tracer

_spec = importlib.util.spec_from_file_location("bench_tve", Path(__file__).with_name("bench_time_vs_error.py"))
tve = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(tve)


def verdict(ratios: list[float], goal: float, error_reached: bool) -> tuple[float, float, float, str]:
    """(mean, standard error, z, verdict) of the paired time ratios against ``goal`` (lower is better).

    held: z = (goal - mean) / s.e. >= 2 and the adaptive render reached the
    path tracer's error; missed: z <= -2; else not resolved.
    """
    q = np.asarray(ratios, np.float64)
    mean, se = float(q.mean()), float(q.std(ddof=1) / math.sqrt(len(q)))
    z = (goal - mean) / se if se > 0 else math.copysign(math.inf, goal - mean)
    if z <= -2:
        return mean, se, z, "missed (z <= -2)"
    return mean, se, z, "held (z >= 2)" if z >= 2 and error_reached else "not resolved"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default="indirect_room")
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--spp", type=int, default=256, help="the path tracer's budget")
    ap.add_argument("--n", type=int, required=True, help="adaptive ILFR: reconstruction rays N per pixel")
    ap.add_argument("--m1", type=int, default=1)
    ap.add_argument("--mbar2", type=float, default=3.0)
    ap.add_argument("--pairs", type=int, default=16)
    ap.add_argument("--goal", type=float, default=0.5, help="the goal on the time ratio")
    ap.add_argument("--ref-spp", type=int, default=1024)
    ap.add_argument("--ref-cache", default="results/local/time_vs_error")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    if args.pairs < 2:
        ap.error("--pairs must be >= 2 (a standard error needs two)")
    scene = get_scene(args.scene, args.res, args.res)
    tracer = Tracer(scene)
    small = get_scene(args.scene, 8, 8)  # compile before timing
    render_path(small, 1), render_adaptive(small, "covariance", m1=1, mbar2=1, n2=2)
    ref = tve.reference(scene, tracer, args.ref_spp, Path(args.ref_cache))
    ratios, errs = [], None
    for k in range(args.pairs):
        pt = render_path(scene, args.spp, seed=args.seed, tracer=tracer)
        ad = render_adaptive(scene, "covariance", seed=args.seed, m1=args.m1, mbar2=args.mbar2, n2=args.n,
                             tracer=tracer)
        t_pt, t_ad = float(pt.metadata["time_s"]), float(ad.metadata["time_s"])
        errs = tuple(tve.errors(r.image.numpy(), r.layers["indirect"].numpy(), ref)["rmse"] for r in (pt, ad))
        ratios.append(t_ad / t_pt)
        print(f"pair {k}: path tracer {args.spp} spp {t_pt:.2f} s, adaptive N = {args.n} {t_ad:.2f} s: "
              f"ratio {ratios[-1]:.3f}", flush=True)
    mean, se, z, says = verdict(ratios, args.goal, errs[1] <= errs[0])
    print(f"RMSE: path tracer {errs[0]:.5f}, adaptive {errs[1]:.5f}"
          + ("" if errs[1] <= errs[0] else " (adaptive above the path tracer: raise --n)"))
    print(f"{args.scene}: adaptive / path-tracer time over {len(ratios)} pairs = {mean:.3f} +- {se:.3f} (s.e.), "
          f"z = {z:.1f} against the goal {args.goal}: {says}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
