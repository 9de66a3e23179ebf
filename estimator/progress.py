"""Progress bars for long jobs (vehicle-sim, replay, report, demo) on a terminal; silent everywhere else.

    with bar("replay", total=3600.0, unit="s of log") as b:    # total None: a spinner with elapsed time
        b.update(123.4)                                         # absolute position (thread-safe)
        b.advance(1.0)                                          # or relative
    with polled("replay", total, lambda: position()):         # a thread samples position() 10x a second
        long_call()

Shown only when stderr is a terminal, not under systemd (JOURNAL_STREAM / INVOCATION_ID set), not with
CTE_NO_PROGRESS=1, and only with `rich` installed (extra `tui`); otherwise every call is a no-op, so the
daemon's log never carries one. The bar goes to stderr and disappears when done (transient), so the
command's own one-line summary stays the last word. No estimator imports: the plant's CLI uses it too.
"""
from __future__ import annotations

import os
import sys
import threading
from contextlib import contextmanager
from typing import Callable, Iterator

__all__ = ["enabled", "bar", "polled", "NullBar"]


def enabled(stream=None) -> bool:
    """Whether progress is shown on `stream` (default stderr): a TTY, not systemd, rich importable."""
    stream = sys.stderr if stream is None else stream
    if os.environ.get("CTE_NO_PROGRESS") == "1":
        return False
    if os.environ.get("JOURNAL_STREAM") or os.environ.get("INVOCATION_ID"):
        return False
    try:
        if not stream.isatty():
            return False
    except (AttributeError, ValueError):
        return False
    try:
        import rich.progress  # noqa: F401
    except ImportError:
        return False
    return True


class NullBar:
    """The do-nothing bar (not a terminal, systemd, no rich)."""

    def update(self, completed: float, total: float | None = None) -> None:
        pass

    def advance(self, n: float = 1.0) -> None:
        pass

    def describe(self, text: str) -> None:
        pass


class _RichBar:
    def __init__(self, progress, task):
        self._p, self._t = progress, task

    def update(self, completed: float, total: float | None = None) -> None:
        if total is not None:
            self._p.update(self._t, completed=completed, total=total)
        else:
            self._p.update(self._t, completed=completed)

    def advance(self, n: float = 1.0) -> None:
        self._p.advance(self._t, n)

    def describe(self, text: str) -> None:
        self._p.update(self._t, description=text)


@contextmanager
def bar(description: str, total: float | None = None, unit: str = "", stream=None) -> Iterator:
    """A progress bar with rate and ETA (spinner + elapsed time when `total` is None)."""
    if not enabled(stream):
        yield NullBar()
        return
    from rich.console import Console
    from rich.progress import (BarColumn, Progress, SpinnerColumn, TaskProgressColumn, TextColumn,
                               TimeElapsedColumn, TimeRemainingColumn)

    console = Console(file=sys.stderr if stream is None else stream)
    cols = [SpinnerColumn(), TextColumn("[progress.description]{task.description}"), BarColumn(),
            TaskProgressColumn(),
            TextColumn("{task.completed:,.0f}" + ("/{task.total:,.0f}" if total else "") + f" {unit}"),
            TextColumn("[progress.data.speed]{task.fields[rate]}"),
            TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn()]
    with Progress(*cols, console=console, transient=True, refresh_per_second=8) as p:
        task = p.add_task(description, total=total, rate="")
        yield _RateBar(p, task, unit)


class _RateBar(_RichBar):
    """Shows the rate as `unit`/s ("x real time" for a unit of seconds of log or drive)."""

    def __init__(self, progress, task, unit: str):
        super().__init__(progress, task)
        self._unit = unit

    def _rate(self) -> None:
        speed = next(t for t in self._p.tasks if t.id == self._t).speed
        if speed:
            self._p.update(self._t, rate=(f"{speed:,.0f}x real time" if self._unit.startswith("s ")
                                          else f"{speed:,.0f} {self._unit}/s"))

    def update(self, completed: float, total: float | None = None) -> None:
        super().update(completed, total)
        self._rate()

    def advance(self, n: float = 1.0) -> None:
        super().advance(n)
        self._rate()


@contextmanager
def polled(description: str, total: float | None, position: Callable[[], float | None], unit: str = "",
           interval: float = 0.1, stream=None) -> Iterator:
    """A bar whose position a background thread reads from `position()` every `interval` s, for work
    that offers no callback (e.g. the replay engines: their pipeline's `frame_time`)."""
    with bar(description, total, unit, stream) as b:
        if isinstance(b, NullBar):
            yield b
            return
        stop = threading.Event()

        def run():
            while not stop.wait(interval):
                try:
                    x = position()
                except Exception:  # noqa: BLE001 - a progress read never breaks the work
                    x = None
                if x is not None:
                    b.update(x)

        th = threading.Thread(target=run, name="progress", daemon=True)
        th.start()
        try:
            yield b
        finally:
            stop.set()
            th.join(1.0)
