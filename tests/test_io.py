"""EXR / PNG / atomic-write tests for reuse_torch.io."""

from __future__ import annotations

import json
import math
import os

import numpy as np
import OpenEXR
import pytest
import skimage.io
import torch

from reuse_torch.io import (
    atomic_path,
    atomic_write,
    atomic_write_json,
    atomic_write_text,
    read_exr,
    save_image,
    tonemap_srgb,
    write_exr,
    write_false_color_png,
    write_png,
)


def _layers(h: int = 5, w: int = 7, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        "rgb": rng.uniform(0, 10, (h, w, 3)).astype(np.float32),
        "albedo": torch.from_numpy(rng.uniform(0, 1, (h, w, 3)).astype(np.float32)),
        "variance": rng.uniform(0, 1, (h, w)).astype(np.float32),
    }


def _file_channels(path) -> list[str]:
    with OpenEXR.File(str(path), separate_channels=True) as f:
        return sorted(f.channels())


def test_exr_round_trip_values_and_channel_names(tmp_path):
    layers = _layers()
    p = tmp_path / "out.exr"
    write_exr(p, layers)
    assert _file_channels(p) == sorted(
        ["R", "G", "B", "albedo.R", "albedo.G", "albedo.B", "variance.Y"]
    )
    got, meta = read_exr(p)
    assert set(got) == {"rgb", "albedo", "variance"} and meta == {}
    for name, ref in layers.items():
        ref = np.asarray(ref)
        assert got[name].dtype == np.float32 and got[name].shape == ref.shape
        np.testing.assert_array_equal(got[name], ref)  # float32 storage: bit exact


def test_exr_channel_values_in_file(tmp_path):
    """Each channel holds the right plane (catches R/G/B swaps independent of read_exr)."""
    img = np.zeros((2, 3, 3), np.float32)
    img[..., 0], img[..., 1], img[..., 2] = 1.0, 2.0, 3.0
    p = tmp_path / "c.exr"
    write_exr(p, {"": img, "aov": img * 10})
    with OpenEXR.File(str(p), separate_channels=True) as f:
        ch = {k: np.asarray(v.pixels) for k, v in f.channels().items()}
    assert ch["R"].dtype == np.float32
    for c, v in zip("RGB", (1.0, 2.0, 3.0)):
        assert np.all(ch[c] == v) and np.all(ch[f"aov.{c}"] == 10 * v)


def test_exr_half(tmp_path):
    img = np.full((2, 2, 3), 0.1, np.float32)
    p = tmp_path / "h.exr"
    write_exr(p, {"rgb": img}, half=True)
    with OpenEXR.File(str(p), separate_channels=True) as f:
        assert f.channels()["R"].pixels.dtype == np.float16
    got, _ = read_exr(p)
    assert got["rgb"].dtype == np.float32
    np.testing.assert_allclose(got["rgb"], img, rtol=1e-3)
    with pytest.raises(ValueError, match="overflowing float16"):
        write_exr(tmp_path / "o.exr", {"rgb": img * 1e6}, half=True)


def test_exr_metadata_types(tmp_path):
    meta = {"seed": 1234, "spp": 64, "method": "restir", "time": 12.345678901234567,
            "git": "a1b2c3d", "bigint": 2**40, "flag": True, "numpy_int": np.int64(7),
            "numbers": [1, 2.5]}
    p = tmp_path / "m.exr"
    write_exr(p, {"rgb": np.ones((2, 2, 3))}, meta)
    _, got = read_exr(p)
    assert got == {**meta, "numpy_int": 7}
    for k in ("seed", "spp", "bigint", "numpy_int"):
        assert type(got[k]) is int
    assert type(got["time"]) is float and got["time"] == meta["time"]
    assert type(got["method"]) is str and type(got["flag"]) is bool
    with pytest.raises(ValueError, match="bad"):
        write_exr(tmp_path / "n.exr", {"rgb": np.ones((2, 2, 3))}, {"bad": math.nan})


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_exr_refuses_nonfinite(tmp_path, bad):
    img = np.ones((4, 4, 3), np.float32)
    img[1, 2, 0] = bad
    img[3, 3, :] = bad
    p = tmp_path / "bad.exr"
    with pytest.raises(ValueError, match=r"'albedo'.* 2 of 16 pixels"):
        write_exr(p, {"rgb": np.ones((4, 4, 3)), "albedo": img})
    assert not p.exists() and list(tmp_path.iterdir()) == []
    write_exr(p, {"albedo": img}, allow_nonfinite=True)
    got, _ = read_exr(p)
    assert np.isnan(got["albedo"][1, 2, 0]) == math.isnan(bad)
    assert not np.isfinite(got["albedo"][1, 2, 0])


def test_exr_shape_errors(tmp_path):
    with pytest.raises(ValueError, match="shape"):
        write_exr(tmp_path / "a.exr", {"rgb": np.ones((2, 2, 4))})
    with pytest.raises(ValueError, match="other layers"):
        write_exr(tmp_path / "a.exr", {"rgb": np.ones((2, 2, 3)), "x": np.ones((3, 2))})


def test_atomic_write_failure_leaves_old_file(tmp_path):
    p = tmp_path / "result.json"
    p.write_text("old")

    def writer(tmp):
        assert tmp.parent == p.parent and tmp.suffix == ".json" and tmp != p
        tmp.write_text("partial")
        raise RuntimeError("crash mid-write")

    with pytest.raises(RuntimeError):
        atomic_write(p, writer)
    assert p.read_text() == "old"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["result.json"]

    with pytest.raises(RuntimeError), atomic_path(tmp_path / "new.exr") as tmp:
        tmp.write_text("partial")
        raise RuntimeError
    assert sorted(x.name for x in tmp_path.iterdir()) == ["result.json"]


def test_atomic_exr_failure_leaves_old_file(tmp_path, monkeypatch):
    p = tmp_path / "img.exr"
    write_exr(p, {"rgb": np.ones((2, 2, 3))})
    before = p.read_bytes()

    class Boom:
        def __init__(self, *a):
            pass

        def write(self, path):
            with open(path, "wb") as f:
                f.write(b"trunc")
            raise OSError("disk full")

    monkeypatch.setattr(OpenEXR, "File", Boom)
    with pytest.raises(OSError):
        write_exr(p, {"rgb": np.zeros((2, 2, 3))})
    assert p.read_bytes() == before
    assert [x.name for x in tmp_path.iterdir()] == ["img.exr"]


def test_atomic_write_text_json(tmp_path):
    p = tmp_path / "sub" / "r.json"
    atomic_write_json(p, {"b": 1, "a": [1.5]})
    assert p.read_text() == '{\n  "a": [\n    1.5\n  ],\n  "b": 1\n}\n'
    assert json.loads(p.read_text()) == {"a": [1.5], "b": 1}
    with pytest.raises(ValueError):
        atomic_write_json(p, {"a": math.nan})
    assert json.loads(p.read_text()) == {"a": [1.5], "b": 1}
    atomic_write_text(tmp_path / "t.txt", "hi")
    assert (tmp_path / "t.txt").read_text() == "hi"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["sub", "t.txt"]
    umask = os.umask(0)
    os.umask(umask)
    assert p.stat().st_mode & 0o777 == 0o666 & ~umask  # like open(), not mkstemp's 0o600


def test_srgb_known_values():
    lin = np.array([[[0.0, 1.0, 0.5], [0.0031308, 2.0, -1.0]]])
    u8 = tonemap_srgb(lin)
    assert u8.dtype == np.uint8
    # 0.0031308 * 12.92 * 255 = 10.31; 0.5 -> 1.055 * 0.5^(1/2.4) - 0.055 = 0.73536 -> 187.5 -> 188
    np.testing.assert_array_equal(u8, [[[0, 255, 188], [10, 255, 0]]])
    # exposure: 0.25 * 2^1 = 0.5
    assert tonemap_srgb(np.full((1, 1, 3), 0.25), exposure=1.0)[0, 0, 0] == 188
    # both branches meet at the boundary (continuity of the piecewise OETF)
    from reuse_torch.io import srgb_oetf

    lo, hi = srgb_oetf(np.array([0.0031308, 0.0031308 + 1e-12]))
    assert abs(lo - 0.0031308 * 12.92) < 1e-12 and abs(hi - lo) < 1e-6
    assert abs(srgb_oetf(np.array(0.5)) - (1.055 * 0.5 ** (1 / 2.4) - 0.055)) < 1e-15
    with pytest.raises(ValueError, match="non-finite"):
        tonemap_srgb(np.array([[[math.nan, 0, 0]]]))


def test_png_written_and_readable(tmp_path):
    img = torch.linspace(0, 1, 4 * 6 * 3).reshape(4, 6, 3)
    p = tmp_path / "prev.png"
    write_png(p, img)
    back = skimage.io.imread(p)
    assert back.dtype == np.uint8 and back.shape == (4, 6, 3)
    np.testing.assert_array_equal(back, tonemap_srgb(img))

    q = tmp_path / "var.png"
    m = np.linspace(0, 1, 1000).reshape(20, 50)
    m[0, 0] = 1e6  # outlier: must not wash out the map
    vmax = write_false_color_png(q, m)
    assert vmax < 2.0
    fc = skimage.io.imread(q)
    assert fc.shape == (20, 50, 3) and fc.dtype == np.uint8
    assert len({tuple(c) for c in fc.reshape(-1, 3)}) > 50


def test_save_image(tmp_path):
    layers = _layers()
    base = tmp_path / "cbox_1.5"
    paths = save_image(base, layers, {"spp": 4})
    names = sorted(p.name for p in paths)
    assert names == sorted(["cbox_1.5.exr", "cbox_1.5.png", "cbox_1.5.albedo.png", "cbox_1.5.variance.png"])
    assert sorted(p.name for p in tmp_path.iterdir()) == names
    got, meta = read_exr(tmp_path / "cbox_1.5.exr")
    assert meta == {"spp": 4} and set(got) == set(layers)
    # a false-colour preview carries its scale: the map magnified to >= 256 px wide (here 7 -> 37 x), a bar below
    var_png = skimage.io.imread(tmp_path / "cbox_1.5.variance.png")
    k = -(-256 // 7)
    assert var_png.shape == (5 * k + 56, 7 * k, 3)
    raw = tmp_path / "raw.png"
    vmax = write_false_color_png(raw, layers["variance"])
    np.testing.assert_array_equal(var_png[: 5 * k : k, :: k], skimage.io.imread(raw))  # the map itself, unchanged
    assert vmax > 0 and len({tuple(c) for c in var_png[5 * k:].reshape(-1, 3)}) > 20  # the bar: colours and text
    np.testing.assert_array_equal(skimage.io.imread(tmp_path / "cbox_1.5.png"), tonemap_srgb(layers["rgb"]))

    bad = {"rgb": np.full((2, 2, 3), math.nan)}
    with pytest.raises(ValueError):
        save_image(tmp_path / "bad", bad)
    assert not any(p.name.startswith("bad") or p.name.startswith(".bad") for p in tmp_path.iterdir())


def test_exr_metadata_is_typed_for_other_readers(tmp_path):
    """Strings and 32-bit integers are native EXR attributes (tev, exrheader show them as they are)."""
    import OpenEXR

    p = tmp_path / "t.exr"
    write_exr(p, {"rgb": np.ones((2, 2, 3))}, {"method": "mis", "spp": 64, "time_s": 1.5, "big": 2**40})
    with OpenEXR.File(str(p)) as f:
        h = dict(f.header())
    assert h["reuse:method"] == "mis" and h["reuse:spp"] == 64 and type(h["reuse:spp"]) is int
    assert h["reuse-json:time_s"] == "1.5" and h["reuse-json:big"] == str(2**40)
    assert not any(isinstance(v, str) and v.startswith('"') for v in h.values())
