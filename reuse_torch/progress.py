"""One progress display per long command: named stages, one bar, one overall ETA.

A method announces its stages and their expected work up front
(``progress.plan(("pass 1", rays), ("radii", disks), ("reconstruction", rays))``),
then reports work as it goes (``progress.stage("radii")``, ``progress.update(n)``).
The bar's total is the sum of all stages' work, so tqdm's ETA is the ETA of
the whole command; the bar's label names the current stage. Units are
"work items" (rays, disks): stages of very different cost per item can be
weighted by their planned cost (``weight``).

:data:`NO_PROGRESS` is the silent default every render function takes.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class Progress:
    """A single tqdm bar over planned stages; see the module docstring."""

    description: str = ""
    enabled: bool = True
    _bar: object = field(default=None, repr=False)
    _weights: dict = field(default_factory=dict, repr=False)
    _current: str = ""

    def plan(self, *stages: tuple[str, float] | tuple[str, float, float]) -> "Progress":
        """Announce (name, work[, weight]) per stage; work * weight adds to the bar's total."""
        if not self.enabled:
            return self
        total = 0.0
        for s in stages:
            name, work, weight = (s + (1.0,))[:3]
            self._weights[name] = float(weight)
            total += float(work) * float(weight)
        from tqdm import tqdm

        if self._bar is None:
            self._bar = tqdm(total=total, desc=self.description, unit="", unit_scale=True,
                             bar_format="{desc}: {percentage:3.0f}%|{bar}| [{elapsed}<{remaining}]")
        else:
            self._bar.total += total
            self._bar.refresh()
        return self

    def stage(self, name: str) -> "Progress":
        """Label the bar with the stage now running."""
        if not self.enabled:
            return self
        self._current = name
        if self._bar is not None:
            self._bar.set_description_str(f"{self.description} [{name}]" if self.description else name)
        return self

    def update(self, work: float) -> None:
        """``work`` items of the current stage are done."""
        if self._bar is not None:
            self._bar.update(float(work) * self._weights.get(self._current, 1.0))

    def close(self, finished: bool = True) -> None:
        """End the bar; a finished job shows 100 % (the plan's work estimates are approximate)."""
        if self._bar is not None:
            if finished:
                self._bar.n = self._bar.total
                self._bar.refresh()
            self._bar.close()
            self._bar = None

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, exc_type, *exc) -> None:
        self.close(finished=exc_type is None)


#: the silent progress object (every call is a no-op; it holds no state)
NO_PROGRESS = Progress(enabled=False)


def as_progress(progress: Progress | bool | None, description: str = "") -> Progress:
    """``True`` -> a new visible :class:`Progress`; ``False``/``None`` -> :data:`NO_PROGRESS`; a Progress as is."""
    if isinstance(progress, Progress):
        return progress
    return Progress(description) if progress else NO_PROGRESS
