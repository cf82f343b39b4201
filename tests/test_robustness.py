"""Bad input and stressful requests stop before any work with one line naming the flag or field (exit 2).

Classes (the robustness issue): outputs that cannot be written, work without
bounds, flags that are not what they look like, interrupts that land inside
compiled code, metrics a reference leaves undefined.
"""

from __future__ import annotations

import os
import time

import pytest
import yaml

from reuse_torch.cli import _by_interrupt, main

TINY = ["--width", "8", "--height", "8", "--spp", "1"]


def status(argv: list[str]) -> int:
    """The exit status of ``reuse-torch argv`` (argparse exits by SystemExit, the commands return)."""
    try:
        return main(argv)
    except SystemExit as e:
        return int(e.code)


def one_line_error(capsys, flag: str) -> str:
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1, err
    assert flag in err, err
    return err


def _dangling(tmp_path):
    (tmp_path / "link").symlink_to(tmp_path / "nowhere" / "deeper")
    return tmp_path / "link"


def _loop(tmp_path):
    (tmp_path / "loop").symlink_to(tmp_path / "loop")
    return tmp_path / "loop" / "x"


def _under_file(tmp_path):
    (tmp_path / "f").write_text("")
    return tmp_path / "f" / "sub"


@pytest.mark.parametrize("make_out", [_dangling, _loop, _under_file], ids=["dangling link", "link loop", "under a file"])
def test_render_out_that_cannot_hold_files_fails_before_rendering(tmp_path, capsys, monkeypatch, make_out):
    from reuse_torch.integrators import PathTracer

    def never(*a, **kw):
        raise AssertionError("rendered before checking --out")

    monkeypatch.setattr(PathTracer, "render", never)
    assert main(["render", "cornell_box", *TINY, "--out", str(make_out(tmp_path))]) == 2
    one_line_error(capsys, "--out")


@pytest.mark.parametrize("blocked", ["cache", "tiny_quick"])
def test_run_whose_subfolder_is_a_file_fails_before_rendering(tmp_path, capsys, blocked):
    (tmp_path / blocked).write_text("in the way")
    t0 = time.perf_counter()
    assert main(["run", "configs/example_tiny.yaml", "--quick", "--out", str(tmp_path), "-q"]) == 2
    one_line_error(capsys, "--out")
    assert time.perf_counter() - t0 < 30 and sorted(p.name for p in tmp_path.iterdir()) == [blocked]


def test_name_is_bounded_in_bytes_not_characters(tmp_path, capsys):
    assert main(["render", "cornell_box", *TINY, "--out", str(tmp_path), "--name", "\u00e9" * 199]) == 2
    one_line_error(capsys, "--name")


@pytest.mark.parametrize("argv, flag", [
    (["render", "cornell_box", "--width", "1024", "--height", "1024", "--spp", "65536"], "rays"),
    (["render", "cornell_box", "--method", "ilfr", "--width", "2048", "--height", "2048", "--n", "8192"], "rays"),
    (["render", "cornell_box", *TINY, "--threads", "100000"], "--threads"),
    (["render", "cornell_box", "--method", "path", "--n", "4", *TINY], "--n"),  # not --name
    (["run", "configs/example_tiny.yaml", "--work", "1"], "--work"),  # not --workers
    (["render", "cornell_box", "--method", "adaptive", "--sampler", "{type: sure, eps: 0.1, eps: 0.2}",
      "--width", "8", "--height", "8"], "duplicate key 'eps'"),
])
def test_unbounded_or_ambiguous_requests_are_refused(tmp_path, capsys, argv, flag):
    t0 = time.perf_counter()
    assert status([*argv, "--out", str(tmp_path)]) == 2
    one_line_error(capsys, flag)
    assert time.perf_counter() - t0 < 30  # refused up front, not after hours of work


def test_config_work_bound_names_the_field(tmp_path, capsys):
    cfg = {"name": "huge", "scene": "cornell_box", "resolution": [2048, 2048], "seeds": 1,
           "reference": {"spp": 64}, "runs": [{"method": "path", "spp": 65536}]}
    path = tmp_path / "huge.yaml"
    path.write_text(yaml.safe_dump(cfg))
    assert main(["run", str(path), "--out", str(tmp_path / "out")]) == 2
    err = one_line_error(capsys, "runs[0]")
    assert str(path) in err and "--yes" in err


def test_a_valid_small_config_with_ssim_loads(tmp_path):
    """The implicit quick section (half the resolution) keeps SSIM's 11x11 window."""
    from reuse_torch.harness import load_config

    cfg = {"name": "small", "scene": "cornell_box", "resolution": [16, 16], "seeds": 1, "metrics": ["ssim"],
           "reference": {"spp": 4}, "runs": [{"method": "path", "spp": 1}]}
    (tmp_path / "small.yaml").write_text(yaml.safe_dump(cfg))
    assert load_config(tmp_path / "small.yaml").resolution == (16, 16)
    assert min(load_config(tmp_path / "small.yaml", quick=True).resolution) >= 11


def test_an_interrupt_inside_compiled_code_counts_as_an_interrupt(tmp_path, capsys, monkeypatch):
    """numba turns a Ctrl-C that lands as a compiled function returns into a SystemError."""
    from reuse_torch.integrators import PathTracer

    def interrupted(self, *a, **kw):
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt:
            raise SystemError("CPUDispatcher(_build_bvh) returned a result with an exception set")  # noqa: B904

    monkeypatch.setattr(PathTracer, "render", interrupted)
    assert main(["render", "cornell_box", *TINY, "--out", str(tmp_path)]) == 130
    assert capsys.readouterr().err.strip() == "reuse-torch: interrupted; nothing was written"
    assert not _by_interrupt(SystemError("a real bug"))


def test_flip_of_a_black_reference_is_not_applicable_not_a_failure():
    import numpy as np

    from reuse_torch.harness.records import compute_metrics

    black = {"image": np.zeros((4, 4, 3), np.float32)}
    run = {"image": np.full((4, 4, 3), 0.5, np.float32)}
    m = compute_metrics(run, black, ["flip", "rmse"])
    assert m["flip"] is None and m["rmse"] == pytest.approx(0.5)


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_read_only_out_fails_before_rendering(tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    assert main(["render", "cornell_box", *TINY, "--out", str(ro)]) == 2
    one_line_error(capsys, "--out")


@pytest.mark.parametrize("argv, flag", [
    (["--method", "ilfr", "--gather-rays", "32", "--n", "4"], "--gather-rays"),
    (["--method", "photon", "--n1", "8", "--n", "4"], "--n1"),
    (["--method", "photon", "--floor", "2", "--n", "4"], "--floor"),
    (["--method", "adaptive", "--sampler", "uniform", "--n1", "64", "--n2", "4"], "--n1"),
])
def test_a_flag_without_effect_in_its_mode_is_refused(tmp_path, capsys, argv, flag):
    assert status(["render", "cornell_box", "--width", "8", "--height", "8", *argv, "--out", str(tmp_path)]) == 2
    one_line_error(capsys, flag)


def test_the_same_flag_in_the_mode_that_uses_it_renders(tmp_path):
    assert status(["render", "cornell_box", "--width", "8", "--height", "8", "--method", "ilfr", "--n", "4",
                   "--gather-rays", "4", "--recursive-passes", "1", "--out", str(tmp_path), "-qq"]) == 0


def test_ctrl_c_of_a_parallel_run_stops_cleanly(tmp_path):
    """SIGINT mid-sweep (2 workers): exit 130, one line, no leaked-semaphore warning, no worker left."""
    import signal
    import subprocess
    import sys

    cfg = {"name": "sig", "scene": "cornell_box", "resolution": [48, 48], "seeds": 6, "reference": {"spp": 16},
           "executor": {"type": "local", "workers": 2}, "runs": [{"method": "ilfr", "mp": [1, 2], "n": 128}]}
    (tmp_path / "sig.yaml").write_text(yaml.safe_dump(cfg))
    cmd = [sys.executable, "-c", "import sys; from reuse_torch.cli import main; sys.exit(main())",
           "run", str(tmp_path / "sig.yaml"), "--out", str(tmp_path / "out"), "--quiet"]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    runs = tmp_path / "out" / "sig" / "runs"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not (runs.is_dir() and list(runs.glob("*.json"))):
        time.sleep(0.2)  # interrupt once the first run is written: the pool is busy with the others
    workers = children_of(p.pid)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    lines = err.decode().strip().splitlines()
    assert p.returncode == 130 and len(lines) == 1 and "interrupted" in lines[0], lines
    finished = sorted(runs.glob("*.json"))
    assert finished and all(f.with_suffix(".exr").exists() for f in finished)  # whole runs only
    assert workers
    for _ in range(50):  # the resource tracker ends once its last client is gone
        alive = [w for w in workers if _alive(w)]
        if not alive:
            break
        time.sleep(0.1)
    assert not alive, alive


def test_an_interrupted_pool_leaves_no_manager_thread(tmp_path):
    """An interrupted LocalExecutor waits for concurrent.futures' manager thread before it returns.

    Left running, that thread closes its wake-up pipe while the interpreter's exit hook writes to it (Python
    3.11 takes no lock there): the exit of ``reuse-torch run`` then printed an OSError traceback after its
    one-line "interrupted" message.
    """
    import threading

    from reuse_torch.harness.executors import LocalExecutor

    with pytest.raises(KeyboardInterrupt):
        with LocalExecutor(2) as ex:
            for _ in ex.map_unordered(time.sleep, [0.0, 30.0, 30.0, 30.0]):
                raise KeyboardInterrupt  # as Ctrl-C does once the first task is back
    managers = [t for t in threading.enumerate() if type(t).__name__ == "_ExecutorManagerThread"]
    assert not any(t.is_alive() for t in managers), managers


def _alive(pid: int) -> bool:
    try:
        return open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0] != "Z"  # a zombie is gone
    except OSError:
        return False


def children_of(pid: int) -> list[int]:
    """Process ids whose parent is ``pid`` (Linux /proc)."""
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                stat = open(f"/proc/{d}/stat").read()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(d))
    return out
