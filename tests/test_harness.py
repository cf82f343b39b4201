"""The experiment harness: configs, runs, resume, executors, reports (reuse_torch.harness)."""

from __future__ import annotations

import csv
import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from reuse_torch import cli
from reuse_torch.errors import InputError
from reuse_torch.harness import config as hconfig
from reuse_torch.harness import load_config, run_experiment, write_report
from reuse_torch.harness import runner as hrunner
from reuse_torch.harness.runs import expand_runs, run_paths
from reuse_torch.io import read_exr
from reuse_torch.metrics import mean_and_stderr, relmse, rmse

ROOT = Path(__file__).resolve().parent.parent
TINY = ROOT / "configs" / "example_tiny.yaml"

#: 16x16, 2 seeds: ilfr x2, adaptive with two samplers sharing stage 1, path -> 10 runs
SMALL = {
    "name": "small", "scene": "cornell_box", "resolution": [16, 16], "seeds": 2, "reference": {"spp": 16},
    "executor": {"type": "local", "workers": 2},
    "runs": [
        {"method": "ilfr", "mp": [1, 2], "n": 8},
        {"method": "adaptive", "sampler": ["uniform", "covariance"], "n1": 4, "mbar2": 1, "n2": 8},
        {"method": "path", "spp": 2},
    ],
}


def write_config(path: Path, doc: dict) -> Path:
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def read_csv(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def without(rows: list[dict], *cols: str) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in cols} for r in rows]


def run_cli(*args: str) -> int:
    return cli.main(["run", *map(str, args)])


# --------------------------------------------------------------------------- the tiny experiment, end to end
@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("tiny")
    t0 = time.perf_counter()
    rc = run_cli(TINY, "--out", out, "--quiet")
    return out, out / "tiny", rc, time.perf_counter() - t0


def test_tiny_experiment_runs_end_to_end(tiny):
    out, exp_dir, rc, _ = tiny
    assert rc == 0
    rows = read_csv(exp_dir / "results.csv")
    assert len(rows) == 12 and {r["status"] for r in rows} == {"ok"}
    assert len({r["run_id"] for r in rows}) == 12
    assert [r["run_id"] for r in rows] == sorted(r["run_id"] for r in rows)
    adaptive = [r for r in rows if r["method"] == "adaptive"]
    assert sorted({r["sampler"] for r in adaptive}) == ["covariance", "uniform"]
    assert sorted(r["seed"] for r in adaptive) == ["0", "0", "1", "1", "2", "2"]
    for name in ("results.md", "report.json", "plots/rmse_indirect_vs_time.png", "plots/rmse_indirect_vs_samples.png",
                 "plots/variance_maps.png"):
        assert (exp_dir / name).stat().st_size > 0, name
    report = json.loads((exp_dir / "report.json").read_text())
    assert report["runs"] == {"total": 12, "ok": 12, "failed": 0, "missing": 0}
    assert report["environment"]["git_revision"] and report["environment"]["torch"]
    assert report["relmse_formula"] == "mean((x - y)^2 / (y^2 + 1e-2))"


def test_tiny_csv_agrees_with_the_saved_images(tiny):
    """Recompute every run's metrics from its EXR and the cached reference EXR: exactly the CSV's numbers."""
    out, exp_dir, _, _ = tiny
    report = json.loads((exp_dir / "report.json").read_text())
    ref = read_exr(exp_dir / report["reference"]["file"])[0]["image"]
    for row in read_csv(exp_dir / "results.csv"):
        layers, meta = read_exr(exp_dir / "runs" / f"{row['run_id']}.exr")
        assert meta["seed"] == int(row["seed"])
        assert float(row["rmse"]) == rmse(layers["image"], ref)
        assert float(row["relmse"]) == relmse(layers["image"], ref)
        rec = json.loads((exp_dir / "runs" / f"{row['run_id']}.json").read_text())
        assert float(row["time_s"]) == rec["time_s"] and int(row["samples_spent"]) == rec["samples_spent"]
    by_mp = {r["mp"]: int(r["samples_spent"]) for r in read_csv(exp_dir / "results.csv") if r["method"] == "ilfr"}
    assert by_mp["4"] == 4 * by_mp["1"]


def test_tiny_markdown_table_agrees_with_the_csv(tiny):
    _, exp_dir, _, _ = tiny
    rows = read_csv(exp_dir / "results.csv")
    md = (exp_dir / "results.md").read_text()
    assert "mean((x - y)^2 / (y^2 + 1e-2))" in md
    lines = [ln for ln in md.splitlines() if ln.startswith("| ") and not ln.startswith("| method")]
    assert len(lines) == 4
    header = [c.strip() for c in next(ln for ln in md.splitlines() if ln.startswith("| method")).strip("|").split("|")]
    for ln in lines:
        cells = dict(zip(header, (c.strip() for c in ln.strip("|").split("|"))))
        group = [r for r in rows if r["method"] == cells["method"] and r["sampler"] == cells["sampler"]
                 and r["mp"] == cells["mp"]]
        assert len(group) == 3
        for col, title in (("rmse", "RMSE"), ("relmse", "relMSE")):
            m, se = mean_and_stderr([float(r[col]) for r in group])
            assert cells[title] == f"{m:.4g} ± {se:.2g}"


def test_tiny_mean_and_variance_images_agree_with_the_runs(tiny):
    _, exp_dir, _, _ = tiny
    rows = read_csv(exp_dir / "results.csv")
    for pid in sorted({r["point_id"] for r in rows}):
        runs = [read_exr(exp_dir / "runs" / f"{r['run_id']}.exr")[0] for r in rows if r["point_id"] == pid]
        stack = np.stack([r["image"] for r in runs]).astype(np.float64)
        agg, meta = read_exr(exp_dir / "images" / f"{pid}.exr")
        assert meta["n_seeds"] == 3
        np.testing.assert_allclose(agg["image"], stack.mean(0), rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(agg["variance"], stack.var(0, ddof=1), rtol=1e-5, atol=1e-10)
        assert (exp_dir / "images" / f"{pid}.png").is_file()
        assert (exp_dir / "images" / f"{pid}.variance.png").is_file()
        if pid.startswith("adaptive"):
            for layer in ("heuristic", "allocation"):
                want = np.stack([r[layer] for r in runs]).astype(np.float64).mean(0)
                np.testing.assert_allclose(agg[layer], want, rtol=1e-6)
                assert (exp_dir / "images" / f"{pid}.{layer}.png").is_file()


def test_rerun_of_a_finished_experiment_renders_nothing_and_keeps_the_tables(tiny):
    out, exp_dir, _, _ = tiny
    before = (exp_dir / "results.csv").read_bytes(), (exp_dir / "results.md").read_bytes()
    summary = run_experiment(load_config(TINY), out, progress=False)
    write_report(load_config(TINY), out)
    assert (summary.skipped, summary.rendered) == (12, 0)
    assert ((exp_dir / "results.csv").read_bytes(), (exp_dir / "results.md").read_bytes()) == before


# --------------------------------------------------------------------------- executors and resume
@pytest.fixture(scope="module")
def small_local(tmp_path_factory):
    d = tmp_path_factory.mktemp("small_local")
    cfg = write_config(d / "small.yaml", SMALL)
    assert run_cli(cfg, "--out", d / "results", "--quiet") == 0
    return cfg, d / "results" / "small"


def _images(exp_dir: Path) -> dict[str, dict[str, np.ndarray]]:
    return {p.stem: read_exr(p)[0] for p in sorted((exp_dir / "runs").glob("*.exr"))}


def test_local_and_dask_executors_give_identical_numbers(small_local, tmp_path):
    pytest.importorskip("distributed")
    cfg, local_dir = small_local
    assert run_cli(cfg, "--out", tmp_path, "--executor", "dask", "--workers", "2", "--quiet") == 0
    dask_dir = tmp_path / "small"
    a, b = read_csv(local_dir / "results.csv"), read_csv(dask_dir / "results.csv")
    assert len(a) == 10 and without(a, "time_s") == without(b, "time_s")
    ia, ib = _images(local_dir), _images(dask_dir)
    assert ia.keys() == ib.keys() and len(ia) == 10
    for run_id in ia:
        for layer in ia[run_id]:
            np.testing.assert_array_equal(ia[run_id][layer], ib[run_id][layer], err_msg=f"{run_id}.{layer}")
    assert json.loads((dask_dir / "report.json").read_text())["executor"]["type"] == "dask"


def test_serial_executor_matches_the_process_pool(small_local, tmp_path):
    cfg, local_dir = small_local
    assert run_cli(cfg, "--out", tmp_path, "--executor", "serial", "--quiet") == 0
    a, b = read_csv(local_dir / "results.csv"), read_csv(tmp_path / "small" / "results.csv")
    assert without(a, "time_s") == without(b, "time_s")


def test_interrupt_and_resume_gives_the_same_csv(small_local, tmp_path):
    cfg, full_dir = small_local
    exp = load_config(cfg)
    seen = []

    def interrupt_after_three(record):
        seen.append(record["run_id"])
        if len(seen) == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_experiment(exp, tmp_path, progress=False, on_record=interrupt_after_three)
    exp_dir = tmp_path / "small"
    assert sorted(p.stem for p in (exp_dir / "runs").glob("*.json")) == sorted(seen)
    assert not (exp_dir / "results.csv").exists()
    # what a crash can leave besides finished runs: a temp file, a damaged record, an EXR without record
    (exp_dir / "runs" / ".x.1234.json").write_text("{")
    all_ids = [r.run_id for r in expand_runs(exp)]
    unfinished = [i for i in all_ids if i not in seen]
    run_paths(exp_dir, unfinished[0])[0].write_text('{"run_id": "trunc')
    run_paths(exp_dir, unfinished[1])[1].write_bytes(b"half an exr")
    run_paths(exp_dir, seen[0])[1].unlink()  # a finished run that lost its image is run again
    exr = run_paths(exp_dir, seen[1])[1]
    exr.write_bytes(exr.read_bytes()[:200])  # a finished run whose image was truncated is run again
    stale = exp_dir / "runs" / ".x.pid999999.abcd.exr"  # a temp file of a writer that is gone
    stale.write_bytes(b"partial")

    assert run_cli(cfg, "--out", tmp_path, "--quiet") == 0
    a, b = read_csv(full_dir / "results.csv"), read_csv(exp_dir / "results.csv")
    assert [r["run_id"] for r in b] == sorted(all_ids)  # every run once, no duplicates
    assert without(a, "time_s") == without(b, "time_s")
    kept = {r["run_id"]: r["time_s"] for r in b}
    assert all(json.loads(run_paths(exp_dir, i)[0].read_text())["time_s"] == float(kept[i]) for i in seen[2:])
    assert not stale.exists()
    first = (exp_dir / "results.csv").read_bytes()
    summary = run_experiment(exp, tmp_path, progress=False)
    write_report(exp, tmp_path)
    assert summary.rendered == 0 and (exp_dir / "results.csv").read_bytes() == first


def test_cli_terminated_and_resumed(tmp_path):
    """As a user would: start `reuse-torch run`, stop it (SIGTERM) after some runs, run it again."""
    doc = dict(SMALL, seeds=3, executor={"type": "local", "workers": 2})
    cfg = write_config(tmp_path / "small.yaml", doc)
    out = tmp_path / "results"
    cmd = [sys.executable, "-m", "reuse_torch.cli", "run", str(cfg), "--out", str(out), "--quiet"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    runs = out / "small" / "runs"
    deadline = time.time() + 300  # generous: a loaded machine may take long to finish the first two runs
    finished = lambda: [p for p in runs.glob("*.json") if not p.name.startswith(".")]  # noqa: E731  (not atomic-write temps)
    while time.time() < deadline and proc.poll() is None and len(finished()) < 2:
        time.sleep(0.02)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "rerun the same command to resume" in err
    done = len(finished())
    assert 2 <= done < 15 and not (out / "small" / "results.csv").exists()
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    rows = read_csv(out / "small" / "results.csv")
    assert len(rows) == 15 and len({r["run_id"] for r in rows}) == 15 and {r["status"] for r in rows} == {"ok"}


def _children(pid: int) -> list[int]:
    """Pids of the processes whose parent is ``pid`` (Linux /proc)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")
def test_pool_workers_die_with_a_killed_parent(tmp_path):
    """kill -9 of `reuse-torch run` leaves no worker (and no resource tracker) behind."""
    doc = dict(SMALL, seeds=4, executor={"type": "local", "workers": 2})
    cfg = write_config(tmp_path / "small.yaml", doc)
    cmd = [sys.executable, "-m", "reuse_torch.cli", "run", str(cfg), "--out", str(tmp_path / "r"), "--quiet"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 300  # generous on a loaded machine: waits for the workers to start
    kids: list[int] = []
    while time.time() < deadline and proc.poll() is None and len(kids) < 3:  # 2 workers + the resource tracker
        time.sleep(0.1)
        kids = _children(proc.pid)
    assert len(kids) >= 2, kids
    proc.kill()
    proc.wait(timeout=10)
    deadline = time.time() + 90  # a worker still importing its modules notices once it runs its initializer
    alive = kids
    while time.time() < deadline and alive:
        time.sleep(0.2)
        alive = [k for k in kids if Path(f"/proc/{k}").exists() and "zombie" not in _state(k)]
    assert not alive, f"still running after the parent was killed: {alive}"


def _state(pid: int) -> str:
    try:
        return {"Z": "zombie", "X": "dead"}.get(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0], "")
    except OSError:
        return "dead"


# --------------------------------------------------------------------------- failures and stage-1 sharing
def test_failed_runs_are_recorded_and_retried(tmp_path, monkeypatch):
    from reuse_torch.integrators import Ilfr, PathTracer

    orig_ilfr, orig_path = Ilfr.render, PathTracer.render

    def nan_for_seed_1(self, scene, tracer, seed, params, *a, **kw):
        r = orig_ilfr(self, scene, tracer, seed, params, *a, **kw)
        if seed == 1 and scene.camera.width == 16:
            r.layers["image"] = r.layers["image"] * float("nan")
        return r

    def broken_path(self, scene, tracer, seed, params, *a, **kw):
        if params.spp == 2:
            raise ValueError("the path tracer broke")
        return orig_path(self, scene, tracer, seed, params, *a, **kw)

    monkeypatch.setattr(Ilfr, "render", nan_for_seed_1)
    monkeypatch.setattr(PathTracer, "render", broken_path)
    doc = dict(SMALL, executor={"type": "serial"}, runs=[{"method": "ilfr", "n": 8}, {"method": "path", "spp": 2}])
    cfg = write_config(tmp_path / "f.yaml", doc)
    assert run_cli(cfg, "--out", tmp_path, "--quiet") == 1
    rows = {(r["method"], r["seed"]): r for r in read_csv(tmp_path / "small" / "results.csv")}
    assert rows[("ilfr", "0")]["status"] == "ok" and float(rows[("ilfr", "0")]["rmse"]) > 0
    assert rows[("ilfr", "1")]["status"] == "failed" and "non-finite" in rows[("ilfr", "1")]["error"]
    assert rows[("ilfr", "1")]["rmse"] == ""
    assert {rows[("path", s)]["status"] for s in "01"} == {"failed"}
    assert "the path tracer broke" in rows[("path", "0")]["error"]
    md = (tmp_path / "small" / "results.md").read_text()
    assert "## Failed runs" in md and "the path tracer broke" in md
    assert re.search(r"\| ilfr \|.*\| 1/2 \|", md)

    monkeypatch.setattr(Ilfr, "render", orig_ilfr)
    monkeypatch.setattr(PathTracer, "render", orig_path)
    summary = run_experiment(load_config(cfg), tmp_path, progress=False)
    assert (summary.skipped, summary.rendered, summary.failed) == (1, 3, 0)
    write_report(load_config(cfg), tmp_path)
    assert {r["status"] for r in read_csv(tmp_path / "small" / "results.csv")} == {"ok"}


def test_samplers_share_one_stage_1_per_seed_without_changing_numbers(tmp_path, monkeypatch):
    import reuse_torch.integrators.adaptive as adaptive
    from reuse_torch.integrators import render_adaptive
    from reuse_torch.scene import get_scene

    calls = []
    orig = adaptive.run_stage1

    def counting(scene, tracer, needs, seed, *a, **kw):
        if scene.camera.width == 16:
            calls.append((seed, frozenset(needs)))
        return orig(scene, tracer, needs, seed, *a, **kw)

    monkeypatch.setattr(adaptive, "run_stage1", counting)
    doc = dict(SMALL, executor={"type": "serial"},
               runs=[{"method": "adaptive", "sampler": ["uniform", "covariance", "contrast"], "n1": 4, "mbar2": 1,
                      "n2": 8}])
    cfg = write_config(tmp_path / "s.yaml", doc)
    summary = run_experiment(load_config(cfg), tmp_path, progress=False)
    assert summary.rendered == 6 and summary.failed == 0
    assert sorted(s for s, _ in calls) == [0, 1]  # once per seed, for three samplers
    assert all(n == {"heuristic", "sample_pixel", "sample_value", "mean"} for _, n in calls)
    # the shared stage 1 gives the numbers each sampler gets on its own
    scene = get_scene("cornell_box", 16, 16)
    for run in expand_runs(load_config(cfg)):
        own = render_adaptive(scene, run.point.sampler.spec, seed=run.seed, n1=4, mbar2=1.0, n2=8)
        stored = read_exr(run_paths(tmp_path / "small", run.run_id)[1])[0]
        np.testing.assert_array_equal(stored["image"], own.layers["image"].numpy().astype(np.float32))
        np.testing.assert_array_equal(stored["allocation"], own.layers["allocation"].numpy().astype(np.float32))


def test_a_new_reference_rescores_finished_runs_without_rendering_them(tmp_path):
    doc = dict(SMALL, executor={"type": "serial"}, runs=[{"method": "ilfr", "n": 8}])
    cfg = write_config(tmp_path / "r.yaml", doc)
    run_experiment(load_config(cfg), tmp_path, progress=False)
    write_report(load_config(cfg), tmp_path)
    before = {r["run_id"]: r["rmse"] for r in read_csv(tmp_path / "small" / "results.csv")}
    cfg = write_config(tmp_path / "r.yaml", dict(doc, reference={"spp": 32}))
    summary = run_experiment(load_config(cfg), tmp_path, progress=False)
    assert (summary.skipped, summary.rendered) == (2, 0)
    write_report(load_config(cfg), tmp_path)
    report = json.loads((tmp_path / "small" / "report.json").read_text())
    assert "32spp" in report["reference"]["file"]
    ref = read_exr(tmp_path / "small" / report["reference"]["file"])[0]["image"]
    for row in read_csv(tmp_path / "small" / "results.csv"):
        assert row["rmse"] != before[row["run_id"]]
        assert float(row["rmse"]) == rmse(read_exr(tmp_path / "small" / "runs" / f"{row['run_id']}.exr")[0]["image"], ref)


# --------------------------------------------------------------------------- configs
BAD = [
    ("unknown sampler", {"runs": [{"method": "adaptive", "sampler": ["uniform", "bogus"]}]}, "runs[0].sampler[1]",
     "unknown sampler 'bogus'"),
    ("negative budget", {"runs": [{"method": "ilfr"}, {"method": "adaptive", "mbar2": -1}]}, "runs[1].mbar2", ">= 0"),
    ("negative n", {"runs": [{"method": "ilfr", "n": [8, -4]}]}, "runs[0].n[1]", ">= 1"),
    ("zero spp", {"reference": {"spp": 0}}, "reference.spp", ">= 1"),
    ("missing scene file", {"scene": "scenes/nothere.yaml"}, "scene", "not found"),
    ("unknown scene", {"scene": "cornel_box"}, "scene", "unknown built-in scene"),
    ("n as a string", {"runs": [{"method": "ilfr", "n": "64"}]}, "runs[0].n", "integer"),
    ("float n", {"runs": [{"method": "ilfr", "n": 64.5}]}, "runs[0].n", "integer"),
    ("pool as a string", {"runs": [{"method": "adaptive", "pool": "yes"}]}, "runs[0].pool", "true or false"),
    ("seeds as a float", {"seeds": 2.5}, "seeds", "number of seeds"),
    ("bool as a count", {"seeds": True}, "seeds", "number of seeds"),
    ("bad resolution", {"resolution": [32]}, "resolution", "[width, height]"),
    ("sampler as a number", {"runs": [{"method": "adaptive", "sampler": 3}]}, "runs[0].sampler", "sampler name"),
    ("bad sampler param", {"runs": [{"method": "adaptive", "sampler": {"type": "contrast", "thresholds": [1, 2]}}]},
     "runs[0].sampler.thresholds", "3 positive numbers"),
    ("unknown top key", {"colour": "red"}, "colour", "allowed: name, scene"),
    ("unknown group key", {"runs": [{"method": "ilfr", "mbar2": 3}]}, "runs[0].mbar2", "allowed: method, sweep, mp"),
    ("unknown reference key", {"reference": {"sp": 4}}, "reference.sp", "allowed: method, seed, spp"),
    ("unknown method", {"runs": [{"method": "aaff"}]}, "runs[0].method", "unknown method 'aaff'"),
    ("reference not path", {"reference": {"method": "ilfr"}}, "reference.method", "path tracer"),
    ("reference seed reused", {"seeds": [0, 1000]}, "reference.seed", "also a run seed"),
    ("zip lengths", {"runs": [{"method": "adaptive", "sweep": "zip", "m1": [1, 2], "mbar2": [1, 2, 3]}]},
     "runs[0].sweep", "one length"),
    ("executor type", {"executor": {"type": "slurm"}}, "executor.type", "local, dask, serial"),
    ("quick key", {"quick": {"nn": 3}}, "quick.nn", "allowed: seeds"),
    ("quick value", {"quick": {"n": -1}}, "quick.n", ">= 1"),
    ("duplicate point", {"runs": [{"method": "ilfr", "mp": [1, 1]}]}, "runs[0]", "repeats"),
    ("oracle sampler", {"runs": [{"method": "adaptive", "sampler": "oracle"}]}, "runs[0].sampler", "oracle_variance"),
    ("too many runs", {"seeds": 50, "runs": [{"method": "path", "spp": list(range(1, 51))}]}, "runs", "pass --yes"),
    ("a sweep too large to expand", {"runs": [{"method": "path", "spp": list(range(1, 1001)),
                                               "rr_depth": list(range(1, 1001))}]}, "runs", "split the experiment"),
    ("not enough memory", {"resolution": [16384, 16384], "runs": [{"method": "ilfr", "mp": 64}]}, "runs[0]",
     "needs about"),
    ("cap below floor", {"runs": [{"method": "adaptive", "cap": 2, "floor": 3}]}, "runs[0]", "must be >= floor"),
    ("unknown metric", {"metrics": ["rmse", "psnrr"]}, "metrics", "unknown metric 'psnrr'"),
    ("missing plugin", {"plugins": ["nothere.py"]}, "plugins[0]", "plugin file not found"),
    ("infinite sampler parameter", {"runs": [{"method": "adaptive", "sampler": {"type": "sure", "smooth_sigma": ".inf"}}]},
     "runs[0].sampler.smooth_sigma", "number"),
    ("tiny thresholds", {"runs": [{"method": "adaptive", "sampler": {"type": "contrast", "thresholds": [1e-320] * 3}}]},
     "runs[0].sampler.thresholds", "in [1e-6, 1e6]"),
    ("huge scales", {"runs": [{"method": "adaptive", "sampler": {"type": "sure", "scales": [1.0e9]}}]},
     "runs[0].sampler.scales", "sigma_s in [0, 16]"),
]


@pytest.mark.parametrize("case,change,field,message", BAD, ids=[b[0] for b in BAD])
def test_bad_configs_fail_before_rendering_naming_the_field(case, change, field, message, tmp_path, monkeypatch,
                                                            capsys):
    from reuse_torch.integrators import METHODS

    def no_rendering(*a, **kw):
        raise AssertionError("rendered despite a bad config")

    monkeypatch.setattr(hrunner, "execute_task", no_rendering)
    for name in list(METHODS):
        monkeypatch.setattr(METHODS[name], "render", no_rendering)
        monkeypatch.setattr(METHODS[name], "render_shared", no_rendering)
    doc = {"scene": "cornell_box", "resolution": [16, 16], "runs": [{"method": "ilfr"}]} | change
    cfg = write_config(tmp_path / "bad.yaml", doc)
    with pytest.raises(InputError) as e:
        load_config(cfg)
    assert e.value.field == field and e.value.source == str(cfg)
    assert message in e.value.message, e.value.message
    assert run_cli(cfg, "--out", tmp_path / "out") == 2
    err = capsys.readouterr().err
    assert f"{cfg}: {field}:" in err and message in err
    assert not (tmp_path / "out").exists()


def test_bad_mesh_in_a_scene_file_names_the_scene_file(tmp_path):
    (tmp_path / "room.yaml").write_text(yaml.safe_dump({
        "camera": {"origin": [0, 1, 4], "target": [0, 1, 0], "fov_y_deg": 40},
        "meshes": [{"file": "missing.obj", "albedo": [0.5, 0.5, 0.5]}]}))
    cfg = write_config(tmp_path / "c.yaml", {"scene": "room.yaml", "runs": [{"method": "ilfr"}]})
    with pytest.raises(InputError) as e:
        load_config(cfg)
    assert e.value.source.endswith("room.yaml") and e.value.field == "meshes[0].file"


def test_missing_and_broken_config_files(tmp_path):
    with pytest.raises(InputError, match="config file not found"):
        load_config(tmp_path / "none.yaml")
    (tmp_path / "b.yaml").write_text("runs: [unclosed")
    with pytest.raises(InputError, match="invalid YAML"):
        load_config(tmp_path / "b.yaml")


def test_config_docstring_example_is_a_valid_config(tmp_path):
    text = hconfig.__doc__.split("A complete, commented example::")[1].split("\nWithout a")[0]
    doc = yaml.safe_load(text)
    exp = load_config(write_config(tmp_path / "doc.yaml", doc))
    assert exp.name == "tiny" and exp.seeds == (0, 1, 2) and exp.resolution == (32, 32)
    methods = [p.method for p in exp.points]
    assert methods.count("ilfr") == 2 and methods.count("path") == 2 and methods.count("adaptive") == 5
    zipped = [(p.params["m1"], p.params["mbar2"]) for p in exp.points if p.group == 3]
    assert zipped == [(1, 7.0), (2, 6.0), (3, 5.0)]


def test_sweeps_defaults_and_quick():
    exp = load_config(TINY)
    assert exp.executor.type == "local" and exp.metrics == ("rmse_indirect", "relmse_indirect", "rmse", "relmse")
    assert [(p.method, p.params.get("mp"), p.sampler and p.sampler.name) for p in exp.points] == [
        ("ilfr", 1, None), ("ilfr", 4, None), ("adaptive", None, "uniform"), ("adaptive", None, "covariance")]
    assert exp.points[2].params["rounds"] == 1 and exp.points[2].params["pool"] is True
    q = load_config(TINY, quick=True)
    assert q.name == "tiny_quick" and q.seeds == (0, 1) and q.resolution == (16, 16)
    assert q.reference.spp == 64 and q.reference.seed == 1000
    assert [p.params.get("n", p.params.get("n2")) for p in q.points] == [16, 16, 16, 16]


def test_default_quick_section(tmp_path):
    cfg = write_config(tmp_path / "q.yaml", {"scene": "cornell_box", "resolution": [32, 24], "seeds": 5,
                                             "runs": [{"method": "ilfr"}]})
    q = load_config(cfg, quick=True)
    assert q.name == "q_quick" and q.seeds == (0, 1) and q.resolution == (16, 12)


def test_run_ids_are_stable_and_depend_on_every_parameter(tmp_path):
    a = {r.run_id for r in expand_runs(load_config(TINY))}
    assert a == {r.run_id for r in expand_runs(load_config(TINY))}
    doc = yaml.safe_load(TINY.read_text())
    doc["runs"] = doc["runs"][::-1]
    doc["runs"][0]["sampler"] = doc["runs"][0]["sampler"][::-1]
    assert {r.run_id for r in expand_runs(load_config(write_config(tmp_path / "r.yaml", doc)))} == a
    doc["runs"][0]["rounds"] = 2  # a non-default value of a parameter not in the id's readable part
    b = {r.run_id for r in expand_runs(load_config(write_config(tmp_path / "r.yaml", doc)))}
    assert len(a - b) == 6 and len(a & b) == 6
    assert all(re.fullmatch(r"[A-Za-z0-9._=-]+", i) for i in a)


def test_pyproject_test_extra_has_dask():
    text = (ROOT / "pyproject.toml").read_text()
    extra = re.search(r"^test = \[(.*)\]", text, re.M).group(1)
    assert "dask[distributed]" in extra


@pytest.mark.parametrize("path", sorted((ROOT / "configs").glob("*.yaml")), ids=lambda p: p.name)
def test_every_shipped_config_is_valid(path):
    for quick in (False, True):
        exp = load_config(path, quick=quick)
        runs = expand_runs(exp)
        assert runs and len({r.run_id for r in runs}) == len(runs)


def test_indirect_metrics_compare_the_indirect_layers():
    from reuse_torch import metrics
    from reuse_torch.harness.records import compute_metrics

    rs = np.random.default_rng(0)
    run = {k: rs.uniform(size=(4, 5, 3)) for k in ("image", "indirect")}
    ref = {k: rs.uniform(size=(4, 5, 3)) for k in ("image", "indirect")}
    m = compute_metrics(run, ref, ["rmse", "rmse_indirect", "relmse_indirect"])
    assert m["rmse"] == metrics.rmse(run["image"], ref["image"])
    assert m["rmse_indirect"] == metrics.rmse(run["indirect"], ref["indirect"]) != m["rmse"]
    assert m["relmse_indirect"] == metrics.relmse(run["indirect"], ref["indirect"])
