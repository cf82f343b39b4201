"""A small plugin registry (name -> class), shared by methods, samplers and built-in scenes.

Plugins register by decorator (``@register_method``, ``@register_sampler``);
installed packages register through Python entry points (group
``reuse_torch.methods`` or ``reuse_torch.samplers``: each entry point names a
module, or an object in one, whose import registers the plugin), loaded the
first time a registry is listed or a name is missing. Plugin files and
modules named on the command line (``--plugin``) or in a config
(``plugins:``) are imported by :mod:`reuse_torch.plugins`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, MutableMapping
from importlib import metadata
from typing import Generic, TypeVar

from .errors import InputError

T = TypeVar("T")


class Registry(MutableMapping[str, T], Generic[T]):
    """Names -> plugins of one ``kind`` (``"method"``, ``"sampler"``), a mutable mapping.

    ``registry.get_or_fail(name)`` raises an :class:`InputError` listing the
    known names; registering a different object under a taken name is an
    error (re-registering the same class, e.g. on a module reload, is not).
    """

    def __init__(self, kind: str, entry_point_group: str | None = None):
        self.kind = kind
        self.entry_point_group = entry_point_group
        self._items: dict[str, T] = {}
        self._entry_points_loaded = entry_point_group is None

    # -- the mapping ------------------------------------------------------------------------
    def __getitem__(self, name: str) -> T:
        if name not in self._items:
            self.load_entry_points()
        return self._items[name]

    def __setitem__(self, name: str, value: T) -> None:
        self._items[name] = value

    def __delitem__(self, name: str) -> None:
        del self._items[name]

    def __iter__(self) -> Iterator[str]:
        self.load_entry_points()
        return iter(sorted(self._items))

    def __len__(self) -> int:
        self.load_entry_points()
        return len(self._items)

    def __contains__(self, name: object) -> bool:
        if name not in self._items:
            self.load_entry_points()
        return name in self._items

    # -- registration -----------------------------------------------------------------------
    def add(self, name: str, value: T) -> T:
        """Register ``value`` under ``name``; a different object under a taken name is a ``ValueError``."""
        old = self._items.get(name)
        if old is not None and _identity(old) != _identity(value):
            raise ValueError(f"register_{self.kind}: name '{name}' already taken by {_identity(old)}")
        self._items[name] = value
        return value

    def decorator(self, name_of: Callable[[T], str], check: Callable[[T], None] | None = None):
        """A class decorator registering ``cls`` under ``name_of(cls)`` after ``check(cls)``."""
        def register(cls: T) -> T:
            if check is not None:
                check(cls)
            return self.add(name_of(cls), cls)
        return register

    def get_or_fail(self, name: str, field: str | None = None) -> T:
        """The plugin named ``name``, or an :class:`InputError` (field ``field``, default the kind) listing the known ones."""
        if not isinstance(name, str) or name not in self:
            raise InputError(None, field or self.kind, f"unknown {self.kind} {name!r}; known: {', '.join(self)}")
        return self._items[name]

    def load_entry_points(self) -> None:
        """Import the modules that installed packages declare under the entry-point group (once)."""
        if self._entry_points_loaded:
            return
        self._entry_points_loaded = True
        for ep in metadata.entry_points(group=self.entry_point_group):
            try:
                ep.load()
            except Exception as e:  # noqa: BLE001  (a broken plugin is named, not a traceback)
                raise InputError(f"entry point {ep.name} ({ep.value})", self.entry_point_group,
                                 f"cannot load the plugin: {type(e).__name__}: {e}") from e


def _identity(obj: object) -> str:
    return f"{getattr(obj, '__module__', '?')}.{getattr(obj, '__qualname__', repr(obj))}"
