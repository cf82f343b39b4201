"""reuse_torch.yamlio.load_yaml: safe_load semantics, duplicate keys rejected, every problem an InputError."""

from __future__ import annotations

import datetime
import re
from pathlib import Path

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from reuse_torch.errors import InputError
from reuse_torch.params import describe_error, number_hint, suggestion
from reuse_torch.yamlio import UniqueKeyLoader, load_yaml


def write(tmp_path: Path, text: str | bytes, name: str = "f.yaml") -> Path:
    p = tmp_path / name
    (p.write_bytes if isinstance(text, bytes) else p.write_text)(text)
    return p


def error(path: Path, **kw) -> InputError:
    with pytest.raises(InputError) as info:
        load_yaml(path, **kw)
    e = info.value
    assert str(e).startswith(f"{e.source}: ") and "Traceback" not in str(e)
    return e


# -- what it reads: the same as yaml.safe_load ------------------------------------------------
SAME = {
    "mapping": "a: 1\nb: [1, 2.5, x]\nc: {d: null, e: true}\n",
    "types": "i: 0x10\nf: 1.0e3\ns: 1e3\nn: .nan\ninf: -.inf\nb: yes\nd: 2024-01-02\nq: '7'\n",
    "anchors and merge": "base: &b {x: 1, y: 2}\nother:\n  <<: *b\n  x: 3\nlist: [*b, *b]\n",
    "merge of several": "a: &a {x: 1}\nb: &b {x: 2, y: 3}\nc: {<<: [*a, *b], z: 4}\n",
    "list top level": "- 1\n- {a: 2}\n",
    "scalar top level": "hello\n",
    "empty": "",
    "comments only": "# nothing\n",
    "utf-8 text": "name: café\n",
    "bom": "\ufeffa: 1\n",
    "complex keys stay as PyYAML makes them": "? [1, 2]\n: x\n",
}


@pytest.mark.parametrize("case", list(SAME), ids=list(SAME))
def test_reads_like_safe_load(tmp_path, case):
    text = SAME[case]
    path = write(tmp_path, text.encode("utf-8"))
    try:
        expected = yaml.safe_load(text.lstrip("\ufeff"))
    except yaml.YAMLError:  # an unhashable complex key: both refuse
        error(path)
        return
    got = load_yaml(path)
    if case == "types":  # NaN != NaN
        nan = got.pop("n")
        assert nan != nan
        expected.pop("n")
    assert got == expected
    assert type(got) is type(expected)


@settings(max_examples=60, deadline=None)
@given(st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=8)
    | st.dates(),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4),
    max_leaves=20,
))
def test_round_trips_what_safe_dump_writes(tmp_path_factory, value):
    path = tmp_path_factory.mktemp("rt") / "v.yaml"
    text = yaml.safe_dump(value, allow_unicode=True)
    path.write_text(text, encoding="utf-8")
    assert load_yaml(path) == yaml.safe_load(text)


def test_is_a_safe_loader(tmp_path):
    assert issubclass(UniqueKeyLoader, yaml.SafeLoader)
    e = error(write(tmp_path, "a: !!python/object/apply:os.system ['true']\n"))
    assert e.field == "line 1, column 4" and "could not determine a constructor" in e.message


def test_dates_are_dates(tmp_path):
    assert load_yaml(write(tmp_path, "d: 2024-01-02\n")) == {"d": datetime.date(2024, 1, 2)}


# -- duplicate keys ---------------------------------------------------------------------------
DUPLICATES = {
    "top level": ("a: 1\nb: 2\na: 3\n", "a", "duplicate key 'a' at line 3, column 1 (first at line 1)"),
    "nested mapping": ("camera:\n  fov: 40\n  width: 2\n  fov: 45\n", "camera.fov",
                       "duplicate key 'fov' at line 4, column 3 (first at line 2)"),
    "mesh entry": ("meshes:\n  - file: a.obj\n    albedo: [1, 1, 1]\n  - file: b.obj\n    albedo: [1, 1, 1]\n"
                   "    emission: [1, 1, 1]\n    albedo: [0, 0, 0]\n",
                   "meshes[1].albedo", "duplicate key 'albedo' at line 7, column 5 (first at line 5)"),
    "flow mapping": ("x: [{a: 1, a: 2}]\n", "x[0].a", "duplicate key 'a' at line 1, column 12 (first at line 1)"),
    "same value twice": ("a: 1\na: 1\n", "a", "duplicate key 'a'"),
    "keys equal as values": ("1: a\n0x1: b\n", "1", "duplicate key 1"),
    "quoted and plain": ("a: 1\n'a': 2\n", "a", "duplicate key 'a'"),
    "beside a merge": ("d: &d {x: 1}\ne:\n  <<: *d\n  y: 1\n  y: 2\n", "e.y", "duplicate key 'y' at line 5"),
    "inside a merge source": ("d: &d {x: 1, x: 2}\ne: {<<: *d}\n", "d.x", "duplicate key 'x'"),
    "null key": ("~: 1\nnull: 2\n", "None", "duplicate key None"),
}


@pytest.mark.parametrize("case", list(DUPLICATES), ids=list(DUPLICATES))
def test_duplicate_keys_are_errors_naming_the_key_path_and_lines(tmp_path, case):
    text, field, message = DUPLICATES[case]
    e = error(write(tmp_path, text))
    assert e.field == field, str(e)
    assert message in e.message, str(e)


def test_a_merged_key_may_be_overridden(tmp_path):
    text = "defaults: &d {albedo: [1, 1, 1], two_sided: false}\nmesh:\n  <<: *d\n  albedo: [0, 0, 0]\n"
    assert load_yaml(write(tmp_path, text))["mesh"] == {"albedo": [0, 0, 0], "two_sided": False}


def test_duplicate_in_a_recursive_document_falls_back_to_line_and_column(tmp_path):
    # the duplicate sits in a mapping reached through an alias cycle: still found and reported
    e = error(write(tmp_path, "a: &a\n  self: *a\n  k: 1\n  k: 2\n"))
    assert "duplicate key 'k' " in e.message and e.field in ("a.k", "line 4, column 3")


# -- files and text ---------------------------------------------------------------------------
def test_missing_file(tmp_path):
    e = error(tmp_path / "nope.yaml", what="config file")
    assert (e.source, e.field, e.message) == (str(tmp_path / "nope.yaml"), "<file>", "config file not found")


def test_directory(tmp_path):
    e = error(tmp_path)
    assert e.field == "<file>" and "not a file" in e.message


def test_not_a_regular_file(tmp_path):
    e = error(Path("/dev/null"))
    assert e.field == "<file>" and "not a regular file" in e.message


def test_unreadable_file(tmp_path, monkeypatch):
    path = write(tmp_path, "a: 1\n")

    def deny(self):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(Path, "read_bytes", deny)
    e = error(path, what="scene file")
    assert e.field == "<file>" and e.message == "cannot read the scene file: Permission denied"


def test_source_names_the_file_in_errors(tmp_path):
    e = error(write(tmp_path, "a: [1\n"), source="configs/x.yaml")
    assert str(e).startswith("configs/x.yaml: line ")


def test_bad_utf8_names_line_and_column(tmp_path):
    e = error(write(tmp_path, b"a: 1\nname: caf\xe9\n"), what="scene file")
    assert e.field == "line 2, column 10"
    assert e.message == "not valid UTF-8 (byte 0xe9); save the scene file as UTF-8"


INVALID = {
    "unclosed flow sequence": ("camera: [1, 2\nmeshes: {file: a\n", "line 2, column 7",
                               "expected ',' or ']', but got ':' (while parsing a flow sequence at line 1, column 9)"),
    "bad indentation": ("camera:\n  origin: [0, 0, 1]\n target: [0, 0, 0]\n", "line 3, column 2",
                        "expected <block end>"),
    "tab indentation": ("a:\n\tb: 1\n", "line 2, column 1", "found character '\\t' that cannot start any token"),
    "two documents": ("a: 1\n---\nb: 2\n", "line 2, column 1",
                      "expected a single document in the stream, but found another document"),
    "control character": ('a: "x\x01"\n', "line 1, column 6", "character 0x0001 is not allowed"),
    "undefined alias": ("a: *nope\n", "line 1, column 4", "found undefined alias 'nope'"),
    "unhashable key": ("? [1, [2]]\n: x\n", "line 1, column 3", "found unhashable key"),
    "too deep": ("[" * 3000 + "]" * 3000, "<file>", "nested too deeply"),
}


@pytest.mark.parametrize("case", list(INVALID), ids=list(INVALID))
def test_invalid_yaml_names_line_and_column(tmp_path, case):
    text, field, message = INVALID[case]
    e = error(write(tmp_path, text))
    assert e.field == field, str(e)
    assert e.message.startswith("invalid YAML: ") and message in e.message, str(e)


# -- the message helpers in reuse_torch.params --------------------------------------------------
def test_number_hint():
    for s in ("1e3", " -2E-4 ", "1.0e3", "1E+3", "4e1"):  # strings to PyYAML ...
        assert isinstance(yaml.safe_load(s.strip()), str)
        assert "write 1.0e+3, not 1e3" in number_hint(s), s
    assert yaml.safe_load("1.0e+3") == 1000.0  # ... and what the hint says to write is a float
    for s in ("0.5", "64", "1.0e+3", "-.5"):  # numbers that were quoted
        assert number_hint(s) == " (remove the quotes)", s
    for v in ("forty", "nan", "inf", "-Infinity", "", 3, None):
        assert number_hint(v) == "", v


def test_suggestion():
    assert suggestion("fov", ["origin", "fov_y_deg"]) == " (did you mean 'fov_y_deg'?)"
    assert suggestion("albedos", ["albedo", "emission"]) == " (did you mean 'albedo'?)"
    assert suggestion("emision", ["albedo", "emission"]) == " (did you mean 'emission'?)"
    assert suggestion("zzz", ["albedo", "emission"]) == ""


def test_describe_error_hints_are_opt_in():
    """Other callers (method and sampler parameters) keep their messages unless they ask for hints."""
    int_err = {"type": "int_type", "loc": ("spp",), "input": "64"}
    extra = {"type": "extra_forbidden", "loc": ("spp",), "input": 1}
    assert describe_error(int_err) == "expected an integer, got the string '64'"
    assert describe_error(int_err, hints=True) == "expected an integer, got the string '64' (remove the quotes)"
    assert describe_error(extra, ["spp", "seed"], where="method path") == \
        "unknown key 'spp' for method path; allowed: spp, seed"
    assert re.search(r"did you mean 'spp'", describe_error({**extra, "loc": ("sp",)}, ["spp"], hints=True))
