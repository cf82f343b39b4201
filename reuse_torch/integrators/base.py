"""The rendering-method plugin: :class:`Method`, its registry and :func:`register_method`.

A method is one class: a ``name``, a one-line ``summary``, one typed
parameter model ``Params`` (:class:`~reuse_torch.params.Parameters`: names,
types, defaults, bounds, descriptions), the ``rate_keys`` that name an output,
and :meth:`Method.render`. Everything else derives from these: the CLI's
flags and help (``reuse-torch render SCENE --method M --help``), the config
schema of a run group, the harness's CSV columns, file stems and warm-up.
Optional hooks: :meth:`samples_spent`, :meth:`share_key` with
:meth:`render_shared` (runs that can share work, such as one adaptive stage 1
serving several samplers), :meth:`stem`, :meth:`summary_lines`.

A new method, inside the package or in a plugin file::

    @register_method
    class Mine(Method):
        name = "mine"
        summary = "what it does, in one line"
        Params = MineParams           # a Parameters subclass
        rate_keys = ("spp",)

        def render(self, scene, tracer, seed, params, progress=NO_PROGRESS):
            ...
            return Render(layers, metadata)
"""

from __future__ import annotations

import time
from collections.abc import Hashable, Mapping, Sequence
from typing import Any, ClassVar

from ..errors import InputError
from ..film import Render
from ..params import Parameters
from ..progress import NO_PROGRESS, Progress
from ..registry import Registry

#: every registered method by name (entry-point group ``reuse_torch.methods``)
METHODS: Registry[type["Method"]] = Registry("method", "reuse_torch.methods")


class Method:
    """A rendering method; see the module docstring. Instances hold no state."""

    name: ClassVar[str] = ""
    summary: ClassVar[str] = ""
    Params: ClassVar[type[Parameters]] = Parameters
    #: parameters that name an output (file stems, the CSV's rate columns)
    rate_keys: ClassVar[tuple[str, ...]] = ()
    #: parameter overrides that make a render tiny (warm-up of compiled kernels before timing)
    preview: ClassVar[Mapping[str, Any]] = {}

    # -- parameters ---------------------------------------------------------------------------
    def params(self, values: Mapping[str, Any] | Parameters | None = None, /, **overrides: Any) -> Parameters:
        """Validated parameters from a mapping and/or keywords (defaults fill the rest); InputError if bad."""
        if isinstance(values, Parameters) and not overrides:
            return values
        base = values.as_dict() if isinstance(values, Parameters) else dict(values or {})
        return self.Params.parse({**base, **overrides}, what=f"method {self.name}")

    def check_inputs(self, params: Parameters) -> None:
        """Checks that need more than one parameter's model (raise :class:`InputError` naming the field).

        Called by the CLI and the config loader before anything renders.
        """

    # -- rendering ----------------------------------------------------------------------------
    def render(self, scene, tracer, seed: int, params: Parameters, progress: Progress = NO_PROGRESS) -> Render:
        """One image of ``scene`` with ``params`` and ``seed`` (bit-identical for the same inputs)."""
        raise NotImplementedError

    def share_key(self, params: Parameters) -> Hashable | None:
        """Runs (of one seed) whose keys are equal and not None are rendered together by :meth:`render_shared`."""
        return None

    def render_shared(self, scene, tracer, seed: int, params: Sequence[Parameters],
                      progress: Progress = NO_PROGRESS) -> list[Render | Exception]:
        """Render several parameter sets of one seed; a failed one is its exception, not a raise.

        Each render's metadata gets ``wall_s``, the wall time charged to it.
        The default renders them one after the other; methods that can share
        work between them (their :meth:`share_key` s agree) override this.
        """
        out: list[Render | Exception] = []
        for p in params:
            t0 = time.perf_counter()
            try:
                r = self.render(scene, tracer, seed, p, progress)
                r.metadata["wall_s"] = time.perf_counter() - t0
                out.append(r)
            except Exception as e:  # noqa: BLE001  (reported per run by the caller)
                out.append(e)
        return out

    def samples_spent(self, params: Parameters, metadata: Mapping[str, Any], num_pixels: int) -> int | None:
        """Indirect (or camera) samples a run spent, for time/samples-against-error plots."""
        v = metadata.get("samples_spent")
        return None if v is None else int(v)

    def estimate_memory(self, params: Parameters, num_pixels: int) -> int:
        """Peak bytes a render of ``num_pixels`` pixels needs (coarse; 0: unknown). See :mod:`reuse_torch.resources`."""
        return 0

    def unused(self, params: Parameters) -> dict[str, str]:
        """{parameter: why} of the parameters that have no effect with these values (``gather_rays`` without
        recursive filtering). The CLI refuses such a flag when it is given; a config sweep may hold them."""
        return {}

    def estimate_rays(self, params: Parameters, num_pixels: int) -> float:
        """Rays (camera paths, samples, reconstruction rays) a render of ``num_pixels`` traces (coarse; 0: unknown)."""
        return 0.0

    def preview_params(self, params: Parameters) -> Parameters:
        """``params`` with :attr:`preview` applied: the same kernels, a tiny amount of work."""
        return self.params(params.as_dict() | dict(self.preview)) if self.preview else params

    # -- naming and reporting -------------------------------------------------------------------
    def stem(self, params: Parameters) -> str:
        """The part of an output file name that says which rates made it (default ``key<value>_...``)."""
        d = params.as_dict()
        return "_".join(f"{k}{_compact(d[k])}" for k in self.rate_keys if k in d) or "default"

    def summary_lines(self, render: Render) -> list[str]:
        """Extra lines for the CLI's summary of a finished render (counters worth a glance)."""
        return []


def _compact(v: Any) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def _check_method(cls: type) -> None:
    if not (isinstance(cls, type) and issubclass(cls, Method)) or not cls.name:
        raise TypeError(f"register_method: {cls!r} is not a Method subclass with a name")
    if not (isinstance(cls.Params, type) and issubclass(cls.Params, Parameters)):
        raise TypeError(f"register_method: {cls.__name__}.Params must be a reuse_torch.params.Parameters subclass")
    unknown = sorted(set(cls.rate_keys) - set(cls.Params.field_names()))
    if unknown:
        raise TypeError(f"register_method: {cls.__name__}.rate_keys names unknown parameters {unknown}")


#: class decorator: register a :class:`Method` subclass under its ``name``
register_method = METHODS.decorator(lambda cls: cls.name, _check_method)


def get_method(name: str, field: str = "method") -> Method:
    """The method registered as ``name`` (an instance); :class:`InputError` listing the known ones."""
    if isinstance(name, Method):
        return name
    return METHODS.get_or_fail(name, field)()


def method_names() -> list[str]:
    return list(METHODS)


__all__ = ["METHODS", "Method", "InputError", "get_method", "method_names", "register_method"]
