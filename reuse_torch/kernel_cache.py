"""Where compiled kernels are kept: numba's cache keyed by the whole package's source (README, Method M13).

numba keys a cached kernel by its own file alone (its path, size and
modification time). A kernel that calls or inlines a function of another file
-- ``fold_pixels`` in ``reuse/pixel_fold.py`` calls ``fold_entries`` of
``reuse/pixel_terms.py``, every kernel calls ``rng`` and ``numba_math`` --
keeps the old code of that function after the other file changes: after a
``git pull``, or an edit of a helper, an image could come from code that is no
longer there, without any sign. So numba's cache lives in a directory named
by a digest of every source file of the package (:func:`source_digest`):
any change of the package's code starts from an empty cache (compiling takes
a minute or two), and no kernel compiled from other sources is ever loaded.

The directory is :func:`cache_dir`/``numba-<digest>``, beside the native
kernels (``$REUSE_TORCH_CACHE``, else ``$XDG_CACHE_HOME/reuse_torch`` or
``~/.cache/reuse_torch``; a private directory in the temporary directory if
that is not a writable directory of this user's). A ``NUMBA_CACHE_DIR`` set
in the environment is left as it is: then its owner decides. ``make
clean-cache`` deletes the directories.

This module defines no kernel: :mod:`reuse_torch` imports it first, since numba
picks a cached function's directory when the function is decorated.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

#: the package's root, whose sources the digest covers
PACKAGE_DIR = Path(__file__).parent
#: the files that make up the compiled code: Python (numba kernels and what they call) and the native kernels' C
SOURCE_SUFFIXES = (".py", ".c")


def cache_dir() -> Path:
    """The directory compiled kernels are kept in (it may not exist, or not be usable: :func:`private_cache_dir`)."""
    if os.environ.get("REUSE_TORCH_CACHE"):
        return Path(os.environ["REUSE_TORCH_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "reuse_torch"


def _private_dir(path: Path) -> bool:
    """Create ``path`` (mode 0700) if needed; True if it is a directory of this user's that no one else can write."""
    try:
        path.mkdir(mode=0o700, parents=True, exist_ok=True)
        st = path.stat()
    except OSError:
        return False
    mine = not hasattr(os, "getuid") or st.st_uid == os.getuid()
    return mine and not st.st_mode & 0o022 and os.access(path, os.W_OK)


def private_cache_dir() -> Path | None:
    """:func:`cache_dir` if it is a private, writable directory (created if need be), else one of our own in the
    temporary directory (e.g. under a read-only home; never one another user made), else None."""
    if _private_dir(cache_dir()):
        return cache_dir()
    fallback = Path(tempfile.gettempdir()) / f"reuse_torch-{os.getuid() if hasattr(os, 'getuid') else 'user'}"
    return fallback if _private_dir(fallback) else None


def source_digest(root: Path = PACKAGE_DIR) -> str:
    """A digest of every source file under ``root`` (their paths relative to it, and their bytes), 16 hex digits."""
    h = hashlib.sha256()
    for path in sorted(p for p in root.rglob("*") if p.suffix in SOURCE_SUFFIXES and "__pycache__" not in p.parts):
        h.update(path.relative_to(root).as_posix().encode() + b"\0")
        h.update(hashlib.sha256(path.read_bytes()).digest())
    return h.hexdigest()[:16]


def configure_numba(config) -> str | None:
    """Point numba's ``config.CACHE_DIR`` at ``numba-<source digest>`` in the private cache directory, unless
    ``NUMBA_CACHE_DIR`` is set; returns the directory used (None: numba's own choice stands)."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return None
    base = private_cache_dir()
    if base is None:
        return None
    config.CACHE_DIR = str(base / f"numba-{source_digest()}")
    return config.CACHE_DIR
