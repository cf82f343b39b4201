"""The report page in a real browser: headless Chromium opens index.html from disk (file://), no network.

Playwright drives Debian's ``chromium`` (``apt-get install -y chromium``; ``.ci/run`` installs it) through
``executable_path``; nothing is downloaded (no ``playwright install``). Skipped, saying why, only when no
browser or no Playwright is installed. Checks, with real mouse and key events: no console error, no failed
or non-local request; every panel's data decoded at the render size and every plot image loaded at its
file's size; canvas pixels equal to the Python tone mapping (exposure) and colour maps; zoom about the
cursor down to single pixels (nearest neighbour), pan, flips between panels and views, the crop inspector's
numbers against numpy, the table's numbers against results.csv / metrics.csv, sorting; a screenshot.
"""

from __future__ import annotations

import csv
import math
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
import skimage.io

from reuse_torch.cli import main
from reuse_torch.io import read_exr, tonemap_srgb, write_exr
from reuse_torch.report_page.maps import colormap_table, colour_index

CHROMIUM = os.environ.get("REUSE_TORCH_CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"
#: what works on a machine with a closed network (no background connections to be refused)
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]
VIEWPORT = {"width": 1400, "height": 1000}


@pytest.fixture(scope="module")
def chromium():
    """A fresh Chromium profile (its own --user-data-dir), closed after the module."""
    sync_api = pytest.importorskip("playwright.sync_api", reason="Playwright not installed (pip install -e '.[test]')")
    if not Path(CHROMIUM).is_file():
        pytest.skip(f"no Chromium at {CHROMIUM} (apt-get install -y chromium; or set REUSE_TORCH_CHROMIUM)")
    profile = tempfile.mkdtemp(prefix="reuse-torch-chromium-")
    pw = sync_api.sync_playwright().start()
    try:
        ctx = pw.chromium.launch_persistent_context(profile, executable_path=CHROMIUM, args=ARGS, headless=True,
                                                    viewport=VIEWPORT, device_scale_factor=1)
        yield ctx
        ctx.close()
    finally:
        pw.stop()
        shutil.rmtree(profile, ignore_errors=True)


class Opened:
    """A page opened from disk, with what it logged and requested."""

    def __init__(self, ctx, index: Path):
        self.page = ctx.new_page()
        self.errors: list[str] = []
        self.requests: list[str] = []
        self.page.on("console", lambda m: self.errors.append(f"console {m.type}: {m.text}") if m.type == "error" else None)
        self.page.on("pageerror", lambda e: self.errors.append(f"page error: {e}"))
        self.page.on("requestfailed", lambda r: self.errors.append(f"failed: {r.url} {r.failure}"))
        self.page.on("request", lambda r: self.requests.append(r.url))
        self.page.goto(index.resolve().as_uri())
        self.page.wait_for_function("window.viewerState && (window.viewerState.ready || window.viewerState.error)",
                                    timeout=30_000)
        assert self.state()["error"] is None, self.state()["error"]

    def state(self) -> dict:
        return self.page.evaluate("JSON.parse(JSON.stringify(window.viewerState))")

    def check_clean(self) -> None:
        assert not self.errors, self.errors
        assert self.requests and all(u.startswith(("file://", "data:")) for u in self.requests), self.requests

    def pixel(self, i: int, x: int, y: int) -> list[int]:
        """RGB of panel i's canvas at the centre of image pixel (x, y)."""
        return self.page.evaluate("""([i, x, y]) => {
            const c = document.querySelectorAll('#panels canvas')[i], p = reuseViewer.imageToClient(i, x + 0.5, y + 0.5);
            return Array.from(c.getContext('2d').getImageData(p.canvasX, p.canvasY, 1, 1).data).slice(0, 3); }""",
                                  [i, x, y])

    def client(self, i: int, x: float, y: float) -> tuple[int, int]:
        """The client pixel (integers: where the mouse can be) over image point (x, y) of panel i."""
        p = self.page.evaluate("([i, x, y]) => reuseViewer.imageToClient(i, x, y)", [i, x, y])
        return round(p["x"]), round(p["y"])

    def image_at(self, i: int, cx: float, cy: float) -> tuple[float, float]:
        p = self.page.evaluate("([i, x, y]) => reuseViewer.clientToImage(i, x, y)", [i, cx, cy])
        return p["x"], p["y"]


def read_csv(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def lut(name: str) -> np.ndarray:
    return np.frombuffer(bytes.fromhex(colormap_table(name)), np.uint8).reshape(256, 3)


def test_experiment_page_in_chromium(tiny_quick, chromium, tmp_path):
    _, exp_dir = tiny_quick
    o = Opened(chromium, exp_dir / "index.html")
    page = o.page
    doc = page.evaluate("window.REUSE_PAGE")
    W, H = doc["width"], doc["height"]
    panels = doc["panels"]
    st = o.state()
    assert st["panels"] == ["ref", "p1", "p2", "p3", "p4"] and st["mode"] == "grid" and st["view"] == "image"

    # every panel's views decoded at the render size; every plot loaded at its PNG's size
    for p in panels:
        for key in p["views"]:
            n = page.evaluate("([id, k]) => reuseViewer.data(id, k).length", [p["id"], key])
            kind = next(v["kind"] for v in doc["views"] if v["key"] == key)
            assert n == W * H * (3 if kind == "rgb" else 1), (p["id"], key)
    assert page.locator("#panels canvas").count() == len(panels) == 5
    imgs = page.evaluate("Array.from(document.querySelectorAll('#plots img')).map(i => "
                         "[i.getAttribute('src'), i.complete, i.naturalWidth, i.naturalHeight])")
    assert len(imgs) == 3
    for src, complete, w, h in imgs:
        hh, ww = skimage.io.imread(exp_dir / src).shape[:2]
        assert complete and (w, h) == (ww, hh), src

    # EV 0: each panel's canvas shows its own image through the preview's tone mapping
    images = {p["id"]: np.asarray(page.evaluate("([id]) => Array.from(reuseViewer.data(id, 'image'))", [p["id"]]),
                                  np.float32).reshape(H, W, 3) for p in panels}
    ref = read_exr(next(exp_dir / f["path"] for f in panels[0]["files"]))[0]["image"]
    assert np.array_equal(images["ref"], ref)
    for i, p in enumerate(panels):
        for x, y in ((3, 4), (8, 12), (13, 2)):
            assert o.pixel(i, x, y) == list(tonemap_srgb(images[p["id"]][y:y + 1, x:x + 1])[0, 0]), (p["id"], x, y)

    # wheel zoom about the cursor: the image point under it stays put, every panel follows
    cx, cy = o.client(1, 6.3, 9.7)
    under = o.image_at(1, cx, cy)
    page.mouse.move(cx, cy)
    page.mouse.wheel(0, -400)
    page.wait_for_function("window.viewerState.zoom > 1.5")
    st = o.state()
    assert st["zoom"] == pytest.approx(math.exp(400 * 0.0015), rel=1e-9)
    assert o.image_at(1, cx, cy) == pytest.approx(under, abs=1e-9)
    for i, p in enumerate(panels):
        assert o.pixel(i, 6, 9) == list(tonemap_srgb(images[p["id"]][9:10, 6:7])[0, 0])
    # down to single pixels: at the deepest zoom a pixel is 64 screen pixels, nearest neighbour (flat colour)
    for _ in range(12):
        page.mouse.wheel(0, -600)
    page.wait_for_function("window.viewerState.pixelScale >= 63.99")
    st = o.state()
    assert st["pixelScale"] == pytest.approx(64.0, rel=1e-9)
    x0, y0 = o.image_at(1, cx, cy)
    px, py = int(x0), int(y0)
    colours = page.evaluate("""([i, x, y]) => { const c = document.querySelectorAll('#panels canvas')[i];
        const p = reuseViewer.imageToClient(i, x + 0.5, y + 0.5), g = c.getContext('2d');
        return [-25, -10, 0, 10, 25].map(d => Array.from(g.getImageData(p.canvasX + d, p.canvasY - d, 1, 1).data)); }""",
                            [1, px, py])
    want = list(tonemap_srgb(images["p1"][py:py + 1, px:px + 1])[0, 0]) + [255]
    assert all(c == want for c in colours), colours
    # drag pans all panels by the mouse's travel
    before = o.state()
    page.mouse.move(cx, cy)
    page.mouse.down()
    page.mouse.move(cx + 128, cy + 64, steps=4)
    page.mouse.up()
    after = o.state()
    assert after["cx"] == pytest.approx(before["cx"] - 128 / 64, abs=1e-9)
    assert after["cy"] == pytest.approx(before["cy"] - 64 / 64, abs=1e-9)
    page.keyboard.press("r")
    assert o.state()["zoom"] == 1 and o.state()["cx"] == W / 2

    # flips: number keys show one panel, arrows step, m/M the views, i image <-> last map, g back to all
    page.keyboard.press("3")
    st = o.state()
    assert (st["mode"], st["active"]) == ("single", 2)
    hidden = page.evaluate("Array.from(document.querySelectorAll('#panels figure')).map(f => f.hidden)")
    assert hidden == [True, True, False, True, True]
    page.keyboard.press("ArrowRight")
    assert o.state()["active"] == 3
    views = o.state()["views"]
    assert views[:2] == ["image", "seed"] and "relmse" in views
    page.keyboard.press("m")
    assert o.state()["view"] == "seed"
    for _ in range(views.index("relmse") - 1):
        page.keyboard.press("m")
    assert o.state()["view"] == "relmse"
    spec = next(v for v in doc["views"] if v["key"] == "relmse")
    relmse = np.asarray(page.evaluate("Array.from(reuseViewer.data('p3', 'relmse'))"), np.float64).reshape(H, W)
    colours = lut(spec["colormap"])[colour_index(relmse, spec)]
    for x, y in ((2, 3), (10, 7), (15, 15)):
        assert o.pixel(3, x, y) == list(colours[y, x]), (x, y)
    assert page.locator(".colorbar .scale[data-view=relmse]").count() == 1
    page.keyboard.press("i")
    assert o.state()["view"] == "image"
    page.keyboard.press("i")
    assert o.state()["view"] == "relmse"
    for _ in range(views.index("relmse")):
        page.keyboard.press("M")
    assert o.state()["view"] == "image"
    page.keyboard.press("M")
    assert o.state()["view"] == views[-1]  # wraps around
    page.keyboard.press("m")
    page.keyboard.press("g")
    assert o.state()["mode"] == "grid"

    # exposure: +/- keys and the slider act on the linear data (not on the PNGs)
    x, y = 8, 12
    page.keyboard.press("+")
    page.keyboard.press("+")
    assert o.state()["exposure"] == 1.0
    for i, p in enumerate(panels):
        assert o.pixel(i, x, y) == list(tonemap_srgb(images[p["id"]][y:y + 1, x:x + 1], 1.0)[0, 0])
    assert o.pixel(1, x, y) != list(tonemap_srgb(images["p1"][y:y + 1, x:x + 1], 0.0)[0, 0])
    page.locator("#exposure").fill("-3")
    assert o.state()["exposure"] == -3.0 and "-3.0 EV" in page.locator(".toolbar output").inner_text()
    assert o.pixel(2, x, y) == list(tonemap_srgb(images["p2"][y:y + 1, x:x + 1], -3.0)[0, 0])
    page.keyboard.press("e")

    # crop: shift-drag from pixel (2, 3) to pixel (9, 11) selects x 2..9, y 3..11 in every panel
    a, b = o.client(1, 2.5, 3.5), o.client(1, 9.5, 11.5)
    page.keyboard.down("Shift")
    page.mouse.move(*a)
    page.mouse.down()
    page.mouse.move(*b, steps=3)
    page.mouse.up()
    page.keyboard.up("Shift")
    st = o.state()
    assert st["crop"] == {"x0": 2, "y0": 3, "x1": 10, "y1": 12}
    assert page.locator("#crops figure").count() == 5 and len(st["cropStats"]) == 5
    y_crop = ref[3:12, 2:10].astype(np.float64)
    for s in st["cropStats"]:
        x_crop = images[s["panel"]][3:12, 2:10].astype(np.float64)
        assert s["pixels"] == 72 and s["mean"] == pytest.approx(x_crop.mean(), rel=1e-12)
        assert s["rmse"] == pytest.approx(math.sqrt(np.mean((x_crop - y_crop) ** 2)), rel=1e-12, abs=1e-15)
        assert s["relmse"] == pytest.approx(np.mean((x_crop - y_crop) ** 2 / (y_crop**2 + 1e-2)), rel=1e-12, abs=1e-15)

    # the table: the numbers of results.csv, best marked, sortable
    rows = read_csv(exp_dir / "results.csv")
    cells = page.evaluate("Array.from(document.querySelectorAll('table.results tbody tr')).map(tr => "
                          "Object.fromEntries(Array.from(tr.cells).map(td => [td.dataset.col, "
                          "[td.dataset.value, td.textContent, td.classList.contains('best')]])))")
    assert len(cells) == 4
    means = []
    for row, point in zip(cells, doc["table"]["rows"]):
        mine = [r for r in rows if r["point_id"] == point["point_id"]["text"]]
        for col in ("rmse", "relmse", "rmse_indirect", "relmse_indirect", "time_s", "samples_spent"):
            assert float(row[col][0]) == pytest.approx(np.mean([float(r[col]) for r in mine]), rel=1e-15)
        means.append(float(row["rmse"][0]))
    assert [r["rmse"][2] for r in cells] == [m == min(means) for m in means]
    page.locator("table.results th[data-col=rmse]").click()
    order = page.evaluate("Array.from(document.querySelectorAll('table.results td[data-col=rmse]')).map(td => +td.dataset.value)")
    assert order == sorted(means)
    assert page.locator("table.results th[data-col=rmse]").get_attribute("aria-sort") == "ascending"

    shot = tmp_path / "experiment.png"
    page.evaluate("window.scrollTo(0, 0)")
    page.screenshot(path=str(shot), full_page=True)
    assert skimage.io.imread(shot).shape[1] == VIEWPORT["width"]
    o.check_clean()
    page.close()


def test_compare_page_in_chromium(chromium, tmp_path):
    """`reuse-torch compare` of three EXRs: four panels, exposure on the linear data, metrics.csv's numbers."""
    rng = np.random.default_rng(11)
    ref = rng.uniform(0.0, 3.0, (20, 24, 3)).astype(np.float32)
    inputs = []
    for k, sigma in enumerate((0.05, 0.2, 0.4)):
        p = tmp_path / f"render_{k}.exr"
        write_exr(p, {"image": np.maximum(ref + rng.normal(0, sigma, ref.shape), 0).astype(np.float32)})
        inputs.append(p)
    write_exr(tmp_path / "ref.exr", {"image": ref})
    out = tmp_path / "cmp"
    assert main(["compare", *map(str, inputs), "--reference", str(tmp_path / "ref.exr"), "--out", str(out), "-qq"]) == 0
    o = Opened(chromium, out / "index.html")
    page = o.page
    assert o.state()["panels"] == ["ref", "p0", "p1", "p2"]
    metrics = read_csv(out / "metrics.csv")
    for k, r in enumerate(metrics):
        for m in ("rmse", "relmse", "ssim", "flip"):
            v = page.locator(f"table.results tbody tr[data-row='{k}'] td[data-col={m}]").get_attribute("data-value")
            assert float(v) == float(r[m]), (k, m)
    img = read_exr(inputs[1])[0]["image"]
    for ev in (0.0, 2.0):
        if ev:
            for _ in range(4):
                page.keyboard.press("=")
        assert o.state()["exposure"] == ev
        assert o.pixel(2, 5, 7) == list(tonemap_srgb(img[7:8, 5:6], ev)[0, 0])
    page.keyboard.press("2")
    page.keyboard.press("m")
    assert (o.state()["mode"], o.state()["active"], o.state()["view"]) == ("single", 1, "relmse")
    page.evaluate("window.scrollTo(0, 0)")
    page.screenshot(path=str(tmp_path / "compare.png"), full_page=True)
    assert (tmp_path / "compare.png").stat().st_size > 0
    o.check_clean()
    page.close()
