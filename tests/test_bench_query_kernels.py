"""scripts/bench_query_kernels.py: two builds of the native query on one captured pass-2 block (README, Method M13)."""

from __future__ import annotations

import pytest

from reuse_torch import native

from .script_loader import load_script
from .test_wide_bvh import needs_native

SMALL = ["--scenes", "cornell_box", "--res", "24", "--n", "8", "--mp", "1", "--reps", "2"]


@pytest.fixture(scope="module")
def bench():
    return load_script("bench_query_kernels")


@needs_native
def test_the_same_build_twice_reports_equal_rows_and_a_ratio(bench, capsys):
    bench.main([str(native.SOURCE_DIR / "disk_walk.c"), *SMALL])
    out = capsys.readouterr().out
    assert "cornell_box:" in out and "rows equal" in out and "new / old x" in out, out


@needs_native
def test_a_build_whose_answers_differ_is_refused(bench, tmp_path):
    """A kernel that drops every ray's surface (steps 2-5 skipped) must stop the comparison, naming the scene."""
    source = (native.SOURCE_DIR / "disk_walk.c").read_text()
    call = "    return query_steps(tree, ray, io, res, leaf_scan(tree, ray, io));"
    assert call in source
    broken = tmp_path / "broken.c"
    broken.write_text(source.replace(call, "    return leaf_scan(tree, ray, io); /* no surface: lo = hi = 0 */"))
    with pytest.raises(SystemExit, match="cornell_box: the new build's rows differ"):
        bench.main([str(native.SOURCE_DIR / "disk_walk.c"), str(broken), *SMALL])


def test_a_revision_that_is_not_one_is_named(bench, tmp_path):
    with pytest.raises(SystemExit, match="neither a C file nor a git revision"):
        bench.kernel_source("no-such-revision-xyz", tmp_path)
