"""The command line: outputs with metadata, one-line errors for bad input."""

from __future__ import annotations

import numpy as np
import pytest

from reuse_torch.cli import main
from reuse_torch.io import read_exr


def test_render_path_writes_exr_and_png_with_metadata(tmp_path, capsys):
    rc = main(["render", "cornell_box", "--spp", "4", "--width", "16", "--height", "12", "--seed", "3",
               "--out", str(tmp_path), "--quiet"])
    assert rc == 0
    layers, meta = read_exr(tmp_path / "cornell_box_path_4spp_s3.exr")
    assert set(layers) >= {"image", "direct", "indirect", "variance"}
    assert layers["image"].shape == (12, 16, 3) and np.isfinite(layers["image"]).all()
    assert meta["seed"] == 3 and meta["spp"] == 4 and meta["method"] == "path" and "git_revision" in meta
    assert (tmp_path / "cornell_box_path_4spp_s3.png").exists()
    assert (tmp_path / "cornell_box_path_4spp_s3.variance.png").exists()


def test_adaptive_summary_is_printed(tmp_path, capsys):
    assert main(["render", "cornell_box", "--method", "adaptive", "--mbar2", "1", "--n2", "4", "--width", "8",
                 "--height", "8", "--out", str(tmp_path)]) == 0
    assert "unsupported rays" in capsys.readouterr().out


def test_render_ilfr_and_adaptive(tmp_path):
    assert main(["render", "cornell_box", "--method", "ilfr", "--mp", "2", "--n", "8", "--width", "16", "--height", "16",
                 "--variance-maps", "--out", str(tmp_path), "--quiet"]) == 0
    layers, meta = read_exr(tmp_path / "cornell_box_ilfr_mp2_n8_s0.exr")
    assert {"heuristic", "support", "V", "C", "predicted_variance"} <= set(layers) and meta["n"] == 8
    assert main(["render", "cornell_box", "--method", "adaptive", "--sampler", "contrast", "--m1", "4", "--mbar2", "2",
                 "--no-pool", "--n2", "8", "--width", "16", "--height", "16", "--out", str(tmp_path), "--quiet"]) == 0
    layers, meta = read_exr(tmp_path / "cornell_box_adaptive_contrast_m4n16_mbar2_n8_s0.exr")
    assert meta["sampler"] == "contrast" and meta["pool"] is False and "allocation" in layers


@pytest.mark.parametrize("argv, needle", [
    (["render", "no_such_scene"], "unknown scene"),
    (["render", "missing.yaml"], "missing.yaml"),
    (["render", "cornell_box", "--method", "nope"], "unknown method"),
    (["render", "cornell_box", "--method", "adaptive", "--sampler", "nope"], "unknown sampler"),
    (["render", "cornell_box", "--max-depth", "0"], "--max-depth"),
    (["render", "cornell_box", "--method", "adaptive", "--mbar2", "inf"], "--mbar2"),
    (["render", "cornell_box", "--method", "adaptive", "--mbar2", "1e12"], "--mbar2"),
    (["render", "cornell_box", "--method", "adaptive", "--sampler", "oracle"], "oracle"),
    (["render", "cornell_box", "--method", "ilfr", "--mp", "99999999"], "--mp"),
])
def test_bad_input_is_one_line_naming_the_field(argv, needle, tmp_path, capsys):
    assert main(argv + ["--out", str(tmp_path), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0] and "Traceback" not in err[0]
    assert not list(tmp_path.iterdir())  # nothing half-written
