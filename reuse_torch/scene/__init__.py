"""Scenes: the :class:`Scene` container, built-in scenes and YAML scene files."""

from __future__ import annotations

from pathlib import Path

from ..errors import SceneError
from .builtin import BUILTIN_SCENES, builtin_scene, register_scene
from .loader import load_scene
from ..color import luminance
from .scene import Emitters, Material, Scene

SCENE_FILE_SUFFIXES = (".yaml", ".yml")


def get_scene(name_or_path: str | Path, width: int | None = None, height: int | None = None) -> Scene:
    """A built-in scene by name (see ``BUILTIN_SCENES``) or a YAML scene file (``.yaml`` / ``.yml``).

    ``width`` / ``height`` override the scene's resolution (as
    :meth:`Scene.with_resolution` does for a scene at hand). Loading a file
    again is cheap: mesh files are read once per process and version
    (:data:`reuse_torch.scene.loader.MESH_CACHE`).
    """
    if isinstance(name_or_path, Path) or str(name_or_path).lower().endswith(SCENE_FILE_SUFFIXES):
        path = Path(name_or_path)
        if path.suffix.lower() not in SCENE_FILE_SUFFIXES:
            raise SceneError(str(path), "scene", "a scene file must end in .yaml or .yml")
        return load_scene(path, width, height)
    name = str(name_or_path)
    if name in BUILTIN_SCENES:
        return builtin_scene(name, width, height)
    hint = " (a scene file must end in .yaml or .yml)" if Path(name).suffix or "/" in name else ""
    raise SceneError(
        "<builtin>", "scene", f"unknown scene {name!r}{hint}; built-in scenes: {', '.join(sorted(BUILTIN_SCENES))}"
    )


__all__ = [
    "BUILTIN_SCENES",
    "builtin_scene",
    "register_scene",
    "get_scene",
    "load_scene",
    "Emitters",
    "Material",
    "Scene",
    "luminance",
]
