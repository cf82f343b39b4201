"""Multi-layer OpenEXR I/O (OpenEXR >= 3.3 python ``File`` API).

Channel naming follows the EXR layer convention (OpenEXR "Technical
Introduction", section "Layers"; what Nuke/Blender/tev read): layer ``name`` with
3 channels is written as ``name.R``, ``name.G``, ``name.B``; a 1-channel layer
as ``name.Y``. The main layer (``""`` or ``"rgb"``) is written as plain
``R``, ``G``, ``B`` (or ``Y``) and read back under the name ``"rgb"``.

Metadata is stored as one attribute per key, typed where EXR has the type:
a string as a string attribute and an integer that fits EXR's 32-bit ``int``
as an int attribute, both named ``reuse:<key>`` (what tev or ``exrheader``
show as they are); every other value (floats, which EXR would round to
32 bits, booleans, large integers, lists, mappings) as the JSON text of the
value in a string attribute ``reuse-json:<key>``. Every value comes back with
its type and, for floats, its exact float64 value.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import OpenEXR
import torch

from .atomic import atomic_path

META_PREFIX = "reuse:"
JSON_PREFIX = "reuse-json:"
_INT32 = (-(2**31), 2**31 - 1)
MAIN_LAYER = "rgb"
_RGB = ("R", "G", "B")
_RGBA = ("R", "G", "B", "A")

ArrayLike = torch.Tensor | np.ndarray


def _to_numpy(x: ArrayLike) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu()
        if not x.is_floating_point():
            x = x.double()
        return x.numpy()
    return np.asarray(x)


def _jsonable(v: Any) -> Any:
    """Numpy/torch scalars -> python scalars; everything else unchanged."""
    if isinstance(v, torch.Tensor) and v.numel() == 1:
        return v.item()
    if isinstance(v, np.generic):
        return v.item()
    return v


def _attribute(key: str, value: Any) -> dict[str, Any]:
    """One metadata entry as an EXR attribute: native str / int32, else JSON text (see the module docstring)."""
    if isinstance(value, str):
        return {META_PREFIX + key: value}
    if isinstance(value, int) and not isinstance(value, bool) and _INT32[0] <= value <= _INT32[1]:
        return {META_PREFIX + key: value}
    return {JSON_PREFIX + key: json.dumps(value, allow_nan=False, sort_keys=True)}


def _channel_names(layer: str, nchannels: int) -> tuple[str, ...]:
    base = ("Y",) if nchannels == 1 else _RGB
    if layer in ("", MAIN_LAYER):
        return base
    if layer.endswith(".") or layer.startswith((META_PREFIX, JSON_PREFIX)):
        raise ValueError(f"write_exr: invalid layer name {layer!r}")
    return tuple(f"{layer}.{c}" for c in base)


def write_exr(
    path: str | os.PathLike,
    layers: Mapping[str, ArrayLike],
    metadata: Mapping[str, Any] | None = None,
    half: bool = False,
    allow_nonfinite: bool = False,
) -> Path:
    """Atomically write ``layers`` to a single-part scanline EXR (ZIP compression); return ``path``.

    Args:
        path: output file (``.exr``).
        layers: ``{name: [H, W, 3] or [H, W]}`` tensors/arrays, all with the same H, W.
            ``[H, W, 1]`` is treated as ``[H, W]``. Name ``""``/``"rgb"`` = main layer.
        metadata: ``{key: value}`` with JSON-serialisable values (seed, spp, method,
            time, git revision, ...). NaN/Inf values raise ``ValueError``.
        half: store float16 instead of float32.
        allow_nonfinite: write NaN/Inf pixels instead of raising.

    Raises:
        ValueError: a layer has NaN/Inf pixels (or values that overflow float16
            with ``half=True``), naming the layer and the pixel count; bad shapes.
    """
    if not layers:
        raise ValueError("write_exr: no layers given")
    if "" in layers and MAIN_LAYER in layers:
        raise ValueError('write_exr: both "" and "rgb" given; they are the same (main) layer')
    dtype = np.float16 if half else np.float32
    channels: dict[str, np.ndarray] = {}
    hw: tuple[int, int] | None = None
    for name, img in layers.items():
        a = _to_numpy(img)
        if a.ndim == 3 and a.shape[2] == 1:
            a = a[..., 0]
        if not (a.ndim == 2 or (a.ndim == 3 and a.shape[2] == 3)) or 0 in a.shape:
            raise ValueError(f"write_exr: layer {name!r} has shape {a.shape}, expected [H, W, 3] or [H, W]")
        if hw is None:
            hw = a.shape[:2]
        elif a.shape[:2] != hw:
            raise ValueError(f"write_exr: layer {name!r} is {a.shape[:2]}, other layers are {hw}")
        with np.errstate(over="ignore"):  # check after the cast: float64 -> float32/16 can overflow to Inf
            stored = a.astype(dtype)
        if not allow_nonfinite:
            bad = ~np.isfinite(stored) if stored.ndim == 2 else ~np.isfinite(stored).all(axis=2)
            if bad.any():
                n_src = int((~np.isfinite(a)).reshape(*a.shape[:2], -1).any(axis=2).sum())
                why = "NaN/Inf" if n_src else f"values overflowing {np.dtype(dtype).name}"
                raise ValueError(
                    f"write_exr: layer {name!r} has {int(bad.sum())} of {bad.size} pixels with {why} "
                    f"(pass allow_nonfinite=True to write them anyway)"
                )
        planes = [stored] if stored.ndim == 2 else [stored[..., i] for i in range(3)]
        for cname, plane in zip(_channel_names(name, len(planes)), planes):
            channels[cname] = np.ascontiguousarray(plane)

    header: dict[str, Any] = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    for key, value in (metadata or {}).items():
        if not isinstance(key, str) or not key:
            raise ValueError(f"write_exr: metadata key {key!r} must be a non-empty str")
        try:
            header.update(_attribute(key, _jsonable(value)))
        except (TypeError, ValueError) as e:
            raise ValueError(f"write_exr: metadata {key!r}={value!r} is not JSON-serialisable: {e}") from e

    with atomic_path(path) as tmp:
        OpenEXR.File(header, channels).write(str(tmp))
    return Path(path)


def read_exr(path: str | os.PathLike) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Read an EXR written by :func:`write_exr` (or any single-part layered EXR).

    Returns:
        layers: ``{name: float32 [H, W, 3] (R, G, B) or [H, W] (Y)}``; the unprefixed
            layer is named ``"rgb"``. Layers with R, G, B, A give [H, W, 4]; channels
            fitting no pattern are returned one per entry under their full name.
        metadata: ``{key: value}`` from the ``reuse:<key>`` JSON attributes.
    """
    # Copy everything inside the ``with``: File.__exit__ clears the header dict it returned.
    with OpenEXR.File(str(path), separate_channels=True) as f:
        header = dict(f.header())
        pix = {name: np.array(ch.pixels, dtype=np.float32, copy=True) for name, ch in f.channels().items()}

    groups: dict[str, dict[str, np.ndarray]] = {}
    for cname, plane in pix.items():
        layer, _, c = cname.rpartition(".")
        groups.setdefault(layer or MAIN_LAYER, {})[c] = plane
    layers: dict[str, np.ndarray] = {}
    for layer, chans in groups.items():
        keys = set(chans)
        if keys == {"Y"}:
            layers[layer] = chans["Y"]
        elif keys in (set(_RGB), set(_RGBA)):
            order = _RGB if keys == set(_RGB) else _RGBA
            layers[layer] = np.stack([chans[c] for c in order], axis=-1)
        else:
            for c, plane in chans.items():
                layers[c if layer == MAIN_LAYER else f"{layer}.{c}"] = plane

    metadata = {}
    for k, v in header.items():
        if k.startswith(JSON_PREFIX) and isinstance(v, str):
            metadata[k[len(JSON_PREFIX):]] = json.loads(v)
        elif k.startswith(META_PREFIX) and isinstance(v, (str, int)):
            metadata[k[len(META_PREFIX):]] = v
    return layers, metadata
