"""`estimator monitor`: a live terminal view of the estimates on a CAN bus or in a log played back.

    run_monitor(config, setup, logs=None, speed=1.0, history=10.0) -> exit code

Shell around the pure `state.MonitorState`: a reader thread (python-can bus, or a log paced at
`speed` x real time by its stamps, 0 = as fast as possible) queues frames; the main thread feeds
them to the state and redraws the screen (rich, extra `tui`) 4 times a second; `q` (or Ctrl-C) quits.
A bus that goes quiet is shown as such ("no frame for N s") and watched on; a receive error closes
the bus and reopens it with a back-off, as the daemon does. stdout not a terminal: the log is played
to its end and one final screen is printed (bus mode needs a terminal).
"""
from __future__ import annotations

import os
import queue
import select
import sys
import threading
import time

from estimator.errors import BusError, UsageError

__all__ = ["run_monitor"]

REDRAW = 0.25       # s between screen updates
BACKOFF = (0.1, 0.5, 1.0, 2.0, 5.0)


def _source_text(config, logs, speed) -> str:
    if logs:
        pace = "as fast as possible" if speed == 0 else f"{speed:g}x real time"
        return f"log {' '.join(map(str, logs))} ({pace})"
    b = config.bus
    return f"{b.interface} channel {b.channel}"


class _Reader(threading.Thread):
    """Frames into a queue: from a bus (reopened after receive errors) or from logs, paced."""

    def __init__(self, config, logs, speed, filters):
        super().__init__(name="monitor-reader", daemon=True)
        self.config, self.logs, self.speed, self.filters = config, logs, speed, filters
        self.q: queue.Queue = queue.Queue(maxsize=100_000)
        self.stop = threading.Event()
        self.ended = False
        self.error: str | None = None
        self.last_rx = time.monotonic()
        self.bus = None

    def open(self):
        from estimator.service.daemon import BusSetupError, open_bus

        try:
            self.bus = open_bus(self.config.bus, self.config.bus.channel, self.filters)
        except BusSetupError as e:
            raise BusError(str(e)) from None

    def _put(self, msg) -> None:
        self.last_rx = time.monotonic()
        while not self.stop.is_set():
            try:
                self.q.put(msg, timeout=0.1)
                return
            except queue.Full:
                continue

    def run(self) -> None:
        try:
            self._run_logs() if self.logs else self._run_bus()
        except Exception as e:  # noqa: BLE001 - shown on the screen, never a traceback
            self.error = f"{type(e).__name__}: {e}"
        self.ended = True

    def _run_logs(self) -> None:
        from estimator.service.io import open_log

        t_first = w0 = None
        for path in self.logs:
            for m in open_log(path):
                if self.stop.is_set():
                    return
                if self.speed > 0:
                    if t_first is None:
                        t_first, w0 = m.timestamp, time.monotonic()
                    delay = w0 + (m.timestamp - t_first) / self.speed - time.monotonic()
                    if delay > 0 and self.stop.wait(delay):
                        return
                self._put(m)

    def _run_bus(self) -> None:
        import can

        from estimator.service.daemon import BusSetupError, open_bus

        k = 0
        while not self.stop.is_set():
            try:
                m = self.bus.recv(0.1)
                k = 0
            except (can.CanError, OSError) as e:
                self.error = f"receive error: {e}; reopening"
                try:
                    self.bus.shutdown()
                except Exception:  # noqa: BLE001
                    pass
                while not self.stop.wait(BACKOFF[min(k, len(BACKOFF) - 1)]):
                    k += 1
                    try:
                        self.bus = open_bus(self.config.bus, self.config.bus.channel, self.filters)
                        self.error = None
                        break
                    except BusSetupError as e2:
                        self.error = f"reopening: {e2}"
                continue
            if m is not None:
                self._put(m)

    def close(self) -> None:
        self.stop.set()
        self.join(2)
        if self.bus is not None:
            self.bus.shutdown()


class _Keys:
    """Single key presses from the terminal (cbreak mode, restored on exit)."""

    def __init__(self):
        import termios
        import tty

        self.fd = sys.stdin.fileno()
        self._old = termios.tcgetattr(self.fd)
        tty.setcbreak(self.fd)

    def poll(self, timeout: float) -> str:
        r, _w, _x = select.select([self.fd], [], [], timeout)
        return os.read(self.fd, 32).decode(errors="replace") if r else ""

    def close(self) -> None:
        import termios

        termios.tcsetattr(self.fd, termios.TCSADRAIN, self._old)


def run_monitor(config, setup, logs=None, speed: float = 1.0, history: float = 10.0) -> int:
    try:
        from rich.console import Console
        from rich.live import Live
    except ImportError:
        raise UsageError("estimator monitor needs rich: pip install 'clutch-torque-estimator[tui]'") from None
    from estimator.monitor.state import MonitorState
    from estimator.monitor.view import render

    st = MonitorState.from_setup(setup, history=history)
    tty = sys.stdout.isatty() and sys.stdin.isatty()
    if not tty and not logs:
        raise UsageError("estimator monitor on a bus needs a terminal (stdout and stdin); --log plays a log")
    filters = [{"can_id": i, "can_mask": 0x1FFFFFFF if i > 0x7FF else 0x7FF, "extended": i > 0x7FF}
               for i in st.ids_of_interest] if config.bus.receive_filters else None
    reader = _Reader(config, logs, speed, filters)
    if not logs:
        reader.open()
    source = _source_text(config, logs, speed)
    console = Console()

    def drain(limit: float) -> None:
        t_end = time.monotonic() + limit
        while time.monotonic() < t_end:
            try:
                st.feed(reader.q.get_nowait())
            except queue.Empty:
                return

    def screen():
        quiet = time.monotonic() - reader.last_rx
        src = source + (f"   [red]{reader.error}[/]" if reader.error else "")
        return render(st, src, quiet, reader.ended and reader.q.empty(), history, console.width)

    reader.start()
    if not tty:       # a log to its end, then one screen
        try:
            while not (reader.ended and reader.q.empty()):
                drain(0.5)
                time.sleep(0.01)
        finally:
            reader.close()
        console.print(screen())
        return 0
    keys = _Keys()
    try:
        with Live(screen(), console=console, screen=True, auto_refresh=False) as live:
            next_draw = 0.0
            while True:
                drain(0.05)
                if "q" in keys.poll(0.02).lower():
                    break
                now = time.monotonic()
                if now >= next_draw:
                    live.update(screen(), refresh=True)
                    next_draw = now + REDRAW
    finally:
        keys.close()
        reader.close()
    return 0
