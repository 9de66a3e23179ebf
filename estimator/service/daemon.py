"""`estimator run`: the live shell around the Pipeline (python-can bus loop, signals, sd_notify).

Loop: `bus.recv(timeout)` -> `pipeline.on_frame(msg)`; on a receive timeout `pipeline.on_tick(now)`
with now = last frame time + monotonic seconds since it arrived - tick_margin (input time base).
Frame timestamps are python-can's (kernel receive time on socketcan = CLOCK_REALTIME); a jump of
the realtime clock (NTP stepping it at boot) shows up as a frame whose stamp disagrees with the
monotonic prediction by > CLOCK_JUMP s: the shell then re-anchors (adds an offset to all later
stamps) so the pipeline's time base stays continuous; the recording stores the corrected stamps.

Signals: SIGTERM/SIGINT -> stop transmitting, flush + close recording, exit 0 (< 1 s: recv timeouts are
capped at MAX_WAIT). SIGHUP -> reload config + calibration; on success a new Pipeline (observers
re-converge, estimates invalid meanwhile; alive counters continue); on error the old one keeps running.
Bus errors (OSError / CanError from recv) -> close, reopen with exponential backoff; the pipeline keeps
ticking meanwhile so estimates go invalid, and it resumes by itself when frames return.
"""
from __future__ import annotations

import errno
import json
import logging
import shutil
import signal
import subprocess
import threading
import time
from pathlib import Path
from typing import Callable

import can

from estimator.service.notify import Notifier, watchdog_interval
from estimator.kernel.contract import STATE_NAMES
from estimator.kernel.pipeline import Pipeline
from estimator.service.ratelog import RateLimitedLog

log = logging.getLogger("estimator.daemon")

MAX_WAIT = 0.1          # s, longest blocking recv (signal latency, watchdog, ticks)
CLOCK_JUMP = 1.0        # s, frame stamp vs monotonic prediction beyond which we re-anchor
STATUS_EVERY = 1.0      # s, sd_notify STATUS= and metrics snapshot
BACKOFF = (0.1, 0.2, 0.5, 1.0, 2.0, 5.0)


from estimator.errors import BusError  # noqa: E402


class BusSetupError(BusError):
    """Cannot open the configured bus at start (unknown interface, bad channel): one line."""


def open_bus(bus_cfg, channel: str, can_filters=None, *, virtual_preserve: bool = False) -> can.BusABC:
    kwargs: dict = {"interface": bus_cfg.interface, "channel": channel, "receive_own_messages": False}
    if can_filters is not None:
        kwargs["can_filters"] = can_filters
    if bus_cfg.fd:
        kwargs["fd"] = True
    if getattr(bus_cfg, "data_bitrate", 0):
        kwargs["data_bitrate"] = bus_cfg.data_bitrate
    kwargs.update(getattr(bus_cfg, "kwargs", None) or {})     # --bus-kwargs / [bus.kwargs] / python-can's config
    if bus_cfg.interface == "virtual" and virtual_preserve:
        kwargs["preserve_timestamps"] = True
    if bus_cfg.bitrate and bus_cfg.interface not in ("socketcan", "virtual"):
        # USB/PCI adapters take the bitrate as an open parameter (no privilege involved)
        kwargs["bitrate"] = bus_cfg.bitrate
    if bus_cfg.interface not in can.interfaces.VALID_INTERFACES:
        raise BusSetupError(f"unknown CAN interface {bus_cfg.interface!r} "
                            f"(python-can knows: {', '.join(sorted(can.interfaces.VALID_INTERFACES))})")
    try:
        return can.Bus(**kwargs)
    except (can.CanError, OSError, ValueError, ImportError, NotImplementedError) as e:
        raise BusSetupError(f"cannot open {bus_cfg.interface} channel {channel!r}: {e}") from None


def socketcan_bitrate(channel: str) -> int | None:
    """Bitrate of a SocketCAN interface via `ip -j -d link` (netlink, no privilege); None = unknown."""
    ip = shutil.which("ip")
    if not ip:
        return None
    try:
        out = subprocess.run([ip, "-j", "-d", "link", "show", "dev", channel], capture_output=True,
                             timeout=2, check=True, text=True).stdout
        info = json.loads(out)[0].get("linkinfo", {}).get("info_data", {})
        br = info.get("bittiming", {}).get("bitrate")
        return int(br) if br else None
    except (OSError, subprocess.SubprocessError, ValueError, IndexError, KeyError):
        return None


def check_bitrate(bus_cfg, channel: str) -> None:
    """Check (never set) the bitrate. socketcan: read it; mismatch/unknown -> warn or error per config."""
    if not bus_cfg.bitrate or bus_cfg.bitrate_check == "off" or bus_cfg.interface != "socketcan":
        return
    actual = socketcan_bitrate(channel)
    if actual == bus_cfg.bitrate:
        log.info("bitrate of %s is %d bit/s as configured", channel, actual)
        return
    text = (f"bitrate of {channel} is unknown (virtual interface or no `ip`), expected {bus_cfg.bitrate}"
            if actual is None else f"bitrate of {channel} is {actual} bit/s, configured {bus_cfg.bitrate}")
    if bus_cfg.bitrate_check == "error" and actual is not None:
        raise BusSetupError(text + " (bus.bitrate_check = error; the daemon never sets it: "
                            "configure the interface with systemd-networkd / ip link)")
    log.warning("%s", text)


def kernel_rx_dropped(bus_cfg, channel: str) -> int:
    """Interface receive drops from sysfs (socketcan); -1 when unknown.

    python-can 4.6.1's socketcan reader accepts exactly one ancillary message (the timestamp), so the
    per-socket SO_RXQ_OVFL counter cannot be enabled without breaking its recv; we report the
    interface's rx_dropped + rx_fifo_errors instead (docs/deploy.md)."""
    if bus_cfg.interface != "socketcan":
        return -1
    base = Path("/sys/class/net") / channel / "statistics"
    try:
        return sum(int((base / n).read_text()) for n in ("rx_dropped", "rx_fifo_errors"))
    except (OSError, ValueError):
        return -1


class Daemon:
    def __init__(self, config, calibration, codec, *, config_path=None, calibration_path=None,
                 loader: Callable | None = None, notifier: Notifier | None = None,
                 bus_factory: Callable | None = None, install_signals: bool = True,
                 clock: str = "monotonic"):
        """`loader(config_path, calibration_path) -> (config, calibration, codec)` is used on SIGHUP.

        clock="monotonic" (production): now = last frame time + monotonic time since it arrived.
        clock="frames" (demo/tests on a virtual bus carrying simulation time faster than real time):
        now = the last frame's own timestamp, no extrapolation and no jump detection."""
        if clock not in ("monotonic", "frames"):
            raise ValueError(f"clock must be 'monotonic' or 'frames', got {clock!r}")
        self.clock = clock
        self.config, self.calibration, self.codec = config, calibration, codec
        self.config_path, self.calibration_path = config_path, calibration_path
        self.loader = loader
        self.notifier = notifier or Notifier()
        self.bus_factory = bus_factory
        self.install_signals = install_signals
        self.ratelog = RateLimitedLog(log, config.logging.warn_interval)
        self.pipeline = Pipeline(config, calibration, codec, timer=time.perf_counter_ns)
        self.stop_event = threading.Event()
        self.ready = threading.Event()      # set once the bus is open (READY=1)
        self._reload = False
        self.bus: can.BusABC | None = None
        self.tx_bus: can.BusABC | None = None
        self.recorder = None
        self.metrics = None
        self.errors: dict[str, int] = {}
        self.frames_sent = 0
        self.clock_jumps = 0
        self._offset = 0.0
        self._anchor: tuple[float, float] | None = None   # (pipeline time of last frame, monotonic)
        self.reloads = 0
        self.metrics_config = config.metrics
        self._drops_seen = -1

    # ------------------------------------------------------------------------------- lifecycle
    def request_stop(self, *_a) -> None:
        self.stop_event.set()

    def request_reload(self, *_a) -> None:
        self._reload = True

    def _count(self, kind: str, text: str) -> None:
        self.errors[kind] = self.errors.get(kind, 0) + 1
        self.ratelog.warn(kind, text)

    def _filters(self):
        if not self.config.bus.receive_filters:
            return None
        return [{"can_id": i, "can_mask": 0x1FFFFFFF if i > 0x7FF else 0x7FF, "extended": i > 0x7FF}
                for i in sorted(self.pipeline.inputs.input_ids)]

    def _open(self) -> None:
        b = self.config.bus
        factory = self.bus_factory or (lambda ch, filters: open_bus(b, ch, filters))
        check_bitrate(b, b.channel)
        self.bus = factory(b.channel, self._filters())
        if b.tx_channel and b.tx_channel != b.channel and not b.listen_only:
            self.tx_bus = factory(b.tx_channel, [{"can_id": 0x1FFFFFFF, "can_mask": 0x1FFFFFFF,
                                                  "extended": True}])
        else:
            self.tx_bus = self.bus
        log.info("bus open: %s channel %s%s%s", b.interface, b.channel,
                 f", tx on {b.tx_channel}" if self.tx_bus is not self.bus else "",
                 ", listen-only" if b.listen_only else "")

    def _close_bus(self) -> None:
        for bus in {id(x): x for x in (self.tx_bus, self.bus) if x is not None}.values():
            try:
                bus.shutdown()
            except Exception:  # noqa: BLE001 - shutting down a broken bus must not raise
                pass
        self.bus = self.tx_bus = None

    def _start_extras(self) -> None:
        c = self.config
        if c.recording.enabled:
            from estimator.service.recorder import Recorder

            self.recorder = Recorder(c.recording.path, c.recording.max_bytes, c.bus.channel)
            log.info("recording to %s (rotate at %d bytes)", c.recording.path, c.recording.max_bytes)
        if c.metrics.enabled and self.metrics is None:
            from estimator.service.metrics import Metrics

            self.metrics = Metrics(c.metrics.address, c.metrics.port)

    # ---------------------------------------------------------------------------------- timing
    def _frame_time(self, msg: can.Message, mono: float) -> float:
        ts = (msg.timestamp or 0.0) + self._offset
        if self._anchor is not None and self.clock == "monotonic":
            last_t, last_mono = self._anchor
            predicted = last_t + (mono - last_mono)
            # forward: stamp ahead of any possible arrival; backward: before the last frame (a queue
            # backlog only ever lags, never goes back in time)
            if ts > predicted + CLOCK_JUMP or ts < last_t - CLOCK_JUMP:
                self._offset += predicted - ts
                self.clock_jumps += 1
                log.warning("frame clock jumped by %+.3f s against the monotonic clock; re-anchored",
                            ts - predicted)
                ts = predicted
        self._anchor = (ts, mono)
        return ts

    def _now(self, mono: float) -> float | None:
        if self._anchor is None:
            return None
        last_t, last_mono = self._anchor
        if self.clock == "frames":
            return last_t
        return last_t + (mono - last_mono) - self.config.timeouts.tick_margin

    # ---------------------------------------------------------------------------------- output
    def _send(self, frames: list[can.Message], record: bool = True) -> None:
        for m in frames:
            if record and self.recorder is not None:
                self.recorder.tx(m)
            if self.config.bus.listen_only or self.tx_bus is None:
                continue
            try:
                self.tx_bus.send(m, timeout=0.005)
                self.frames_sent += 1
            except can.CanOperationError as e:
                kind = "tx_enobufs" if getattr(e, "error_code", None) == errno.ENOBUFS else "tx_error"
                self._count(kind, f"send of 0x{m.arbitration_id:X} failed: {e}")
            except (can.CanError, OSError) as e:
                self._count("tx_error", f"send of 0x{m.arbitration_id:X} failed: {e}")

    def snapshot(self) -> dict:
        p = self.pipeline
        errors = dict(self.errors)
        errors.update({f"rx_{k}": v for k, v in p.inputs.error_counts().items()})
        errors["late_frames"] = p.stats["late_frames"]
        errors["clock_jumps"] = self.clock_jumps
        return {"frames_rx": p.stats["frames_rx"], "frames_sent": self.frames_sent,
                "frames_rejected": p.stats["frames_rejected"], "errors": errors,
                "steps": p.stats["steps"], "step_seconds": p.step_time_ns / 1e9,
                "state": STATE_NAMES[p.state], "timeout_mask": p.timeout_mask,
                "kernel_rx_dropped": kernel_rx_dropped(self.config.bus, self.config.bus.channel)}

    def _status(self) -> None:
        snap = self.snapshot()
        drops = snap["kernel_rx_dropped"]
        if drops > self._drops_seen >= 0:
            self.ratelog.warn("kernel_rx_dropped", f"{self.config.bus.channel}: the kernel dropped "
                              f"{drops - self._drops_seen} received frames (rx_dropped + rx_fifo_errors "
                              f"now {drops})")
        self._drops_seen = drops
        text = self.pipeline.status_text() + (f" kernel_drops={drops}" if drops >= 0 else "")
        self.notifier.status(text)
        if self.metrics is not None:
            self.metrics.publish(snap)
        log.debug("%s", text)

    # ---------------------------------------------------------------------------------- reload
    def _do_reload(self) -> None:
        self._reload = False
        self.notifier.reloading(time.clock_gettime_ns(time.CLOCK_MONOTONIC) // 1000)
        try:
            if self.loader is None:
                raise RuntimeError("no loader configured")
            config, calibration, codec = self.loader(self.config_path, self.calibration_path)
            new = Pipeline(config, calibration, codec, timer=time.perf_counter_ns)
        except Exception as e:  # noqa: BLE001 - any bad file: keep the old configuration running
            log.error("reload failed, keeping the running configuration: %s", e)
            self.notifier.ready(self.pipeline.status_text())
            return
        new.alive_counters = self.pipeline.alive_counters   # receivers see a continuous alive counter
        bus_changed = config.bus != self.config.bus
        rec_changed = config.recording != self.config.recording
        self.config, self.calibration, self.codec, self.pipeline = config, calibration, codec, new
        self.ratelog.interval = config.logging.warn_interval
        logging.getLogger("estimator").setLevel(config.logging.level.upper())
        if bus_changed:
            self._close_bus()               # the loop reopens it with the new [bus] settings
        elif self.bus is not None:
            try:                            # a new signal map may read other IDs
                self.bus.set_filters(self._filters())
            except (can.CanError, OSError, NotImplementedError) as e:
                log.warning("could not update the receive filters: %s", e)
        if self.recorder is not None:
            self.recorder.close()
            self.recorder = None
        if config.recording.enabled:
            from estimator.service.recorder import Recorder

            path = config.recording.path
            if not rec_changed:   # a new file per configuration, so each file replays with one config
                p = Path(path)
                path = str(p.with_name(f"{p.stem}.reload{self.reloads + 1}{p.suffix}"))
            self.recorder = Recorder(path, config.recording.max_bytes, config.bus.channel)
        if config.metrics != self.metrics_config:
            log.warning("[metrics] changes take effect at the next restart")
        self.reloads += 1
        log.info("reloaded config %s, calibration %s (observers reset)", config.source,
                 getattr(calibration, "source", "?"))
        self.notifier.ready(self.pipeline.status_text())

    # ------------------------------------------------------------------------------------ run
    def run(self) -> int:
        if self.install_signals:
            signal.signal(signal.SIGTERM, self.request_stop)
            signal.signal(signal.SIGINT, self.request_stop)
            signal.signal(signal.SIGHUP, self.request_reload)
        self._open()                       # errors here are fatal (bad config): BusSetupError
        self._start_extras()
        self.notifier.ready(self.pipeline.status_text())
        self.ready.set()
        wd = watchdog_interval()
        max_wait = min(MAX_WAIT, wd) if wd else MAX_WAIT
        last_status = last_wd = time.monotonic()
        backoff_i, reopen_at = 0, 0.0
        try:
            while not self.stop_event.is_set():
                mono = time.monotonic()
                if wd and mono - last_wd >= wd:        # only when systemd asked (WATCHDOG_USEC)
                    self.notifier.watchdog()
                    last_wd = mono
                if mono - last_status >= STATUS_EVERY:
                    self._status()
                    last_status = mono
                if self._reload:
                    self._do_reload()
                if self.bus is None:
                    self._tick(mono)
                    if mono >= reopen_at:
                        try:
                            self._open()
                            backoff_i = 0
                            log.info("bus reopened")
                        except BusSetupError as e:
                            delay = BACKOFF[min(backoff_i, len(BACKOFF) - 1)]
                            backoff_i += 1
                            reopen_at = mono + delay
                            self._count("bus_reopen", f"{e}; retry in {delay:g} s")
                    self.stop_event.wait(min(max_wait, max(0.0, reopen_at - mono)) or 0.01)
                    continue
                timeout = max_wait
                dl = self.pipeline.next_deadline()
                now = self._now(mono)
                if dl is not None and now is not None:
                    timeout = min(timeout, max(0.0, dl - now))
                try:
                    msg = self.bus.recv(timeout)
                except (can.CanError, OSError) as e:
                    self._count("bus_error", f"receive failed ({e}); reopening")
                    self._close_bus()
                    reopen_at = time.monotonic() + BACKOFF[0]
                    continue
                mono = time.monotonic()
                if msg is None:
                    self._tick(mono)
                    continue
                if msg.is_error_frame:
                    self._count("error_frame", "CAN error frame received")
                    continue
                t = self._frame_time(msg, mono)
                if t != msg.timestamp:
                    msg.timestamp = t
                rejected = self.pipeline.n_frames_rejected
                out = self.pipeline.on_frame(msg)
                if self.recorder is not None:
                    ft = self.pipeline.frame_time
                    earlier = [m for m in out if m.timestamp < ft]   # grid instants before the frame
                    for m in earlier:
                        self.recorder.tx(m)
                    self.recorder.rx(msg, ft)
                    self._send(earlier, record=False)
                    out = out[len(earlier):]
                if self.pipeline.n_frames_rejected != rejected:
                    self.ratelog.warn("rx_rejected", f"input frame 0x{msg.arbitration_id:X} rejected: "
                                      f"{self.pipeline.inputs.last_error}")
                self._send(out)
        finally:
            self._shutdown()
        return 0

    def _tick(self, mono: float) -> None:
        now = self._now(mono)
        if now is not None:
            self._send(self.pipeline.on_tick(now))

    def _shutdown(self) -> None:
        self.notifier.stopping()
        self._close_bus()
        if self.recorder is not None:
            self.recorder.close()
            self.recorder = None
        if self.metrics is not None:
            self.metrics.close()
            self.metrics = None
        self.ratelog.flush()
        log.info("stopped: %s", self.pipeline.status_text())
        self.notifier.close()
