"""scripts/check_claims.py on synthetic experiment folders whose answer is known (README, Method M12)."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from reuse_torch.io import write_exr

from .script_loader import load_script

COLUMNS = ["experiment", "method", "sampler", "seed", "mp", "n", "samples_spent", "time_s", "rmse", "rmse_indirect",
           "status", "run_id", "point_id"]


@pytest.fixture(scope="module")
def claims():
    return load_script("check_claims")


def fig3_folder(root: Path, adaptive_noise: float, seeds: int = 12) -> Path:
    """A fig3-like folder: truth t, uniform M=4/5 with noise 0.1 (M=5 a bit less), adaptive with ``adaptive_noise``;
    H_p of the M=4 point = its noise level map (so it predicts the variance map)."""
    exp = root / "fig3_uniform_vs_adaptive_quick"
    (exp / "runs").mkdir(parents=True)
    rng = np.random.default_rng(0)
    truth = rng.uniform(0.2, 1.0, (16, 16, 3))
    level = np.linspace(0.5, 1.5, 16)[None, :, None] * np.ones((16, 1, 1))  # noise grows left to right
    points = {"u4": ("ilfr", "", 4, 0.1), "u5": ("ilfr", "", 5, 0.095), "ad": ("adaptive", "covariance", "", adaptive_noise)}
    rows = []
    for k, (pid, (method, sampler, mp, sigma)) in enumerate(points.items()):
        for s in range(seeds):
            noise = np.random.default_rng(100 * s + 7).normal(size=truth.shape)  # shared across points (CRN)
            img = truth + sigma * level * noise + np.random.default_rng(1000 * k + s).normal(0, 0.002, truth.shape)
            write_exr(exp / "runs" / f"{pid}-s{s}.exr", {"indirect": img.astype(np.float32), "image": img.astype(np.float32),
                                                         "heuristic": level[..., 0].astype(np.float32)})
            err = float(np.sqrt(((img - truth) ** 2).mean()))
            rows.append({"experiment": exp.name, "method": method, "sampler": sampler, "seed": s, "mp": mp, "n": 64,
                         "samples_spent": 1, "time_s": 1.0 + 0.01 * s, "rmse": err, "rmse_indirect": err,
                         "status": "ok", "run_id": f"{pid}-s{s}", "point_id": pid})
    with open(exp / "results.csv", "w", newline="") as f:
        w = csv.DictWriter(f, COLUMNS)
        w.writeheader()
        w.writerows(rows)
    return exp


@pytest.mark.parametrize("noise, expected", [(0.07, "held"), (0.13, "partly held")])  # 0.13: worse error, H_p still predicts
def test_fig3_verdict_follows_the_data(claims, tmp_path, noise, expected):
    measured, outcome = claims.check("fig3_uniform_vs_adaptive", fig3_folder(tmp_path, noise))
    assert outcome == expected, measured
    assert any("Spearman" in m for m in measured)


def test_fig3_not_resolved_when_methods_are_equal(claims, tmp_path):
    measured, outcome = claims.check("fig3_uniform_vs_adaptive", fig3_folder(tmp_path, 0.0975))
    assert outcome != "held" and outcome != "not held", measured


def test_missing_images_leave_the_csv_subclaims(claims, tmp_path):
    """Without the per-seed EXRs the paired MSE sub-claims still come from results.csv; the rest say what they need."""
    exp = fig3_folder(tmp_path, 0.07)
    next((exp / "runs").glob("ad-s0.exr")).unlink()
    measured, outcome = claims.check("fig3_uniform_vs_adaptive", exp)
    assert outcome == "held", measured  # the two MSE sub-claims hold; the image ones are left out
    assert any("runs/*.exr" in m for m in measured) and not any("variance adaptive" in m for m in measured)


def fig5_folder(root: Path, mse: dict[tuple[str, str], float], seeds: int = 12) -> Path:
    """A fig5-like results.csv (no images): per (sampler, m1) point a per-seed indirect MSE of mse[...] x (1 + shared
    seed noise of 5 %) x (1 + own noise of 0.3 %), so paired differences of 1 % and more are resolved."""
    exp = root / "fig5_samplers_quick"
    exp.mkdir(parents=True)
    columns = [*COLUMNS, "m1"]
    rows = []
    for k, ((sampler, m1), level) in enumerate(mse.items()):
        method, pid = ("ilfr", "uniform") if sampler == "uniform" else ("adaptive", f"{sampler}-{m1}")
        for s in range(seeds):
            shared = np.random.default_rng(s).normal(0, 0.05)
            own = np.random.default_rng(1000 * k + s).normal(0, 0.003)
            err = float(np.sqrt(level * (1 + shared) * (1 + own)))
            rows.append({"experiment": exp.name, "method": method, "sampler": "" if sampler == "uniform" else sampler,
                         "seed": s, "mp": 8 if sampler == "uniform" else "", "n": 512, "m1": m1, "samples_spent": 1,
                         "time_s": 1.0, "rmse": err, "rmse_indirect": err, "status": "ok", "run_id": f"{pid}-s{s}",
                         "point_id": pid})
    with open(exp / "results.csv", "w", newline="") as f:
        w = csv.DictWriter(f, columns)
        w.writeheader()
        w.writerows(rows)
    return exp


def paper_order(swap: tuple[str, str] | None = None) -> dict[tuple[str, str], float]:
    """MSE levels in the paper's Fig. 5 order (covariance < geometric < contrast < entropy < SURE), 3 % apart, at
    both baseline settings; ``swap`` exchanges two baselines' levels at M_1 = 16."""
    level = {"geometric": 1.03, "contrast": 1.06, "entropy": 1.09, "sure": 1.12}
    swapped = {**level, swap[0]: level[swap[1]], swap[1]: level[swap[0]]} if swap else level
    return {("covariance", "1"): 1.0, ("uniform", ""): 1.125, **{(s, "16"): v for s, v in swapped.items()},
            **{(s, "1"): v for s, v in level.items()}}


def test_fig5_checks_every_step_of_the_papers_order(claims, tmp_path):
    measured, outcome = claims.check("fig5_samplers", fig5_folder(tmp_path, paper_order()))
    assert outcome == "held", measured
    steps = [m for m in measured if m.startswith("the paper's order")]
    assert len(steps) == 6 and all("z = +" in m for m in steps), steps  # 3 steps x 2 settings, each resolved


def test_fig5_a_reversed_step_is_not_held(claims, tmp_path):
    """Geometric and contrast exchanged at M_1 = 16: covariance is still lowest, that step of the order fails."""
    measured, outcome = claims.check("fig5_samplers", fig5_folder(tmp_path, paper_order(swap=("geometric", "contrast"))))
    assert outcome == "partly held", measured
    step = next(m for m in measured if m.startswith("the paper's order: geometric vs contrast (M_1 = 16)"))
    assert "z = -" in step, step
