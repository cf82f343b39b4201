"""Writing a page: ``index.html`` and ``page/`` (the viewer's script and style, the data as ``.js`` files).

Layout of ``<dir>/``::

    index.html            the skeleton: loads page/viewer.css, page/data.js, page/panel-<k>.js, page/viewer.js
    page/viewer.js        the viewer (package data, copied)
    page/viewer.css       its style (package data, copied)
    page/data.js          window.REUSE_PAGE = <the page document>  (model.page_document)
    page/panel-<k>.js     REUSE_PAGE_BLOBS["<id>"] = {<view>: {shape, data}}  (model.panel_blobs)

Plain ``<script src>`` tags, no ``fetch`` and no modules (both are refused
on ``file://`` by Chromium): the page opens from disk, without a server and
without network. Every file is written atomically; panel files of an earlier
build that this one does not write are removed.
"""

from __future__ import annotations

import html
import json
import os
from importlib import resources
from pathlib import Path

from .model import Page, page_document, panel_blobs

PAGE_DIR = "page"
ASSETS = ("viewer.js", "viewer.css")


def asset_text(name: str) -> str:
    """A file of the package's ``assets/`` (installed as package data)."""
    return resources.files(__package__).joinpath("assets", name).read_text(encoding="utf-8")


def _js_assignment(target: str, value) -> str:
    return f"{target} = {json.dumps(value, separators=(',', ':'), allow_nan=False)};\n"


def write_page(page: Page, out_dir: str | os.PathLike) -> Path:
    """Write ``out_dir/index.html`` and ``out_dir/page/`` for ``page``; return the path of ``index.html``."""
    from ..io import atomic_write_text

    out_dir = Path(out_dir)
    page_dir = out_dir / PAGE_DIR
    page_dir.mkdir(parents=True, exist_ok=True)
    for name in ASSETS:
        atomic_write_text(page_dir / name, asset_text(name))
    atomic_write_text(page_dir / "data.js", _js_assignment("window.REUSE_PAGE", page_document(page)))
    panel_files = []
    for k, panel in enumerate(page.panels):
        name = f"panel-{k}.js"
        blob = _js_assignment(f"(window.REUSE_PAGE_BLOBS = window.REUSE_PAGE_BLOBS || {{}})[{json.dumps(panel.id)}]",
                              panel_blobs(page, panel))
        atomic_write_text(page_dir / name, blob)
        panel_files.append(name)
    for stale in page_dir.glob("panel-*.js"):
        if stale.name not in panel_files:
            stale.unlink()
    scripts = "\n".join(f'<script src="{PAGE_DIR}/{n}"></script>' for n in ["data.js", *panel_files, "viewer.js"])
    text = (asset_text("index.html").replace("{{title}}", html.escape(page.title))
            .replace("{{scripts}}", scripts))
    return atomic_write_text(out_dir / "index.html", text)
