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
    (["render", "cornell_box", "--width", "16000", "--height", "16000"], "needs about"),
    (["render", "cornell_box", "--width", "100000"], "--width"),
    (["render", "cornell_box", "--method", "ilfr", "--mp", "60000"], "needs about"),
    (["render", "cornell_box", "--method", "adaptive", "--rounds", "100000"], "--rounds"),
    (["render", "cornell_box", "--method", "adaptive", "--sampler", "{type: contrast, thresholds: [a, b, c]}"],
     "--sampler (thresholds)"),
])
def test_bad_input_is_one_line_naming_the_field(argv, needle, tmp_path, capsys):
    assert main(argv + ["--out", str(tmp_path), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0] and "Traceback" not in err[0]
    assert not list(tmp_path.iterdir())  # nothing half-written


def test_method_help_lists_that_methods_flags_with_defaults(capsys):
    with pytest.raises(SystemExit) as e:
        main(["render", "cornell_box", "--method", "ilfr", "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert "--mp N" in out and "--n N" in out and "(default: 512)" in out and "--variance-maps" in out
    assert "--spp" not in out and "--mbar2" not in out and "--sampler" not in out
    with pytest.raises(SystemExit):
        main(["render", "cornell_box", "--method", "adaptive", "--help"])
    out = capsys.readouterr().out
    assert "--n2 N" in out and "--mbar2 X" in out and "(default: covariance)" in out and "--no-pool" in out


@pytest.mark.parametrize("argv, needle", [
    (["--method", "ilfr", "--spp", "999"], "--spp is a parameter of method path, not of ilfr"),
    (["--method", "path", "--mbar2", "3"], "--mbar2 is a parameter of method aaf_adaptive, adaptive, not of path"),
    (["--method", "ilfr", "--max-depth", "1"], "--max-depth is a parameter of method path"),
    (["--method", "path", "--bogus", "1"], "unrecognized arguments: --bogus"),
])
def test_a_flag_the_method_does_not_take_is_an_error(argv, needle, tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["render", "cornell_box", *argv, "--out", str(tmp_path)])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0]
    assert not list(tmp_path.iterdir())


def test_list_and_version(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    for name in ("cornell_box", "boxes_room", "path", "ilfr", "adaptive", "covariance", "contrast", "sure"):
        assert f"  {name} " in out
    assert "n=512" in out and "n2=512" in out
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.startswith("reuse-torch ")


def test_reference_flag_prints_the_error_against_a_reference(tmp_path, capsys):
    base = ["render", "cornell_box", "--width", "8", "--height", "8", "--out", str(tmp_path)]
    assert main(base + ["--spp", "16", "--name", "ref", "-qq"]) == 0
    assert main(base + ["--spp", "2", "--reference", str(tmp_path / "ref.exr")]) == 0
    out = capsys.readouterr().out
    assert "against the reference: image: RMSE" in out and "indirect: RMSE" in out
    assert main(base + ["--width", "9", "--reference", str(tmp_path / "ref.exr")]) == 2
    assert "is 8x8, the render is 9x8" in capsys.readouterr().err


@pytest.mark.parametrize("flags, field", [
    (["--name", "../escaped"], "--name"),
    (["--name", ".hidden"], "--name"),
    (["--out", "FILE"], "--out"),
    (["--out", "FILE/below"], "--out"),
])
def test_outputs_are_checked_before_rendering(flags, field, tmp_path, capsys):
    (tmp_path / "FILE").write_text("a file")
    flags = [f.replace("FILE", str(tmp_path / "FILE")) for f in flags]
    out = ["--out", str(tmp_path / "o")] if "--out" not in flags else []
    assert main(["render", "cornell_box", "--width", "8", "--height", "8", *out, *flags]) == 2
    err = capsys.readouterr().err
    assert f": {field}:" in err and "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["FILE"]


def test_a_finished_render_with_nonfinite_values_is_written_and_reported(tmp_path, capsys, monkeypatch):
    from reuse_torch.integrators import PathTracer

    orig = PathTracer.render

    def poisoned(self, *a, **kw):
        r = orig(self, *a, **kw)
        r.layers["variance"][0, 0, 0] = float("inf")
        r.layers["indirect"][1, 1, 1] = 1e39  # beyond float32
        return r

    monkeypatch.setattr(PathTracer, "render", poisoned)
    assert main(["render", "cornell_box", "--width", "8", "--height", "8", "--out", str(tmp_path), "-qq"]) == 1
    err = capsys.readouterr().err
    assert "non-finite values" in err and "variance: 1" in err and "indirect: 1" in err
    layers, _ = read_exr(tmp_path / "cornell_box_path_64spp_s0.exr")
    assert np.isinf(layers["variance"][0, 0, 0]) and np.isinf(layers["indirect"][1, 1, 1])
    assert (tmp_path / "cornell_box_path_64spp_s0.png").exists()


def test_ctrl_c_during_a_render_is_one_line_and_status_130(tmp_path, capsys, monkeypatch):
    from reuse_torch.integrators import PathTracer

    def interrupted(self, *a, **kw):
        raise KeyboardInterrupt

    monkeypatch.setattr(PathTracer, "render", interrupted)
    assert main(["render", "cornell_box", "--width", "8", "--height", "8", "--out", str(tmp_path)]) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == "reuse-torch: interrupted; nothing was written" and "Traceback" not in "".join(err)
    assert not tmp_path.exists() or not list(tmp_path.iterdir())
