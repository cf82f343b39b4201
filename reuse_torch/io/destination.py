"""Output destinations, checked before any work: a plain file stem, and folders that can hold files.

A render or a sweep must never run for hours and then fail on where its
results go. The CLI calls these first; each problem is one line at
``--name`` or ``--out`` (:class:`~reuse_torch.errors.InputError`).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from ..errors import InputError


def check_destination(out: Path, stem: str) -> None:
    """Fail before rendering if the outputs could not be written: a bad stem, or an unwritable directory."""
    if (not stem or "/" in stem or "\\" in stem or "\0" in stem or stem in (".", "..") or stem.startswith(".")
            or len(stem.encode("utf-8", "surrogateescape")) > 200):
        raise InputError(None, "--name", f"expected a plain file name (no path separators, not starting with '.', "
                                         f"at most 200 bytes), got {stem[:80]!r}{'...' if len(stem) > 80 else ''}")
    check_directories(out)


def check_directories(*dirs: Path) -> None:
    """Each of ``dirs`` is, or is made here, a directory a file can be written into; else one line at ``--out``.

    Made and probed before any work, so no render is lost to an unwritable
    destination (a file in the way, a dangling link, a read-only or virtual
    file system, a link loop). All are looked at before any is made.
    """
    for out in dirs:
        probe = out
        while not (probe.exists() or probe.is_symlink()) and probe != probe.parent:
            probe = probe.parent
        if probe.exists() and not probe.is_dir():
            raise InputError(None, "--out", f"{probe} is not a directory")
        if probe.is_symlink() and not probe.exists():
            raise InputError(None, "--out", f"{probe} is a broken symbolic link (or a loop of links)")
    for out in dirs:
        try:
            out.mkdir(parents=True, exist_ok=True)
            with tempfile.NamedTemporaryFile(dir=out, prefix=".write-probe-"):
                pass
        except OSError as e:
            why = "not writable" if isinstance(e, PermissionError) or e.errno == 30 else (e.strerror or str(e)).lower()
            raise InputError(None, "--out", f"{out} cannot hold the outputs: {why}") from None
