#!/usr/bin/env python
"""Deliberately broken copies of the reuse code, and the default-suite tests that catch each (README, Method M12).

For every mutant: copy the tracked files of this repository to a scratch
folder, apply one textual change to the reuse code, run the physics and
reuse tests there, and print which tests fail. A mutant no test kills is a
hole in the test suite (exit status 1).

    python scripts/check_mutants.py [--only psi,radii2] [--tests tests/test_physics.py ...]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

#: name -> (files, original text, broken text, what it breaks); the text is replaced in every file given
MUTANTS = {
    "psi": (("reuse_torch/integrators/ilfr.py",), "psi=psi.numpy(),", "psi=1.05 * psi.numpy(),",
            "cached sample values psi inflated by 5%"),
    "radii2": (("reuse_torch/reuse/radii.py",), "return r, refit_disk_bvh(bvh, r)",
               "return 2 * r, refit_disk_bvh(bvh, 2 * r)", "disk radii doubled after shrinking"),
    "k48": (("reuse_torch/reuse/radii.py",), "K_NEIGHBOURS = 12", "K_NEIGHBOURS = 48",
            "48 nearest neighbours for the radii instead of 12"),
    "weights": (("reuse_torch/reuse/disk_query.py", "reuse_torch/reuse/pixel_fold.py"), "(1.0 - sd[i, _F]) / total", "1.0 / total",
                "disk weights not the normalised tent (1 - f) / sum(1 - f)"),
}
TESTS = ["tests/test_physics.py", "tests/test_disks.py", "tests/test_ilfr.py", "tests/test_adaptive.py"]


def tracked_files() -> list[str]:
    out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    return [f for f in out.decode().split("\0") if f]


def make_copy(dest: Path, mutant: str) -> None:
    """Tracked files of the repository in ``dest``, with ``mutant`` applied (error if its text is not found once)."""
    for f in tracked_files():
        target = dest / f
        target.parent.mkdir(parents=True, exist_ok=True)
        src = ROOT / f
        if src.is_file():
            target.write_bytes(src.read_bytes())
    paths, old, new, _ = MUTANTS[mutant]
    for path in paths:
        text = (dest / path).read_text()
        if text.count(old) != 1:
            raise SystemExit(f"check_mutants: {path}: the text {old!r} of mutant {mutant!r} occurs "
                             f"{text.count(old)} times (update MUTANTS)")
        (dest / path).write_text(text.replace(old, new))


def failing_tests(dest: Path, tests: list[str]) -> list[str]:
    env = {**os.environ, "PYTHONPATH": str(dest)}
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-rf", *tests],
                       cwd=dest, env=env, capture_output=True, text=True)
    return [line.split()[1] for line in r.stdout.splitlines() if line.startswith("FAILED")]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", default=",".join(MUTANTS), help="comma-separated mutant names")
    ap.add_argument("--tests", nargs="*", default=TESTS)
    args = ap.parse_args()
    survivors = []
    print("| mutant | what it breaks | tests that fail |\n|---|---|---|")
    for name in args.only.split(","):
        with tempfile.TemporaryDirectory(prefix=f"mutant_{name}_") as d:
            make_copy(Path(d), name)
            failed = failing_tests(Path(d), args.tests)
        print(f"| {name} | {MUTANTS[name][3]} | {', '.join(f'`{t}`' for t in failed) or '**none: survives**'} |",
              flush=True)
        if not failed:
            survivors.append(name)
    return 1 if survivors else 0


if __name__ == "__main__":
    sys.exit(main())
