"""Loading plugins: a Python file or an importable module that registers methods or samplers.

``reuse-torch render ... --plugin my_samplers.py`` (repeatable), ``plugins:
[my_samplers.py]`` in an experiment config (paths relative to the config), or
a module name (``--plugin mypkg.samplers``). Importing the plugin runs its
``@register_sampler`` / ``@register_method`` decorators. Installed packages
need none of this: they declare entry points (:mod:`reuse_torch.registry`).

A file is imported under a module name derived from its resolved path, so
loading it twice (CLI and config, or in every worker process) imports it once.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import sys
from collections.abc import Iterable
from pathlib import Path
from types import ModuleType

from .errors import InputError


def is_file_spec(spec: str) -> bool:
    """A plugin spec names a file (``*.py`` or a path) rather than a module."""
    return spec.endswith(".py") or "/" in spec or "\\" in spec


def resolve(spec: str, base: Path | None = None) -> str:
    """An absolute file path for a file spec (relative to ``base``), the spec itself for a module."""
    if is_file_spec(spec):
        p = Path(spec).expanduser()
        return str((base / p if base is not None and not p.is_absolute() else p).resolve())
    return spec


def load_plugin(spec: str, base: Path | None = None, source: str | Path | None = None,
                field: str = "--plugin") -> ModuleType:
    """Import one plugin; an :class:`InputError` at ``source``/``field`` if it cannot be imported."""
    if not isinstance(spec, str) or not spec.strip():
        raise InputError(source, field, f"expected a plugin file (.py) or module name, got {spec!r}")
    target = resolve(spec, base)
    try:
        if not is_file_spec(spec):
            return importlib.import_module(target)
        path = Path(target)
        if not path.is_file():
            raise InputError(source, field, f"plugin file not found: {path}")
        name = f"reuse_torch_plugin_{path.stem}_{hashlib.sha256(str(path).encode()).hexdigest()[:8]}"
        if name in sys.modules:
            return sys.modules[name]
        module_spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(module_spec)
        sys.modules[name] = module
        try:
            module_spec.loader.exec_module(module)
        except BaseException:
            del sys.modules[name]
            raise
        return module
    except InputError:
        raise
    except Exception as e:  # noqa: BLE001  (anything a plugin raises on import is reported in one line)
        raise InputError(source, field, f"cannot load plugin {spec!r}: {type(e).__name__}: {e}") from e


def load_plugins(specs: Iterable[str], base: Path | None = None, source: str | Path | None = None,
                 field: str = "--plugin") -> list[str]:
    """Import every plugin; return their resolved specs (what worker processes import again)."""
    out = []
    for i, spec in enumerate(specs):
        load_plugin(spec, base, source, field if source is None else f"{field}[{i}]")
        out.append(resolve(spec, base))
    return out
