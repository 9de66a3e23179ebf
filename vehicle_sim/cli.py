"""`vehicle-sim`: run a scenario and put its frames on a CAN bus or into a log.

    vehicle-sim --list-scenarios                      # name, own duration, one line each
    vehicle-sim --scenario NAME [--profile production|paper] [--seed N] [--duration S] [-q] --log FILE [--no-truth]
    vehicle-sim --scenario NAME -i IF -c CH [-b B] [--fd] [--bus-kwargs K=V ...] [--realtime | --speed X]

`--duration` beyond the scenario's own: the scenario repeated with variation (drives.drive; `--seed`
picks the variation too). The drive is simulated, sampled, encoded and written (or sent) in pieces of
`PIECE_S` s of drive (memory: one piece), with a progress bar on a terminal (estimator.progress; none
with --quiet, through a pipe or under systemd). Frames are encoded with the one codec
(`dbc.codec.Codec`): alive counters run per message from 0 and every CRC is right. Logs: timestamps =
simulation time from 0, written as fast as possible; `.log` (or no extension) = candump `-L` format,
other extensions go to python-can's writer for that format (asc, blf, trc, csv, mf4); written beside
the name and renamed when complete (estimator.service.outputs), kept as FILE.partial when interrupted.
On a bus the frames are paced in real time (`--speed X`: X times real time, 0 = as fast as possible).
Bus flags are python-can's own (`can.cli.add_bus_arguments`); without -i/-c python-can's configuration
(CAN_INTERFACE, ~/.canrc, ...) names the bus; `--log` with a bus flag is an error (one output per run).
Exit codes: 0 ok, 2 bad arguments / unknown scenario, 3 log not writable, 4 bus cannot be opened,
130 / 143 interrupted (SIGINT / SIGTERM).
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

EXIT_OK, EXIT_USAGE, EXIT_IO, EXIT_BUS = 0, 2, 3, 4


class SimCliError(Exception):
    def __init__(self, message: str, code: int = EXIT_USAGE):
        super().__init__(message)
        self.code = code


def encoded_frames(arrays, codec, channel: str = "vcan0", counters: dict | None = None):
    """(t, arbitration_id, bytes) in send order for a sensors.BusArrays, every message's counter from 0
    — or, with ``counters`` (message -> frames sent before), continuing from there (updated in place):
    the frames of consecutive pieces of one drive.

    Returns numpy arrays (t float64, ids int64, data uint8 (n, 8)) and the per-row lengths."""
    names = list(arrays.messages)
    enc, ids, lens = [], [], []
    for n in names:
        m = arrays.messages[n]
        spec = codec.message(n)
        cols = {k: m.signals[k] for k in spec.payload_signals}
        c0 = counters.get(n, 0) if counters is not None else 0
        alive = (np.arange(len(m), dtype=np.int64) + c0) & 15
        if counters is not None:
            counters[n] = c0 + len(m)
        b = codec.encode_many(n, cols, alive)
        pad = np.zeros((len(m), 8), dtype=np.uint8)
        pad[:, :spec.length] = b[:, :8]
        enc.append(pad)
        ids.append(spec.frame_id)
        lens.append(spec.length)
    t, mi, row = arrays.merged_order()
    data = np.concatenate(enc) if enc else np.zeros((0, 8), dtype=np.uint8)
    offsets = np.cumsum([0] + [len(arrays.messages[n]) for n in names])[:-1]
    flat = offsets[mi] + row if len(names) else row
    return t, np.asarray(ids, dtype=np.int64)[mi], data[flat], np.asarray(lens)[mi]


def iter_messages(arrays, codec, channel: str = "vcan0", counters: dict | None = None):
    return _messages(encoded_frames(arrays, codec, channel, counters), channel)


def _messages(frames, channel: str):
    import can

    t, ids, data, lens = frames
    for ti, i, d, n in zip(t.tolist(), ids.tolist(), data, lens.tolist()):
        yield can.Message(timestamp=ti, arbitration_id=i, data=bytes(d[:n]), is_extended_id=i > 0x7FF,
                          channel=channel)


class LogWriter:
    """A log written frame block by frame block: candump ``-L`` text for .log (or no extension), else
    python-can's writer for the extension (asc, blf, trc, csv, mf4)."""

    def __init__(self, path, channel: str = "vcan0"):
        self.path, self.channel, self.n = Path(path), channel, 0
        self._f = self._w = None
        if self.path.suffix.lower() in (".log", ""):
            self._f = open(self.path, "w", buffering=1 << 20)
            return
        import can

        try:
            self._w = can.Logger(str(self.path))
        except ImportError as e:        # e.g. .mf4 without asammdf (python-can raises a bare NotImplemented)
            raise ValueError(f"{e} (for .mf4: pip install asammdf)") from None
        except NotImplementedError as e:
            raise ValueError(f"{str(e).splitlines()[0] if str(e) else 'format not supported'} "
                             "(for .mf4: pip install asammdf)") from None
        mdf, t0 = getattr(self._w, "_mdf", None), getattr(self._w, "_start_time", None)
        if mdf is not None and t0 is not None:
            # python-can's MF4Writer stores its start time as naive local time: readers in another time
            # zone would shift every frame; the same instant in UTC is unambiguous
            from datetime import datetime, timezone

            mdf.header.start_time = datetime.fromtimestamp(t0, timezone.utc)

    def write(self, frames) -> None:
        """One block of `encoded_frames` output, in send order."""
        t, ids, data, lens = frames
        if self._f is not None:
            ch = self.channel
            hexrows = [r.tobytes().hex().upper() for r in data]
            self._f.writelines(f"({ti:.6f}) {ch} {i:03X}#{h[:2 * n]}\n" if i <= 0x7FF else
                               f"({ti:.6f}) {ch} {i:08X}#{h[:2 * n]}\n"
                               for ti, i, h, n in zip(t.tolist(), ids.tolist(), hexrows, lens.tolist()))
        else:
            for m in _messages(frames, self.channel):
                self._w.on_message_received(m)
        self.n += len(t)

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
        elif self._w is not None:
            self._w.stop()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def write_log(arrays, codec, path, channel: str = "vcan0") -> int:
    """Write every frame to `path` (candump for .log, else python-can's writer). Returns frame count."""
    with LogWriter(path, channel) as w:
        w.write(encoded_frames(arrays, codec, channel))
    return w.n


def send_on_bus(arrays, codec, bus, speed: float = 1.0, stop=None) -> int:
    """Send every frame on `bus`, paced at `speed` x real time (0 = as fast as possible)."""
    sender = BusSender(bus, speed, stop)
    sender.send(encoded_frames(arrays, codec))
    return sender.n


class BusSender:
    """Frames sent block by block on `bus`, paced at `speed` x real time from the first block (0 = as
    fast as possible). A failed send is counted; warnings at most one a second, with the count."""

    def __init__(self, bus, speed: float = 1.0, stop=None):
        self.bus, self.speed, self.stop = bus, speed, stop
        self.channel = getattr(bus, "channel_info", "vcan0")
        self.n = self.failed = 0
        self._t0: float | None = None               # the first send: t = 0 of the drive
        self._warned = -math.inf

    def send(self, frames) -> bool:
        """Send one block of `encoded_frames` output; False once `stop` is set."""
        import can

        if self._t0 is None:
            self._t0 = time.monotonic()
        speed, t0 = self.speed, self._t0
        for m in _messages(frames, self.channel):
            if self.stop is not None and self.stop.is_set():
                return False
            if speed > 0:
                delay = t0 + m.timestamp / speed - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            try:
                self.bus.send(m, timeout=0.1)
                self.n += 1
            except can.CanError as e:
                self.failed += 1
                if time.monotonic() - self._warned >= 1.0:
                    self._warned = time.monotonic()
                    print(f"vehicle-sim: warning: send failed ({self.failed} so far): {e}", file=sys.stderr)
        return True


def scenario_of(name: str, duration: float | None, seed: int = 0):
    """The drive of `--scenario NAME [--duration S]` (drives.drive: longer than the scenario's own
    duration it is the scenario repeated with variation), one-line SimCliError when it cannot be."""
    from vehicle_sim import drives

    if name not in drives.names():
        raise SimCliError(f"unknown scenario {name!r} (vehicle-sim --list-scenarios)")
    try:
        return drives.drive(name, duration, seed)
    except (TypeError, ValueError) as e:
        raise SimCliError(f"scenario {name}: {e}") from None


def simulate_arrays(scenario: str, profile: str, seed: int, duration: float | None, truth: bool):
    """The whole drive in memory: (BusArrays, SimResult) — for short drives and tests; the CLI streams."""
    from vehicle_sim import sensors, simulate

    result = simulate(scenario_of(scenario, duration, seed))
    return sensors.bus_sample_arrays(result, profile, seed, truth=truth), result


def list_scenarios(out=None) -> None:
    """Name, own duration and one line of description of each scenario `--scenario` takes."""
    from vehicle_sim import drives

    out = sys.stdout if out is None else out
    rows = drives.catalogue()
    w = max(len(n) for n, _, _ in rows)
    for n, d, text in rows:
        print(f"{n:<{w}}  {d:>5g} s  {text}", file=out)
    print(f"\n--duration S longer than a scenario's own: the scenario, then varied repeats of it with "
          f"stretches of ordinary driving (same --seed, same drive)", file=out)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="vehicle-sim", description="DCT driveline plant: frames on a CAN "
                                 "bus or into a log")
    ap.add_argument("--list-scenarios", action="store_true")
    ap.add_argument("--scenario")
    ap.add_argument("--profile", choices=("production", "paper", "production-cmd"), default="production",
                    help="production-cmd: production + the TCU's ClutchCommand (issue 13)")
    ap.add_argument("--seed", type=int, default=0, help="sensor noise and the variation of a long drive")
    ap.add_argument("--duration", type=float, metavar="S",
                    help="drive length; longer than the scenario's own: it repeated with variation "
                         "(--list-scenarios)")
    ap.add_argument("--no-truth", action="store_true", help="leave the SimTruth* frames out")
    ap.add_argument("--log", metavar="FILE", help="write a log (candump .log, or asc/blf/trc/csv/mf4)")
    import can.cli

    can.cli.add_bus_arguments(ap, group_title="bus arguments (python-can's; instead of --log)")
    for act in ap._actions:     # an unknown interface: our one-line error (exit 4), not argparse's list
        if act.dest == "interface":
            act.choices, act.metavar = None, "INTERFACE"
            act.help = "python-can interface to send on (socketcan, virtual, pcan, ...)"
    ap.add_argument("--realtime", action="store_true", help="pace in real time (the default on a bus)")
    ap.add_argument("--speed", type=float, default=None, metavar="X",
                    help="pace at X times real time on a bus (0 = as fast as possible)")
    ap.add_argument("-q", "--quiet", action="store_true",
                    help="no progress bar and no summary line (errors are still printed)")
    return ap


def main(argv=None) -> int:
    a = build_parser().parse_args(argv)
    try:
        return _main(a)
    except SimCliError as e:
        print(f"vehicle-sim: error: {e}", file=sys.stderr)
        return e.code
    except _Interrupted as e:
        print(f"vehicle-sim: {e}", file=sys.stderr)
        return e.code
    except KeyboardInterrupt:
        return EXIT_SIGINT


EXIT_SIGINT, EXIT_SIGTERM = 130, 143        # 128 + signal number, as shells report a killed process
PIECE_S = 10.0                              # s of drive simulated, sampled and written at a time


class _Interrupted(Exception):
    def __init__(self, message: str, code: int):
        super().__init__(message)
        self.code = code


class _Term(BaseException):
    """SIGTERM, raised where the main thread is (handled like Ctrl-C)."""


def _main(a) -> int:
    if a.list_scenarios:
        list_scenarios()
        return EXIT_OK
    if not a.scenario:
        raise SimCliError("give --list-scenarios or --scenario NAME with --log FILE or --interface IF")
    bus_flags = [f for f, d in (("--interface", "interface"), ("--bitrate", "bitrate"), ("--fd", "fd"),
                                ("--data-bitrate", "data_bitrate"), ("--timing", "timing"),
                                ("--bus-kwargs", "bus_kwargs")) if getattr(a, d, None) not in (None, False)]
    if a.log and bus_flags:
        raise SimCliError(f"--log writes a file, {'/'.join(bus_flags)} is for a bus: give one of them")
    if a.duration is not None and not 0 < a.duration <= 7200:
        raise SimCliError(f"--duration must be in (0, 7200] s, got {a.duration:g}")
    speed = 1.0 if a.speed is None else a.speed
    if speed < 0:
        raise SimCliError("--speed must be >= 0")
    sc = scenario_of(a.scenario, a.duration, a.seed)
    from estimator.service.outputs import OutputError, OutputPlan

    plan = OutputPlan()
    log = None
    if a.log:
        if not Path(a.log).parent.is_dir():
            raise SimCliError(f"cannot write log {a.log}: no such directory {Path(a.log).parent}", EXIT_IO)
        try:
            log = plan.file(a.log, "log")
        except OutputError as e:
            raise SimCliError(str(e), EXIT_USAGE if e.usage else EXIT_IO) from None
    from dbc.codec import Codec

    codec = Codec()
    bus = None if log else open_bus(a)          # before the simulation: a bad bus fails fast
    channel = getattr(a, "channel", None) or "vcan0"
    t0 = time.perf_counter()
    done = [0.0]
    import signal

    def on_term(signum, frame):
        raise _Term()

    try:
        old_term = signal.signal(signal.SIGTERM, on_term)
    except ValueError:          # not the main thread (tests calling main() from a thread)
        old_term = None
    try:
        with _bar(f"vehicle-sim {sc.name}", sc.duration, a.quiet) as bar:
            if log:
                with plan.writing(log) as tmp:
                    try:
                        w = LogWriter(tmp, channel)
                    except (OSError, ValueError) as e:
                        raise SimCliError(f"cannot write log {a.log}: {e}", EXIT_IO) from None
                    with w:
                        n = _stream(sc, a, codec, w.write, bar, done)
            else:
                sender = BusSender(bus, speed)
                _stream(sc, a, codec, sender.send, bar, done)
                n = sender.n
    except (KeyboardInterrupt, _Term) as e:
        what = "SIGTERM" if isinstance(e, _Term) else "SIGINT"
        kept = (f"; what was done is kept in {', '.join(map(str, plan.partials))}" if plan.partials
                else "" if bus is not None else "; no log written")
        raise _Interrupted(f"interrupted ({what}) at {done[0]:.1f} of {sc.duration:g} s of drive{kept}",
                           EXIT_SIGTERM if what == "SIGTERM" else EXIT_SIGINT) from None
    except OSError as e:
        if plan.partials:
            raise SimCliError(f"cannot write log {a.log}: {e}; what was done is kept in "
                              f"{', '.join(map(str, plan.partials))}", EXIT_IO) from None
        raise SimCliError(f"cannot write log {a.log}: {e}", EXIT_IO) from None
    finally:
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)
        if bus is not None:
            bus.shutdown()
    if not a.quiet:
        if log:
            print(f"vehicle-sim: {sc.name}: {n} frames over {done[0]:.2f} s -> {a.log} "
                  f"({time.perf_counter() - t0:.2f} s)", file=sys.stderr)
        else:
            print(f"vehicle-sim: {sc.name}: sent {n} frames on {bus.channel_info}", file=sys.stderr)
    return EXIT_OK


def _stream(sc, a, codec, put, bar, done) -> int:
    """Simulate, sample and encode the drive piece by piece, handing each block of frames to `put`
    (memory: one piece). `done[0]`: s of drive handed over so far. Returns the frame count."""
    from vehicle_sim.bus_model import drive_pieces
    from vehicle_sim.sensors import SensorModelError
    from vehicle_sim.sim import SimError

    counters: dict[str, int] = {}
    n = 0
    try:
        for piece, arrays in drive_pieces(sc, a.profile, a.seed, truth=not a.no_truth, seconds=PIECE_S):
            frames = encoded_frames(arrays, codec, counters=counters)
            if put(frames) is False:
                break
            n += len(frames[0])
            done[0] = float(piece.t[-1])
            bar.update(done[0])
    except (SimError, SensorModelError) as e:
        raise SimCliError(f"scenario {sc.name}: {e}") from None
    return n


def _bar(description: str, total: float, quiet: bool):
    """A progress bar (s of drive, rate, ETA) on a terminal (estimator.progress: nothing without a TTY,
    under systemd, without rich, or with --quiet)."""
    from contextlib import nullcontext

    try:
        from estimator.progress import NullBar, bar
    except ImportError:     # pragma: no cover - the plant installed without the estimator
        return nullcontext(type("NullBar", (), {"update": lambda self, *a: None})())
    return nullcontext(NullBar()) if quiet else bar(description, total=total, unit="s of drive")


def open_bus(a):
    """The bus of python-can's flags in `a`; what they leave out python-can fills from its configuration
    (CAN_INTERFACE, ~/.canrc). One-line SimCliError when none is configured or it cannot open."""
    import can

    kw = {k: getattr(a, k) for k in ("interface", "channel", "fd", "data_bitrate", "timing")
          if getattr(a, k, None) not in (None, False)}
    kw.update(getattr(a, "bus_kwargs", None) or {})
    if getattr(a, "bitrate", None) and getattr(a, "interface", None) not in ("socketcan", "virtual"):
        kw["bitrate"] = a.bitrate
    try:
        return can.Bus(**kw)
    except can.CanInterfaceNotImplementedError as e:
        if not kw.get("interface") and "None" in str(e):      # python-can's config names none either
            raise SimCliError("give --log FILE, or a bus: -i/--interface IF -c/--channel CH (or python-can's "
                              "CAN_INTERFACE/CAN_CHANNEL or ~/.canrc)") from None
        raise SimCliError(f"cannot open {kw.get('interface')} channel {kw.get('channel')!r}: {e}", EXIT_BUS) from None
    except (can.CanError, OSError, ValueError, ImportError, NotImplementedError, TypeError) as e:
        raise SimCliError(f"cannot open {kw.get('interface') or 'the configured bus'} channel "
                          f"{kw.get('channel')!r}: {e}", EXIT_BUS) from None


if __name__ == "__main__":
    sys.exit(main())
