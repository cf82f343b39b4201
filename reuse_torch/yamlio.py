"""Reading YAML input files (scene files, experiment configs) with one-line errors.

:func:`load_yaml` reads a file as ``yaml.safe_load`` does (the same types:
``dict``, ``list``, ``str``, ``int``, ``float``, ``bool``, ``None``, dates),
with two differences:

- a key given twice in one mapping (``albedo`` twice in one mesh entry) is an
  error instead of the last one silently winning. Keys compare as YAML values,
  so ``1`` and ``0x1`` are the same key; a key that comes from a merge
  (``<<: *defaults``) may be overridden, as YAML intends;
- every problem raises :class:`~reuse_torch.errors.InputError` naming the file
  and where in it: ``<file>`` (not found, a directory, unreadable), ``line L,
  column C`` (bad UTF-8, invalid YAML) or the key path of a duplicate
  (``meshes[1].albedo``), e.g.
  ``scenes/room.yaml: meshes[1].albedo: duplicate key 'albedo' at line 14, column 5 (first at line 12)``.

Checking the structure and types of what was read is the caller's business
(pydantic models, see :mod:`reuse_torch.params`).
"""

from __future__ import annotations

import collections.abc
from pathlib import Path
from typing import Any

import yaml
from yaml.nodes import MappingNode, Node, ScalarNode, SequenceNode

from .errors import InputError

__all__ = ["load_yaml", "UniqueKeyLoader"]

_MERGE_TAG = "tag:yaml.org,2002:merge"
_VALUE_TAG = "tag:yaml.org,2002:value"


class _DuplicateKey(Exception):
    def __init__(self, key: Any, mapping: MappingNode, first: Node, again: Node):
        super().__init__(key)
        self.key, self.mapping, self.first, self.again = key, mapping, first, again


class UniqueKeyLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that raises on a key given twice in one mapping.

    The check runs on each mapping node's own keys before PyYAML flattens its
    merge keys (``<<``) into it, so keys merged in from an anchor may still be
    overridden. Only scalar keys are compared (PyYAML rejects the rest as
    unhashable or keeps them as they are).
    """

    def __init__(self, stream):
        super().__init__(stream)
        self._checked: set[int] = set()
        self.root: Node | None = None

    def construct_document(self, node):
        self.root = node
        return super().construct_document(node)

    def _check_unique(self, node: MappingNode) -> None:
        if id(node) in self._checked:
            return
        self._checked.add(id(node))
        seen: dict[Any, Node] = {}
        for key_node, _ in node.value:
            if not isinstance(key_node, ScalarNode) or key_node.tag in (_MERGE_TAG, _VALUE_TAG):
                continue
            key = self.construct_object(key_node)
            if not isinstance(key, collections.abc.Hashable):
                continue
            if key in seen:
                raise _DuplicateKey(key, node, seen[key], key_node)
            seen[key] = key_node

    def flatten_mapping(self, node):
        # also reached for merge sources, possibly before they are constructed themselves
        if isinstance(node, MappingNode):
            self._check_unique(node)
        return super().flatten_mapping(node)

    def construct_mapping(self, node, deep=False):
        if isinstance(node, MappingNode):
            self._check_unique(node)
        return super().construct_mapping(node, deep=deep)


def _key_path(root: Node | None, target: Node, key: Any) -> str | None:
    """``meshes[1].albedo``: where mapping ``target`` (and its ``key``) sits below ``root``, or None."""
    if root is None:
        return None
    seen: set[int] = set()
    stack: list[tuple[Node, str]] = [(root, "")]
    while stack:
        node, path = stack.pop()
        if node is target:
            return f"{path}.{key}" if path else str(key)
        if id(node) in seen:
            continue
        seen.add(id(node))
        if isinstance(node, MappingNode):
            for k, v in reversed(node.value):
                name = k.value if isinstance(k, ScalarNode) else "?"
                stack.append((v, f"{path}.{name}" if path else str(name)))
        elif isinstance(node, SequenceNode):
            for i, v in reversed(list(enumerate(node.value))):
                stack.append((v, f"{path}[{i}]"))
    return None


def _line_col(mark) -> str:
    return f"line {mark.line + 1}, column {mark.column + 1}"


def _yaml_problem(e: yaml.YAMLError, text: str) -> tuple[str, str]:
    """(where, message) of a PyYAML error."""
    if isinstance(e, yaml.reader.ReaderError):  # a character YAML does not allow (a control character, ...)
        before = text[: e.position]
        line, col = before.count("\n") + 1, len(before) - (before.rfind("\n") + 1) + 1
        ch = e.character if isinstance(e.character, str) else chr(e.character)
        return f"line {line}, column {col}", f"invalid YAML: character {ord(ch):#06x} is not allowed in YAML"
    mark = getattr(e, "problem_mark", None) or getattr(e, "context_mark", None)
    where = _line_col(mark) if mark is not None else "<file>"
    problem = getattr(e, "problem", None) or str(e)
    context, cmark = getattr(e, "context", None), getattr(e, "context_mark", None)
    if context and not context.startswith("while"):  # "expected a single document in the stream"
        problem = f"{context}, {problem}"
    elif context and cmark is not None and mark is not None and (cmark.line, cmark.column) != (mark.line, mark.column):
        problem += f" ({context} at {_line_col(cmark)})"
    elif context:
        problem += f" ({context})"
    return where, f"invalid YAML: {problem}"


def loads_unique(text: str) -> Any:
    """``yaml.safe_load(text)`` with :class:`UniqueKeyLoader`: ValueError for a key given twice (a flag's value)."""
    loader = UniqueKeyLoader(text)
    try:
        return loader.get_single_data()
    except _DuplicateKey as d:
        raise ValueError(f"duplicate key {d.key!r} (first at column {d.first.start_mark.column + 1}, again at column "
                         f"{d.again.start_mark.column + 1})") from None
    finally:
        loader.dispose()


def load_yaml(path: str | Path, source: str | Path | None = None, *, what: str = "file") -> Any:
    """The YAML document in ``path`` (``yaml.safe_load`` semantics), rejecting duplicate keys.

    ``source`` names the file in errors (default: ``path`` as given); ``what``
    names its kind in them (``"scene file"`` -> "scene file not found").
    An empty file gives ``None``. Raises :class:`InputError` for every problem.
    """
    path = Path(path)
    src = str(path if source is None else source)
    if not path.exists():
        raise InputError(src, "<file>", f"{what} not found")
    if not path.is_file():
        raise InputError(src, "<file>", "not a file (a directory?)" if path.is_dir() else "not a regular file")
    try:
        data = path.read_bytes()
    except OSError as e:
        raise InputError(src, "<file>", f"cannot read the {what}: {e.strerror or e}") from e
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        start = data[: e.start]
        line = start.count(b"\n") + 1
        col = len(start[start.rfind(b"\n") + 1 :].decode("utf-8", "replace")) + 1
        raise InputError(src, f"line {line}, column {col}",
                         f"not valid UTF-8 (byte {data[e.start]:#04x}); save the {what} as UTF-8") from None
    loader = None
    try:
        loader = UniqueKeyLoader(text)  # the reader rejects characters YAML does not allow here
        return loader.get_single_data()
    except _DuplicateKey as d:
        at = _line_col(d.again.start_mark)
        path_ = _key_path(loader.root if loader else None, d.mapping, d.key)
        msg = f"duplicate key {d.key!r}{f' at {at}' if path_ else ''} (first at line {d.first.start_mark.line + 1})"
        raise InputError(src, path_ or at, msg) from None
    except yaml.YAMLError as e:
        where, msg = _yaml_problem(e, text)
        raise InputError(src, where, msg) from None
    except RecursionError:
        raise InputError(src, "<file>", "invalid YAML: nested too deeply") from None
    finally:
        if loader is not None:
            loader.dispose()
