"""Typed parameters of rendering methods and samplers (pydantic v2), and their errors as :class:`InputError`.

A method or a sampler declares its parameters once, as a :class:`Parameters`
model: names, types, defaults, bounds and a one-line description each. The
CLI builds its flags from the model, the experiment config validates run
groups with it and the harness fills defaults from it, so a parameter's facts
live in one place. Models are frozen, forbid unknown keys, accept no
implicit conversions (``"64"`` is not an integer, ``1`` is not ``true``) and
no NaN or infinity.

Errors: :func:`input_error` turns a pydantic ``ValidationError`` into the
project's one-line :class:`~reuse_torch.errors.InputError` naming the file
and the field (``configs/x.yaml: runs[1].mbar2: must be >= 0, got -1``),
with the allowed keys listed for an unknown one.
"""

from __future__ import annotations

import difflib
import re
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from .errors import InputError

#: the most samples or rays per pixel any rate may ask for (keeps sample counters and memory sane)
MAX_PER_PIXEL = 1 << 16

#: an integer >= 1 (a count: samples, rays, rounds)
Count = Annotated[int, Field(ge=1, le=MAX_PER_PIXEL)]
#: an integer >= 0
NonNegative = Annotated[int, Field(ge=0, le=MAX_PER_PIXEL)]
#: a finite float >= 0 (a mean rate such as Mbar_2)
Rate = Annotated[float, Field(ge=0.0, lt=float(MAX_PER_PIXEL))]
#: a path depth: -1 (unbounded) or >= 1 segments
Depth = Annotated[int, Field(ge=-1, le=1024)]


class Parameters(BaseModel):
    """Base of every parameter model: frozen, no unknown keys, no implicit conversion, finite floats.

    Subclasses declare fields with defaults and a ``description`` (shown by
    ``reuse-torch render --method M --help`` and in ``reuse-torch list``).
    """

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False,
                              validate_default=True)

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """The parameter names, in declaration order."""
        return tuple(cls.model_fields)

    @classmethod
    def default(cls, name: str) -> Any:
        """The default of parameter ``name``."""
        return cls.model_fields[name].get_default(call_default_factory=True)

    @classmethod
    def parse(cls, values: Mapping[str, Any], source: str | Path | None = None, prefix: str = "",
              what: str = "", noun: str = "key") -> "Parameters":
        """Validate ``values`` (missing keys take their defaults); :class:`InputError` on bad input.

        ``source`` and ``prefix`` locate the error (file, and the field path the
        keys live under, e.g. ``runs[1]``); ``what`` names the owner in the
        unknown-key message (e.g. ``method ilfr``), ``noun`` what a key is called there.
        """
        try:
            return cls.model_validate(dict(values))
        except ValidationError as e:
            raise input_error(e, source, prefix, cls.field_names(), what, noun, model=cls) from None

    def as_dict(self) -> dict[str, Any]:
        """``{name: value}`` of every parameter, values as validated (tuples, nested specs kept as they are)."""
        return {k: getattr(self, k) for k in type(self).model_fields}


def kind(v: Any) -> str:
    """How a value reads in an error message: ``a string '64'``, ``the number 64.5``, ..."""
    if v is None:
        return "null"
    if isinstance(v, bool):
        return f"the boolean {str(v).lower()}"
    if isinstance(v, int):
        return f"the integer {v}"
    if isinstance(v, float):
        return f"the number {v!r}"
    if isinstance(v, str):
        return f"the string {v!r}"
    if isinstance(v, (list, tuple)):
        return f"a list {list(v)!r}"
    if isinstance(v, Mapping):
        return "a mapping"
    return f"{type(v).__name__} {v!r}"


def _bound_text(ctx: Mapping[str, Any] | None) -> str:
    ops = {"ge": ">=", "gt": ">", "le": "<=", "lt": "<"}
    return " and ".join(f"{ops[k]} {ctx[k]}" for k in ops if ctx and k in ctx)


def suggestion(key: Any, allowed: Iterable[str]) -> str:
    """`` (did you mean 'albedo'?)`` for a misspelt ``key``, or ``""``.

    A prefix either way counts (``fov`` -> ``fov_y_deg``, ``albedos`` -> ``albedo``),
    then the closest match by :func:`difflib.get_close_matches`.
    """
    allowed, k = list(allowed), str(key).lower()
    close = [a for a in allowed if k and (k.startswith(a.lower()) or a.lower().startswith(k))]
    close = close or difflib.get_close_matches(str(key), allowed, n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


#: what PyYAML (YAML 1.1) reads as a float: a decimal point, and an exponent only with a sign
_YAML11_FLOAT = re.compile(r"[-+]?(?:[0-9][0-9_]*)?\.[0-9_]*(?:[eE][-+][0-9]+)?")
EXPONENT_HINT = (" (YAML reads an exponent as a number only after a decimal point and with a sign: "
                 "write 1.0e+3, not 1e3 or 1.0e3)")


def number_hint(v: Any) -> str:
    """Why a string that was meant as a number is one, or ``""``.

    PyYAML (YAML 1.1) reads ``1e3``, ``1.0e3`` and ``1E+3`` as strings: a float
    needs a decimal point and a signed exponent (``1.0e+3``); any other number
    in a string was quoted (`` (remove the quotes)``).
    """
    if not isinstance(v, str):
        return ""
    s = v.strip()
    if s.lower().lstrip("+-") in ("inf", "infinity", "nan"):
        return ""
    try:
        float(s)
    except ValueError:
        return ""
    if "e" in s.lower() and not _YAML11_FLOAT.fullmatch(s):
        return EXPONENT_HINT
    return " (remove the quotes)"


def describe_error(err: Mapping[str, Any], allowed: Iterable[str] = (), where: str = "", noun: str = "key",
                   hints: bool = False) -> str:
    """One pydantic error (an item of ``ValidationError.errors()``) as a sentence of ours.

    With ``hints``, an unknown key gets a "did you mean" (:func:`suggestion`)
    and a number given as a string says why it is one (:func:`number_hint`).
    """
    t, v, ctx = err["type"], err.get("input"), err.get("ctx") or {}
    hint = number_hint(v) if hints else ""
    if t == "extra_forbidden":
        key = err["loc"][-1] if err["loc"] else v
        allowed = list(allowed)
        return (f"unknown {noun} '{key}'{suggestion(key, allowed) if hints else ''}{f' for {where}' if where else ''}; "
                f"allowed: {', '.join(allowed) if allowed else 'none (it takes no parameters)'}")
    if t == "missing":
        return "required, but missing"
    if t in ("dict_type", "model_type", "mapping_type"):
        return f"expected a mapping of keys, got {kind(v)}"
    if t in ("too_short", "too_long"):
        n = ctx.get("min_length") if t == "too_short" else ctx.get("max_length")
        return f"expected {'at least' if t == 'too_short' else 'at most'} {n} item(s), got {kind(v)}"
    if t in ("int_type", "int_from_float", "int_parsing"):
        return f"expected an integer, got {kind(v)}{hint}"
    if t in ("bool_type", "bool_parsing"):
        return f"expected true or false, got {kind(v)}"
    if t in ("float_type", "float_parsing"):
        return f"expected a number, got {kind(v)}{hint}"
    if t == "finite_number":
        return f"expected a finite number, got {kind(v)}"
    if t in ("string_type",):
        return f"expected a string, got {kind(v)}"
    if t in ("greater_than_equal", "greater_than", "less_than_equal", "less_than"):
        return f"must be {_bound_text(ctx)}, got {v!r}"
    if t == "literal_error":
        expected = str(ctx.get("expected", "?")).replace("'", "").replace(" or ", ", ")
        return f"expected one of {expected}, got {kind(v)}"
    if t in ("tuple_type", "list_type"):
        return f"expected a list, got {kind(v)}"
    if t in ("value_error", "assertion_error"):
        e = ctx.get("error")
        return str(e) if e is not None else err["msg"].removeprefix("Value error, ")
    return err["msg"]


def field_path(prefix: str, loc: Iterable[Any]) -> str:
    """``runs[1]`` + ``("thresholds", 2)`` -> ``runs[1].thresholds[2]``."""
    out = prefix
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif part not in ("", "__root__"):
            out = f"{out}.{part}" if out else str(part)
    return out


def input_error(e: ValidationError, source: str | Path | None, prefix: str = "", allowed: Iterable[str] = (),
                what: str = "", noun: str = "key", model: type[BaseModel] | None = None,
                hints: bool = False) -> InputError:
    """The first error of ``e`` as an :class:`InputError` located at ``source``: ``prefix`` + its location.

    A validator that raised an :class:`InputError` itself (a nested spec, such
    as a sampler's own parameters) keeps its finer location: an error at
    field ``sampler.thresholds`` raised while validating ``runs[0].sampler``
    is reported at ``runs[0].sampler.thresholds``. ``hints`` as in :func:`describe_error`.
    """
    err = e.errors(include_url=False)[0]
    return _located(err, source, prefix, list(err["loc"]), allowed, what or prefix or "the top level", noun, model,
                    hints)


def relocate(e: ValidationError, source: str | Path | None, field: str, skip: int = 1) -> InputError:
    """The first error of ``e`` as an :class:`InputError` at ``field``, dropping the first ``skip`` location parts.

    For a value validated on its own at a known place (``runs[0].n[1]``),
    where pydantic's location (``("n",)``) would name the field again.
    """
    err = e.errors(include_url=False)[0]
    return _located(err, source, field, list(err["loc"])[skip:], (), field, "key", None)


def _located(err, source, prefix, loc, allowed, where, noun, model, hints=False) -> InputError:
    inner = (err.get("ctx") or {}).get("error")
    if isinstance(inner, InputError):
        # a nested spec's own error (e.g. a sampler parameter): keep its finer location below the field
        sub = inner.field.split(".", 1)[1] if inner.field and "." in inner.field else ""
        loc = loc + ([sub] if sub else [])
        return InputError(source if inner.source is None else inner.source, field_path(prefix, loc) or None,
                          inner.message)
    message = describe_error(err, allowed, where=where, noun=noun, hints=hints)
    if err["type"] == "missing" and model is not None and loc and loc[-1] in model.model_fields:
        description = model.model_fields[loc[-1]].description
        message = f"required: {description}" if description else message
    return InputError(source, field_path(prefix, loc) or None, message)
