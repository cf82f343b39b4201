"""Command line: ``reuse-torch render SCENE --method path --spp 256 --seed 0 --out results/render``.

Subcommands:

- ``render SCENE``: one image of a built-in scene (``cornell_box``, ...) or a
  YAML scene file, with any registered method; the method's parameters are
  flags built from its parameter model (``reuse-torch render SCENE --method
  ilfr --help`` lists them, with defaults);
- ``run CONFIG [--quick]``: an experiment config (``configs/``; schema in
  ``reuse_torch/harness/config.py``) into ``<out>/<name>/``;
- ``report RESULTS_DIR``: rebuild an experiment's tables, images, plots and
  interactive page (``index.html``) from its folder (after an interrupted
  or resumed run; ``--page-only``: the page alone, from the folder's files);
- ``compare A.exr [B.exr ...] --reference REF.exr --out DIR``: metrics and
  the interactive page for any EXRs (ours, Mitsuba's, pbrt's);
- ``list [scenes|methods|samplers]``: what is available, one line each.

``--plugin FILE.py`` or ``--plugin package.module`` (repeatable) imports
plugins that register methods or samplers. Bad input prints one line naming
the file or flag and the field, and exits with status 2; Ctrl-C exits with 130.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import types
import typing
import warnings
from pathlib import Path
from typing import Any

from . import __version__
from .errors import InputError

#: flags every ``render`` takes, whatever the method
COMMON_RENDER_FLAGS = ("--method", "--seed", "--width", "--height", "--out", "--name", "--quiet", "--plugin",
                       "--threads", "--reference", "--yes", "--help")


class OneLineParser(argparse.ArgumentParser):
    """argparse, but a usage error is one line (``reuse-torch render: error: ...``), exit status 2.

    Flags are never abbreviated: ``--n`` must not quietly become ``--name``.
    """

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> typing.NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _int(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None


def _float(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None


def _optional(parse):
    def parse_or_none(text: str):
        return None if text.lower() in ("none", "null") else parse(text)
    return parse_or_none


def _yaml_value(text: str) -> Any:
    """A flag value that is a name, a list ``[1, 2]`` or a mapping ``{type: contrast, thresholds: [..]}``."""
    import yaml

    from .yamlio import loads_unique

    if text[:1] in "[{":
        try:
            return loads_unique(text)  # a key given twice is an error, as in files
        except yaml.YAMLError as e:
            raise argparse.ArgumentTypeError(f"cannot read {text!r} as YAML: {' '.join(str(e).split())}") from None
        except ValueError as e:
            raise argparse.ArgumentTypeError(f"cannot read {text!r}: {e}") from None
    return text


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def add_parameter_flags(parser: argparse.ArgumentParser, method) -> None:
    """One flag per field of the method's parameter model, typed, with its description and default."""
    group = parser.add_argument_group(f"method '{method.name}' parameters", method.summary)
    for name, f in method.Params.model_fields.items():
        default = f.get_default(call_default_factory=True)
        shown = getattr(default, "label", default)
        kw: dict[str, Any] = dict(dest=f"param__{name}", default=argparse.SUPPRESS,
                                  help=f"{f.description or name} (default: {shown})")
        ann = f.annotation
        args = typing.get_args(ann)
        optional = typing.get_origin(ann) in (typing.Union, types.UnionType) and type(None) in args
        base = next((a for a in args if a is not type(None)), ann) if optional else ann
        if typing.get_origin(base) is typing.Annotated:
            base = typing.get_args(base)[0]
        if base is bool:
            kw["action"] = argparse.BooleanOptionalAction
        elif typing.get_origin(base) is typing.Literal:
            kw["choices"] = typing.get_args(base)
        elif base in (int, float):
            kw["type"] = _optional(_int if base is int else _float) if optional else (_int if base is int else _float)
            kw["metavar"] = "N" if base is int else "X"
        else:
            kw["type"] = _yaml_value
            kw["metavar"] = "VALUE"
        group.add_argument(_flag(name), **kw)


def build_parser(method=None) -> argparse.ArgumentParser:
    p = OneLineParser(prog="reuse-torch", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action="version", version=f"reuse-torch {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=OneLineParser)

    r = sub.add_parser("render", help="render one image of a scene",
                       description="Render one image. The method's parameters are flags; "
                                   "`reuse-torch render SCENE --method M --help` lists those of M.")
    r.add_argument("scene", help="built-in scene name (reuse-torch list scenes) or YAML scene file")
    r.add_argument("--method", default="path", help="rendering method (reuse-torch list methods; default: path)")
    r.add_argument("--seed", type=_int, default=0, help="seed; the same seed and flags give a bit-identical image (default: 0)")
    r.add_argument("--width", type=_int, default=None, help="override the camera's width")
    r.add_argument("--height", type=_int, default=None, help="override the camera's height")
    r.add_argument("--out", default="results/render", help="output directory (default: results/render)")
    r.add_argument("--name", default=None, help="output file stem (default: <scene>_<method>_<rates>_s<seed>)")
    r.add_argument("--reference", default=None, metavar="REF.exr",
                   help="print RMSE and relMSE (image and indirect layers) against this EXR")
    _common_flags(r)
    if method is not None:
        add_parameter_flags(r, method)

    x = sub.add_parser("run", help="run an experiment config (methods x samplers x seeds) and write its report",
                       description="Run every (point, sampler, seed) of an experiment config that is not finished "
                                   "yet, then write <out>/<name>/: results.csv, results.md, images/, plots/, "
                                   "report.json. Rerunning resumes; failed runs are retried.")
    x.add_argument("config", help="experiment config (YAML), e.g. configs/example_tiny.yaml")
    x.add_argument("--quick", action="store_true",
                   help="apply the config's quick: section (fewer seeds, lower resolution, ...); writes <name>_quick/")
    x.add_argument("--out", default="results/local",
                   help="results root: <out>/<name>/ and <out>/cache/ (default: results/local, kept out of git; "
                        "the committed results were made with --out results)")
    x.add_argument("--executor", choices=("local", "dask", "serial"), default=None,
                   help="override the config's executor type (local process pool, Dask, or serial in-process)")
    x.add_argument("--workers", type=_int, default=None, help="override the executor's number of workers")
    _common_flags(x)

    rp = sub.add_parser("report", help="rebuild an experiment's tables, images, plots and index.html from its folder",
                        description="Rebuild <RESULTS_DIR>/: results.csv, results.md, images/, plots/, report.json "
                                    "and index.html from the run records (runs/), e.g. after an interrupted run, with "
                                    "the config named in report.json. --page-only rebuilds index.html alone from "
                                    "the folder's files (no config needed).")
    rp.add_argument("results_dir", metavar="RESULTS_DIR", help="an experiment's folder, e.g. results/tiny_quick")
    rp.add_argument("--page-only", action="store_true",
                    help="only index.html (and page/), from report.json, results.csv and the EXRs in the folder")
    rp.add_argument("--quiet", "-q", action="count", default=0, help="no summary; twice: not even the paths written")
    rp.add_argument("--plugin", action="append", default=[], metavar="FILE_OR_MODULE",
                    help="import a plugin first (repeatable; the config's own plugins are imported anyway)")

    c = sub.add_parser("compare", help="compare EXRs against a reference: metrics.csv and the interactive page",
                       description="Compare EXRs (their 'image' layer, else the main RGB channels) against a "
                                   "reference: DIR/metrics.csv and DIR/index.html (side-by-side viewer, error maps, "
                                   "table). Works for any renderer's EXRs of the reference's size.")
    c.add_argument("inputs", nargs="+", metavar="EXR", help="the images to compare")
    c.add_argument("--reference", required=True, metavar="REF.exr", help="the reference EXR")
    c.add_argument("--out", required=True, metavar="DIR", help="output folder for index.html, page/, metrics.csv")
    c.add_argument("--metrics", default=None, metavar="M1,M2,...",
                   help="comma-separated metrics (default: rmse,relmse,ssim,flip); also mse, psnr, and each "
                        "with _indirect (needs an indirect layer)")
    c.add_argument("--title", default=None, help="the page's title (default: the inputs' names)")
    c.add_argument("--quiet", "-q", action="count", default=0, help="no table; twice: not even the paths written")

    lst = sub.add_parser("list", help="list the built-in scenes, the methods and the samplers, one line each")
    lst.add_argument("what", nargs="?", choices=("scenes", "methods", "samplers"), default=None)
    lst.add_argument("--plugin", action="append", default=[], metavar="FILE_OR_MODULE",
                     help="import a plugin first (repeatable)")
    return p


def _common_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--yes", "-y", action="store_true",
                   help="go ahead with work the size checks would refuse (memory, very large sweeps)")
    p.add_argument("--quiet", "-q", action="count", default=0,
                   help="no progress bar and no summary; twice: not even the paths written")
    p.add_argument("--plugin", action="append", default=[], metavar="FILE_OR_MODULE",
                   help="import a plugin file (.py) or module that registers methods or samplers (repeatable)")
    p.add_argument("--threads", type=_int, default=None,
                   help="compute threads (Embree tracing, numba, torch); default: all cores")


# --------------------------------------------------------------------------- render
def _method_flags_error(argv: list[str], method_name: str) -> str | None:
    """If ``argv`` holds a flag of another method, the message that says so."""
    from .integrators import METHODS, get_method

    own = {_flag(n) for n in get_method(method_name).Params.field_names()}
    for tok in argv:
        flag = tok.split("=", 1)[0]
        if not flag.startswith("--") or flag in own or flag in COMMON_RENDER_FLAGS:
            continue
        owners = [m for m in METHODS if flag in {_flag(n) for n in METHODS[m].Params.field_names()}
                  or flag.removeprefix("--no-") in {n.replace("_", "-") for n in METHODS[m].Params.field_names()}]
        if owners:
            return (f"{flag} is a parameter of method {', '.join(owners)}, not of {method_name} "
                    f"(see reuse-torch render SCENE --method {method_name} --help)")
    return None


def parse_render(argv: list[str]) -> argparse.Namespace:
    """Two passes: find ``--method`` and ``--plugin`` first, then parse with that method's flags."""
    from .integrators import get_method
    from .plugins import load_plugins

    pre = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    pre.add_argument("--method", default="path")
    pre.add_argument("--plugin", action="append", default=[])
    known, _ = pre.parse_known_args(argv[1:])
    load_plugins(known.plugin)
    method = get_method(known.method, "--method")
    parser = build_parser(method)
    args, extra = parser.parse_known_args(argv)
    if extra:
        message = _method_flags_error(extra, method.name) or f"unrecognized arguments: {' '.join(extra)}"
        parser.exit(2, f"reuse-torch render: error: {message}\n")
    args.method_obj = method
    args.param_values = {k.removeprefix("param__"): v for k, v in vars(args).items() if k.startswith("param__")}
    return args


def _as_flag_error(e: InputError) -> InputError:
    """A parameter error from the model, located at its flag (``mbar2`` -> ``--mbar2``)."""
    if e.source is not None or not e.field:
        return e
    head, _, rest = e.field.partition(".")
    return InputError(None, _flag(head) + (f" ({rest})" if rest else ""), e.message)


def cmd_render(args: argparse.Namespace) -> int:
    from .integrators.base import Method
    from .io import check_destination, nonfinite_counts, save_image
    from .progress import Progress
    from .provenance import git_revision
    from .resources import check_memory, check_work, set_threads
    from .scene import get_scene
    from .tracer import Tracer

    method: Method = args.method_obj
    if args.seed < 0:
        raise InputError(None, "--seed", f"must be >= 0, got {args.seed}")
    set_threads(args.threads)
    try:
        params = method.params(args.param_values)
        method.check_inputs(params)
        for name, why in method.unused(params).items():
            if name in args.param_values:
                raise InputError(None, name, f"{why}: drop the flag or set what makes it count")
    except InputError as e:
        raise _as_flag_error(e) from None
    for flag, v in (("--width", args.width), ("--height", args.height)):
        if v is not None and not 1 <= v <= 1 << 14:
            raise InputError(None, flag, f"must be in [1, 16384], got {v}")
    scene = get_scene(args.scene, args.width, args.height)
    what = f"{method.name} at {scene.camera.width}x{scene.camera.height} ({method.stem(params)})"
    check_memory(method.estimate_memory(params, scene.camera.num_pixels), what, None, None, allow=args.yes)
    check_work(method.estimate_rays(params, scene.camera.num_pixels), what, None, None, allow=args.yes)
    reference = _read_reference(args.reference, scene) if args.reference else None
    stem = args.name or f"{scene.name}_{method.name}_{method.stem(params)}_s{args.seed}"
    out = Path(args.out) / stem
    check_destination(out.parent, stem)
    t0 = time.perf_counter()
    with Progress(f"{method.name} {scene.camera.width}x{scene.camera.height}", enabled=not args.quiet) as progress:
        render = method.render(scene, Tracer(scene), args.seed, params, progress)
    meta = dict(render.metadata, git_revision=git_revision(), scene_source=scene.source,
                wall_time_s=time.perf_counter() - t0)
    existed = Path(f"{out}.exr").exists()
    bad = nonfinite_counts(render.layers)
    written = save_image(out, render.layers, meta, allow_nonfinite=bool(bad))  # never lose a finished render
    if not args.quiet:
        m = render.metadata
        print(f"{scene.name}: {method.name} {scene.camera.width}x{scene.camera.height} ({method.stem(params)}) in "
              f"{m['time_s']:.2f} s; mean radiance {render.image.mean().item():.5f}; "
              f"non-finite samples zeroed: {m.get('nonfinite_samples', 0)}")
        for line in method.summary_lines(render):
            print(f"  {line}")
        if reference is not None:
            print(f"  {_compare_text(render, reference)}")
    if args.quiet < 2:
        note = " (replaced the earlier files)" if existed else ""
        print(f"wrote {written[0]} and {len(written) - 1} PNG previews in {written[0].parent}{note}"
              if args.quiet else "\n".join(f"  wrote {p}" for p in written))
    if bad:
        what = ", ".join(f"{k}: {n}" for k, n in bad.items())
        print(f"reuse-torch: warning: non-finite values (NaN/Inf, or beyond float32) written as they are into "
              f"{written[0]} ({what}); the previews show them as 0", file=sys.stderr)
        return 1
    return 0


def _read_reference(path: str, scene) -> dict:
    from .io import read_exr

    try:
        layers, _ = read_exr(path)
    except Exception as e:  # noqa: BLE001  (a missing or damaged reference is the user's input)
        raise InputError(path, "--reference", f"cannot read the reference EXR: {type(e).__name__}: {e}") from None
    image = layers.get("image", layers.get("rgb"))
    if image is None or image.ndim != 3:
        raise InputError(path, "--reference", f"no RGB 'image' (or main) layer; layers: {sorted(layers)}")
    want = (scene.camera.height, scene.camera.width)
    if image.shape[:2] != want:
        raise InputError(path, "--reference", f"is {image.shape[1]}x{image.shape[0]}, the render is {want[1]}x{want[0]}")
    return {"image": image, **({"indirect": layers["indirect"]} if "indirect" in layers else {})}


def _compare_text(render, reference: dict) -> str:
    from .metrics import relmse, rmse

    parts = []
    for layer in ("image", "indirect"):
        if layer in reference and layer in render.layers:
            x = render.layers[layer].numpy()
            parts.append(f"{layer}: RMSE {rmse(x, reference[layer]):.5g}, relMSE {relmse(x, reference[layer]):.5g}")
    return "against the reference: " + "; ".join(parts)


# --------------------------------------------------------------------------- run
def cmd_run(args: argparse.Namespace) -> int:
    """``reuse-torch run CONFIG``: exit 0 if every run finished, 1 if some failed, 130 if interrupted."""
    import signal

    from .harness import load_config, run_experiment, write_report
    from .io import check_directories
    from .resources import set_threads
    from .harness.config import check_resources
    from .plugins import load_plugins

    load_plugins(args.plugin)
    set_threads(args.threads)
    exp = load_config(args.config, quick=args.quick, allow_large=args.yes).with_executor(args.executor, args.workers)
    check_resources(exp, args.yes)
    for note in exp.notes:
        print(f"reuse-torch: note: {note}", file=sys.stderr)
    check_directories(Path(args.out) / exp.name / "runs", Path(args.out) / "cache" / "reference")

    def on_term(signum, frame):  # SIGTERM stops like Ctrl-C: finished runs stay, a rerun resumes
        raise KeyboardInterrupt

    old_handler = signal.signal(signal.SIGTERM, on_term)
    try:
        summary = run_experiment(exp, args.out, progress=not args.quiet)
    except (KeyboardInterrupt, SystemError) as e:
        if not _by_interrupt(e):
            raise
        print(f"reuse-torch: interrupted; finished runs are in {Path(args.out) / exp.name / 'runs'}; "
              f"rerun the same command to resume", file=sys.stderr)
        return 130
    finally:
        signal.signal(signal.SIGTERM, old_handler)
    files = write_report(exp, args.out)
    if not args.quiet:
        print(f"{exp.name}: {summary.total} runs ({summary.skipped} already finished, {summary.rendered} rendered, "
              f"{files.failed} failed) in {summary.time_s:.1f} s on executor {exp.executor.type}")
    if args.quiet < 2:
        paths = (files.csv, files.markdown, files.manifest, *files.plots, files.page)
        print(f"wrote {files.csv.parent}/: results.csv, results.md, report.json, plots/, images/, index.html" if args.quiet
              else "\n".join(f"  wrote {p}" for p in paths))
    if summary.reference_error:
        print(f"reuse-torch: the reference failed: {summary.reference_error}", file=sys.stderr)
    for run_id, error in summary.failures:
        print(f"reuse-torch: run {run_id} failed: {error}", file=sys.stderr)
    return 1 if (files.failed or files.missing or summary.reference_error) else 0


# --------------------------------------------------------------------------- report, compare
def cmd_report(args: argparse.Namespace) -> int:
    """``reuse-torch report RESULTS_DIR``: exit 0, or 1 if the experiment has failed or missing runs."""
    from .harness.page import write_experiment_page

    exp_dir = Path(args.results_dir)
    if not exp_dir.is_dir():
        raise InputError(exp_dir, None, "no such directory" if not exp_dir.exists() else "not a directory")
    if args.page_only:
        page = write_experiment_page(exp_dir)
        if args.quiet < 2:
            print(f"wrote {page}")
        return 0
    from .harness.rebuild import rebuild_report
    from .plugins import load_plugins

    load_plugins(args.plugin)
    files = rebuild_report(exp_dir)
    if not args.quiet:
        print(f"{exp_dir.name}: {files.ok} finished runs, {files.failed} failed, {files.missing} missing")
    if args.quiet < 2:
        print(f"wrote {files.csv.parent}/: results.csv, results.md, report.json, plots/, images/, index.html")
    return 1 if (files.failed or files.missing) else 0


def cmd_compare(args: argparse.Namespace) -> int:
    """``reuse-torch compare A.exr ... --reference REF.exr --out DIR``: exit 0."""
    from .harness.compare import write_compare

    metrics = None
    if args.metrics is not None:
        metrics = [m.strip() for m in args.metrics.split(",") if m.strip()]
        if not metrics:
            raise InputError(None, "--metrics", "no metric given")
    page, csv_path, rows, notes = write_compare(args.inputs, args.reference, args.out, metrics, args.title)
    for n in notes:
        print(f"reuse-torch: note: {n}", file=sys.stderr)
    if not args.quiet:
        names = [k for k in rows[0] if k not in ("label", "file")]
        width = max(len(r["label"]) for r in rows)
        print(f"{'':{width}s}  " + "  ".join(f"{m:>12s}" for m in names))
        for r in rows:
            print(f"{r['label']:{width}s}  " + "  ".join(f"{r[m]:12.6g}" for m in names))
    if args.quiet < 2:
        print(f"wrote {page} and {csv_path}")
    return 0


# --------------------------------------------------------------------------- list
def cmd_list(args: argparse.Namespace) -> int:
    from .integrators import METHODS
    from .plugins import load_plugins
    from .samplers import SAMPLERS
    from .scene import BUILTIN_SCENES

    load_plugins(args.plugin)
    what = [args.what] if args.what else ["scenes", "methods", "samplers"]
    if "scenes" in what:
        print("scenes (or any YAML scene file):")
        for name, fn in sorted(BUILTIN_SCENES.items()):
            print(f"  {name:16s} {(fn.__doc__ or '').strip().splitlines()[0]}")
    if "methods" in what:
        print("methods (reuse-torch render SCENE --method M --help for their flags):")
        for name in METHODS:
            m = METHODS[name]
            defaults = " ".join(f"{k}={getattr(v, 'label', v)}" for k, v in m.Params().as_dict().items())
            print(f"  {name:16s} {m.summary}\n  {'':16s}   {defaults}")
    if "samplers" in what:
        print("samplers (for --method adaptive --sampler S):")
        for name in SAMPLERS:
            s = SAMPLERS[name]
            params = " ".join(f"{k}={v}" for k, v in s.Params().as_dict().items())
            print(f"  {name:16s} {s.summary}" + (f"\n  {'':16s}   {params}" if params else ""))
    return 0


COMMANDS = {"render": cmd_render, "run": cmd_run, "report": cmd_report, "compare": cmd_compare, "list": cmd_list}


def _by_interrupt(e: BaseException) -> bool:
    """An exception that a Ctrl-C caused: KeyboardInterrupt itself, or the SystemError numba raises when the
    interrupt lands while a compiled function returns ("returned a result with an exception set")."""
    while e is not None:
        if isinstance(e, KeyboardInterrupt):
            return True
        e = e.__cause__ or e.__context__
    return False


def main(argv: list[str] | None = None) -> int:
    """The ``reuse-torch`` command; exit status 0, 1 (some runs failed), 2 (bad input) or 130 (interrupted).

    Called as the console script (``argv`` None), an interrupted ``render``
    ends with ``os._exit(130)`` once its message is out: numba's and Embree's
    worker threads may still be running, and tearing the interpreter down
    under them can crash it. ``run`` renders in worker processes and exits
    normally, so that multiprocessing releases its semaphores.
    """
    console = argv is None
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("default")
            if argv[:1] == ["render"]:
                args = parse_render(argv)
            else:
                args = build_parser().parse_args(argv)
            code = COMMANDS[args.command](args)
    except InputError as e:
        print(f"reuse-torch: error: {e}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, SystemError) as e:
        if not _by_interrupt(e):
            raise
        print("reuse-torch: interrupted; nothing was written", file=sys.stderr)
        code = 130
    if code == 130 and console and argv[:1] == ["render"]:  # run's pools clean up at a normal exit
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(130)
    return code


if __name__ == "__main__":
    sys.exit(main())
