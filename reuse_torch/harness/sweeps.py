"""Run groups and sweeps: one ``runs:`` entry -> its values -> configuration points.

A group names a method and gives each of its parameters one value or a list;
lists are swept as a Cartesian product or, with ``sweep: zip``, element by
element. Every value is validated on its own by the method's parameter
model (so an error names ``runs[1].n[2]``), then every point as a whole (rules
across parameters, the method's own :meth:`~reuse_torch.integrators.base.Method.check_inputs`).
Sweeps are counted before they are expanded, so a huge one is refused
without being built.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from ..errors import InputError
from ..integrators.base import Method, get_method, method_names
from ..params import Parameters, field_path, kind, relocate
from ..samplers import SamplerChoice

#: group keys that are not method parameters
GROUP_META_KEYS = ("method", "sweep")
#: runs an experiment may have without ``--yes`` / ``allow_large``, and at all
MAX_RUNS_UNCONFIRMED = 2000
MAX_RUNS = 200_000


@dataclass(frozen=True)
class Point:
    """One configuration point: a method with all its parameters (defaults filled) and its sampler, if any."""

    group: int
    method: str
    params: dict  # every parameter but the sampler, defaults filled (ids and tables read this)
    sampler: SamplerChoice | None = None
    explicit: tuple[str, ...] = ()  # parameters the config sets (rather than defaults)
    model: Parameters | None = field(default=None, compare=False)  # the validated parameter model

    @property
    def label(self) -> str:
        return self.sampler.label if self.sampler else self.method


@dataclass(frozen=True)
class RunGroup:
    """One entry of ``runs:``: a method and its values, swept as a product or zipped."""

    index: int
    method: str
    sweep: str
    values: dict  # key -> list of values given (a single value is a one-element list)
    fields: dict  # key -> the config field each value came from (for errors)


def parse_group(source: Path, g: Any, i: int, origin: dict) -> RunGroup:
    f = f"runs[{i}]"
    if not isinstance(g, Mapping):
        raise InputError(source, f, f"expected a mapping {{method: ..., <parameters>}}, got {kind(g)}")
    name = g.get("method")
    if name is None:
        raise InputError(source, field_path(f, ["method"]), f"required; known methods: {', '.join(method_names())}")
    try:
        method = get_method(name)
    except InputError as e:
        raise InputError(source, field_path(f, ["method"]), e.message) from None
    allowed = (*GROUP_META_KEYS, *method.Params.field_names())
    for k in g:
        if k not in allowed:
            raise InputError(source, field_path(f, [k]), f"unknown key '{k}' in {f} (method {name}); "
                                                         f"allowed: {', '.join(allowed)}")
    sweep = g.get("sweep", "product")
    if sweep not in ("product", "zip"):
        raise InputError(source, field_path(f, ["sweep"]), f"expected one of product, zip, got {kind(sweep)}")
    values: dict[str, list] = {}
    fields: dict[str, list[str]] = {}
    for key in method.Params.field_names():
        if key not in g:
            continue
        kf = origin.get(key, field_path(f, [key]))
        raw = g[key]
        if isinstance(raw, list):
            if not raw:
                raise InputError(source, kf, "an empty list sweeps nothing; give at least one value")
            items = [(f"{kf}[{j}]", x) for j, x in enumerate(raw)]
        else:
            items = [(kf, raw)]
        values[key] = [_value(source, method, key, ff, x) for ff, x in items]
        fields[key] = [ff for ff, _ in items]
    return RunGroup(i, name, sweep, values, fields)


def _value(source: Path, method: Method, key: str, f: str, v: Any) -> Any:
    """One value of one parameter, checked on its own (cross-parameter rules are checked per point)."""
    try:
        return getattr(method.Params.model_validate({key: v}), key)
    except ValidationError as e:
        if not any(x["loc"] and x["loc"][0] == key for x in e.errors()):
            return v  # a rule across parameters: the point's check reports it
        raise relocate(e, source, f) from None


def expand_group(source: Path, g: RunGroup) -> list[Point]:
    method = get_method(g.method)
    keys = list(g.values)
    if g.sweep == "zip":
        lengths = {k: len(g.values[k]) for k in keys if len(g.values[k]) > 1}
        if len(set(lengths.values())) > 1:
            raise InputError(source, f"runs[{g.index}].sweep", f"zip needs lists of one length, got {lengths}")
        n = max(lengths.values(), default=1)
        combos = [tuple(g.values[k][j if len(g.values[k]) > 1 else 0] for k in keys) for j in range(n)]
    else:
        combos = list(itertools.product(*(g.values[k] for k in keys)))
    out = []
    for combo in combos:
        model = method.Params.parse(dict(zip(keys, combo)), source, f"runs[{g.index}]", what=f"method {g.method}")
        try:
            method.check_inputs(model)
        except InputError as e:
            raise InputError(source, field_path(f"runs[{g.index}]", [e.field] if e.field else []), e.message) from None
        d = model.as_dict()
        sampler = next((v for v in d.values() if isinstance(v, SamplerChoice)), None)
        params = {k: v for k, v in d.items() if not isinstance(v, SamplerChoice)}
        out.append(Point(g.index, g.method, params, sampler, tuple(keys), model))
    return out


def _run_count(g: RunGroup) -> int:
    lengths = [len(v) for v in g.values.values()]
    if g.sweep == "zip":
        return max(lengths, default=1)
    n = 1
    for k in lengths:
        n *= k
    return n


def check_run_count(source: Path, groups: tuple[RunGroup, ...], seeds: int, confirmed: bool, where: str) -> None:
    """Refuse a sweep too large to expand, and one larger than MAX_RUNS_UNCONFIRMED unless confirmed."""
    points = sum(_run_count(g) for g in groups)
    runs = points * seeds
    if runs > MAX_RUNS:
        raise InputError(source, f"{where}runs", f"{points} points x {seeds} seeds = {runs} runs; at most {MAX_RUNS} "
                                                 "are allowed: split the experiment")
    if runs > MAX_RUNS_UNCONFIRMED and not confirmed:
        raise InputError(source, f"{where}runs", f"{points} points x {seeds} seeds = {runs} runs; pass --yes to run "
                                                 f"more than {MAX_RUNS_UNCONFIRMED}")
