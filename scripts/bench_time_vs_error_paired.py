#!/usr/bin/env python
"""Issue 9, item 5, paired: the path tracer at its budget and covariance-adaptive ILFR at one N, alternated.

``bench_time_vs_error.py`` times each point once or twice and interpolates
the time to reach the path tracer's error; on a machine whose speed drifts
between minutes, the ratio of two such times moves by more than the goal's
margin. Here the two renders run in pairs, one right after the other (which
of them goes first alternates), many times in one process. Pair k renders
both methods at seed ``--seed`` + k, so the pairs are over seeds too, and
the claim "adaptive ILFR at N reaches the path tracer's RMSE in at most
``--goal`` of its time" splits into two paired sub-claims (README, Method
M12):

- time: goal - t_adaptive / t_path per pair, its mean and standard error;
- error: RMSE_path - RMSE_adaptive per seed (full image against the cached
  reference, the reference's own noise subtracted), mean and standard error.

Each is held at z >= 2 and not held at z <= -2, and the claim is held when
both are (:func:`reuse_torch.stats.combine`). The pairs are written to a
JSON file under ``--out`` atomically after every pair; a rerun with the same
settings resumes after the last finished pair.

    .venv/bin/python scripts/bench_time_vs_error_paired.py --n 85 --pairs 30

Choose ``--n`` so that the adaptive render's RMSE is below the path
tracer's over the seeds, not at one seed: on ``indirect_room`` the committed
time-vs-error table puts the crossing at N = 73 for seed 0, but over 14
seeds N = 73 stays above the path tracer's RMSE and N = 85 is well below it
(results/README.md). The reference is the one ``bench_time_vs_error.py``
caches (two halves, noise subtracted).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
from pathlib import Path

from reuse_torch import stats
from reuse_torch.integrators.adaptive import render_adaptive
from reuse_torch.integrators.path import render_path
from reuse_torch.io.atomic import atomic_write_json
from reuse_torch.scene import get_scene
from reuse_torch.tracer import Tracer

_spec = importlib.util.spec_from_file_location("bench_tve", Path(__file__).with_name("bench_time_vs_error.py"))
tve = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(tve)


def verdict(pairs: list[dict], goal: float) -> dict:
    """The claim's two paired sub-claims over ``pairs`` (each with t_path, t_adaptive, rmse_path, rmse_adaptive).

    Returns {"time": Estimate of goal - ratio, "error": Estimate of
    RMSE_path - RMSE_adaptive, "ratio": Estimate of the time ratio itself,
    "verdict": the combined verdict}.
    """
    ratio = stats.mean_se([p["t_adaptive"] / p["t_path"] for p in pairs])
    time = stats.Estimate(goal - ratio.value, ratio.se, ratio.n)
    error = stats.mean_se([p["rmse_path"] - p["rmse_adaptive"] for p in pairs])
    return {"time": time, "error": error, "ratio": ratio,
            "verdict": stats.combine([stats.verdict(time.z), stats.verdict(error.z)])}


def render_pair(scene, tracer, args, ref: dict, seed: int, adaptive_first: bool) -> dict:
    """One pair at ``seed``: both renders' wall times and full-image and indirect RMSE against ``ref``."""
    renders = {
        "path": lambda: render_path(scene, args.spp, seed=seed, tracer=tracer),
        "adaptive": lambda: render_adaptive(scene, "covariance", seed=seed, m1=args.m1, mbar2=args.mbar2, n2=args.n,
                                            tracer=tracer),
    }
    order = ("adaptive", "path") if adaptive_first else ("path", "adaptive")
    done = {key: renders[key]() for key in order}
    row = {"seed": seed, "adaptive_first": adaptive_first}
    for key, r in done.items():
        e = tve.errors(r.image.numpy(), r.layers["indirect"].numpy(), ref)
        row.update({f"t_{key}": float(r.metadata["time_s"]), f"rmse_{key}": e["rmse"],
                    f"rmse_indirect_{key}": e["rmse_indirect"]})
    return row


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
    ap.add_argument("--seed", type=int, default=0, help="pair k renders at seed + k")
    ap.add_argument("--out", default="results/time_vs_error", help="folder of the pairs' JSON")
    args = ap.parse_args(argv)
    if args.pairs < 2:
        ap.error("--pairs must be >= 2 (a standard error needs two)")
    settings = {k: getattr(args, k) for k in ("scene", "res", "spp", "n", "m1", "mbar2", "ref_spp", "seed")}
    out = Path(args.out) / f"paired_{args.scene}_{args.res}_n{args.n}.json"
    pairs = []
    if out.exists():
        old = json.loads(out.read_text())
        if old.get("settings") == settings:
            pairs = old["pairs"][: args.pairs]
            print(f"resuming after {len(pairs)} finished pairs in {out}")
    scene = get_scene(args.scene, args.res, args.res)
    tracer = Tracer(scene)
    small = get_scene(args.scene, 8, 8)  # compile before timing
    render_path(small, 1), render_adaptive(small, "covariance", m1=1, mbar2=1, n2=2)
    ref = tve.reference(scene, tracer, args.ref_spp, Path(args.ref_cache))
    for k in range(len(pairs), args.pairs):
        p = render_pair(scene, tracer, args, ref, args.seed + k, adaptive_first=k % 2 == 1)
        pairs.append(p)
        atomic_write_json(out, {"settings": settings, "pairs": pairs})
        print(f"pair {k + 1}/{args.pairs} (seed {p['seed']}): path tracer {p['t_path']:.2f} s, RMSE "
              f"{p['rmse_path']:.5f}; adaptive {p['t_adaptive']:.2f} s, RMSE {p['rmse_adaptive']:.5f}; "
              f"ratio {p['t_adaptive'] / p['t_path']:.3f}", flush=True)
    v = verdict(pairs, args.goal)
    print(f"{args.scene}, {len(pairs)} pairs (seeds {args.seed}..{args.seed + len(pairs) - 1}): "
          f"adaptive N = {args.n} / path tracer {args.spp} spp time = {v['ratio'].value:.3f} +- {v['ratio'].se:.3f}")
    print(f"  time, goal {args.goal} - ratio: {v['time'].text()}")
    print(f"  error, RMSE path - RMSE adaptive: {v['error'].text()}")
    print(f"  claim (adaptive at the path tracer's error in <= {args.goal} of its time): {v['verdict']}")
    print(f"  pairs in {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
