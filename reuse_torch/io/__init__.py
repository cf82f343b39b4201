"""Output files: atomic writes, multi-layer EXR with metadata, PNG previews."""

from .atomic import atomic_path, atomic_write, atomic_write_json, atomic_write_text, remove_stale_temp_files
from .exr import read_exr, write_exr
from .preview import nonfinite_counts, save_image, srgb_oetf, tonemap_srgb, write_false_color_png, write_png

__all__ = [
    "atomic_path",
    "atomic_write",
    "atomic_write_json",
    "atomic_write_text",
    "remove_stale_temp_files",
    "read_exr",
    "write_exr",
    "nonfinite_counts",
    "save_image",
    "srgb_oetf",
    "tonemap_srgb",
    "write_false_color_png",
    "write_png",
]
