"""Command line: ``reuse-torch render SCENE --method path --spp 256 --seed 0 --out results/render``.

SCENE is a built-in scene name (``cornell_box``, ...) or a YAML scene file.
``reuse-torch run CONFIG [--quick]`` runs an experiment config (``configs/``; the
schema is documented in ``reuse_torch/harness/config.py``) into ``results/<name>/``.
Bad input prints one line naming the file and the field, and exits with status 2.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import warnings
from pathlib import Path

from .errors import InputError


def _int_at_least(low: int, what: str):
    """An argparse type: an integer >= ``low``."""
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a {what} integer, got {text!r}") from None
        if v < low:
            raise argparse.ArgumentTypeError(f"expected a {what} integer, got {v}")
        return v
    return parse


_positive_int = _int_at_least(1, "positive")
MAX_SAMPLES_PER_PIXEL = 1 << 16  # far beyond any useful rate; keeps sample ids and memory sane
_seed = _int_at_least(0, "non-negative")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="reuse-torch", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("render", help="render one image of a scene")
    r.add_argument("scene", help="built-in scene name or YAML scene file")
    r.add_argument("--method", default="path", help="rendering method (default: path)")
    r.add_argument("--spp", type=_positive_int, default=64, help="samples per pixel (path tracer)")
    r.add_argument("--seed", type=_seed, default=0)
    r.add_argument("--width", type=_positive_int, default=None, help="override the camera's width")
    r.add_argument("--height", type=_positive_int, default=None, help="override the camera's height")
    r.add_argument("--max-depth", type=int, default=-1, help="longest path in segments, -1 = unbounded (Mitsuba's convention)")
    r.add_argument("--rr-depth", type=_positive_int, default=5, help="first vertex where Russian roulette may end a path")
    r.add_argument("--estimator", choices=("mis", "bsdf", "light"), default="mis", help="direct light estimator (path)")
    g = r.add_argument_group("ilfr")
    g.add_argument("--mp", type=_positive_int, default=1, help="indirect light samples per pixel, M_p (ilfr)")
    g.add_argument("--n", type=_positive_int, default=512, help="reconstruction rays per pixel, N (ilfr)")
    g.add_argument("--recursive-passes", type=int, default=0, help="recursive filtering passes, 0 = off (ilfr)")
    g.add_argument("--gather-rays", type=_positive_int, default=16, help="gather rays per disk for recursive filtering")
    g.add_argument("--variance-maps", action="store_true", help="also write V_p, C_p and the predicted variance (ilfr)")
    a = r.add_argument_group("adaptive (two-stage ILFR)")
    a.add_argument("--sampler", default="covariance", help="sampler name (adaptive)")
    a.add_argument("--m1", type=_positive_int, default=1, help="stage-1 samples per pixel, M_1")
    a.add_argument("--n1", type=_positive_int, default=16, help="stage-1 reconstruction rays, N_1")
    a.add_argument("--mbar2", type=float, default=7.0, help="mean stage-2 samples per pixel, Mbar_2")
    a.add_argument("--no-pool", action="store_true", help="discard the stage-1 samples in the final reconstruction")
    a.add_argument("--rounds", type=_positive_int, default=1, help="stage-2 rounds, rescoring between them")
    r.add_argument("--out", default="results/render", help="output directory")
    r.add_argument("--name", default=None, help="output file stem (default: <scene>_<method>_<spp>spp_s<seed>)")
    r.add_argument("--quiet", action="store_true", help="no progress bar, no summary")

    x = sub.add_parser("run", help="run an experiment config (methods x samplers x seeds) and write its report",
                       description="Run every (point, sampler, seed) of an experiment config that is not finished "
                                   "yet, then write results/<name>/: results.csv, results.md, images/, plots/, "
                                   "report.json. Rerunning resumes; failed runs are retried.")
    x.add_argument("config", help="experiment config (YAML), e.g. configs/example_tiny.yaml")
    x.add_argument("--quick", action="store_true",
                   help="apply the config's quick: section (fewer seeds, lower resolution, ...); "
                        "writes <name>_quick/")
    x.add_argument("--out", default="results", help="results root: <out>/<name>/ and <out>/cache/ (default: results)")
    x.add_argument("--executor", choices=("local", "dask", "serial"), default=None,
                   help="override the config's executor type (local process pool, Dask, or serial in-process)")
    x.add_argument("--workers", type=_positive_int, default=None, help="override the executor's number of workers")
    x.add_argument("--quiet", action="store_true", help="no progress bar, no summary")
    return p


def cmd_render(args: argparse.Namespace) -> int:
    from .integrators import METHODS
    from .io import save_image
    from .provenance import git_revision
    from .scene import get_scene

    if args.method not in METHODS:
        raise InputError("--method", None, f"unknown method {args.method!r}; known: {sorted(METHODS)}")
    if args.max_depth == 0 or args.max_depth < -1:
        raise InputError("--max-depth", None, f"must be -1 (unbounded) or >= 1, got {args.max_depth}")
    if args.recursive_passes < 0:
        raise InputError("--recursive-passes", None, f"must be >= 0, got {args.recursive_passes}")
    scene = get_scene(args.scene, args.width, args.height)
    t0 = time.perf_counter()
    options, rates = METHOD_OPTIONS[args.method](args)
    render = METHODS[args.method](scene, seed=args.seed, progress=not args.quiet, **options)
    meta = dict(render.metadata, git_revision=git_revision(), scene_source=scene.source, wall_time_s=time.perf_counter() - t0)
    stem = args.name or f"{scene.name}_{args.method}_{rates}_s{args.seed}"
    out = Path(args.out) / stem
    written = save_image(out, render.layers, meta)
    if not args.quiet:
        print(f"{scene.name}: {args.method} {scene.camera.width}x{scene.camera.height} ({rates}) in "
              f"{render.metadata['time_s']:.2f} s; mean radiance {render.image.mean().item():.5f}; "
              f"non-finite samples zeroed: {render.metadata['nonfinite_samples']}")
        if args.method in ("ilfr", "adaptive"):
            m = render.metadata
            print(f"  indirect samples {m['indirect_samples']}, unsupported rays {m['unsupported_rays']} of "
                  f"{m['reconstruction_rays']}, fallback pixels {m['fallback_pixels']}, "
                  f"disk hits per ray {m['disk_hits_per_ray']:.1f}")
        for path in written:
            print(f"  wrote {path}")
    return 0


def _path_options(args) -> tuple[dict, str]:
    opts = dict(spp=args.spp, max_depth=args.max_depth, rr_depth=args.rr_depth, estimator=args.estimator)
    return opts, f"{args.spp}spp"


def _ilfr_options(args) -> tuple[dict, str]:
    if args.mp >= MAX_SAMPLES_PER_PIXEL:
        raise InputError("--mp", None, f"must be below {MAX_SAMPLES_PER_PIXEL}, got {args.mp}")
    opts = dict(mp=args.mp, n=args.n, rr_depth=args.rr_depth, recursive_passes=args.recursive_passes,
                gather_rays=args.gather_rays, variance_maps=args.variance_maps)
    rf = f"_rf{args.recursive_passes}" if args.recursive_passes else ""
    return opts, f"mp{args.mp}_n{args.n}{rf}"


def _adaptive_options(args) -> tuple[dict, str]:
    if not (math.isfinite(args.mbar2) and 0 <= args.mbar2 < MAX_SAMPLES_PER_PIXEL):
        raise InputError("--mbar2", None, f"must be a finite number in [0, {MAX_SAMPLES_PER_PIXEL}), got {args.mbar2}")
    opts = dict(sampler=args.sampler, m1=args.m1, n1=args.n1, mbar2=args.mbar2, n2=args.n, pool=not args.no_pool,
                rounds=args.rounds, recursive_passes=args.recursive_passes)
    return opts, f"{args.sampler}_m{args.m1}n{args.n1}_mbar{args.mbar2:g}_n{args.n}"


METHOD_OPTIONS = {"path": _path_options, "ilfr": _ilfr_options, "adaptive": _adaptive_options}
def cmd_run(args: argparse.Namespace) -> int:
    """``reuse-torch run CONFIG``: exit 0 if every run finished, 1 if some failed, 130 if interrupted."""
    import signal

    from .harness import load_config, run_experiment, write_report

    exp = load_config(args.config, quick=args.quick).with_executor(args.executor, args.workers)

    def on_term(signum, frame):  # SIGTERM stops like Ctrl-C: finished runs stay, a rerun resumes
        raise KeyboardInterrupt

    old_handler = signal.signal(signal.SIGTERM, on_term)
    try:
        summary = run_experiment(exp, args.out, progress=not args.quiet)
    except KeyboardInterrupt:
        print(f"reuse-torch: interrupted; finished runs are in {Path(args.out) / exp.name / 'runs'}; "
              f"rerun the same command to resume", file=sys.stderr)
        return 130
    finally:
        signal.signal(signal.SIGTERM, old_handler)
    files = write_report(exp, args.out)
    if not args.quiet:
        print(f"{exp.name}: {summary.total} runs ({summary.skipped} already finished, {summary.rendered} rendered, "
              f"{files.failed} failed) in {summary.time_s:.1f} s on executor {exp.executor.type}")
        for path in (files.csv, files.markdown, files.manifest, *files.plots):
            print(f"  wrote {path}")
    if summary.reference_error:
        print(f"reuse-torch: the reference failed: {summary.reference_error}", file=sys.stderr)
    for run_id, error in summary.failures:
        print(f"reuse-torch: run {run_id} failed: {error}", file=sys.stderr)
    return 1 if (files.failed or files.missing or summary.reference_error) else 0


COMMANDS = {"render": cmd_render, "run": cmd_run}


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("default")
            return COMMANDS[args.command](args)
    except InputError as e:
        print(f"reuse-torch: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
