"""The contact mask and the masked metrics (README, Method M12; harness/masks.py)."""

from __future__ import annotations

import numpy as np
import pytest

from reuse_torch.harness.masks import MASK_LAYER, MASKED_METRIC_NAMES, contact_mask, masked_metric
from reuse_torch.harness.records import compute_metrics
from reuse_torch.scene import builtin_scene
from reuse_torch.tracer import Tracer


def test_contact_mask_marks_the_corners_of_the_cornell_box():
    """The back wall's corners are contacts (z_min ~ 0 there); the middle of the back wall, ~ half the box away
    from everything, is not; the mask depends on the fraction as it should (monotone)."""
    scene = builtin_scene("cornell_box", 32, 32)
    tracer = Tracer(scene)
    m = contact_mask(scene, tracer)
    assert 0.05 < m.mean() < 0.4
    assert not m[12:20, 12:20].any()
    wider = contact_mask(scene, tracer, fraction=0.1)
    assert (wider >= m).all() and wider.sum() > m.sum()


def test_masked_metric_is_the_metric_over_the_masked_pixels():
    rs = np.random.default_rng(0)
    ref = {k: rs.uniform(size=(6, 5, 3)) for k in ("image", "indirect")}
    run = {k: v + rs.normal(0, 0.1, v.shape) for k, v in ref.items()}
    mask = np.zeros((6, 5), bool)
    mask[:2, 1:4] = True
    ref[MASK_LAYER] = mask
    got = compute_metrics(run, ref, ["rmse_contact", "rmse_indirect_contact", "rmse"])
    assert got["rmse_contact"] == pytest.approx(np.sqrt(np.mean((run["image"][mask] - ref["image"][mask]) ** 2)))
    assert got["rmse_indirect_contact"] == pytest.approx(
        np.sqrt(np.mean((run["indirect"][mask] - ref["indirect"][mask]) ** 2)))
    assert got["rmse_contact"] != pytest.approx(got["rmse"])
    assert masked_metric("rmse_contact", run, {k: v for k, v in ref.items() if k != MASK_LAYER}) is None
    assert set(MASKED_METRIC_NAMES) >= {"rmse_contact", "rmse_indirect_contact", "relmse_indirect_contact"}
