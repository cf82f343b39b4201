"""The README's worked examples run as written."""

from __future__ import annotations

import re
import sys
from pathlib import Path

README = Path(__file__).resolve().parent.parent / "README.md"


def python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def test_readme_sampler_example_runs(tmp_path, monkeypatch):
    blocks = python_blocks()
    module = next(b for b in blocks if b.startswith("# my_samplers.py"))
    (tmp_path / "my_samplers.py").write_text(module)
    monkeypatch.syspath_prepend(str(tmp_path))
    usage = next(b for b in blocks if b.startswith("import my_samplers"))
    usage = usage.replace("64, 64", "16, 16").replace("n2=64", "n2=8")  # same code, CI-sized
    ns: dict = {}
    exec(compile(usage, "README usage", "exec"), ns)
    assert ns["render"].layers["allocation"].sum() > 0
    sys.modules.pop("my_samplers", None)


def test_readme_matrices_example_runs():
    block = next(b for b in python_blocks() if "keep_matrices=True" in b)
    block = block.replace("64, 64", "16, 16").replace("64 * 64", "16 * 16")
    ns: dict = {}
    exec(compile(block, "README matrices", "exec"), ns)
    assert ns["A"].shape[0] == 256 and ns["image"].shape == (256, 3)
