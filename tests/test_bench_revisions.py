"""scripts/bench_revisions.py: a revision exported as a package of its own, and the paired summary it prints."""

from __future__ import annotations

import importlib
import math
import sys

import numpy as np
import pytest

from .script_loader import load_script


@pytest.fixture(scope="module")
def bench():
    return load_script("bench_revisions")


def test_a_revision_imports_beside_the_working_tree(bench, tmp_path, monkeypatch):
    name = bench.export_revision("HEAD", tmp_path)
    assert name.startswith("reuse_rev_") and (tmp_path / name / "__init__.py").is_file()
    assert bench.export_revision("HEAD", tmp_path) == name  # asked for twice: exported once
    monkeypatch.syspath_prepend(str(tmp_path))
    try:
        pass2 = importlib.import_module(name + ".integrators.ilfr_pass2")
        assert pass2.__file__.startswith(str(tmp_path)) and callable(pass2.reconstruct)
    finally:
        for mod in [m for m in sys.modules if m == name or m.startswith(name + ".")]:
            del sys.modules[mod]


def test_a_bad_revision_is_named(bench, tmp_path):
    with pytest.raises(SystemExit, match="'no-such-rev' is not a revision"):
        bench.export_revision("no-such-rev", tmp_path)


def test_the_summary_is_the_mean_log_ratio_and_its_z(bench):
    ratios = [0.8, 0.9, 1.0, 0.85]
    logs = np.log(ratios)
    se = logs.std(ddof=1) / math.sqrt(4)
    text = bench.log_ratio_summary(ratios)
    assert text.startswith(f"x{np.median(ratios):.3f} ") and f"{logs.mean():+.3f} +- {se:.3f}" in text
    assert f"z = {logs.mean() / se:+.1f}" in text
