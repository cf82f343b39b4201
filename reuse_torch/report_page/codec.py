"""Float arrays as text a ``<script>`` can carry: float32, byte planes, zlib, base64.

The page opens from disk (``file://``), where Chromium refuses ``fetch`` and
taints canvases drawn from local image files, so the linear data travels
inside ``.js`` files as base64 strings. Encoding of a float array ``a`` of
any shape (C order)::

    b = a.astype('<f4').tobytes()                 # 4 n bytes, little-endian float32
    s = b.reshape(n, 4).T.tobytes()               # byte planes: all byte 0s, then all byte 1s, ...
    text = base64(zlib.compress(s, 6))            # RFC 1950 stream, RFC 4648 base64

The byte-plane shuffle (as in Blosc/HDF5's shuffle filter) puts the sign and
exponent bytes of neighbouring pixels side by side, so deflate finds the
redundancy of smooth images; the viewer undoes it with the browser's
``DecompressionStream("deflate")`` and a transpose. float32 keeps the EXR's
values exactly, so numbers the page computes (crop means, RMSE) equal those
computed in Python from the same files.
"""

from __future__ import annotations

import base64
import zlib

import numpy as np


def encode_float32(a: np.ndarray, level: int = 6) -> str:
    """Any-shape array -> base64 text of the zlib-compressed byte planes of its float32 values."""
    f = np.ascontiguousarray(a, dtype="<f4")
    planes = f.view(np.uint8).reshape(-1, 4).T.tobytes()
    return base64.b64encode(zlib.compress(planes, level)).decode("ascii")


def decode_float32(text: str, shape: tuple[int, ...]) -> np.ndarray:
    """The inverse of :func:`encode_float32` (what the viewer does in JavaScript)."""
    planes = np.frombuffer(zlib.decompress(base64.b64decode(text)), dtype=np.uint8)
    n = int(np.prod(shape))
    if planes.size != 4 * n:
        raise ValueError(f"decode_float32: {planes.size} bytes for shape {shape} ({4 * n} expected)")
    return planes.reshape(4, n).T.copy().view("<f4").reshape(shape)
