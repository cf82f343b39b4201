"""Atomic file writes: write to a temp file in the target's directory, then ``os.replace``.

A reader (or a crashed run) never sees a half-written output: the target is
either the old file or the complete new one. ``os.replace`` is atomic on POSIX
when source and target are on the same file system, hence the temp file lives
in the target's directory. The temp file keeps the target's suffix so writers
that infer the format from the suffix (OpenEXR, ``skimage.io.imsave``) work.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any


def _default_mode() -> int:
    """Permission bits a plain ``open(path, "w")`` would give: 0o666 & ~umask."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


_DEFAULT_MODE = _default_mode()
#: temp files carry the writer's pid (``.<stem>.pid<pid>.<random><suffix>``), so stale ones can be told apart
TEMP_TAG = "pid"
_TEMP_RE = re.compile(rf"^\..*\.{TEMP_TAG}(\d+)\.[^.]+(\.[^.]+)?$")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process: alive
        return True
    return True


def remove_stale_temp_files(directory: str | os.PathLike) -> list[Path]:
    """Delete temp files in ``directory`` left by writers that no longer run (e.g. a SIGKILLed job); return them.

    A temp file of a live process (another job writing right now) is kept.
    """
    d = Path(directory)
    removed = []
    if not d.is_dir():
        return removed
    for p in d.iterdir():
        m = _TEMP_RE.match(p.name)
        if m and p.is_file() and not _alive(int(m.group(1))):
            with contextlib.suppress(FileNotFoundError):
                p.unlink()
                removed.append(p)
    return removed


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temp path next to ``path``; on success ``os.replace`` it onto ``path``.

    The temp path has the same suffix as ``path`` (``out.exr`` -> ``.out.pid<pid>.<random>.exr``).
    Missing parent directories are created. If the body raises, the temp file is
    removed and ``path`` is left untouched. The new file gets the old file's
    permission bits if it existed, else ``0o666 & ~umask``.

    Example::

        with atomic_path("out.png") as tmp:
            skimage.io.imsave(tmp, img)
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.{TEMP_TAG}{os.getpid()}.", suffix=path.suffix)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        mode = path.stat().st_mode & 0o7777 if path.exists() else _DEFAULT_MODE
        os.chmod(tmp, mode)
        with open(tmp, "rb+") as f:  # flush to disk before the rename (durability)
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


def atomic_write(path: str | os.PathLike, write_fn: Callable[[Path], Any]) -> Path:
    """Call ``write_fn(tmp_path)`` and atomically move the result onto ``path``; return ``path``."""
    with atomic_path(path) as tmp:
        write_fn(tmp)
    return Path(path)


def atomic_write_text(path: str | os.PathLike, text: str, encoding: str = "utf-8") -> Path:
    """Atomically write ``text`` to ``path``; return ``path``."""
    return atomic_write(path, lambda tmp: tmp.write_text(text, encoding=encoding))


def atomic_write_json(path: str | os.PathLike, obj: Any) -> Path:
    """Atomically write ``obj`` as JSON (sorted keys, indent 2, trailing newline); return ``path``.

    ``allow_nan=False``: a NaN/Inf anywhere in ``obj`` raises ``ValueError`` before
    anything is written, instead of producing the non-standard ``NaN`` token.
    """
    text = json.dumps(obj, sort_keys=True, indent=2, allow_nan=False) + "\n"
    return atomic_write_text(path, text)
