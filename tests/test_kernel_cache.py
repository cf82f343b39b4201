"""numba's cache keyed by the package's whole source (reuse_torch/kernel_cache.py)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

from reuse_torch import kernel_cache


def _tree(root: Path) -> Path:
    (root / "pkg" / "sub").mkdir(parents=True)
    (root / "pkg" / "a.py").write_text("x = 1\n")
    (root / "pkg" / "sub" / "b.py").write_text("y = 2\n")
    (root / "pkg" / "sub" / "k.c").write_text("int f(void) { return 0; }\n")
    return root / "pkg"


def test_the_digest_follows_every_source_file_and_nothing_else(tmp_path):
    pkg = _tree(tmp_path)
    d0 = kernel_cache.source_digest(pkg)
    assert d0 == kernel_cache.source_digest(pkg) and len(d0) == 16
    (pkg / "__pycache__").mkdir()
    (pkg / "__pycache__" / "a.cpython-311.pyc").write_bytes(b"\0\1")
    (pkg / "notes.txt").write_text("not code\n")
    assert kernel_cache.source_digest(pkg) == d0  # caches and other files do not count
    (pkg / "sub" / "b.py").write_text("y = 3\n")  # a callee's file changes: every kernel's cache must go
    d1 = kernel_cache.source_digest(pkg)
    (pkg / "sub" / "k.c").write_text("int f(void) { return 1; }\n")
    d2 = kernel_cache.source_digest(pkg)
    (pkg / "sub" / "b.py").rename(pkg / "b.py")  # the same bytes under another path
    d3 = kernel_cache.source_digest(pkg)
    (pkg / "c.py").write_text("")  # a new, empty module
    d4 = kernel_cache.source_digest(pkg)
    assert len({d0, d1, d2, d3, d4}) == 5


def test_numba_is_pointed_at_the_digest_directory_unless_numba_cache_dir_is_set(tmp_path, monkeypatch):
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setenv("REUSE_TORCH_CACHE", str(tmp_path / "cache"))
    config = SimpleNamespace(CACHE_DIR="")
    got = kernel_cache.configure_numba(config)
    assert got == config.CACHE_DIR == str(tmp_path / "cache" / f"numba-{kernel_cache.source_digest()}")
    assert (tmp_path / "cache").is_dir() and not (tmp_path / "cache").stat().st_mode & 0o077
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "mine"))
    config = SimpleNamespace(CACHE_DIR=str(tmp_path / "mine"))
    assert kernel_cache.configure_numba(config) is None and config.CACHE_DIR == str(tmp_path / "mine")


def test_the_package_kernels_are_cached_in_the_digest_directory(tmp_path):
    """In a fresh process: a kernel decorated in one module and one that calls it from another both keep their
    compiled code under numba-<digest>, not beside their sources where numba's own key would leave them stale."""
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env["REUSE_TORCH_CACHE"] = str(tmp_path)
    code = ("import reuse_torch\n"
            "from reuse_torch.reuse import pixel_fold, pixel_terms\n"
            "print(pixel_terms.fold_entries._cache._cache_path)\n"
            "print(pixel_fold.fold_pixels._cache._cache_path)\n")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    want = tmp_path / f"numba-{kernel_cache.source_digest()}"
    paths = out.stdout.split()
    assert len(paths) == 2 and all(Path(p).is_relative_to(want) for p in paths), out.stdout
