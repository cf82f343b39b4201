"""Output files: atomic writes, multi-layer EXR with metadata, PNG previews, destinations checked up front."""

from .atomic import atomic_path, atomic_write, atomic_write_json, atomic_write_text, remove_stale_temp_files
from .destination import check_destination, check_directories
from .exr import read_exr, write_exr
from .preview import nonfinite_counts, save_image, srgb_oetf, tonemap_srgb, write_false_color_png, write_png

__all__ = [
    "atomic_path",
    "atomic_write",
    "atomic_write_json",
    "atomic_write_text",
    "remove_stale_temp_files",
    "check_destination",
    "check_directories",
    "read_exr",
    "write_exr",
    "nonfinite_counts",
    "save_image",
    "srgb_oetf",
    "tonemap_srgb",
    "write_false_color_png",
    "write_png",
]
