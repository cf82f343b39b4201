"""Interactive report pages: image comparisons as in a paper's supplementary material, static files.

A page is ``index.html`` plus ``page/`` (the viewer's JavaScript and CSS,
shipped here as package data under ``assets/``, and the data as ``.js``
files): it opens from disk with no server and no network. Modules, one
concept each: :mod:`.maps` (the views: linear images and false-colour error,
variance and statistic maps, their formulas and shared colour scales),
:mod:`.codec` (float32 data as base64 text), :mod:`.model` (:class:`Page`,
its panels and table, the JSON the viewer reads), :mod:`.write` (the files).
The builders live where their inputs do: :mod:`reuse_torch.harness.page`
(an experiment's results folder) and :mod:`reuse_torch.harness.compare` (any
set of EXRs against a reference).
"""

from __future__ import annotations

from .model import Column, Page, Panel, format_stat, metric_conventions, page_document, panel_blobs
from .write import write_page

__all__ = ["Column", "Page", "Panel", "format_stat", "metric_conventions", "page_document", "panel_blobs",
           "write_page"]
