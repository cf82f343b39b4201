"""Built-in scenes generated in code (a small registry: name -> builder).

Every builder takes the output ``width`` and ``height`` and returns a :class:`Scene`.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from ..camera import Camera
from ..errors import SceneError
from .geometry import box, ceiling_light, quad, room
from .scene import Material, Scene

BUILTIN_SCENES: dict[str, Callable[..., Scene]] = {}


def register_scene(name: str):
    def deco(fn):
        BUILTIN_SCENES[name] = fn
        return fn
    return deco


def builtin_scene(name: str, width: int | None = None, height: int | None = None) -> Scene:
    """The built-in scene ``name``, at its default resolution unless ``width`` / ``height`` are given.

    A size that is not a positive integer (0, 2.5, ...) raises :class:`SceneError`
    at ``camera.width (override)`` instead of falling back to the default.
    """
    if name not in BUILTIN_SCENES:
        raise SceneError("<builtin>", "scene", f"unknown built-in scene {name!r}; known: {sorted(BUILTIN_SCENES)}")
    scene = BUILTIN_SCENES[name]()
    if width is None and height is None:
        return scene
    cam = scene.camera
    return scene.with_resolution(cam.width if width is None else width, cam.height if height is None else height)


WHITE = (0.725, 0.71, 0.68)
RED = (0.63, 0.065, 0.05)
GREEN = (0.14, 0.45, 0.091)
LIGHT = (17.0, 12.0, 4.0)


@register_scene("cornell_box")
def cornell_box(width: int = 256, height: int = 256) -> Scene:
    """The classic Cornell box (Cornell University data, millimetres scaled by 0.01).

    Red left wall (x = 5.56), green right wall (x = 0), white floor, ceiling and
    back; a short and a tall white block; a 1.3 x 1.05 area light 5 mm under
    the ceiling, facing down. The front is open, as in the original. The camera
    stands where the original's does, with a vertical field of view of 37.5
    degrees instead of its 39.3, which shows the void around the open front as
    a black frame: 37.5 degrees frames the box (the edge rays meet the walls
    just inside the front opening).
    """
    s = 0.01
    walls = room((0.0, 0.0, 0.0), (556.0 * s, 548.8 * s, 559.2 * s))
    white = Material("white", WHITE)
    meshes = [
        (walls["floor"], white),
        (walls["ceiling"], Material("ceiling", WHITE)),
        (walls["back"], Material("back", WHITE)),
        (walls["right"], Material("red", RED)),  # x = max is on the image's left
        (walls["left"], Material("green", GREEN)),
        (box((185.5 * s, 82.5 * s, 169.0 * s), (165 * s, 165 * s, 167 * s), rot_y_deg=-17.0), Material("short_block", WHITE)),
        (box((368.5 * s, 165.0 * s, 351.25 * s), (165 * s, 330 * s, 167 * s), rot_y_deg=17.0), Material("tall_block", WHITE)),
        (ceiling_light(278.0 * s, 279.5 * s, 130.0 * s, 105.0 * s, 548.3 * s), Material("light", (0.0, 0.0, 0.0), LIGHT)),
    ]
    cam = Camera((278.0 * s, 273.0 * s, -800.0 * s), (278.0 * s, 273.0 * s, 0.0), (0.0, 1.0, 0.0), 37.5, width, height)
    return Scene.from_meshes("cornell_box", meshes, cam)


# -- scenes with many contact regions ---------------------------------------------------------
# Boxes are described by their footprint centre (x, z), the height y0 of the surface they stand on,
# their size and a rotation about +y, so that stacking ("on") and touching ("beside") are exact by
# construction: a box on another box has its bottom at the lower box's top and its footprint inside
# the lower box's top face; boxes beside each other share a face plane. Bottom faces are left out
# (they lie on their support) unless a box overhangs its supports.


class _Box:
    def __init__(self, x: float, z: float, y0: float, size, rot: float = 0.0, bottom: bool = False):
        self.x, self.z, self.y0, self.rot, self.bottom = float(x), float(z), float(y0), float(rot), bottom
        self.size = tuple(float(s) for s in size)

    @property
    def top(self) -> float:
        return self.y0 + self.size[1]

    def _axes(self) -> tuple[np.ndarray, np.ndarray]:
        """World directions (x, z components) of the box's local x and z axes (matches geometry.box)."""
        a = np.radians(self.rot)
        return np.array([np.cos(a), -np.sin(a)]), np.array([np.sin(a), np.cos(a)])

    def footprint(self) -> np.ndarray:
        """[4, 2] (x, z) corners of the box's footprint."""
        ax, az = self._axes()
        hx, hz = self.size[0] / 2, self.size[2] / 2
        c = np.array([self.x, self.z])
        return np.array([c + sx * hx * ax + sz * hz * az for sx, sz in ((-1, -1), (1, -1), (1, 1), (-1, 1))])

    def mesh(self) -> np.ndarray:
        return box((self.x, self.y0 + self.size[1] / 2, self.z), self.size, rot_y_deg=self.rot, bottom=self.bottom)

    def on(self, size, dx: float = 0.0, dz: float = 0.0, rot: float | None = None) -> "_Box":
        """A box standing on this one, its centre offset by (dx, dz) in world axes."""
        return _Box(self.x + dx, self.z + dz, self.top, size, self.rot if rot is None else rot)

    def beside(self, size, axis: str, shift: float = 0.0) -> "_Box":
        """A box with the same rotation on the same floor, touching this one's face ``axis`` ('+x', '-z', ...).

        ``shift`` slides it along the shared face (along the box's other horizontal axis).
        """
        ax, az = self._axes()
        sign = 1.0 if axis[0] == "+" else -1.0
        i, normal, along = (0, ax, az) if axis[1] == "x" else (2, az, ax)
        d = sign * (self.size[i] + float(size[i])) / 2
        x, z = np.array([self.x, self.z]) + d * normal + shift * along
        return _Box(x, z, self.y0, size, self.rot)


def _soup(boxes: list[_Box]) -> np.ndarray:
    return np.concatenate([b.mesh() for b in boxes])


def _boxes_room_layout() -> dict:
    """Geometry of ``boxes_room`` (used by the builder and by tests)."""
    lo, hi = (0.0, 0.0, 0.0), (5.0, 3.0, 6.0)
    # back-left corner (image left is +x): a stack of three in the corner, a crate beside it
    a1 = _Box(4.3, 5.5, 0.0, (1.4, 0.9, 1.0))  # touches the x = 5 wall and the back wall
    a2 = a1.on((0.9, 0.7, 0.7), dx=0.05, dz=0.05, rot=12.0)
    a3 = a2.on((0.4, 0.4, 0.4), dx=-0.05, dz=-0.05, rot=-25.0)
    a4 = a1.beside((0.6, 0.5, 0.6), "-x", shift=0.2)  # touches a1 and the back wall
    # against the x = 0 wall: a tall box with a neighbour in front and behind, small boxes on top
    b1 = _Box(0.5, 3.6, 0.0, (1.0, 1.3, 1.4))
    b2 = b1.on((0.7, 0.45, 0.8), dx=0.0, dz=-0.1, rot=20.0)
    b3 = b1.beside((0.8, 0.6, 0.8), "+z", shift=-0.1)
    b4 = b3.on((0.5, 0.35, 0.5), rot=35.0)
    b5 = b1.beside((0.6, 0.35, 0.6), "-z", shift=-0.2)
    # free-standing in the middle, rotated: a cube with a box on it and a low box against it
    c1 = _Box(2.5, 3.9, 0.0, (0.9, 0.9, 0.9), rot=28.0)
    c2 = c1.on((0.5, 0.5, 0.5), dx=0.02, dz=-0.02, rot=-12.0)
    c3 = c1.beside((0.55, 0.3, 0.7), "-x", shift=0.05)
    c4 = c1.beside((0.6, 0.45, 0.6), "+z", shift=0.1)
    # against the x = 5 wall, in front of the corner stack: two touching boxes, one on top
    d1 = _Box(4.6, 4.1, 0.0, (0.8, 0.7, 0.8))
    d2 = d1.beside((0.6, 0.45, 0.9), "-z", shift=0.1)
    d3 = d1.on((0.45, 0.45, 0.45), rot=40.0)
    # columns, floor to ceiling: one touching the crate a4, one touching b3, one free-standing
    columns = [_Box(x, z, 0.0, (0.3, hi[1], 0.3)) for x, z in ((3.3, 5.25), (0.95, 4.6), (2.0, 5.3))]
    lights = [(1.9, 3.9, 1.0, 0.6), (3.6, 4.3, 0.8, 0.6)]  # (cx, cz, sx, sz), just under the ceiling
    return {
        "room": (lo, hi),
        "boxes": {
            "crates_warm": [a1, a3, b2, c1, d1],
            "crates_white": [a2, a4, b1, b4, c2, c3, d2, d3],
            "crates_blue": [b3, b5, c4],
        },
        "columns": columns,
        "lights": lights,
    }


@register_scene("boxes_room")
def boxes_room(width: int = 256, height: int = 256) -> Scene:
    """A closed 5 x 3 x 6 room with stacked boxes, boxes against walls and each other, and columns.

    Floor y = 0, ceiling y = 3, back wall z = 6; red wall at x = 5 (image left), blue-green wall
    at x = 0 (image right). Boxes stand on the floor or on other boxes (footprints inside their
    support), touch walls and neighbours face to face; three 0.3 x 0.3 columns run floor to
    ceiling; two rectangular lights hang 5 mm under the ceiling, facing down. The camera stands
    inside the room by the front wall (z = 0), looking in and slightly down.
    """
    lay = _boxes_room_layout()
    lo, hi = lay["room"]
    walls = room(lo, hi)
    colours = {"crates_warm": (0.75, 0.55, 0.3), "crates_white": WHITE, "crates_blue": (0.3, 0.45, 0.6)}
    meshes = [
        (walls["floor"], Material("floor", (0.6, 0.6, 0.58))),
        (np.concatenate([walls["ceiling"], walls["back"], walls["front"]]), Material("walls", WHITE)),
        (walls["right"], Material("red_wall", RED)),  # x = 5: image left
        (walls["left"], Material("green_wall", (0.12, 0.4, 0.35))),
        *((_soup(b), Material(name, colours[name])) for name, b in lay["boxes"].items()),
        (_soup(lay["columns"]), Material("columns", (0.7, 0.7, 0.7))),
        (
            np.concatenate([ceiling_light(cx, cz, sx, sz, hi[1] - 0.005) for cx, cz, sx, sz in lay["lights"]]),
            Material("light", (0.0, 0.0, 0.0), LIGHT),
        ),
    ]
    cam = Camera((2.5, 1.9, 0.3), (2.5, 0.9, 6.0), (0.0, 1.0, 0.0), 65.0, width, height)
    return Scene.from_meshes("boxes_room", meshes, cam)


def _staircase_layout() -> dict:
    """Geometry of ``staircase`` (used by the builder and by tests)."""
    lo, hi = (0.0, 0.0, 0.0), (5.0, 3.5, 6.0)
    n, rise, run, x0 = 10, 0.22, 0.3, 1.0
    z0, z1 = 4.6, 6.0  # the flight runs along the back wall (z = 6), rising toward +x
    # each step is a solid block from the floor up to its tread, touching the next one
    steps = [_Box(x0 + (i + 0.5) * run, (z0 + z1) / 2, 0.0, (run, (i + 1) * rise, z1 - z0)) for i in range(n)]
    landing = _Box((x0 + n * run + hi[0]) / 2, 4.9, 0.0, (hi[0] - x0 - n * run, (n + 1) * rise, 2.2))  # z 3.8..6
    # a baluster on every tread near its open edge, and a taller newel post on the floor by the first step
    balusters = [_Box(s.x, z0 + 0.08, s.top, (0.05, 0.9, 0.05)) for s in steps]
    newel = _Box(x0 - 0.08, z0 + 0.08, 0.0, (0.1, 1.1, 0.1))
    # a rail along the landing's open front edge, on two posts
    lx0, lx1 = landing.x - landing.size[0] / 2, landing.x + landing.size[0] / 2
    lz = landing.z - landing.size[2] / 2
    posts = [_Box(x, lz + 0.06, landing.top, (0.06, 0.9, 0.06)) for x in (lx0 + 0.06, lx1 - 0.06)]
    rail = _Box(landing.x, lz + 0.06, posts[0].top, (lx1 - lx0 - 0.04, 0.06, 0.08), bottom=True)
    # things on the floor: a chest against the first steps, a crate beside it, a box under the landing's edge
    chest = _Box(1.9, z0 - 0.3, 0.0, (0.8, 0.5, 0.6))  # touches the steps' front faces (z = 4.6)
    crate = chest.beside((0.5, 0.4, 0.5), "-x", shift=0.05)
    cube = chest.on((0.35, 0.35, 0.35), rot=30.0)
    block = _Box(lx0 + 0.35, lz - 0.3, 0.0, (0.7, 0.8, 0.6))  # touches the landing's front face
    return {
        "room": (lo, hi),
        "steps": steps + [landing],
        "balusters": balusters + [newel] + posts + [rail],
        "boxes": [chest, crate, cube, block],
        "lights": [(2.4, 3.0, 1.2, 0.8)],
    }


@register_scene("staircase")
def staircase(width: int = 256, height: int = 256) -> Scene:
    """A closed 5 x 3.5 x 6 room with a ten-step staircase along the back wall up to a landing.

    Steps are solid blocks (rise 0.22, run 0.3) each touching the next, so every tread meets the
    next riser in a concave corner; thin balusters stand on the treads, a rail on two posts runs
    along the landing, and a few boxes sit on the floor against the steps. One rectangular light
    hangs 5 mm under the ceiling, facing down. The camera looks from the front right (low x, image
    right) across the room, so it sees the risers, treads and the flight's side profile.
    """
    lay = _staircase_layout()
    lo, hi = lay["room"]
    walls = room(lo, hi)
    meshes = [
        (walls["floor"], Material("floor", (0.55, 0.5, 0.45))),
        (np.concatenate([walls["ceiling"], walls["front"], walls["left"]]), Material("walls", WHITE)),
        (walls["back"], Material("back_wall", (0.65, 0.6, 0.5))),
        (walls["right"], Material("side_wall", (0.25, 0.35, 0.55))),  # x = 5: image left
        (_soup(lay["steps"]), Material("steps", (0.7, 0.68, 0.65))),
        (_soup(lay["balusters"]), Material("balusters", (0.35, 0.2, 0.1))),
        (_soup(lay["boxes"]), Material("boxes", (0.7, 0.5, 0.3))),
        (
            np.concatenate([ceiling_light(cx, cz, sx, sz, hi[1] - 0.005) for cx, cz, sx, sz in lay["lights"]]),
            Material("light", (0.0, 0.0, 0.0), LIGHT),
        ),
    ]
    cam = Camera((0.9, 1.7, 0.5), (3.1, 1.3, 5.2), (0.0, 1.0, 0.0), 58.0, width, height)
    return Scene.from_meshes("staircase", meshes, cam)


# -- light-path stress scenes: indirect light only, and an emitter touching geometry ----------------


def _without_top(b: _Box) -> np.ndarray:
    """The box's mesh without its top face (an emitter takes its place)."""
    tri = b.mesh()
    return tri[~np.all(np.abs(tri[:, :, 1] - b.top) < 1e-12, axis=1)]


def _indirect_room_layout() -> dict:
    """Geometry of ``indirect_room`` (used by the builder and by tests): ``boxes_room``'s boxes and columns,
    lit by two uplights (emitters facing the ceiling on top of pillars) instead of ceiling lights."""
    lay = _boxes_room_layout()
    pillars = [_Box(4.75, 2.55, 0.0, (0.5, 2.2, 0.5)), _Box(0.25, 1.9, 0.0, (0.5, 2.2, 0.5))]  # touch the side walls (and d2)
    return {**lay, "pillars": pillars, "lights": []}  # the pillars' tops are the lights


@register_scene("indirect_room")
def indirect_room(width: int = 256, height: int = 256) -> Scene:
    """``boxes_room``'s stacked and touching boxes and columns, lit only indirectly (README, Method M0).

    Two 0.5 x 0.5 uplights form the tops of two 2.2 high pillars standing against the side walls,
    facing the ceiling. The camera looks down so steeply (its highest ray rises 3 degrees) that it
    sees nothing above y = 2.15, below the lights' plane y = 2.2: every visible pixel is lit by
    light that bounced at least once off the ceiling or the upper walls (the direct layer is zero:
    the reuse methods' best case). The file scene ``configs/scenes/indirect_room.yaml`` is a
    smaller relative (two boxes and one uplight).
    """
    lay = _indirect_room_layout()
    lo, hi = lay["room"]
    walls = room(lo, hi)
    colours = {"crates_warm": (0.75, 0.55, 0.3), "crates_white": WHITE, "crates_blue": (0.3, 0.45, 0.6)}
    tops = [[(x, b.top, z) for x, z in b.footprint()] for b in lay["pillars"]]
    meshes = [
        (walls["floor"], Material("floor", (0.6, 0.6, 0.58))),
        (np.concatenate([walls["ceiling"], walls["back"], walls["front"]]), Material("walls", (0.8, 0.8, 0.78))),
        (walls["right"], Material("red_wall", RED)),  # x = 5: image left
        (walls["left"], Material("green_wall", (0.12, 0.4, 0.35))),
        *((_soup(b), Material(name, colours[name])) for name, b in lay["boxes"].items()),
        (_soup(lay["columns"]), Material("columns", (0.7, 0.7, 0.7))),
        (np.concatenate([_without_top(b) for b in lay["pillars"]]), Material("pillars", (0.7, 0.7, 0.7))),
        (np.concatenate([quad(*t, facing=(t[0][0], t[0][1] + 1.0, t[0][2])) for t in tops]),
         Material("uplight", (0.0, 0.0, 0.0), (80.0, 66.0, 48.0))),
    ]
    cam = Camera((2.5, 1.8, 0.3), (2.5, -1.1, 6.0), (0.0, 1.0, 0.0), 60.0, width, height)  # top ray: 3 deg up
    return Scene.from_meshes("indirect_room", meshes, cam)


def _contact_light_layout() -> dict:
    """Geometry of ``contact_light`` (used by the builder and by tests)."""
    lo, hi = (-2.0, 0.0, 0.0), (2.0, 3.0, 5.0)
    panel = _Box(0.0, 4.6, hi[1] - 0.02, (1.0, 0.02, 0.8), bottom=True)  # x -0.5..0.5, z 4.2..5: on the back wall
    column = _Box(0.65, 4.85, 0.0, (0.3, hi[1], 0.3))  # its face x = 0.5 contains the panel's edge
    wall_box = _Box(-0.6, 4.65, 0.0, (0.7, 0.7, 0.7))  # against the back wall, below the light
    small = wall_box.on((0.25, 0.25, 0.25), rot=30.0)
    crate = _Box(0.9, 3.2, 0.0, (0.6, 0.5, 0.6), rot=-15.0)
    return {"room": (lo, hi), "panel": panel, "boxes": [column, wall_box, small, crate]}


@register_scene("contact_light")
def contact_light(width: int = 256, height: int = 256) -> Scene:
    """An emitter touching geometry (the built-in relative of ``configs/scenes/contact_light.yaml``).

    A 4 x 3 x 5 room; the light is the underside of a 2 cm panel on the ceiling whose far edge lies
    on the back wall (z = 5) and whose right edge lies in the face of a floor-to-ceiling column; a
    box with a small cube on it stands against the wall below, a crate in front. Next-event
    estimation at points of the wall and the column next to the light sees it at distance -> 0:
    light-only NEE has unbounded variance there (the direct-light outliers, README, Method M10).
    """
    lay = _contact_light_layout()
    lo, hi = lay["room"]
    walls = room(lo, hi)
    panel = lay["panel"]
    fp = panel.footprint()
    emitter = quad(*((x, panel.y0, z) for x, z in fp), facing=(panel.x, 0.0, panel.z))
    sides = panel.mesh()
    sides = sides[~np.all(np.abs(sides[:, :, 1] - panel.y0) < 1e-12, axis=1)]  # the bottom is the emitter
    meshes = [
        (np.concatenate([walls["floor"], walls["ceiling"], walls["front"], walls["back"]]), Material("walls", (0.75, 0.74, 0.7))),
        (walls["right"], Material("red_wall", (0.65, 0.08, 0.06))),
        (walls["left"], Material("blue_wall", (0.1, 0.2, 0.6))),
        (_soup(lay["boxes"]), Material("boxes", (0.7, 0.6, 0.5))),
        (sides, Material("panel", WHITE)),
        (emitter, Material("light", (0.0, 0.0, 0.0), (16.0, 14.0, 11.0))),
    ]
    cam = Camera((0.0, 1.3, 0.3), (0.15, 2.0, 5.0), (0.0, 1.0, 0.0), 50.0, width, height)
    return Scene.from_meshes("contact_light", meshes, cam)
