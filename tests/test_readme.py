"""The README's worked examples run as written (at CI size): Python blocks, plugin files from the CLI and configs."""

from __future__ import annotations

import re
import shlex
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from reuse_torch import cli
from reuse_torch.io import read_exr

README = Path(__file__).resolve().parent.parent / "README.md"
#: the README's sizes -> CI sizes (same commands otherwise)
SMALLER = (("64, 64", "16, 16"), ("64 * 64", "16 * 16"), ("n2=64", "n2=8"), ("--width 64", "--width 16"),
           ("--height 64", "--height 16"), ("--n2 64", "--n2 8"))


def shrink(text: str) -> str:
    for a, b in SMALLER:
        text = text.replace(a, b)
    return text


def python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def shell_commands() -> list[list[str]]:
    """Every command of the README's sh blocks (continuation lines joined, comments dropped), as argv."""
    out = []
    for block in re.findall(r"```sh\n(.*?)```", README.read_text(), flags=re.S):
        for line in block.replace("\\\n", " ").splitlines():
            line = line.split(" #")[0].strip()
            if line:
                out.append(shlex.split(line))
    return out


def readme_command(*needles: str) -> list[str]:
    """The argv (without the program) of the one README reuse-torch command containing all ``needles``."""
    hits = [c for c in shell_commands() if c[0].endswith("reuse-torch") and all(n in c for n in needles)]
    assert len(hits) == 1, (needles, hits)
    return shlex.split(shrink(shlex.join(hits[0][1:])))


def write_block(folder: Path, first_line: str) -> Path:
    block = next(b for b in python_blocks() if b.startswith(first_line))
    path = folder / first_line.removeprefix("# ")
    path.write_text(block)
    return path


@pytest.fixture
def plugin_dir(tmp_path, monkeypatch, registry_snapshot):
    """A folder holding the README's plugin files, as the working directory."""
    write_block(tmp_path, "# my_samplers.py")
    write_block(tmp_path, "# my_methods.py")
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    yield tmp_path
    sys.modules.pop("my_samplers", None)


def test_readme_sampler_example_runs(plugin_dir):
    usage = shrink(next(b for b in python_blocks() if b.startswith("import my_samplers")))
    ns: dict = {}
    exec(compile(usage, "README usage", "exec"), ns)
    assert ns["render"].layers["allocation"].sum() > 0


def test_readme_matrices_example_runs():
    block = shrink(next(b for b in python_blocks() if "keep_matrices=True" in b))
    ns: dict = {}
    exec(compile(block, "README matrices", "exec"), ns)
    assert ns["A"].shape[0] == 256 and ns["image"].shape == (256, 3)


def test_readme_sampler_plugin_from_the_cli(plugin_dir):
    argv = readme_command("--plugin", "my_samplers.py")
    assert cli.main(argv + ["--out", "out", "--quiet"]) == 0
    (exr,) = (plugin_dir / "out").glob("*.exr")
    layers, meta = read_exr(exr)
    assert meta["sampler"] == "contact" and layers["allocation"].sum() > 0


def test_readme_method_plugin_from_the_cli(plugin_dir):
    argv = readme_command("--plugin", "my_methods.py")
    assert cli.main(argv + ["--out", "out", "--quiet"]) == 0
    (exr,) = (plugin_dir / "out").glob("cornell_box_ao_*.exr")
    ao = read_exr(exr)[0]["image"]
    assert ao.shape == (16, 16, 3) and 0 < ao.mean() < 1 and ao.max() <= 1


def test_readme_plugins_from_a_config_run_in_worker_processes(plugin_dir):
    """Both plugins through `plugins:`, on the local process pool (workers import the plugin files too)."""
    doc = {"scene": "cornell_box", "resolution": [12, 12], "seeds": 2, "reference": {"spp": 8},
           "plugins": ["my_samplers.py", "my_methods.py"], "executor": {"type": "local", "workers": 2},
           "runs": [{"method": "adaptive", "sampler": {"type": "contact", "power": 1.5}, "m1": 2, "n1": 4,
                     "mbar2": 2, "n2": 4},
                    {"method": "ao", "spp": [2, 4], "radius": 0.5}]}
    (plugin_dir / "exp.yaml").write_text(yaml.safe_dump(doc))
    assert cli.main(["run", "exp.yaml", "--out", "res", "--quiet"]) == 0
    rows = (plugin_dir / "res" / "exp" / "results.csv").read_text().splitlines()
    assert len(rows) == 1 + 2 * 3 and all(",ok," in r for r in rows[1:])
    assert sum("contact[power=1.5]" in r for r in rows) == 2 and sum(",ao," in r for r in rows) == 4
    header = rows[0].split(",")
    ao_rows = [dict(zip(header, r.split(","))) for r in rows[1:] if ",ao," in r]
    assert {r["spp"] for r in ao_rows} == {"2", "4"} and all(r["samples_spent"] for r in ao_rows)
    assert np.isfinite([float(r["rmse"]) for r in ao_rows]).all()


#: flags whose values set the work, forced to CI size (the commands are otherwise run as written)
CI_RATES = {"--spp": "2", "--n": "8", "--n1": "4", "--n2": "8", "--gather-rays": "4", "--mp": "2", "--m1": "2"}


def ci_sized(argv: list[str]) -> list[str]:
    out, it = [], iter(argv)
    for tok in it:
        out.append(tok)
        if tok in CI_RATES:
            next(it)
            out.append(CI_RATES[tok])
    return out


def test_every_readme_render_and_list_command_runs(plugin_dir, capsys):
    """Each `reuse-torch render` / `list` command of the README, as written but at 16x16 and CI rates."""
    root = README.parent
    cmds = [c[1:] for c in shell_commands() if c[0].endswith("reuse-torch") and c[1] in ("render", "list")]
    assert len(cmds) >= 8
    for argv in cmds:
        argv = [str(root / a) if a.startswith("configs/") else a for a in ci_sized(argv)]
        if "--help" in argv:
            with pytest.raises(SystemExit) as e:
                cli.main(argv)
            assert e.value.code == 0, argv
            continue
        extra = ["--width", "16", "--height", "16", "--out", str(plugin_dir / "out"), "-qq"] if argv[0] == "render" else []
        assert cli.main(argv + extra) == 0, (argv, capsys.readouterr().err)
