"""User-facing errors.

Every problem a user can cause (a bad scene file, a bad config, a bad CLI
argument) raises :class:`InputError`, which names the file and the field, so
the CLI can print one line instead of a traceback from deep inside.
"""

from __future__ import annotations

from pathlib import Path


class InputError(ValueError):
    """Bad user input, located by ``source`` (a file or ``<builtin>``) and ``field``."""

    def __init__(self, source: str | Path | None, field: str | None, message: str):
        self.source = str(source) if source is not None else None
        self.field = field
        self.message = message
        where = ": ".join(s for s in (self.source, field) if s)
        super().__init__(f"{where}: {message}" if where else message)


class SceneError(InputError):
    """A scene file or a built-in scene is invalid."""
