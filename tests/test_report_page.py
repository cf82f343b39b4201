"""The report page's data (reuse_torch.report_page, harness/page.py, harness/compare.py): panels, views, numbers.

What the browser shows is decided here, in the page document; tests/test_report_browser.py checks
that the viewer draws it.
"""

from __future__ import annotations

import base64
import csv
import json
import math
import re
import zlib
from pathlib import Path

import numpy as np
import pytest

from reuse_torch.cli import main
from reuse_torch.harness.page import experiment_page
from reuse_torch.io import read_exr, write_exr
from reuse_torch.metrics import flip, mean_and_stderr, relmse, rmse, ssim
from reuse_torch.report_page import Column, page_document, panel_blobs
from reuse_torch.report_page.codec import decode_float32, encode_float32
from reuse_torch.report_page.maps import VIEWS, abs_map, colour_index, relmse_map, shared_scale
from reuse_torch.report_page.model import best_rows


def read_csv(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


# --------------------------------------------------------------------------- codec
def test_codec_layout_by_hand():
    """1.0 and -2.0 as little-endian float32 are 00 00 80 3f and 00 00 00 c0: byte planes 00 00 | 00 00 | 80 00 | 3f c0."""
    text = encode_float32(np.array([1.0, -2.0]))
    assert zlib.decompress(base64.b64decode(text)) == bytes([0, 0, 0, 0, 0x80, 0, 0x3F, 0xC0])


def test_codec_round_trip_is_bit_exact():
    rng = np.random.default_rng(3)
    a = (rng.standard_normal((7, 5, 3)) * 10.0 ** rng.integers(-40, 30, (7, 5, 3))).astype(np.float32)
    a[0, 0] = [0.0, -0.0, np.float32(1e-45)]  # zeros and a denormal
    b = decode_float32(encode_float32(a), a.shape)
    assert b.dtype == np.float32 and np.array_equal(a.view(np.uint32), b.view(np.uint32))


# --------------------------------------------------------------------------- maps
def test_relmse_map_by_hand():
    x = np.array([[[0.5, 1.0, 2.0]]])
    y = np.array([[[0.4, 1.0, 1.0]]])
    var = np.array([[[0.02, 0.0, 0.1]]])
    # n = 4: ((0.1^2 + 3/4 0.02) / (0.16 + 0.01) + 0 + (1 + 3/4 0.1) / (1 + 0.01)) / 3
    want = ((0.01 + 0.015) / 0.17 + 0.0 + 1.075 / 1.01) / 3
    assert relmse_map(x, y, var, 4)[0, 0] == pytest.approx(want, rel=1e-15)
    assert relmse_map(x, y)[0, 0] == pytest.approx((0.01 / 0.17 + 1 / 1.01) / 3, rel=1e-15)
    assert abs_map(x, y)[0, 0] == pytest.approx((0.1 + 0 + 1) / 3, rel=1e-15)


def test_relmse_map_over_seeds_averages_the_runs_relmse():
    """mean over pixels of the seed form == mean over seeds of relmse(x_s, y): the table's number."""
    rng = np.random.default_rng(0)
    y = rng.uniform(0.0, 2.0, (6, 5, 3))
    xs = y + rng.normal(0.1, 0.3, (5, 6, 5, 3))
    m = relmse_map(xs.mean(0), y, xs.var(0, ddof=1), len(xs))
    assert m.mean() == pytest.approx(np.mean([relmse(x, y) for x in xs]), rel=1e-12)


def test_shared_scales():
    log = VIEWS["relmse"]
    # 0, 1e-9 and 1 .. 1000 over two panels: the top is the 99.5th percentile of the positive values (an outlier
    # of 1000 does not set it), the bottom four decades below it (1e-9 is further down)
    a, b = np.array([[0.0, 1e-9]]), np.arange(1.0, 1001.0).reshape(20, 50)
    s = shared_scale(log, [a, b])
    want = np.percentile(np.concatenate([[1e-9], np.arange(1.0, 1001.0)]), 99.5)
    assert s["scale"] == "log" and s["vmax"] == pytest.approx(want, rel=1e-15) and 990 < want < 1000
    assert s["vmin"] == pytest.approx(want / 1e4, rel=1e-15)
    assert shared_scale(VIEWS["allocation"], [np.array([[1.0, 28.0]]), np.array([[4.0, 4.0]])]) == \
        {"scale": "linear", "vmin": 0.0, "vmax": 28.0}
    assert shared_scale(log, [np.array([[-1.0, 2.0]])]) == {"scale": "linear", "vmin": -1.0, "vmax": 2.0}
    assert shared_scale(log, [np.zeros((2, 2))]) == {"scale": "linear", "vmin": 0.0, "vmax": 1.0}
    assert shared_scale(VIEWS["score"], [np.ones((2, 2))]) == {"scale": "log", "vmin": 0.1, "vmax": 1.0}


def test_colour_index_ends_and_middle():
    log = {"scale": "log", "vmin": 1e-4, "vmax": 1.0}
    assert list(colour_index(np.array([0.0, 1e-6, 1e-4, 1e-2, 1.0, 5.0]), log)) == [0, 0, 0, 128, 255, 255]
    lin = {"scale": "linear", "vmin": 0.0, "vmax": 4.0}
    assert list(colour_index(np.array([-1.0, 0.0, 1.0, 2.0, 4.0]), lin)) == [0, 0, 64, 128, 255]


def test_best_rows_lower_higher_ties_and_missing():
    cols = [Column("rmse", "RMSE", "number", "lower"), Column("ssim", "SSIM", "number", "higher"),
            Column("samples", "samples", "number"), Column("method", "method")]
    rows = [{"rmse": {"value": 0.2}, "ssim": {"value": 0.9}, "samples": {"value": 1.0}},
            {"rmse": {"value": 0.1}, "ssim": {"value": None}, "samples": {"value": 2.0}},
            {"rmse": {"value": 0.1}, "ssim": {"value": 0.95}, "samples": {"value": 3.0}}]
    assert best_rows(cols, rows) == {"rmse": [1, 2], "ssim": [2]}


# --------------------------------------------------------------------------- the experiment page
def test_experiment_page_panels_and_views(tiny_quick):
    _, exp_dir = tiny_quick
    page = experiment_page(exp_dir)
    report = json.loads((exp_dir / "report.json").read_text())
    assert [p.role for p in page.panels] == ["reference"] + ["point"] * 4
    assert [p.label for p in page.panels] == ["reference", "ilfr", "ilfr", "adaptive: uniform", "adaptive: covariance"]
    assert [p.sublabel for p in page.panels[1:3]] == ["mp=1, n=16", "mp=4, n=16"]
    assert "rmse_indirect" in report["metrics"]  # an indirect metric: the indirect views are there
    assert set(page.panels[0].views) == {"image", "indirect"}
    for p, point in zip(page.panels[1:], report["points"]):
        layers, _ = read_exr(exp_dir / "images" / f"{point['point_id']}.exr")
        stats = {"variance", "indirect_variance", "heuristic", "allocation", "score", "support"} & set(layers)
        assert {"variance", "indirect_variance", "heuristic", "support"} <= stats
        assert set(p.views) == {"image", "seed", "indirect", "relmse", "relmse_indirect", "abs"} | stats, p.label
        assert (p.label.startswith("adaptive")) == ("allocation" in p.views)
    doc = page_document(page)
    assert [v["key"] for v in doc["views"]] == ["image", "seed", "indirect", "relmse", "relmse_indirect", "abs",
                                               "variance", "indirect_variance", "heuristic", "allocation", "score",
                                               "support"]
    assert (exp_dir / "index.html").is_file() and (exp_dir / "page" / "panel-4.js").is_file()


def test_experiment_page_images_are_the_files(tiny_quick):
    """image = images/<point>.exr, seed = the first seed's run EXR, relmse's pixel mean = the CSV's mean relMSE,
    abs = |mean - ref|; the encoded blobs decode to exactly these arrays."""
    _, exp_dir = tiny_quick
    page = experiment_page(exp_dir)
    report = json.loads((exp_dir / "report.json").read_text())
    rows = read_csv(exp_dir / "results.csv")
    ref = read_exr(exp_dir / report["reference"]["file"])[0]["image"]
    assert np.array_equal(page.panels[0].views["image"], ref)
    for p, point in zip(page.panels[1:], report["points"]):
        pid = point["point_id"]
        mine = sorted((r for r in rows if r["point_id"] == pid), key=lambda r: int(r["seed"]))
        mean = read_exr(exp_dir / "images" / f"{pid}.exr")[0]["image"]
        assert np.array_equal(p.views["image"], mean)
        assert np.array_equal(p.views["seed"], read_exr(exp_dir / "runs" / f"{mine[0]['run_id']}.exr")[0]["image"])
        # float32 storage of the mean and variance images: agreement to ~1e-6, not bit-for-bit
        assert p.views["relmse"].mean() == pytest.approx(np.mean([float(r["relmse"]) for r in mine]), rel=2e-5)
        assert p.views["relmse_indirect"].mean() == pytest.approx(
            np.mean([float(r["relmse_indirect"]) for r in mine]), rel=2e-5)
        assert np.array_equal(p.views["indirect"], read_exr(exp_dir / "images" / f"{pid}.exr")[0]["indirect"])
        np.testing.assert_allclose(p.views["abs"], np.abs(mean.astype(np.float64) - ref).mean(axis=2), rtol=1e-12)
        blobs = panel_blobs(page, p)
        for key, a in p.views.items():
            assert np.array_equal(decode_float32(blobs[key]["data"], tuple(blobs[key]["shape"])),
                                  np.asarray(a, np.float32)), key


def test_experiment_table_equals_results_csv(tiny_quick):
    _, exp_dir = tiny_quick
    doc = page_document(experiment_page(exp_dir))
    rows = read_csv(exp_dir / "results.csv")
    table = doc["table"]
    keys = [c["key"] for c in table["columns"]]
    metrics = ["rmse_indirect", "relmse_indirect", "rmse", "relmse"]  # configs/example_tiny.yaml's, in its order
    assert keys == ["method", "sampler", "mp", "n", "m1", "n1", "mbar2", "n2", "pool", "seeds", "samples_spent",
                    "time_s", *metrics]
    assert len(table["rows"]) == 4
    for row in table["rows"]:
        mine = [r for r in rows if r["point_id"] == row["point_id"]["text"]]
        assert row["seeds"]["text"] == "2" and row["method"]["text"] == mine[0]["method"]
        for col in ("samples_spent", "time_s", *metrics):
            vals = np.array([float(r[col]) for r in mine])
            assert row[col]["value"] == pytest.approx(vals.mean(), rel=1e-15)
            assert row[col]["se"] == pytest.approx(vals.std(ddof=1) / math.sqrt(2), rel=1e-12)
            m, se = mean_and_stderr(vals)
            digits = {"samples_spent": 6, "time_s": 3}.get(col, 4)
            assert row[col]["text"] == (f"{m:.{digits}g} ± {se:.2g}" if se else f"{m:.{digits}g}")
    for col in ("time_s", *metrics):
        vals = [r[col]["value"] for r in table["rows"]]
        assert table["best"][col] == [int(np.argmin(vals))]
    assert "samples_spent" not in table["best"]  # fewer samples is not "better"
    md = (exp_dir / "results.md").read_text()
    for row in table["rows"]:  # the same cells as results.md
        assert row["rmse"]["text"] in md and row["relmse"]["text"] in md


def test_experiment_page_files_and_provenance(tiny_quick):
    _, exp_dir = tiny_quick
    doc = page_document(experiment_page(exp_dir))
    report = json.loads((exp_dir / "report.json").read_text())
    for p in doc["panels"]:
        for f in p["files"]:
            assert (exp_dir / f["path"]).is_file(), f
    assert [f["path"] for f in doc["panels"][1]["files"]] == [
        f"images/{report['points'][0]['point_id']}.exr", *(f"runs/{r}.exr" for r in report["points"][0]["runs"])]
    assert [p["path"] for p in doc["plots"]] == report["files"]["plots"]
    items = dict(doc["provenance"][1]["items"])
    assert items["git_revision"] == report["environment"]["git_revision"] and items["machine"]
    assert "name: tiny" in doc["provenance"][2]["text"]
    assert any("1e-2" in c for c in doc["conventions"])
    html = (exp_dir / "index.html").read_text()
    scripts = re.findall(r'<script src="([^"]+)"', html)
    assert scripts == ["page/data.js", *(f"page/panel-{k}.js" for k in range(5)), "page/viewer.js"]
    assert all((exp_dir / s).is_file() for s in scripts) and "http" not in html.replace("https://", "")


def test_experiment_page_without_reference_and_with_a_failed_point(tiny_quick, tmp_path):
    """No reference (it failed): no reference panel and no error views. A point whose runs all failed: no
    panel, its row says 0/2 seeds with no numbers, and it is never the best."""
    import shutil

    out, exp_dir = tiny_quick
    d = tmp_path / exp_dir.name
    shutil.copytree(exp_dir, d)
    rows = read_csv(d / "results.csv")
    failed = rows[0]["point_id"]
    for r in rows:
        if r["point_id"] == failed:
            r.update(status="failed", rmse="", relmse="", samples_spent="", time_s="", error="boom")
    with open(d / "results.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    page = experiment_page(d)  # the reference file (../cache/reference/...) does not exist beside the copy
    assert [p.role for p in page.panels] == ["point"] * 3
    assert all(set(p.views) & {"relmse", "abs"} == set() for p in page.panels)
    assert "no reference" in page.subtitle
    doc = page_document(page)
    row = next(r for r in doc["table"]["rows"] if r["point_id"]["text"] == failed)
    assert row["seeds"]["text"] == "0/2" and row["rmse"] == {"text": "–", "value": None, "se": None, "n": 0}
    assert doc["table"]["rows"].index(row) not in doc["table"]["best"]["rmse"]


# --------------------------------------------------------------------------- compare
@pytest.fixture
def exrs(tmp_path):
    """A reference and three inputs: ours (an 'image' layer + statistic layers), Mitsuba-like (main RGBA),
    pbrt-like (main RGB and other channels)."""
    rng = np.random.default_rng(5)
    ref = rng.uniform(0.05, 1.5, (12, 14, 3)).astype(np.float32)
    a = (ref + rng.normal(0, 0.1, ref.shape)).astype(np.float32)
    b = (ref * 1.1).astype(np.float32)
    c = (ref + 0.05).astype(np.float32)
    write_exr(tmp_path / "ref.exr", {"image": ref})
    write_exr(tmp_path / "ours.exr", {"image": a, "heuristic": rng.uniform(0, 1, (12, 14)),
                                      "allocation": np.full((12, 14), 3.0)})
    import OpenEXR  # main R, G, B, A channels, as Mitsuba writes them

    channels = {c: np.ascontiguousarray(b[..., i]) for i, c in enumerate("RGB")} | {"A": np.ones((12, 14), np.float32)}
    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}, channels).write(
        str(tmp_path / "mitsuba.exr"))
    write_exr(tmp_path / "pbrt.exr", {"rgb": c, "albedo": np.ones((12, 14, 3))})
    return tmp_path, ref, {"ours": a, "mitsuba": b, "pbrt": c}


def test_compare_metrics_and_page(exrs, capsys):
    d, ref, images = exrs
    out = d / "cmp"
    assert main(["compare", str(d / "ours.exr"), str(d / "mitsuba.exr"), str(d / "pbrt.exr"),
                 "--reference", str(d / "ref.exr"), "--out", str(out)]) == 0
    rows = read_csv(out / "metrics.csv")
    assert [r["label"] for r in rows] == ["ours", "mitsuba", "pbrt"]
    for r in rows:
        x = images[r["label"]].astype(np.float64)
        assert float(r["rmse"]) == rmse(x, ref) and float(r["relmse"]) == relmse(x, ref)
        assert float(r["ssim"]) == ssim(x, ref) and float(r["flip"]) == flip(x, ref)
    # by hand: pbrt is ref + 0.05 everywhere, mitsuba is 1.1 ref
    assert float(rows[2]["rmse"]) == pytest.approx(0.05, rel=1e-5)
    assert float(rows[1]["rmse"]) == pytest.approx(0.1 * math.sqrt(np.mean(ref.astype(np.float64) ** 2)), rel=1e-5)
    js = (out / "page" / "data.js").read_text()
    doc = json.loads(js[js.index("=") + 1:].rstrip().rstrip(";"))
    assert [p["label"] for p in doc["panels"]] == ["reference", "ours", "mitsuba", "pbrt"]
    assert doc["panels"][1]["views"] == ["image", "relmse", "abs", "heuristic", "allocation"]
    assert doc["panels"][2]["views"] == doc["panels"][3]["views"] == ["image", "relmse", "abs"]
    assert doc["table"]["best"]["rmse"] == [int(np.argmin([float(r["rmse"]) for r in rows]))]
    assert doc["table"]["best"]["ssim"] == [int(np.argmax([float(r["ssim"]) for r in rows]))]
    assert "ours" in capsys.readouterr().out


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("reuse-torch: error: "), err
    return err[0]


@pytest.mark.parametrize("case, needle", [
    ("missing", "missing.exr: input: no such file"),
    ("garbage", "garbage.exr: input: cannot read the EXR"),
    ("size", "small.exr: input: is 7x12, the reference"),
    ("nan", "nan.exr: input (layer 'image'): 1 non-finite values"),
    ("no_rgb", "gray.exr: input: no RGB 'image' layer"),
    ("ref_missing", "nope.exr: --reference: no such file"),
    ("metric", "--metrics: unknown metric 'rmsee'"),
    ("indirect", "ours.exr: --metrics: rmse_indirect needs an 'indirect' layer"),
])
def test_compare_bad_input_is_one_line(exrs, capsys, case, needle):
    d, ref, _ = exrs
    (d / "garbage.exr").write_bytes(b"not an exr at all")
    write_exr(d / "small.exr", {"image": ref[:, :7]})
    bad = ref.copy()
    bad[1, 2, 0] = np.nan
    write_exr(d / "nan.exr", {"image": bad}, allow_nonfinite=True)
    write_exr(d / "gray.exr", {"rgb": ref[..., 0]})
    inputs = {"missing": "missing.exr", "garbage": "garbage.exr", "size": "small.exr", "nan": "nan.exr",
              "no_rgb": "gray.exr"}.get(case, "ours.exr")
    argv = ["compare", str(d / inputs), "--reference", str(d / ("nope.exr" if case == "ref_missing" else "ref.exr")),
            "--out", str(d / "cmp")]
    argv += {"metric": ["--metrics", "rmse,rmsee"], "indirect": ["--metrics", "rmse_indirect"]}.get(case, [])
    assert main(argv) == 2
    assert needle in _one_line_error(capsys)
    assert not (d / "cmp" / "index.html").exists()


# --------------------------------------------------------------------------- reuse-torch report
def test_report_rebuilds_an_interrupted_experiment(tiny_quick, tmp_path, capsys, monkeypatch):
    """A folder whose tables and page are gone (a run stopped before its report): `report` rebuilds the same
    results.csv and the page from the run records; --page-only rebuilds the page alone."""
    import shutil

    out, exp_dir = tiny_quick
    copy = tmp_path / "results" / "local"
    shutil.copytree(out, copy)
    d = copy / exp_dir.name
    want_csv = (d / "results.csv").read_text()
    for name in ("results.csv", "results.md", "index.html"):
        (d / name).unlink()
    shutil.rmtree(d / "page")
    # report.json names the config as the run was given it: relative, found from a folder above the results
    config = tmp_path / "configs" / "example_tiny.yaml"
    config.parent.mkdir()
    shutil.copy(Path(__file__).resolve().parent.parent / "configs" / "example_tiny.yaml", config)
    manifest = json.loads((d / "report.json").read_text())
    (d / "report.json").write_text(json.dumps({**manifest, "config": "configs/example_tiny.yaml"}))
    monkeypatch.chdir(d)
    assert main(["report", str(d), "--quiet", "--quiet"]) == 0
    assert (d / "results.csv").read_text() == want_csv
    assert (d / "index.html").is_file() and (d / "page" / "panel-4.js").is_file()
    (d / "index.html").unlink()
    assert main(["report", str(d), "--page-only", "-qq"]) == 0 and (d / "index.html").is_file()
    config.write_text(config.read_text().replace("mp: [1, 4]", "mp: [1, 2]"))  # edited since the run
    assert main(["report", str(d), "-qq"]) == 2
    assert "example_tiny.yaml: runs: the config's points differ" in _one_line_error(capsys)
    assert main(["report", str(tmp_path / "nothing-here")]) == 2
    assert "no such directory" in _one_line_error(capsys)
    assert main(["report", str(tmp_path), "--page-only"]) == 2
    assert "report.json: no report.json" in _one_line_error(capsys)
