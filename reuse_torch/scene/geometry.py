"""Small mesh builders for the built-in scenes: quads and boxes as triangle soups [F, 3, 3]."""

from __future__ import annotations

import numpy as np


def quad(p0, p1, p2, p3, facing=None) -> np.ndarray:
    """Planar quad p0-p1-p2-p3 as two triangles [2, 3, 3].

    With ``facing`` (a point) the winding is flipped if needed so that the face
    normal (v1 - v0) x (v2 - v0) points toward that point.
    """
    p = np.asarray([p0, p1, p2, p3], np.float64)
    tris = np.stack([p[[0, 1, 2]], p[[0, 2, 3]]])
    if facing is not None:
        n = np.cross(p[1] - p[0], p[2] - p[0])
        if np.dot(n, np.asarray(facing, np.float64) - p.mean(0)) < 0:
            tris = tris[:, ::-1]
    return np.ascontiguousarray(tris)


def box(center, size, rot_y_deg: float = 0.0, bottom: bool = False) -> np.ndarray:
    """Axis-aligned box (then rotated about +y by ``rot_y_deg``), normals outward.

    center: (x, y, z) of the box centre; size: (sx, sy, sz). The bottom face is
    left out by default (boxes stand on a floor; no coplanar faces).
    """
    c, h = np.asarray(center, np.float64), 0.5 * np.asarray(size, np.float64)
    a = np.radians(rot_y_deg)
    rot = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], np.float64) * h
    v = corners @ rot.T + c
    idx = lambda sx, sy, sz: ((sx > 0) * 4 + (sy > 0) * 2 + (sz > 0))  # noqa: E731
    faces = [
        [idx(1, -1, -1), idx(1, 1, -1), idx(1, 1, 1), idx(1, -1, 1)],  # +x
        [idx(-1, -1, -1), idx(-1, -1, 1), idx(-1, 1, 1), idx(-1, 1, -1)],  # -x
        [idx(-1, 1, -1), idx(-1, 1, 1), idx(1, 1, 1), idx(1, 1, -1)],  # +y
        [idx(-1, -1, 1), idx(1, -1, 1), idx(1, 1, 1), idx(-1, 1, 1)],  # +z
        [idx(-1, -1, -1), idx(-1, 1, -1), idx(1, 1, -1), idx(1, -1, -1)],  # -z
    ]
    if bottom:
        faces.append([idx(-1, -1, -1), idx(1, -1, -1), idx(1, -1, 1), idx(-1, -1, 1)])
    outward = lambda f: 2 * v[f].mean(0) - c  # noqa: E731  a point outside, beyond the face
    return np.concatenate([quad(*v[f], facing=outward(f)) for f in faces])


def room(lo, hi, facing_inward=True) -> dict[str, np.ndarray]:
    """The six walls of an axis-aligned room [lo, hi], normals facing inward.

    Returns a dict floor, ceiling, left (x = lo), right (x = hi), back (z = hi), front (z = lo).
    """
    (x0, y0, z0), (x1, y1, z1) = lo, hi
    centre = 0.5 * (np.asarray(lo, np.float64) + np.asarray(hi, np.float64))
    return {
        "floor": quad((x0, y0, z0), (x1, y0, z0), (x1, y0, z1), (x0, y0, z1), facing=centre),
        "ceiling": quad((x0, y1, z0), (x1, y1, z0), (x1, y1, z1), (x0, y1, z1), facing=centre),
        "left": quad((x0, y0, z0), (x0, y1, z0), (x0, y1, z1), (x0, y0, z1), facing=centre),
        "right": quad((x1, y0, z0), (x1, y1, z0), (x1, y1, z1), (x1, y0, z1), facing=centre),
        "back": quad((x0, y0, z1), (x1, y0, z1), (x1, y1, z1), (x0, y1, z1), facing=centre),
        "front": quad((x0, y0, z0), (x1, y0, z0), (x1, y1, z0), (x0, y1, z0), facing=centre),
    }


def ceiling_light(cx: float, cz: float, sx: float, sz: float, y: float) -> np.ndarray:
    """Horizontal rectangular light at height ``y`` facing down (-y)."""
    x0, x1, z0, z1 = cx - sx / 2, cx + sx / 2, cz - sz / 2, cz + sz / 2
    return quad((x0, y, z0), (x1, y, z0), (x1, y, z1), (x0, y, z1), facing=(cx, y - 1.0, cz))
