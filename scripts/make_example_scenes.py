"""Write the example scene files under configs/scenes/ (deterministic: same bytes on every run).

    python scripts/make_example_scenes.py            # rewrites configs/scenes/
    python scripts/make_example_scenes.py --out DIR  # somewhere else (the tests compare the two)

Three closed 4 x 3 x 5 rooms (x in [-2, 2], floor y = 0, ceiling y = 3, z in
[0, 5]; the camera stands by the front wall z = 0 looking toward +z, so x = +2
is on the image's left) that share their wall meshes:

- ``room.yaml``: white floor, ceiling, front and back walls, a red wall (left)
  and a blue wall (right), a tall and a short box, a ceiling light 5 mm under
  the ceiling, facing down. Mesh files in OBJ and PLY.
- ``contact_light.yaml``: an emitter touching geometry. The ceiling light is
  flush against the back wall (its far edge lies in the wall's plane) and a
  column from floor to ceiling stands right beside it (the column's side face
  contains the light's right edge); a box stands against the back wall below.
  Next-event estimation at points of the wall and the column next to the light
  sees the light at distance -> 0: the direct-light outliers.
- ``indirect_room.yaml``: an uplight (an emitter facing the ceiling on top of a
  pillar) and a camera that sees nothing above the light's plane, so every
  visible pixel is lit only indirectly (its direct layer is exactly 0).

Meshes are written by hand (OBJ, ASCII PLY) with 6 decimals, vertices deduplicated.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from reuse_torch.scene.geometry import box, ceiling_light, quad, room

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = ROOT / "configs" / "scenes"

LO, HI = (-2.0, 0.0, 0.0), (2.0, 3.0, 5.0)
WHITE = (0.75, 0.74, 0.7)
RED = (0.65, 0.08, 0.06)
BLUE = (0.1, 0.2, 0.6)


# -- mesh writers -------------------------------------------------------------------------------
def _num(x: float) -> str:
    s = f"{round(float(x), 6):.6f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def _indexed(tri: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Deduplicated vertices [V, 3] (rounded to 6 decimals, sorted) and faces [F, 3] of a soup [F, 3, 3]."""
    v = np.round(np.asarray(tri, np.float64).reshape(-1, 3), 6) + 0.0  # + 0.0: no -0
    verts, inverse = np.unique(v, axis=0, return_inverse=True)
    return verts, inverse.reshape(-1, 3)


def write_obj(path: Path, tri: np.ndarray, comment: str) -> None:
    verts, faces = _indexed(tri)
    lines = [f"# {comment}"] + [f"v {' '.join(_num(c) for c in p)}" for p in verts]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")


def write_ply(path: Path, tri: np.ndarray, comment: str) -> None:
    verts, faces = _indexed(tri)
    header = ["ply", "format ascii 1.0", f"comment {comment}", f"element vertex {len(verts)}",
              "property double x", "property double y", "property double z", f"element face {len(faces)}",
              "property list uchar int vertex_indices", "end_header"]
    body = [" ".join(_num(c) for c in p) for p in verts] + [f"3 {a} {b} {c}" for a, b, c in faces]
    path.write_text("\n".join(header + body) + "\n")


# -- geometry -------------------------------------------------------------------------------------
def prism_sides(x0: float, x1: float, z0: float, z1: float, y0: float, y1: float) -> np.ndarray:
    """The four vertical sides of the box [x0, x1] x [y0, y1] x [z0, z1], normals outward (no top or bottom)."""
    c = ((x0 + x1) / 2, (y0 + y1) / 2, (z0 + z1) / 2)
    out = lambda p: 2 * np.mean(np.asarray(p, np.float64), axis=0) - np.asarray(c)  # noqa: E731  beyond the face
    faces = [
        [(x0, y0, z0), (x0, y1, z0), (x0, y1, z1), (x0, y0, z1)],
        [(x1, y0, z0), (x1, y1, z0), (x1, y1, z1), (x1, y0, z1)],
        [(x0, y0, z0), (x1, y0, z0), (x1, y1, z0), (x0, y1, z0)],
        [(x0, y0, z1), (x1, y0, z1), (x1, y1, z1), (x0, y1, z1)],
    ]
    return np.concatenate([quad(*f, facing=out(f)) for f in faces])


def meshes() -> dict[str, tuple[str, np.ndarray, str]]:
    """file name -> (format, triangles, comment)."""
    w = room(LO, HI)  # normals facing into the room
    y_top = HI[1]
    # contact_light: light flush against the back wall (z = 5), column beside it (x = 0.5 face)
    flush = ceiling_light(0.0, 4.6, 1.0, 0.8, y_top - 0.002)  # x in [-0.5, 0.5], z in [4.2, 5.0]
    # indirect_room: a pillar with an up-facing light as its top
    px0, px1, pz0, pz1, ph = -1.7, -1.1, 4.1, 4.7, 2.2
    uplight = quad((px0, ph, pz0), (px1, ph, pz0), (px1, ph, pz1), (px0, ph, pz1), facing=((px0 + px1) / 2, ph + 1, 4.4))
    return {
        "walls.obj": ("obj", np.concatenate([w["floor"], w["ceiling"], w["front"], w["back"]]),
                      "floor, ceiling, front (z = 0) and back (z = 5) walls, normals inward"),
        "red_wall.ply": ("ply", w["right"], "the wall x = +2 (image left), normal inward"),
        "blue_wall.obj": ("obj", w["left"], "the wall x = -2 (image right), normal inward"),
        "tall_box.obj": ("obj", box((0.8, 0.9, 3.4), (0.8, 1.8, 0.8), rot_y_deg=18.0),
                         "a 0.8 x 1.8 x 0.8 box on the floor, normals outward"),
        "short_box.ply": ("ply", box((-0.7, 0.4, 2.3), (0.8, 0.8, 0.8), rot_y_deg=-20.0),
                          "a 0.8 x 0.8 x 0.8 box on the floor, normals outward"),
        "ceiling_light.obj": ("obj", ceiling_light(0.0, 3.0, 1.0, 0.8, y_top - 0.005),
                              "1 x 0.8 light 5 mm under the ceiling, facing down"),
        "flush_light.obj": ("obj", flush, "1 x 0.8 light 2 mm under the ceiling, its edge z = 5 on the back wall, facing down"),
        "column.ply": ("ply", prism_sides(0.5, 0.8, 4.7, 5.0, 0.0, y_top),
                       "0.3 x 0.3 column floor to ceiling against the back wall; its face x = 0.5 touches the light"),
        "wall_box.ply": ("ply", box((-0.6, 0.35, 4.65), (0.7, 0.7, 0.7)),
                         "a 0.7 box on the floor against the back wall, below the light"),
        "pillar.obj": ("obj", prism_sides(px0, px1, pz0, pz1, 0.0, ph), "0.6 x 2.2 x 0.6 pillar carrying the uplight"),
        "uplight.obj": ("obj", uplight, "0.6 x 0.6 light on top of the pillar (y = 2.2), facing up"),
    }


# -- scene files ----------------------------------------------------------------------------------
def _v(x) -> str:
    return "[" + ", ".join(_num(c) for c in x) + "]"


def _scene(name: str, about: str, camera: dict, entries: list[tuple[str, str, tuple, tuple | None]]) -> str:
    lines = [f"# {line}" for line in about.splitlines()]
    lines += [
        "# Generated by scripts/make_example_scenes.py: edit that script, not this file.",
        f"name: {name}",
        "camera:",
        f"  origin: {_v(camera['origin'])}",
        f"  target: {_v(camera['target'])}",
        "  up: [0, 1, 0]",
        f"  fov_y_deg: {_num(camera['fov'])}",
        "  width: 256",
        "  height: 256",
        "meshes:",
    ]
    for mesh_name, file, albedo, emission in entries:
        lines += [f"  - file: meshes/{file}", f"    name: {mesh_name}", f"    albedo: {_v(albedo)}"]
        if emission is not None:
            lines.append(f"    emission: {_v(emission)}")
    return "\n".join(lines) + "\n"


WALLS = [("walls", "walls.obj", WHITE, None), ("red_wall", "red_wall.ply", RED, None),
         ("blue_wall", "blue_wall.obj", BLUE, None)]


def scenes() -> dict[str, str]:
    return {
        "room.yaml": _scene(
            "room",
            "A closed room with a red and a blue wall, two boxes and a ceiling light (facing down).",
            {"origin": (0.0, 1.5, 0.25), "target": (0.0, 1.3, 5.0), "fov": 62},
            WALLS + [("tall_box", "tall_box.obj", (0.72, 0.7, 0.66), None),
                     ("short_box", "short_box.ply", (0.8, 0.65, 0.35), None),
                     ("light", "ceiling_light.obj", (0.0, 0.0, 0.0), (16.0, 14.0, 11.0))]),
        "contact_light.yaml": _scene(
            "contact_light",
            "An emitter touching geometry: a ceiling light flush against the back wall, a column\n"
            "from floor to ceiling right beside it, a box against the wall below (direct-light outliers).",
            {"origin": (0.0, 1.3, 0.3), "target": (0.15, 2.0, 5.0), "fov": 50},
            WALLS + [("column", "column.ply", (0.7, 0.7, 0.7), None),
                     ("wall_box", "wall_box.ply", (0.7, 0.55, 0.4), None),
                     ("light", "flush_light.obj", (0.0, 0.0, 0.0), (16.0, 14.0, 11.0))]),
        "indirect_room.yaml": _scene(
            "indirect_room",
            "Indirect light only: an uplight on a pillar faces the ceiling, and the camera sees nothing\n"
            "above the light, so every visible pixel is lit by light that bounced at least once.",
            {"origin": (0.4, 1.5, 0.25), "target": (-0.3, -0.9, 5.0), "fov": 60},
            WALLS + [("tall_box", "tall_box.obj", (0.72, 0.7, 0.66), None),
                     ("short_box", "short_box.ply", (0.8, 0.65, 0.35), None),
                     ("pillar", "pillar.obj", (0.7, 0.7, 0.7), None),
                     ("uplight", "uplight.obj", (0.0, 0.0, 0.0), (60.0, 54.0, 44.0))]),
    }


def main(out: Path = DEFAULT_OUT) -> list[Path]:
    """Write every scene file and mesh under ``out``; returns the paths written."""
    out = Path(out)
    (out / "meshes").mkdir(parents=True, exist_ok=True)
    written = []
    for file, (fmt, tri, comment) in meshes().items():
        path = out / "meshes" / file
        (write_obj if fmt == "obj" else write_ply)(path, tri, comment)
        written.append(path)
    for file, text in scenes().items():
        path = out / file
        path.write_text(text)
        written.append(path)
    return written


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"output folder (default: {DEFAULT_OUT})")
    paths = main(ap.parse_args().out)
    print(f"wrote {len(paths)} files, {sum(p.stat().st_size for p in paths)} bytes, under {paths[0].parents[1]}")
