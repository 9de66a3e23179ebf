"""`estimator run`: the live shell around the Pipeline (python-can bus loop, signals, sd_notify).

Loop: `bus.recv(timeout)` -> `pipeline.on_frame(msg)`; on a receive timeout `pipeline.on_tick(now)`
with now = last frame time + monotonic seconds since it arrived - tick_margin (input time base).
Interface `socketcan` reads through our raw CAN socket (estimator.service.canrx: kernel receive stamp,
kernel filters, a receive queue sized from the input rates, the socket's overflow count); every other
interface through python-can. Frame timestamps are the bus's (kernel receive time on socketcan =
CLOCK_REALTIME); a jump of the realtime clock (NTP stepping it at boot) shows up as a frame stamped
before the last one by > CLOCK_JUMP s, or later than it can have arrived by > CLOCK_JUMP s: the shell
then re-anchors (adds an offset to all later stamps) so the pipeline's time base stays continuous; the
recording stores the corrected stamps.

Lost frames (docs/service.md, "Frames lost on a slow CPU"): the socket's overflow count (frames the
kernel dropped, queue full) and our own load shedding (a frame read more than bus.max_lag after it
arrived -> drain the queue, keep the newest frame of each input: estimator.service.shedding) are counted
(STATUS, metrics, RxDropCount on the status frame, a rate-limited warning) and told to the pipeline
(`note_lost`) before the next frame, so their counter gaps are not counted as the senders' errors.

Signals: SIGTERM/SIGINT -> stop transmitting, flush + close recording, exit 0 (< 1 s: recv timeouts are
capped at MAX_WAIT). SIGHUP -> reload config + calibration; on success a new Pipeline (observers
re-converge, estimates invalid meanwhile; alive counters continue); on error the old one keeps running.
Bus errors (OSError / CanError from recv) -> close, reopen with exponential backoff; the pipeline keeps
ticking meanwhile so estimates go invalid, and it resumes by itself when frames return.

Bus input never stops the daemon: an unexpected exception while processing one frame or tick (a bug the
input triggered) is counted (`internal_error`: metrics, the `stopped:` line), logged in one rate-limited
line (the traceback at debug level), the observers restart (estimates invalid until they re-converge)
and the loop goes on. Implausible inputs (estimator/kernel/plausibility.py) are logged rate-limited too.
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
from estimator.service import secoc
from estimator.service.shedding import BacklogMeter, shed

log = logging.getLogger("estimator.daemon")

MAX_WAIT = 0.1          # s, longest blocking recv (signal latency, watchdog, ticks)
CLOCK_JUMP = 1.0        # s, frame stamp vs monotonic prediction beyond which we re-anchor
STATUS_EVERY = 1.0      # s, sd_notify STATUS= and metrics snapshot
BACKOFF = (0.1, 0.2, 0.5, 1.0, 2.0, 5.0)
DRAIN_MAX = 20000       # frames read at most in one shedding drain (a foreign flood cannot pin us there)
DEFAULT_RATE = 100.0    # frames/s assumed for an input message without a cycle time (receive queue size)


from estimator.errors import BusError  # noqa: E402


class BusSetupError(BusError):
    """Cannot open the configured bus at start (unknown interface, bad channel): one line."""


def open_bus(bus_cfg, channel: str, can_filters=None, *, virtual_preserve: bool = False,
             rcvbuf: int = 0) -> can.BusABC:
    """The configured bus; `socketcan` is our raw CAN socket (receive queue of >= `rcvbuf` bytes)."""
    if bus_cfg.interface == "socketcan":
        from estimator.service.canrx import RawCanBus

        try:
            return RawCanBus(channel, can_filters, fd=bus_cfg.fd, rcvbuf=rcvbuf)
        except OSError as e:
            raise BusSetupError(f"cannot open socketcan channel {channel!r}: {e.strerror or e}") from None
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
    """Interface receive drops from sysfs (socketcan: the driver's rx_dropped + rx_fifo_errors); -1 when
    unknown. Drops at our own socket are the bus's `overflows` (SO_RXQ_OVFL), counted apart."""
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
        self.signer = secoc.signer_for(config, self.pipeline.tx_ids)     # authenticated outputs (option)
        if self.signer is not None:
            log.info("secoc: an EstimatorAuth frame (0x%X) after each of ours, freshness from %d",
                     config.secoc.auth_id, self.signer.fv)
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
        # receive path: frames read from the bus; lost at the socket (kernel queue overflow) and shed by us
        self.rx_read = self.rx_overflow = self.rx_shed = self.rx_shed_other = self.sheds = 0
        self.shed_by_message: dict[str, int] = {}
        self.lag_max = 0.0                  # s, largest queue delay since the last status
        self._meter = BacklogMeter()
        self._bus_overflows = 0             # the open bus's overflow count at the last frame
        self._lost_unknown = 0              # overflow not yet told to the pipeline

    @property
    def rx_dropped(self) -> int:
        """Input frames lost in our receive path (RxDropCount): socket queue overflow + shed."""
        return self.rx_overflow + self.rx_shed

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

    def _rx_rate(self) -> float:
        """Input frames per second the configuration expects (DBC cycle times)."""
        cycles = [self.codec.message(i).cycle_time for i in self.pipeline.inputs.input_ids]
        return sum(1.0 / ct if ct else DEFAULT_RATE for ct in cycles)

    def _open(self) -> None:
        b = self.config.bus
        if self.bus_factory is None:
            from estimator.service.canrx import rx_buffer_bytes

            rcvbuf = rx_buffer_bytes(self._rx_rate())
            factory = lambda ch, filters: open_bus(b, ch, filters, rcvbuf=rcvbuf)  # noqa: E731
        else:
            factory = self.bus_factory
        check_bitrate(b, b.channel)
        self.bus = factory(b.channel, self._filters())
        self._bus_overflows = getattr(self.bus, "overflows", 0)
        if getattr(self.bus, "stamp_clock", None) == "realtime":     # our socket: kernel CLOCK_REALTIME
            mono = time.monotonic()
            self._meter.reset(floor=mono - time.time() - self._offset, mono=mono)
        else:
            self._meter.reset()
        if b.tx_channel and b.tx_channel != b.channel and not b.listen_only:
            self.tx_bus = factory(b.tx_channel, [{"can_id": 0x1FFFFFFF, "can_mask": 0x1FFFFFFF,
                                                  "extended": True}])
        else:
            self.tx_bus = self.bus
        rcvbuf = getattr(self.bus, "rcvbuf", None)
        log.info("bus open: %s channel %s%s%s%s", b.interface, b.channel,
                 f", tx on {b.tx_channel}" if self.tx_bus is not self.bus else "",
                 ", listen-only" if b.listen_only else "",
                 f", receive queue {rcvbuf} bytes" if rcvbuf else "")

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
    def _jumped(self, ts: float, mono: float) -> bool:
        """The frame clock jumped: a stamp before the last frame's (a backlog only ever lags, never goes
        back in time) or after any possible arrival (mono - stamp below its floor) by > CLOCK_JUMP."""
        if self._anchor is None or self.clock != "monotonic":
            return False
        return ts < self._anchor[0] - CLOCK_JUMP or self._meter.ahead(ts, mono) > CLOCK_JUMP

    def _frame_time(self, msg: can.Message, mono: float) -> float:
        ts = (msg.timestamp or 0.0) + self._offset
        if self._jumped(ts, mono):
            last_t, last_mono = self._anchor
            predicted = last_t + (mono - last_mono)
            self._offset += predicted - ts
            self.clock_jumps += 1
            log.warning("frame clock jumped by %+.3f s against the monotonic clock; re-anchored",
                        ts - predicted)
            ts = predicted
            self._meter.reset()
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
                "frames_read": self.rx_read, "rx_dropped": {"overflow": self.rx_overflow, "shed": self.rx_shed,
                                                            "shed_other": self.rx_shed_other},
                "shed_by_message": dict(self.shed_by_message), "sheds": self.sheds, "lag_max": self.lag_max,
                "kernel_rx_dropped": kernel_rx_dropped(self.config.bus, self.config.bus.channel)}

    def status_text(self) -> str:
        """The pipeline's status + the receive path: read = frames read from the bus, overflow = lost at
        the socket (queue full), shed = input frames we dropped (read = rx + shed + error frames), lag = the
        longest a frame waited in the queue since the last status (s)."""
        return (f"{self.pipeline.status_text()} read={self.rx_read} overflow={self.rx_overflow} "
                f"shed={self.rx_shed} lag={self.lag_max:.3f}")

    def _status(self) -> None:
        snap = self.snapshot()
        drops = snap["kernel_rx_dropped"]
        if drops > self._drops_seen >= 0:
            self.ratelog.warn("kernel_rx_dropped", f"{self.config.bus.channel}: the kernel dropped "
                              f"{drops - self._drops_seen} received frames (rx_dropped + rx_fifo_errors "
                              f"now {drops})")
        self._drops_seen = drops
        text = self.status_text() + (f" kernel_drops={drops}" if drops >= 0 else "")
        self.notifier.status(text)
        if self.metrics is not None:
            self.metrics.publish(snap)
        log.debug("%s", text)
        self.lag_max = 0.0

    # ------------------------------------------------------------------------------ receive path
    def _overflowed(self) -> None:
        """Count what the kernel dropped at our socket up to the frame just read (SO_RXQ_OVFL)."""
        n = getattr(self.bus, "overflows", None)
        if n is None or n == self._bus_overflows:
            return
        lost = n - self._bus_overflows
        self._bus_overflows = n
        self.rx_overflow += lost
        self._lost_unknown += lost
        self._set_rx_dropped()
        self.ratelog.warn("rx_overflow", f"{self.config.bus.channel}: receive queue full, the kernel dropped "
                          f"{lost} frames ({self.rx_overflow} since start; the process falls behind: "
                          f"docs/service.md)")

    def _note_lost(self, n: int, arbitration_id: int | None = None) -> None:
        """Tell the pipeline's receive checks that a counter gap is ours (Pipeline.note_lost, docs/dbc.md)."""
        self.pipeline.note_lost(n, arbitration_id)

    def _set_rx_dropped(self) -> None:
        """RxDropCount on the status frame (Pipeline.rx_dropped)."""
        self.pipeline.rx_dropped = self.rx_dropped

    def _received(self, msg: can.Message, mono: float) -> list[can.Message]:
        """The frames to process for one frame read: it alone, or, when it waited longer than
        bus.max_lag, the newest frame of each input among the queued frames up to the first one that
        waited less than max_lag / 2 (the rest counted as shed)."""
        self.rx_read += 1
        self._overflowed()
        batch = [msg]
        ts = (msg.timestamp or 0.0) + self._offset
        if self.clock == "monotonic" and not msg.is_error_frame and not self._jumped(ts, mono):
            lag = self._meter.lag(ts, mono)
            self.lag_max = max(self.lag_max, lag)
            if 0 < self.config.bus.max_lag < lag:
                batch = self._shed(msg, lag)
        if self._lost_unknown:
            self._note_lost(self._lost_unknown)             # of unknown inputs: all resynchronise
            self._lost_unknown = 0
        return batch

    def _shed(self, first: can.Message, lag: float) -> list[can.Message]:
        frames = [first]
        fresh = self.config.bus.max_lag / 2
        while len(frames) < DRAIN_MAX:
            try:
                m = self.bus.recv(0)
            except (can.CanError, OSError):     # the main loop's next recv meets it again and reopens
                break
            if m is None:
                break
            self.rx_read += 1
            self._overflowed()
            frames.append(m)
            # caught up: the rest of the queue is fresh (on a CPU that reads hardly faster than frames
            # arrive, draining to the very end would take as long as the traffic lasts)
            if not m.is_error_frame and self._meter.lag((m.timestamp or 0.0) + self._offset,
                                                        time.monotonic()) <= fresh:
                break
        p = self.pipeline
        res = shed(frames, {(i, p.inputs.extended[i]) for i in p.inputs.input_ids})
        for (aid, _ext), n in res.lost.items():
            self._note_lost(n, aid)
            name = self.codec.message(aid).name
            self.shed_by_message[name] = self.shed_by_message.get(name, 0) + n
        n = sum(res.lost.values())
        self.rx_shed += n
        self.rx_shed_other += res.other
        self.sheds += 1
        self._set_rx_dropped()
        self.ratelog.warn("rx_shed", f"{self.config.bus.channel}: {lag:.3f} s behind: shed {n} of {len(frames)} "
                          f"queued frames, kept the newest of each input ({self.rx_shed} shed since start)")
        return res.kept

    # ---------------------------------------------------------------------------------- reload
    def _do_reload(self) -> None:
        self._reload = False
        self.notifier.reloading(time.clock_gettime_ns(time.CLOCK_MONOTONIC) // 1000)
        try:
            if self.loader is None:
                raise RuntimeError("no loader configured")
            config, calibration, codec = self.loader(self.config_path, self.calibration_path)
            new = Pipeline(config, calibration, codec, timer=time.perf_counter_ns)
            signer = secoc.signer_for(config, new.tx_ids, previous=self.signer)
        except Exception as e:  # noqa: BLE001 - any bad file: keep the old configuration running
            log.error("reload failed, keeping the running configuration: %s", e)
            self.notifier.ready(self.pipeline.status_text())
            return
        new.alive_counters = self.pipeline.alive_counters   # receivers see a continuous alive counter
        new.rx_dropped = self.rx_dropped
        bus_changed = config.bus != self.config.bus
        rec_changed = config.recording != self.config.recording
        self.config, self.calibration, self.codec, self.pipeline = config, calibration, codec, new
        self.signer = signer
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
                    self._overflowed()          # the bus counts, on an empty queue, what it lost last
                    self._tick(mono)
                    continue
                batch = self._received(msg, mono)
                if len(batch) != 1 or batch[0] is not msg:
                    mono = time.monotonic()         # read during the drain: none arrived after this
                for m in batch:
                    self._guarded(self._process, m, mono)
        finally:
            self._shutdown()
        return 0

    def _guarded(self, fn, msg: can.Message | None, mono: float) -> None:
        """fn(msg, mono) or fn(mono): one frame's or tick's processing. An unexpected exception is counted
        and logged (one rate-limited line), the observers restart, and the daemon goes on."""
        try:
            if msg is None:
                fn(mono)
            else:
                fn(msg, mono)
        except Exception as e:  # noqa: BLE001 - bus input must never stop the daemon
            what = f"frame 0x{msg.arbitration_id:X}" if msg is not None else "a tick"
            self._count("internal_error", f"internal error while processing {what}: {type(e).__name__}: {e} "
                        f"({self.errors.get('internal_error', 0) + 1} since start; observers reset, running on)")
            log.debug("internal error while processing %s", what, exc_info=True)
            try:
                self.pipeline.reset_observers()
            except Exception:  # noqa: BLE001 - the next frame's processing meets (and counts) it again
                pass

    def _process(self, msg: can.Message, mono: float) -> None:
        if msg.is_error_frame:
            self._count("error_frame", "CAN error frame received")
            return
        t = self._frame_time(msg, mono)
        if t != msg.timestamp:
            msg.timestamp = t
        rejected = self.pipeline.n_frames_rejected
        plaus = self.pipeline.inputs.plaus
        events = plaus.n_events
        out = self.pipeline.on_frame(msg)
        if self.signer is not None:
            out = self.signer.messages(out)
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
        if plaus.n_events != events:
            self.ratelog.warn("implausible", f"implausible input: {plaus.last_text}, treated as stale "
                              f"(since start: {plaus.totals()})")
        self._send(out)

    def _tick(self, mono: float) -> None:
        self._guarded(self._tick_now, None, mono)

    def _tick_now(self, mono: float) -> None:
        now = self._now(mono)
        if now is not None:
            out = self.pipeline.on_tick(now)
            self._send(self.signer.messages(out) if self.signer is not None and out else out)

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
        n = self.errors.get("internal_error", 0)
        log.info("stopped: %s%s", self.status_text(), f" internal_errors={n}" if n else "")
        self.notifier.close()
