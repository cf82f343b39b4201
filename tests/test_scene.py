"""Scenes: YAML scene files (round trip, formats, every kind of bad input) and the built-in scenes."""

from __future__ import annotations

import copy
import itertools
import math
import re
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
import yaml

from reuse_torch.errors import InputError, SceneError
from reuse_torch.scene import BUILTIN_SCENES, builtin_scene, get_scene, load_scene
from reuse_torch.scene import builtin as builtin_mod
from reuse_torch.scene import loader as loader_mod

# -- helpers ----------------------------------------------------------------------------------
LIGHT_V = np.array([[-0.3, 0.9, -0.3], [0.3, 0.9, -0.3], [0.3, 0.9, 0.3], [-0.3, 0.9, 0.3]])
LIGHT_F = np.array([[0, 1, 2], [0, 2, 3]])  # normal (v1 - v0) x (v2 - v0) = -y: facing down


def write_mesh(path: Path, vertices, faces) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    trimesh.Trimesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int64), process=False).export(path)
    return path


def write_obj_text(path: Path, vertices, faces) -> Path:
    """OBJ written by hand, so NaN / inf / degenerate vertices survive exactly."""
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in np.asarray(vertices, np.float64).tolist()]
    lines += ["f " + " ".join(str(i + 1) for i in f) for f in faces]
    path.write_text("\n".join(lines) + "\n")
    return path


def base_doc() -> dict:
    return {
        "name": "test_room",
        "camera": {
            "origin": [0.0, 0.0, 0.8],
            "target": [0.0, 0.0, -1.0],
            "up": [0.0, 1.0, 0.0],
            "fov_y_deg": 45,
            "width": 32,
            "height": 24,
        },
        "meshes": [
            {"file": "meshes/box.obj", "albedo": [0.5, 0.25, 0.125], "name": "box"},
            {"file": "meshes/light.obj", "albedo": [0.0, 0.0, 0.0], "emission": [10, 8, 6]},
        ],
    }


@pytest.fixture
def scene_dir(tmp_path, monkeypatch):
    """A scene directory with meshes/box.obj (12 triangles) and meshes/light.obj (2, facing down).

    The working directory is elsewhere, so relative paths must resolve against the scene file.
    """
    d = tmp_path / "scenes"
    box = trimesh.creation.box(extents=(2.0, 2.0, 2.0))
    write_mesh(d / "meshes" / "box.obj", box.vertices, box.faces)
    write_mesh(d / "meshes" / "light.obj", LIGHT_V, LIGHT_F)
    cwd = tmp_path / "elsewhere"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    return d


def write_scene(d: Path, doc, name: str = "scene.yaml") -> Path:
    path = d / name
    path.write_text(doc if isinstance(doc, str) else yaml.safe_dump(doc, sort_keys=False))
    return path


# -- round trip -------------------------------------------------------------------------------
def test_round_trip_obj(scene_dir):
    path = write_scene(scene_dir, base_doc())
    s = load_scene(path)
    assert s.name == "test_room" and s.source == str(path)
    assert s.num_triangles == 12 + 2
    albedo = s.albedo().numpy()
    np.testing.assert_array_equal(albedo[:12], np.tile([0.5, 0.25, 0.125], (12, 1)))
    np.testing.assert_array_equal(albedo[12:], 0.0)
    np.testing.assert_array_equal(s.emission().numpy()[12:], np.tile([10.0, 8.0, 6.0], (2, 1)))
    assert len(s.emitters().index) == 2 and set(s.emitters().index.tolist()) == {12, 13}
    assert [m.name for m in s.materials] == ["box", "light"]  # default name: the file stem
    assert not s.two_sided().any()
    # the vertices are the file's, as stored, and the light keeps its winding (normal down)
    np.testing.assert_allclose(s.vertices[12:], LIGHT_V[LIGHT_F])
    np.testing.assert_allclose(s.normals().numpy()[12:], np.tile([0.0, -1.0, 0.0], (2, 1)))
    cam = s.camera
    assert (cam.origin, cam.target, cam.up) == ((0.0, 0.0, 0.8), (0.0, 0.0, -1.0), (0.0, 1.0, 0.0))
    assert (cam.fov_y_deg, cam.width, cam.height) == (45.0, 32, 24)
    # the files it was read from (e.g. to hash the scene's content): the scene file, then each mesh file
    assert s.files == tuple(str(p.resolve()) for p in (path, scene_dir / "meshes/box.obj", scene_dir / "meshes/light.obj"))
    assert builtin_scene("cornell_box", 8, 8).files == ()


def test_defaults_and_overrides(scene_dir):
    doc = base_doc()
    del doc["name"], doc["camera"]["up"], doc["camera"]["width"], doc["camera"]["height"]
    doc["meshes"][1]["two_sided"] = True
    path = write_scene(scene_dir, doc, "my_room.yml")
    s = load_scene(path)
    assert s.name == "my_room"
    assert s.camera.up == (0.0, 1.0, 0.0) and (s.camera.width, s.camera.height) == (256, 256)
    assert s.two_sided().tolist() == [False] * 12 + [True] * 2
    s = load_scene(path, width=20, height=10)
    assert (s.camera.width, s.camera.height) == (20, 10)
    assert load_scene(path, height=10).camera.width == 256


def test_absolute_mesh_path(scene_dir, tmp_path):
    doc = base_doc()
    doc["meshes"][0]["file"] = str((scene_dir / "meshes" / "box.obj").resolve())
    path = write_scene(tmp_path / "elsewhere", doc)  # in the cwd; the relative light path now fails
    with pytest.raises(SceneError, match=r"meshes\[1\]\.file"):
        load_scene(path)
    doc["meshes"][1]["file"] = str((scene_dir / "meshes" / "light.obj").resolve())
    assert load_scene(write_scene(tmp_path / "elsewhere", doc)).num_triangles == 14


@pytest.mark.parametrize("ext", ["ply", "stl", "glb", "off"])
def test_other_formats(scene_dir, ext):
    box = trimesh.creation.box(extents=(2.0, 2.0, 2.0))
    write_mesh(scene_dir / "meshes" / f"box.{ext}", box.vertices, box.faces)
    doc = base_doc()
    doc["meshes"][0]["file"] = f"meshes/box.{ext}"
    s = load_scene(write_scene(scene_dir, doc))
    assert s.num_triangles == 14
    lo, hi = s.bounds
    np.testing.assert_allclose(lo, [-1, -1, -1])
    np.testing.assert_allclose(hi, [1, 1, 1])
    # outward normals survive the format (no silent re-winding)
    n, c = s.normals().numpy()[:12], s.vertices[:12].mean(1)
    assert np.all(np.einsum("ij,ij->i", n, c) > 0)


def test_glb_with_several_nodes_is_flattened_with_transforms(scene_dir):
    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    ts = trimesh.Scene()
    ts.add_geometry(box, node_name="a")
    ts.add_geometry(box, node_name="b", transform=trimesh.transformations.translation_matrix([5.0, 0.0, 0.0]))
    ts.add_geometry(
        trimesh.Trimesh(LIGHT_V, LIGHT_F, process=False),
        node_name="c",
        transform=trimesh.transformations.translation_matrix([0.0, 2.0, 0.0]),
    )
    ts.export(scene_dir / "meshes" / "multi.glb")
    doc = base_doc()
    doc["meshes"][0]["file"] = "meshes/multi.glb"
    s = load_scene(write_scene(scene_dir, doc))
    assert s.num_triangles == 12 + 12 + 2 + 2
    lo, hi = s.bounds
    np.testing.assert_allclose(lo, [-0.5, -0.5, -0.5])
    np.testing.assert_allclose(hi, [5.5, 2.9, 0.5])


def test_documented_example_loads(tmp_path, monkeypatch):
    """The YAML example in loader.py's docstring (copied into the README) is a valid scene."""
    doc = loader_mod.__doc__
    block = doc.split("::\n", 1)[1].split("\nConventions", 1)[0]
    text = "\n".join(line[4:] for line in block.splitlines())
    room = trimesh.creation.box(extents=(4.0, 3.0, 10.0))
    room.invert()
    write_mesh(tmp_path / "room.obj", room.vertices + [0, 1.5, 0], room.faces)
    write_mesh(tmp_path / "light.obj", LIGHT_V + [0, 2.0, 0], LIGHT_F)
    path = write_scene(tmp_path, text, "room.yaml")
    monkeypatch.chdir(tmp_path.parent)
    s = load_scene(path)
    assert s.name == "my_room" and s.num_triangles == 14 and s.camera.fov_y_deg == 40
    assert len(s.emitters().index) == 2


# -- bad input: each raises SceneError naming the file and the field --------------------------
def _set(*keys_value):
    """A case that sets doc[k0][k1]... = value."""
    *keys, value = keys_value

    def f(doc, d):
        node = doc
        for k in keys[:-1]:
            node = node[k]
        node[keys[-1]] = value
        return doc

    return f


def _delete(*keys):
    def f(doc, d):
        node = doc
        for k in keys[:-1]:
            node = node[k]
        del node[keys[-1]]
        return doc

    return f


def _mesh_file(name, writer):
    """A case that writes a mesh file with ``writer(path)`` and uses it as meshes[0]."""

    def f(doc, d):
        writer(d / "meshes" / name)
        doc["meshes"][0]["file"] = f"meshes/{name}"
        return doc

    return f


def _raw(text):
    return lambda doc, d: text


def _text(edit):
    """A case that edits the YAML text of the document (for what a dict cannot hold, e.g. a duplicate key)."""
    return lambda doc, d: edit(yaml.safe_dump(doc, sort_keys=False))


def _raw_edit(old: str, new: str):
    """A case that replaces ``old`` by ``new`` in the YAML text of the document."""
    return _text(lambda t: t.replace(old, new) if old in t else pytest.fail(f"{old!r} not in the document"))


def _moved_meshes(scale: float, offset: float = 0.0):
    """A case that writes both meshes (and places the camera) scaled by ``scale`` and moved by ``offset``."""

    def f(doc, d):
        box = trimesh.creation.box(extents=(2.0, 2.0, 2.0))
        write_obj_text(d / "meshes" / "small_box.obj", box.vertices * scale + offset, box.faces)  # exact digits
        write_obj_text(d / "meshes" / "small_light.obj", LIGHT_V * scale + offset, LIGHT_F)
        doc["meshes"][0]["file"], doc["meshes"][1]["file"] = "meshes/small_box.obj", "meshes/small_light.obj"
        for key in ("origin", "target"):
            doc["camera"][key] = [c * scale + offset for c in doc["camera"][key]]
        return doc

    return f


TRI = [[0, 0, 0], [1, 0, 0], [0, 1, 0]]
BAD_CASES = {
    # files
    "missing mesh file": (_set("meshes", 0, "file", "meshes/nope.obj"), "meshes[0].file", "not found"),
    "mesh path is a directory": (_set("meshes", 0, "file", "meshes"), "meshes[0].file", "not a file"),
    "mesh file unreadable (garbage ply)": (
        _mesh_file("bad.ply", lambda p: p.write_bytes(b"\x00\x01 not a ply")),
        "meshes[0].file",
        "cannot read",
    ),
    "mesh file unreadable (garbage glb)": (
        _mesh_file("bad.glb", lambda p: p.write_bytes(b"glTF\x02\x00\x00\x00garbage")),
        "meshes[0].file",
        "cannot read",
    ),
    "mesh format unsupported": (
        _mesh_file("box.xyz123", lambda p: p.write_text("1 2 3\n")),
        "meshes[0].file",
        "cannot read",
    ),
    "mesh file without triangles": (
        _mesh_file("points.obj", lambda p: p.write_text("v 0 0 0\nv 1 0 0\n")),
        "meshes[0].file",
        "no triangles",
    ),
    "face index out of range": (
        _mesh_file("oob.obj", lambda p: p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 1 2 9\n")),
        "meshes[0].file",
        "cannot read",
    ),
    "bad YAML syntax": (_raw("camera: [1, 2\nmeshes: {file: a\n"), "line ", "invalid YAML"),
    "duplicate key": (
        _text(lambda t: t.replace("  name: box\n", "  name: box\n  albedo: [1, 1, 1]\n")),
        "meshes[0].albedo",
        "duplicate key 'albedo' at line ",
    ),
    "bad YAML indentation": (_raw("camera:\n  origin: [0, 0, 1]\n target: [0, 0, 0]\n"), "line ", "invalid YAML"),
    "empty file": (_raw(""), "<top level>", "empty"),
    "top level is a list": (_raw("- 1\n- 2\n"), "<top level>", "mapping"),
    # keys
    "unknown top-level key": (_set("lights", []), "lights", "allowed keys: camera, meshes, name"),
    "unknown camera key": (_set("camera", "fov", 40), "camera.fov", "did you mean 'fov_y_deg'"),
    "unknown mesh key": (_set("meshes", 1, "emision", [1, 1, 1]), "meshes[1].emision", "allowed keys: albedo"),
    "missing camera": (_delete("camera"), "camera", "missing required key"),
    "missing meshes": (_delete("meshes"), "meshes", "missing required key"),
    "missing camera origin": (_delete("camera", "origin"), "camera.origin", "missing required key"),
    "missing camera fov": (_delete("camera", "fov_y_deg"), "camera.fov_y_deg", "missing required key"),
    "missing mesh file key": (_delete("meshes", 0, "file"), "meshes[0].file", "missing required key"),
    "missing albedo": (_delete("meshes", 0, "albedo"), "meshes[0].albedo", "missing required key"),
    # structure and types
    "camera not a mapping": (_set("camera", [0, 0, 1]), "camera", "mapping"),
    "meshes not a list": (_set("meshes", {"file": "a.obj"}), "meshes", "list"),
    "meshes empty": (_set("meshes", []), "meshes", "no meshes"),
    "mesh entry not a mapping": (_set("meshes", 0, "meshes/box.obj"), "meshes[0]", "mapping"),
    "albedo too short": (_set("meshes", 0, "albedo", [0.5, 0.5]), "meshes[0].albedo", "exactly 3"),
    "emission too long": (_set("meshes", 1, "emission", [1, 1, 1, 1]), "meshes[1].emission", "exactly 3"),
    "origin too short": (_set("camera", "origin", [0, 1]), "camera.origin", "exactly 3"),
    "target scalar": (_set("camera", "target", 3.0), "camera.target", "list of 3"),
    "up too long": (_set("camera", "up", [0, 1, 0, 0]), "camera.up", "exactly 3"),
    "albedo string": (_set("meshes", 0, "albedo", "white"), "meshes[0].albedo", "list of 3"),
    "albedo component string": (_set("meshes", 0, "albedo", [0.5, "0.5", 0.5]), "meshes[0].albedo[1]", "remove the quotes"),
    "emission component bool": (_set("meshes", 1, "emission", [1, True, 1]), "meshes[1].emission[1]", "boolean"),
    "fov string": (_set("camera", "fov_y_deg", "forty"), "camera.fov_y_deg", "number"),
    "fov exponent string": (_set("camera", "fov_y_deg", "4e1"), "camera.fov_y_deg", "write 1.0e+3"),
    "fov exponent without sign": (_raw_edit("fov_y_deg: 45", "fov_y_deg: 4.0e1"), "camera.fov_y_deg", "write 1.0e+3"),
    "fov bool": (_set("camera", "fov_y_deg", True), "camera.fov_y_deg", "number"),
    "fov null": (_set("camera", "fov_y_deg", None), "camera.fov_y_deg", "number"),
    "origin nan": (_set("camera", "origin", [0, float("nan"), 1]), "camera.origin[1]", "finite"),
    "width not an integer": (_set("camera", "width", 32.5), "camera.width", "integer"),
    "width bool": (_set("camera", "width", True), "camera.width", "integer"),
    "height string": (_set("camera", "height", "24"), "camera.height", "integer"),
    "width zero": (_set("camera", "width", 0), "camera.width", "positive"),
    "height negative": (_set("camera", "height", -4), "camera.height", "positive"),
    "two_sided not a bool": (_set("meshes", 1, "two_sided", "yes please"), "meshes[1].two_sided", "true or false"),
    "mesh file not a string": (_set("meshes", 0, "file", 7), "meshes[0].file", "string"),
    "mesh name not a string": (_set("meshes", 0, "name", 7), "meshes[0].name", "string"),
    "scene name not a string": (_set("name", ["a"]), "name", "string"),
    "scene name null": (_set("name", None), "name", "string"),
    "scene name empty": (_set("name", ""), "name", "it is empty"),
    "scene name with a slash": (_set("name", "rooms/a"), "name", "it contains '/'"),
    "scene name climbing up": (_set("name", "../a"), "name", "it starts with '.'"),
    "scene name dot dot": (_set("name", ".."), "name", "not starting with '.'"),
    "scene name hidden": (_set("name", ".room"), "name", "it starts with '.'"),
    "scene name with a space": (_set("name", "my room"), "name", "it contains ' '"),
    "scene name too long": (_set("name", "r" * 65), "name", "longer than 64 characters"),
    "scene name not ascii": (_set("name", "salle_à_manger"), "name", "it contains 'à'"),
    "mesh name null": (_set("meshes", 0, "name", None), "meshes[0].name", "string"),
    "mesh name empty": (_set("meshes", 0, "name", " "), "meshes[0].name", "empty string"),
    "mesh file empty": (_set("meshes", 0, "file", ""), "meshes[0].file", "empty string"),
    "width too large": (_set("camera", "width", 20000), "camera.width", "<= 16384"),
    # values
    "albedo above 1": (_set("meshes", 0, "albedo", [0.5, 1.2, 0.5]), "meshes[0].albedo", "[0, 1]"),
    "albedo negative": (_set("meshes", 0, "albedo", [0.5, -0.1, 0.5]), "meshes[0].albedo", "[0, 1]"),
    "negative emission": (_set("meshes", 1, "emission", [1, -1, 1]), "meshes[1].emission", ">= 0"),
    "emission too bright": (_set("meshes", 1, "emission", [1, 2.0e6, 1]), "meshes[1].emission", "<= 1e+06"),
    "emission infinite": (_set("meshes", 1, "emission", [1, float("inf"), 1]), "meshes[1].emission[1]", "finite"),
    "emission exponent string": (_set("meshes", 1, "emission", [1, "1e3", 1]), "meshes[1].emission[1]", "write 1.0e+3"),
    "no emitter": (_delete("meshes", 1, "emission"), "emission", "no emitter"),
    "zero emission": (_set("meshes", 1, "emission", [0, 0, 0]), "emission", "no emitter"),
    "NaN vertices": (
        _mesh_file("nan.obj", lambda p: write_obj_text(p, [[0, 0, 0], [1, 0, 0], [float("nan"), 1, 0]], [[0, 1, 2]])),
        "meshes[0].vertices",
        "NaN",
    ),
    "inf vertices": (
        _mesh_file("inf.obj", lambda p: write_obj_text(p, [[0, 0, 0], [1, 0, 0], [float("inf"), 1, 0]], [[0, 1, 2]])),
        "meshes[0].vertices",
        "infinite",
    ),
    "NaN vertices (ply)": (
        _mesh_file("nan.ply", lambda p: write_mesh(p, [[0, 0, 0], [1, 0, 0], [0, float("nan"), 0]], [[0, 1, 2]])),
        "meshes[0].vertices",
        "NaN",
    ),
    "vertex beyond float32 tracing": (
        _mesh_file("far.obj", lambda p: write_obj_text(p, [[0, 0, 0], [1, 0, 0], [0, 2e10, 0]], [[0, 1, 2]])),
        "meshes[0].vertices",
        "beyond the limit of +-1e+10",
    ),
    "scene too small": (_moved_meshes(1e-8), "meshes", "below the minimum of 1e-07"),
    "scene far from the origin": (_moved_meshes(1.0, 1e5), "meshes", "move the scene to the origin"),
    "all triangles degenerate": (
        _mesh_file("flat.obj", lambda p: write_obj_text(p, [[0, 0, 0], [1, 0, 0], [2, 0, 0], [1, 0, 0]], [[0, 1, 2], [0, 1, 3]])),
        "meshes[0]",
        "no non-degenerate triangles",
    ),
    # camera
    "camera target equals origin": (_set("camera", "target", [0.0, 0.0, 0.8]), "camera.target", "target equals origin"),
    "camera up parallel to view": (_set("camera", "up", [0.0, 0.0, -2.0]), "camera.up", "parallel"),
    "camera up zero": (_set("camera", "up", [0, 0, 0]), "camera.up", "zero"),
    "camera beyond float32 tracing": (_set("camera", "origin", [0.0, 0.0, 3e10]), "camera.origin", "beyond the limit"),
    "fov zero": (_set("camera", "fov_y_deg", 0), "camera.fov_y_deg", "(0, 180)"),
    "fov 180": (_set("camera", "fov_y_deg", 180), "camera.fov_y_deg", "(0, 180)"),
    "fov negative": (_set("camera", "fov_y_deg", -30.0), "camera.fov_y_deg", "(0, 180)"),
}


@pytest.mark.parametrize("case", list(BAD_CASES), ids=list(BAD_CASES))
def test_bad_input_names_file_and_field(scene_dir, case):
    mutate, field, message = BAD_CASES[case]
    doc = mutate(copy.deepcopy(base_doc()), scene_dir)
    path = write_scene(scene_dir, doc)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # e.g. the degenerate-triangle warning before the error
        with pytest.raises(SceneError) as info:
            load_scene(path)
    err = info.value
    assert isinstance(err, InputError) and isinstance(err, ValueError)
    text = str(err)
    assert text.startswith(f"{path}: "), text  # names the scene file first ...
    assert err.source == str(path)
    assert field in text and err.field is not None and field in err.field, text  # ... and the field
    assert message in text, text
    assert "Traceback" not in text


def test_first_problem_in_file_order_is_reported(scene_dir):
    """With several problems, the first in file order (camera before meshes) is reported."""
    doc = base_doc()
    doc["camera"]["fov_y_deg"] = 0
    doc["meshes"][0]["albedo"] = [2, 2, 2]
    with pytest.raises(SceneError, match=r"camera\.fov_y_deg"):
        load_scene(write_scene(scene_dir, doc))


def test_first_problem_in_file_order_whatever_the_key_order(scene_dir):
    """File order, not schema order: with meshes written before the camera, a mesh problem comes first."""
    doc = base_doc()
    doc["camera"]["fov_y_deg"] = 0
    doc["meshes"][1]["albedo"] = [2, 2, 2]
    doc["meshes"][0]["file"] = "meshes/nope.obj"  # a later mesh's value error does not hide an earlier missing file
    reordered = {"meshes": doc["meshes"], "camera": doc["camera"]}
    with pytest.raises(SceneError, match=r"meshes\[0\]\.file: mesh file not found"):
        load_scene(write_scene(scene_dir, reordered))
    doc["meshes"][0]["file"] = "meshes/box.obj"
    with pytest.raises(SceneError, match=r"meshes\[1\]\.albedo"):
        load_scene(write_scene(scene_dir, reordered))


def test_default_name_must_be_valid_too(scene_dir):
    doc = base_doc()
    del doc["name"]
    with pytest.raises(SceneError) as info:
        load_scene(write_scene(scene_dir, doc, "my room.yaml"))
    assert info.value.field == "name" and "the file's stem" in str(info.value) and "set name:" in str(info.value)
    doc["name"] = "my_room"
    assert load_scene(write_scene(scene_dir, doc, "my room.yaml")).name == "my_room"


def test_valid_names(scene_dir):
    for name in ("a", "room-2.v1", "_x", "0", "r" * 64, "a..b"):
        doc = base_doc()
        doc["name"] = name
        assert load_scene(write_scene(scene_dir, doc)).name == name


def test_emission_at_the_bound_is_valid(scene_dir):
    doc = base_doc()
    doc["meshes"][1]["emission"] = [1.0e6, 0.0, 1.0e6]
    assert load_scene(write_scene(scene_dir, doc)).emission().max().item() == 1.0e6


def test_scene_file_not_found(tmp_path):
    path = tmp_path / "nope.yaml"
    with pytest.raises(SceneError) as info:
        load_scene(path)
    assert str(path) in str(info.value) and "not found" in str(info.value)


def test_scene_file_not_utf8(tmp_path):
    path = tmp_path / "latin1.yaml"
    path.write_bytes(b"name: caf\xe9\n")
    with pytest.raises(SceneError, match=re.escape(str(path))):
        load_scene(path)


def test_bad_resolution_override(scene_dir):
    path = write_scene(scene_dir, base_doc())
    with pytest.raises(SceneError, match=r"camera\.width \(override\)"):
        load_scene(path, width=0)
    with pytest.raises(SceneError, match=r"camera\.height \(override\)"):
        load_scene(path, height=2.5)


def test_degenerate_triangles_dropped_with_warning(scene_dir):
    # one good triangle, one with collinear corners, one with a repeated corner
    write_obj_text(
        scene_dir / "meshes" / "some_flat.obj",
        [[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0]],
        [[0, 1, 2], [0, 1, 3], [0, 1, 1]],
    )
    doc = base_doc()
    doc["meshes"][0]["file"] = "meshes/some_flat.obj"
    path = write_scene(scene_dir, doc)
    with pytest.warns(UserWarning, match=r"meshes\[0\]: dropped 2 degenerate"):
        s = load_scene(path)
    assert s.num_triangles == 1 + 2 and s.dropped_degenerate == 2
    np.testing.assert_array_equal(s.vertices[0], TRI)


# -- get_scene --------------------------------------------------------------------------------
def test_get_scene_resolves_names_and_paths(scene_dir):
    path = write_scene(scene_dir, base_doc())
    assert get_scene(str(path)).num_triangles == 14
    assert get_scene(path, width=8, height=4).camera.num_pixels == 32
    s = get_scene("cornell_box", 16, 8)
    assert s.name == "cornell_box" and (s.camera.width, s.camera.height) == (16, 8)
    with pytest.raises(SceneError, match="built-in scenes: .*boxes_room.*cornell_box.*staircase"):
        get_scene("cornel_box")
    with pytest.raises(SceneError, match=r"\.yaml or \.yml"):
        get_scene("scenes/room.obj")
    with pytest.raises(SceneError, match="not found"):
        get_scene(str(scene_dir / "missing.yaml"))


# -- built-in scenes --------------------------------------------------------------------------
def _intersect(tri: np.ndarray, o: np.ndarray, d: np.ndarray, t_min: float = 1e-9):
    """Closest hits by Moller-Trumbore in float64 (no acceleration: scenes are small). Returns (t, prim)."""
    t_best = np.full(len(o), np.inf)
    prim = np.full(len(o), -1, np.int64)
    v0, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    for s in range(0, len(o), 256):
        oo, dd = o[s : s + 256, None], d[s : s + 256, None]
        p = np.cross(dd, e2[None])
        det = np.einsum("rfk,fk->rf", p, e1)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / det
            tv = oo - v0[None]
            u = np.einsum("rfk,rfk->rf", tv, p) * inv
            q = np.cross(tv, e1[None])
            v = np.einsum("rk,rfk->rf", dd[:, 0], q) * inv
            t = np.einsum("rfk,fk->rf", q, e2) * inv
        ok = (np.abs(det) > 1e-14) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > t_min)
        t = np.where(ok, t, np.inf)
        j = np.argmin(t, axis=1)
        tj = t[np.arange(len(t)), j]
        t_best[s : s + 256] = tj
        prim[s : s + 256] = np.where(np.isfinite(tj), j, -1)
    return t_best, prim


def _sphere(rng, n):
    d = rng.normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _cosine(rng, normal):
    """Cosine-distributed directions about each row of ``normal``."""
    d = normal + _sphere(rng, len(normal))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


@pytest.fixture(scope="module", params=sorted(BUILTIN_SCENES))
def builtin(request):
    return builtin_scene(request.param, 24, 16)


def test_builtin_builds_and_is_valid(builtin):
    s = builtin
    assert (s.camera.width, s.camera.height) == (24, 16)
    assert s.dropped_degenerate == 0 and s.num_triangles == len(s.material)
    assert np.all(np.isfinite(s.vertices))
    assert bool((s.areas() > 1e-6).all())
    assert all(0 <= a <= 1 for m in s.materials for a in m.albedo)
    if s.name not in ("cornell_box", "contact_light"):  # the detailed rooms
        assert 100 <= s.num_triangles <= 5000
    assert builtin_scene(s.name).camera.width == 256  # default resolution


#: emitters facing the ceiling (+y) instead of the floor, at this height
UPLIGHTS = {"indirect_room": 2.2}
#: scenes whose emitter touches other geometry by design
TOUCHING = {"contact_light"}


def test_builtin_emitters_face_down_into_the_room(builtin):
    """Ceiling lights face down just under the ceiling (uplights face up at their height); light
    leaving them reaches the room, and no geometry touches them unless the scene is about that."""
    s = builtin
    idx = s.emitters().index
    assert len(idx) >= 2
    n = s.normals()[idx].numpy()
    up = s.name in UPLIGHTS
    np.testing.assert_allclose(n, np.tile([0.0, 1.0 if up else -1.0, 0.0], (len(n), 1)), atol=1e-12)
    lo, hi = s.bounds
    c = s.vertices[idx.numpy()].mean(1)
    if up:
        np.testing.assert_allclose(c[:, 1], UPLIGHTS[s.name], atol=1e-12)
    else:
        assert np.all(c[:, 1] < hi[1]) and np.all(c[:, 1] > hi[1] - 0.05)  # just under the ceiling
    assert not s.two_sided()[idx].any()
    # light leaving the emitters reaches the room: its first hits are front faces of other surfaces
    rng = np.random.default_rng(1)
    k = 200  # random points on every emitter triangle
    u, v = rng.random((2, len(idx) * k))
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    tri = np.repeat(s.vertices[idx.numpy()], k, axis=0)
    nk = np.repeat(n, k, axis=0)
    o = tri[:, 0] + u[:, None] * (tri[:, 1] - tri[:, 0]) + v[:, None] * (tri[:, 2] - tri[:, 0]) + 1e-7 * nk
    d = _cosine(rng, nk)
    t, prim = _intersect(s.vertices, o, d)
    hit = prim >= 0
    assert hit.mean() > 0.5
    if s.name in TOUCHING:
        assert np.mean(t[hit] < 1e-2) > 0.001, "the light should touch geometry"
    else:
        assert np.all(t[hit] > 1e-3), "geometry touches or crosses a light"
    assert not np.isin(prim[hit], idx.numpy()).any()
    assert np.all(np.einsum("ij,ij->i", s.normals().numpy()[prim[hit]], d[hit]) < 0)


def test_builtin_camera_centre_ray_hits(builtin):
    s = builtin
    cam = s.camera
    centre = torch.tensor([(cam.height // 2) * cam.width + cam.width // 2])
    o, d = cam.generate_rays(centre, torch.full((1, 2), 0.5, dtype=torch.float64))
    t, prim = _intersect(s.vertices, o.numpy(), d.numpy())
    lo, hi = s.bounds
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    assert prim[0] >= 0 and 0.5 < t[0] <= np.linalg.norm(corners - o.numpy(), axis=1).max()
    assert float(s.normals()[prim[0]] @ d[0]) < 0  # a front face


def test_builtin_free_space_is_consistent(builtin):
    """Random walks from the camera see only front faces: the camera is not inside any object and
    no box is open toward the room (floating, overhanging without a bottom, inside-out)."""
    s = builtin
    rng = np.random.default_rng(0)
    n_all = s.normals().numpy()
    o = np.repeat(np.asarray(s.camera.origin, np.float64)[None], 600, axis=0)
    d = _sphere(rng, len(o))
    closed = s.name != "cornell_box"  # the Cornell box is open at the front
    for bounce in range(3):
        t, prim = _intersect(s.vertices, o, d)
        hit = prim >= 0
        if closed:
            assert hit.all(), f"bounce {bounce}: rays escape a closed room"
        n = n_all[prim[hit]]
        cos = np.einsum("ij,ij->i", n, d[hit])
        assert np.all(cos < 0), f"bounce {bounce}: {int((cos >= 0).sum())} back faces seen from free space"
        if bounce == 0:
            assert np.all(t[hit] > 0.1), "the camera is (almost) touching geometry"
        p = o[hit] + t[hit, None] * d[hit]
        o, d = p + 1e-7 * s.diagonal * n, _cosine(rng, n)


@pytest.mark.parametrize("layout", ["_boxes_room_layout", "_staircase_layout", "_indirect_room_layout"])
def test_builtin_boxes_rest_on_supports_without_interpenetrating(layout):
    """Exact checks on the box layout: every box stands on the floor or on a box (its footprint
    inside its supports unless it has a bottom face), no two boxes overlap in volume, every box is
    inside the room and nothing reaches into a light."""
    lay = getattr(builtin_mod, layout)()
    lo, hi = lay["room"]
    groups = [v for k, v in lay.items() if k not in ("room", "lights")]
    boxes = [b for g in groups for b in (itertools.chain(*g.values()) if isinstance(g, dict) else g)]
    assert len(boxes) >= 10

    def overlap(a, b, tol=1e-9):  # positive-area overlap of two footprints (separating axis test)
        A, B = a.footprint(), b.footprint()
        for P in (A, B):
            for i in range(4):
                e = P[(i + 1) % 4] - P[i]
                axis = np.array([-e[1], e[0]]) / np.linalg.norm(e)
                pa, pb = A @ axis, B @ axis
                if pa.max() <= pb.min() + tol or pb.max() <= pa.min() + tol:
                    return False
        return True

    def inside(pt, b, tol=1e-9):
        ax, az = b._axes()
        r = pt - np.array([b.x, b.z])
        return abs(r @ ax) <= b.size[0] / 2 + tol and abs(r @ az) <= b.size[2] / 2 + tol

    contacts = 0
    for b in boxes:
        fp = b.footprint()
        assert np.all(fp >= np.array([lo[0], lo[2]]) - 1e-9) and np.all(fp <= np.array([hi[0], hi[2]]) + 1e-9)
        assert b.y0 >= 0 and b.top <= hi[1] + 1e-9
        if b.y0 > 0:
            supports = [s for s in boxes if abs(s.top - b.y0) < 1e-12 and overlap(s, b)]
            assert supports, f"box at {(b.x, b.y0, b.z)} floats"
            if not b.bottom:
                assert all(any(inside(p, s) for s in supports) for p in fp), f"box at {(b.x, b.y0, b.z)} overhangs"
            contacts += 1
    for a, b in itertools.combinations(boxes, 2):
        if min(a.top, b.top) - max(a.y0, b.y0) > 1e-9:
            assert not overlap(a, b), f"boxes at {(a.x, a.z)} and {(b.x, b.z)} interpenetrate"
            contacts += overlap(a, b, tol=-1e-9)  # touching side by side
    assert contacts >= 8
    for cx, cz, sx, sz in lay["lights"]:
        light = builtin_mod._Box(cx, cz, hi[1] - 0.005, (sx, 0.005, sz))
        for b in boxes:
            assert b.top < hi[1] - 0.005 or not overlap(light, b), "a box reaches into a light"


def test_builtin_unknown_name():
    with pytest.raises(SceneError, match="unknown built-in scene"):
        builtin_scene("nope")
    assert math.isfinite(builtin_scene("boxes_room", 8, 8).diagonal)


# -- camera checks are scale-free ---------------------------------------------------------------
from reuse_torch.camera import Camera  # noqa: E402
from reuse_torch.scene.scene import MAX_COORDINATE, MAX_EMISSION, Material, Scene  # noqa: E402


@pytest.mark.parametrize("scale", [1e-30, 1e-12, 1.0, 1e12, 1e30])
def test_camera_valid_at_any_scale(scale):
    cam = Camera((0.0, 0.2 * scale, 0.8 * scale), (0.1 * scale, 0.0, -scale), (0.0, 1.0, 0.0), 45.0, 8, 6)
    assert cam.validate() is cam
    # the same frame (and rays) as at scale 1: nothing underflows or overflows
    ref = Camera((0.0, 0.2, 0.8), (0.1, 0.0, -1.0), (0.0, 1.0, 0.0), 45.0, 8, 6)
    for a, b in zip(cam.frame(), ref.frame()):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-15)
    pixel = torch.arange(48)
    jitter = torch.full((48, 2), 0.5, dtype=torch.float64)
    np.testing.assert_allclose(cam.generate_rays(pixel, jitter)[1], ref.generate_rays(pixel, jitter)[1], rtol=1e-12)
    # a camera at a point of the scene's own size, looking at the world origin: also fine
    Camera((scale, scale, scale), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0), 45.0, 8, 6).validate()
    Camera((0.0, 0.0, 0.0), (0.0, 0.0, -scale), (0.0, scale, 0.0), 45.0, 8, 6).validate()  # up of any length


@pytest.mark.parametrize("scale", [1e-30, 1.0, 1e30])
def test_degenerate_camera_rejected_at_any_scale(scale):
    o = (0.3 * scale, 0.2 * scale, 0.8 * scale)
    same = Camera(o, o, (0.0, 1.0, 0.0), 45.0, 8, 6)
    with pytest.raises(SceneError, match=r"camera\.target: target equals origin"):
        same.validate("s.yaml")
    nearly = Camera(o, tuple(c * (1 + 1e-15) for c in o), (0.0, 1.0, 0.0), 45.0, 8, 6)
    with pytest.raises(SceneError, match="target equals origin"):
        nearly.validate()
    for up in ((0.0, 0.0, -scale), (0.0, 0.0, 1e-300), (0.0, 1e-9, -1.0)):  # along the view direction
        with pytest.raises(SceneError, match=r"camera\.up: up is parallel"):
            Camera((0.0, 0.0, scale), (0.0, 0.0, -scale), up, 45.0, 8, 6).validate()
    with pytest.raises(SceneError, match="up is the zero vector"):
        Camera((0.0, 0.0, scale), (0.0, 0.0, -scale), (0.0, 0.0, 0.0), 45.0, 8, 6).validate()


def test_camera_at_the_world_origin_looking_at_itself():
    with pytest.raises(SceneError, match="target equals origin"):
        Camera((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0), 45.0, 8, 6).validate()


# -- Scene.from_meshes checks every scene, built-in or not --------------------------------------
def _quad_light(scale=1.0, emission=(5.0, 5.0, 5.0)):
    tri = np.asarray(LIGHT_V[LIGHT_F], np.float64) * scale
    return tri, Material("light", (0.0, 0.0, 0.0), emission)


def _cam(scale=1.0):
    return Camera((0.0, 0.0, 2.0 * scale), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0), 45.0, 8, 8)


def test_from_meshes_rejects_what_the_loader_rejects():
    box = trimesh.creation.box(extents=(2.0, 2.0, 2.0))
    tri = box.vertices[box.faces]
    ok = [(tri, Material("box", (0.5, 0.5, 0.5))), _quad_light()]
    assert Scene.from_meshes("ok", ok, _cam()).num_triangles == 14
    cases = [
        ("a/b", ok, _cam(), "name", "it contains '/'"),
        ("ok", [(tri, Material("box", (0.5, 1.5, 0.5))), _quad_light()], _cam(), "meshes[0].albedo", "energy conservation"),
        ("ok", [(tri, Material("box", (0.5, 0.5, 0.5))), _quad_light(emission=(1.0, 2 * MAX_EMISSION, 1.0))], _cam(),
         "meshes[1].emission", "overflows"),
        ("ok", [(tri, Material("box", (0.5, 0.5, 0.5))), _quad_light(emission=(1.0, float("nan"), 1.0))], _cam(),
         "meshes[1].emission", "finite"),
        ("ok", [(tri * 2 * MAX_COORDINATE, Material("box", (0.5, 0.5, 0.5))), _quad_light()], _cam(),
         "meshes[0].vertices", "float32"),
        ("ok", ok, Camera((0.0, 0.0, 2 * MAX_COORDINATE), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0), 45.0, 8, 8),
         "camera.origin", "beyond the limit"),
        ("ok", [(tri * 1e-30, Material("box", (0.5, 0.5, 0.5))), _quad_light(1e-30)], _cam(1e-30),
         "meshes", "scale the scene up"),
        ("ok", [(tri * 1e30, Material("box", (0.5, 0.5, 0.5))), _quad_light(1e30)], _cam(1e30),
         "camera.origin", "scale the scene down"),
    ]
    for name, meshes, cam, field, message in cases:
        with pytest.raises(SceneError) as info:
            Scene.from_meshes(name, meshes, cam)
        e = info.value
        assert e.source == "<builtin>" and e.field == field and message in e.message, (field, str(e))


def test_scene_within_the_float32_bounds_is_valid():
    box = trimesh.creation.box(extents=(2.0, 2.0, 2.0))
    tri = box.vertices[box.faces]
    for scale in (1e-5, 1e9):
        s = Scene.from_meshes("s", [(tri * scale, Material("b", (0.5, 0.5, 0.5))), _quad_light(scale)], _cam(scale))
        assert s.num_triangles == 14


# -- Scene.with_resolution ----------------------------------------------------------------------
def test_with_resolution_shares_the_triangles(scene_dir):
    s = load_scene(write_scene(scene_dir, base_doc()))
    normals = s.normals()
    t = s.with_resolution(12, 10)
    assert (t.camera.width, t.camera.height) == (12, 10) and (s.camera.width, s.camera.height) == (32, 24)
    assert t.vertices is s.vertices and t.material is s.material and t.materials is s.materials
    assert t.normals() is normals  # derived data comes along (it does not depend on the camera) ...
    t.areas()
    assert "areas" not in s._cache  # ... but the caches are separate from then on
    assert (t.name, t.source, t.files, t.camera.origin, t.camera.fov_y_deg) == (
        s.name, s.source, s.files, s.camera.origin, 45.0)
    assert s.with_resolution(32, 24).camera == s.camera


@pytest.mark.parametrize("width, height, field, message", [
    (0, 8, "camera.width (override)", "positive integer"),
    (8, 2.5, "camera.height (override)", "positive integer, got the number 2.5"),
    (True, 8, "camera.width (override)", "boolean"),
    (8, 1 << 20, "camera.height (override)", "<= 16384"),
])
def test_with_resolution_checks_the_size(scene_dir, width, height, field, message):
    path = write_scene(scene_dir, base_doc())
    s = load_scene(path)
    with pytest.raises(SceneError) as info:
        s.with_resolution(width, height)
    assert info.value.source == str(path) and info.value.field == field and message in info.value.message
    with pytest.raises(SceneError) as info:
        builtin_scene("cornell_box", 8, 8).with_resolution(width, height)
    assert info.value.source == "<builtin>" and info.value.field == field


def test_with_resolution_renders_like_a_scene_loaded_at_that_size(scene_dir):
    from reuse_torch.integrators.path import render_path

    path = write_scene(scene_dir, base_doc())
    a = render_path(load_scene(path).with_resolution(8, 6), spp=2, seed=3).image
    b = render_path(load_scene(path, 8, 6), spp=2, seed=3).image
    assert a.shape == (6, 8, 3) and torch.equal(a, b)


# -- loading a scene again reads no mesh file again -------------------------------------------------
def test_mesh_files_are_read_once_per_version(scene_dir, monkeypatch):
    loader_mod.MESH_CACHE.clear()
    reads = []
    real = trimesh.load
    monkeypatch.setattr(trimesh, "load", lambda p, *a, **k: reads.append(Path(p).name) or real(p, *a, **k))
    path = write_scene(scene_dir, base_doc())
    a = load_scene(path)
    b = get_scene(path, 8, 8)
    assert reads == ["box.obj", "light.obj"] and loader_mod.MESH_CACHE.hits == 2
    np.testing.assert_array_equal(a.vertices, b.vertices)
    assert a.vertices.flags.writeable and not np.shares_memory(a.vertices, b.vertices)  # scenes own their arrays
    # a changed file (new mtime / size) is read anew, and its old version leaves the cache
    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    write_mesh(scene_dir / "meshes" / "box.obj", box.vertices, box.faces)
    c = load_scene(path)
    assert reads == ["box.obj", "light.obj", "box.obj"] and len(loader_mod.MESH_CACHE) == 2
    assert c.bounds[1][0] == pytest.approx(0.5)
    # a bad file is not cached: fixing it is seen at once
    (scene_dir / "meshes" / "box.obj").write_text("not a mesh\n")
    with pytest.raises(SceneError, match="meshes\\[0\\].file"):
        load_scene(path)
    write_mesh(scene_dir / "meshes" / "box.obj", box.vertices, box.faces)
    assert load_scene(path).num_triangles == 14


def test_mesh_cache_is_bounded():
    cache = loader_mod._MeshCache(entries=2, nbytes=1000)
    arrays = [np.zeros((2, 3, 3)) for _ in range(3)]  # 144 bytes each
    for i, a in enumerate(arrays):
        cache.put((f"f{i}", 0, 0), a)
    assert len(cache) == 2 and cache.get(("f0", 0, 0)) is None and cache.get(("f2", 0, 0)) is arrays[2]
    assert not arrays[2].flags.writeable
    cache.put(("big", 0, 0), np.zeros((12, 3, 3)))  # 864 bytes: evicts until the total fits
    assert cache.get(("big", 0, 0)) is not None and len(cache) == 1
    cache.put(("huge", 0, 0), np.zeros((100, 3, 3)))  # larger than the whole cache: not kept
    assert cache.get(("huge", 0, 0)) is None


def test_builtin_resolution_override_is_checked():
    assert builtin_scene("cornell_box", 12).camera.height == 256
    for w, h in ((0, 8), (8, 0), (2.5, 8)):
        with pytest.raises(SceneError, match=r"<builtin>: camera\.(width|height) \(override\)"):
            get_scene("cornell_box", w, h)
