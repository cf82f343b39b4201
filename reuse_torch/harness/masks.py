"""Image-region masks and the masked metrics of the harness (README, Method M12; the seed paper's Fig. 8).

The **contact mask** marks the pixels near contacts and corners, where
photon mapping's reuse leaves its artifacts (seed paper Sect. 4.6): a pixel
is in it when its pass-1 z_min, the shortest of 16 pass-1 segments
|h - o| (ILFR's pass-1 rays of seed 0: tag ``PASS_INDIRECT``, counter
p 2^24 + j, the same random numbers as ``ilfr`` at M_p = 16), is below
``CONTACT_FRACTION`` of the scene's length scale (its non-black bounding-box diagonal). It depends on the scene and
the resolution only, and is computed once with the reference.

Masked metrics are named ``<metric>[_indirect]_contact`` (``rmse_contact``,
``rmse_indirect_contact``, ...) and are the base metric over the masked pixels;
:func:`reuse_torch.harness.records.attach_masks` adds the mask to the
reference layers (``contact_mask``, [H, W] bool, in memory) when an
experiment asks for one.
"""

from __future__ import annotations

import numpy as np
import torch

from .. import rng
from ..metrics import mse, relmse, rmse

CONTACT_FRACTION = 0.03
CONTACT_RAYS = 16
MASK_LAYER = "contact_mask"
#: base metrics that can be restricted to a mask (per-pixel averages; SSIM and FLIP need whole images)
MASKABLE = {"rmse": rmse, "relmse": relmse, "mse": mse}
MASKED_METRIC_NAMES = tuple(f"{m}{s}_contact" for s in ("", "_indirect") for m in MASKABLE)


def contact_mask(scene, tracer, fraction: float = CONTACT_FRACTION, rays: int = CONTACT_RAYS) -> np.ndarray:
    """[H, W] bool: pixels whose pass-1 z_min (shortest of ``rays`` segments) is below ``fraction`` x diag."""
    from ..integrators.ilfr import SAMPLE_STRIDE, _surface_frame
    from ..sampling import cosine_hemisphere

    cam = scene.camera
    P = cam.num_pixels
    key = rng.stream_key(0, rng.PASS_INDIRECT)
    pix = torch.arange(P).repeat_interleave(rays)
    sid = pix * SAMPLE_STRIDE + torch.arange(rays).repeat(P)
    o, d = cam.generate_rays(pix, rng.uniform(key, sid, 0, 2))
    prim = tracer.intersect(o, d)
    x, n, rho = _surface_frame(scene, prim, d)
    sec = tracer.intersect(tracer.offset_origin(x, n, prim.prim), cosine_hemisphere(rng.uniform(key, sid, 2, 2), n))
    seg = torch.where(prim.mask & (rho.amax(1) > 0) & sec.mask, sec.t, torch.inf)
    z_min = seg.reshape(P, rays).amin(1)
    return (z_min < fraction * scene.length_scale).reshape(cam.height, cam.width).numpy()


def is_masked(name: str) -> bool:
    return name in MASKED_METRIC_NAMES


def masked_metric(name: str, layers: dict, reference: dict) -> float | None:
    """``<metric>[_indirect]_contact`` of a run's ``layers`` against ``reference`` (which holds the mask);
    None when a layer is missing; NaN when the mask is empty."""
    base, _, rest = name.partition("_")
    layer = "indirect" if rest.startswith("indirect") else "image"
    if layer not in layers or layer not in reference or MASK_LAYER not in reference:
        return None
    m = np.asarray(reference[MASK_LAYER], bool)
    if not m.any():
        return float("nan")
    x, y = (np.asarray(a, np.float64)[m] for a in (layers[layer], reference[layer]))
    return float(MASKABLE[base](x, y))
