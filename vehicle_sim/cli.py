"""`vehicle-sim`: run a scenario and put its frames on a CAN bus or into a log.

    vehicle-sim --list-scenarios
    vehicle-sim --scenario NAME [--profile production|paper] [--seed N] [--duration S] --log FILE [--no-truth]
    vehicle-sim --scenario NAME -i IF -c CH [-b B] [--fd] [--bus-kwargs K=V ...] [--realtime | --speed X]

Frames are encoded with the one codec (`dbc.codec.Codec`): alive counters run per message from 0 and
every CRC is right. Logs: timestamps = simulation time from 0, written as fast as possible; `.log`
(or no extension) = candump `-L` format, other extensions go to python-can's writer for that format
(asc, blf, trc, csv, mf4). On a bus the frames are paced in real time (`--speed X`: X times real time,
0 = as fast as possible). Bus flags are python-can's own (`can.cli.add_bus_arguments`); without -i/-c
python-can's configuration (CAN_INTERFACE, ~/.canrc, ...) names the bus; `--log` with a bus flag is an
error (one output per run). Exit codes: 0 ok, 2 bad arguments / unknown scenario, 3 log not writable,
4 bus cannot be opened.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

EXIT_OK, EXIT_USAGE, EXIT_IO, EXIT_BUS = 0, 2, 3, 4


class SimCliError(Exception):
    def __init__(self, message: str, code: int = EXIT_USAGE):
        super().__init__(message)
        self.code = code


def encoded_frames(arrays, codec, channel: str = "vcan0"):
    """(t, arbitration_id, bytes) in send order for a sensors.BusArrays, every message's counter from 0.

    Returns numpy arrays (t float64, ids int64, data uint8 (n, 8)) and the per-row lengths."""
    names = list(arrays.messages)
    enc, ids, lens = [], [], []
    for n in names:
        m = arrays.messages[n]
        spec = codec.message(n)
        cols = {k: m.signals[k] for k in spec.payload_signals}
        counters = np.arange(len(m), dtype=np.int64) & 15
        b = codec.encode_many(n, cols, counters)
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


def iter_messages(arrays, codec, channel: str = "vcan0"):
    import can

    t, ids, data, lens = encoded_frames(arrays, codec, channel)
    for ti, i, d, n in zip(t.tolist(), ids.tolist(), data, lens.tolist()):
        yield can.Message(timestamp=ti, arbitration_id=i, data=bytes(d[:n]), is_extended_id=i > 0x7FF,
                          channel=channel)


def write_log(arrays, codec, path, channel: str = "vcan0") -> int:
    """Write every frame to `path` (candump for .log, else python-can's writer). Returns frame count."""
    p = Path(path)
    if p.suffix.lower() in (".log", ""):
        t, ids, data, lens = encoded_frames(arrays, codec, channel)
        hexrows = [r.tobytes().hex().upper() for r in data]
        with open(p, "w", buffering=1 << 20) as f:
            f.writelines(f"({ti:.6f}) {channel} {i:03X}#{h[:2 * n]}\n" if i <= 0x7FF else
                         f"({ti:.6f}) {channel} {i:08X}#{h[:2 * n]}\n"
                         for ti, i, h, n in zip(t.tolist(), ids.tolist(), hexrows, lens.tolist()))
        return len(t)
    import can

    try:
        w = can.Logger(str(p))
    except ImportError as e:        # e.g. .mf4 without asammdf (python-can raises a bare NotImplemented)
        raise ValueError(f"{e} (for .mf4: pip install asammdf)") from None
    except NotImplementedError as e:
        raise ValueError(f"{str(e).splitlines()[0] if str(e) else 'format not supported'} "
                         "(for .mf4: pip install asammdf)") from None
    mdf, t0 = getattr(w, "_mdf", None), getattr(w, "_start_time", None)
    if mdf is not None and t0 is not None:
        # python-can's MF4Writer stores its start time as naive local time: readers in another time zone
        # would shift every frame; the same instant in UTC is unambiguous
        from datetime import datetime, timezone

        mdf.header.start_time = datetime.fromtimestamp(t0, timezone.utc)
    n = 0
    try:
        for m in iter_messages(arrays, codec, channel):
            w.on_message_received(m)
            n += 1
    finally:
        w.stop()
    return n


def send_on_bus(arrays, codec, bus, speed: float = 1.0, stop=None) -> int:
    """Send every frame on `bus`, paced at `speed` x real time (0 = as fast as possible)."""
    import can

    n = 0
    t0 = time.monotonic()
    for m in iter_messages(arrays, codec, getattr(bus, "channel_info", "vcan0")):
        if stop is not None and stop.is_set():
            break
        if speed > 0:
            delay = t0 + m.timestamp / speed - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        try:
            bus.send(m, timeout=0.1)
            n += 1
        except can.CanError as e:
            print(f"vehicle-sim: warning: send failed: {e}", file=sys.stderr)
    return n


def simulate_arrays(scenario: str, profile: str, seed: int, duration: float | None, truth: bool):
    from vehicle_sim import scenarios, sensors, simulate

    if scenario not in scenarios.names():
        raise SimCliError(f"unknown scenario {scenario!r} (vehicle-sim --list-scenarios)")
    kw = {"duration": duration} if duration is not None else {}
    try:
        sc = scenarios.get(scenario, **kw)
    except (TypeError, ValueError) as e:
        raise SimCliError(f"scenario {scenario}: {e}") from None
    result = simulate(sc)
    return sensors.bus_sample_arrays(result, profile, seed, truth=truth), result


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="vehicle-sim", description="DCT driveline plant: frames on a CAN "
                                 "bus or into a log")
    ap.add_argument("--list-scenarios", action="store_true")
    ap.add_argument("--scenario")
    ap.add_argument("--profile", choices=("production", "paper"), default="production")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=float, metavar="S")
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
    return ap


def main(argv=None) -> int:
    a = build_parser().parse_args(argv)
    try:
        return _main(a)
    except SimCliError as e:
        print(f"vehicle-sim: error: {e}", file=sys.stderr)
        return e.code
    except KeyboardInterrupt:
        return 130


def _main(a) -> int:
    if a.list_scenarios:
        from vehicle_sim import scenarios

        for n in scenarios.names():
            print(n)
        return EXIT_OK
    if not a.scenario:
        raise SimCliError("give --list-scenarios or --scenario NAME with --log FILE or --interface IF")
    bus_flags = [f for f, d in (("--interface", "interface"), ("--bitrate", "bitrate"), ("--fd", "fd"),
                                ("--data-bitrate", "data_bitrate"), ("--timing", "timing"),
                                ("--bus-kwargs", "bus_kwargs")) if getattr(a, d, None) not in (None, False)]
    if a.log and bus_flags:
        raise SimCliError(f"--log writes a file, {'/'.join(bus_flags)} is for a bus: give one of them")
    if a.duration is not None and not 0 < a.duration <= 36000:
        raise SimCliError(f"--duration must be in (0, 36000] s, got {a.duration:g}")
    speed = 1.0 if a.speed is None else a.speed
    if speed < 0:
        raise SimCliError("--speed must be >= 0")
    if a.log:
        p = Path(a.log)
        if not p.parent.is_dir():
            raise SimCliError(f"cannot write log {a.log}: no such directory {p.parent}", EXIT_IO)
    from dbc.codec import Codec

    codec = Codec()
    bus = None if a.log else open_bus(a)          # before the simulation: a bad bus fails fast
    t0 = time.perf_counter()
    try:
        with _stage(f"vehicle-sim: simulating {a.scenario}"):
            arrays, result = simulate_arrays(a.scenario, a.profile, a.seed, a.duration, not a.no_truth)
        channel = getattr(a, "channel", None) or "vcan0"
        if a.log:
            try:
                with _stage(f"vehicle-sim: writing {a.log}"):
                    n = write_log(arrays, codec, a.log, channel)
            except (OSError, ValueError) as e:
                raise SimCliError(f"cannot write log {a.log}: {e}", EXIT_IO) from None
            dur = float(result.t[-1]) if len(result.t) else 0.0
            print(f"vehicle-sim: {a.scenario}: {n} frames over {dur:.2f} s -> {a.log} "
                  f"({time.perf_counter() - t0:.2f} s)", file=sys.stderr)
            return EXIT_OK
        n = send_on_bus(arrays, codec, bus, speed)
    finally:
        if bus is not None:
            bus.shutdown()
    print(f"vehicle-sim: {a.scenario}: sent {n} frames on {bus.channel_info}", file=sys.stderr)
    return EXIT_OK


def _stage(text: str):
    """A spinner with the elapsed time on a terminal (estimator.progress; nothing without rich/a TTY)."""
    try:
        from estimator.progress import bar
    except ImportError:     # pragma: no cover - the plant installed without the estimator
        from contextlib import nullcontext

        return nullcontext()
    return bar(text)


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
