"""Service speed, measured side by side in one run (issue 4 "Checks"):

1. latency, event mode: a sim node sends a plant run paced in real time on a python-can virtual bus,
   the real daemon (`every_input`) receives and broadcasts; latency = wall time at the hand-off of
   the estimate to `bus.send` minus the input frame's receive timestamp (the estimate is stamped
   with it). Median / p99 / max.
2. CPU per input frame and per observer step: process time of a replay over the frames, and of the
   core alone fed the same measurements; plus instructions from valgrind --tool=callgrind
   (deterministic) on a short log: (full replay - reading the log) / frames, core-only / steps.
3. replay throughput per variant (frames/s, x real time) of a production-rate drive (the city-cycle
   scenario repeated to --minutes of log; --hour = 60) vs a naive loop over the same log:
   python-can's LogReader + cantools `decode_message` per frame (no checks, no observers).

    .venv/bin/python benchmarks/bench_service.py [--minutes 5 | --hour] [--no-callgrind | --callgrind-all]
                                                 [--latency-s 5] [--variants paper,improved,kalman]

Goals: latency p99 <= 0.5 ms; improved replay of an hour >= 500x real time; >= 5x the naive loop.
"""
from __future__ import annotations

import argparse
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import can  # noqa: E402

from dbc.codec import Codec  # noqa: E402

VARIANTS = ("paper", "improved", "kalman")


# ----------------------------------------------------------------------------------------- helpers
def make_log(path: Path, minutes: float, scenario: str = "city-cycle", profile: str = "production") -> float:
    """A production-rate drive: `scenario` repeated (different sensor seeds) to `minutes` of log."""
    from vehicle_sim import scenarios, sensors, simulate
    from vehicle_sim.cli import encoded_frames

    codec = Codec()
    res = simulate(scenarios.get(scenario))
    dur = float(res.t[-1])
    reps = max(1, round(minutes * 60 / dur))
    counters: dict[int, int] = {}
    with open(path, "w", buffering=1 << 20) as f:
        for r in range(reps):
            arr = sensors.bus_sample_arrays(res, profile, seed=r, truth=False)
            t, ids, data, lens = encoded_frames(arr, codec)
            off = r * dur
            for ti, i, d, n in zip(t.tolist(), ids.tolist(), data, lens.tolist()):
                # re-encode the alive counter + CRC so the seams carry no counter jumps
                c = counters.get(i, 0)
                counters[i] = (c + 1) & 15
                spec = codec.message(i)
                b = bytearray(d[:n].tobytes())
                b[1] = (b[1] & 0xF0) | c
                b[0] = spec.e2e.crc(b) if spec.e2e is not None else b[0]
                f.write(f"({ti + off:.6f}) vcan0 {i:03X}#{b.hex().upper()}\n")
    return reps * dur


def replay_once(log: Path, variant: str, out: Path | None = None, engine: str = "python"):
    from estimator.service.pipeline import Pipeline
    from estimator.service.replay import run_replay
    from estimator.service.setup import load_setup

    s = load_setup(None, {"estimator": {"variant": variant}})
    p = Pipeline(s.config, s.calibration, s.codec, out_codec=s.out_codec)
    t0, c0 = time.perf_counter(), time.process_time()
    res = run_replay([log], p, out_path=out, collect=False, engine=engine)
    return res, time.perf_counter() - t0, time.process_time() - c0, p


def naive_loop(log: Path):
    import cantools

    db = cantools.database.load_file(str(ROOT / "dbc" / "clutch_torque.dbc"))
    n = 0
    t0 = time.perf_counter()
    for m in can.LogReader(str(log)):
        try:
            db.decode_message(m.arbitration_id, m.data)
        except KeyError:
            pass
        n += 1
    return n, time.perf_counter() - t0


def feed_of(log: Path, variant: str) -> list:
    """(t, [(measurement, value)]) of every accepted input frame (the input stage's output)."""
    from estimator.service.io import open_log
    from estimator.service.pipeline import Pipeline
    from estimator.service.setup import load_setup

    s = load_setup(None, {"estimator": {"variant": variant}})
    stage = Pipeline(s.config, s.calibration, s.codec, out_codec=s.out_codec).inputs
    feed = []
    for m in open_log(log):
        if stage.is_input(m.arbitration_id):
            meas = stage.on_frame(m.arbitration_id, bytes(m.data), m.timestamp)
            if meas:
                feed.append((m.timestamp, meas))
    return feed


def core_only(log: Path | None, variant: str, feed: list | None = None):
    """The core alone (update + advance per input frame) over the measurements of the log."""
    from estimator.calibration import load_calibration
    from estimator.core import EstimatorCore

    if feed is None:
        feed = feed_of(log, variant)
    core = EstimatorCore(load_calibration(), variant=variant, dt=1e-3)
    c0 = time.process_time()
    steps = 0
    for t, meas in feed:
        for name, v in meas:
            if v is not None:
                core.update(name, t, v)
        steps += len(core.advance(t))
    return steps, len(feed), time.process_time() - c0


def short_log(log: Path, td: Path, seconds: float = 5.0) -> Path:
    """The first `seconds` of a candump log (warm-up runs)."""
    out = td / "warmup.log"
    with open(log) as f, open(out, "w") as g:
        t0 = None
        for line in f:
            t = float(line[1:line.index(")")])
            t0 = t if t0 is None else t0
            if t - t0 > seconds:
                break
            g.write(line)
    return out


# ----------------------------------------------------------------------------------------- latency
def latency(seconds: float, variant: str):
    from vehicle_sim import scenarios, sensors, simulate
    from vehicle_sim.cli import send_on_bus

    from estimator.service.daemon import Daemon
    from estimator.service.setup import load_setup

    res = simulate(scenarios.get("upshift-1-2", duration=seconds))
    arr = sensors.bus_sample_arrays(res, "production", 0, truth=False)
    s = load_setup(None, {"bus": {"interface": "virtual", "channel": "bench-lat"},
                          "estimator": {"variant": variant}, "tx": {"mode": "every_input"}})
    lat: list[float] = []
    proc: list[float] = []
    last_rx = [0.0]

    class TimedBus:
        def __init__(self, ch, filters):
            self.bus = can.Bus(interface="virtual", channel=ch, can_filters=filters)

        def recv(self, timeout=None):
            m = self.bus.recv(timeout)
            last_rx[0] = time.perf_counter()
            return m

        def send(self, msg, timeout=None):
            now = time.time()
            if msg.arbitration_id == 0x300:
                lat.append(now - msg.timestamp)    # stamp = the input frame's receive timestamp
                proc.append(time.perf_counter() - last_rx[0])   # recv() returned -> hand-off
            self.bus.send(msg, timeout)

        def shutdown(self):
            self.bus.shutdown()

    d = Daemon(s.config, s.calibration, s.codec, install_signals=False, bus_factory=TimedBus)
    th = threading.Thread(target=d.run, daemon=True)
    th.start()
    d.ready.wait(10)
    sim = can.Bus(interface="virtual", channel="bench-lat")
    send_on_bus(arr, Codec(), sim, speed=1.0)
    time.sleep(0.2)
    d.request_stop()
    th.join(2)
    sim.shutdown()
    # the µs rounding of the stamp moves each value by <= 0.5 µs
    lat.sort()
    proc.sort()
    return lat, proc


# ---------------------------------------------------------------------------------------- callgrind
TARGETS = ("replay", "core")


def callgrind_target(which: str, log: str, variant: str) -> None:
    """What runs under valgrind: the whole replay, or the core alone fed the log's measurements."""
    if which == "replay":
        replay_once(Path(log), variant)
    elif which == "compiled":  # numba's on-disk cache was filled by the warm-up run outside valgrind
        replay_once(Path(log), variant, engine="compiled")
    else:                      # the feed was prepared outside valgrind: only the core is measured
        import pickle

        with open(log + ".feed.pkl", "rb") as f:
            core_only(None, variant, pickle.load(f))


# numba's cache is per CPU model and valgrind reports another one (haswell here): the compiled target is
# built for a generic x86-64 (same code natively and under valgrind), compiled natively first
_GENERIC = {"NUMBA_CPU_NAME": "generic"}


def _target_env(which: str) -> dict:
    import os

    return dict(os.environ, **_GENERIC) if which == "compiled" else dict(os.environ)


def _instructions(vg: str, which: str, log: Path, variant: str, td: str) -> int | None:
    if which == "compiled":      # warm numba's cache for the generic CPU, natively, outside valgrind
        subprocess.run([sys.executable, __file__, "--callgrind-target", which, "--log", str(log), "--variant",
                        variant], capture_output=True, text=True, timeout=3600, env=_target_env(which))
    r = subprocess.run([vg, "--tool=callgrind", f"--callgrind-out-file={td}/cg.{which}.{log.stem}",
                        sys.executable, __file__, "--callgrind-target", which, "--log", str(log),
                        "--variant", variant], capture_output=True, text=True, timeout=3600,
                       env=_target_env(which))
    m = re.search(r"Collected : (\d+)", r.stderr)
    if not m:
        print(f"callgrind {which} failed: {r.stderr[-400:]}", file=sys.stderr)
        return None
    return int(m.group(1))


def callgrind(short: Path, long: Path, variant: str) -> dict[str, int] | None:
    """Instructions of each target on two log lengths; the difference cancels start-up and one-time
    costs (imports, DBC/calibration load, observer construction)."""
    vg = shutil.which("valgrind")
    if not vg:
        return None
    import pickle

    for log in (short, long):
        with open(str(log) + ".feed.pkl", "wb") as f:
            pickle.dump(feed_of(log, variant), f)
    out = {}
    targets = TARGETS
    from estimator.compiled._jit import HAVE_NUMBA

    if variant == "improved" and HAVE_NUMBA:
        targets = TARGETS + ("compiled",)
    with tempfile.TemporaryDirectory() as td:
        for which in targets:
            for log in (short, long):
                n = _instructions(vg, which, log, variant, td)
                if n is None:
                    return None
                out[f"{which}.{log.stem}"] = n
    return out


def pct(xs, q):
    return xs[min(len(xs) - 1, int(q * len(xs)))]


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, default=5.0)
    ap.add_argument("--hour", action="store_true")
    ap.add_argument("--latency-s", type=float, default=5.0)
    ap.add_argument("--no-callgrind", action="store_true")
    ap.add_argument("--callgrind-all", action="store_true", help="callgrind every variant (slow)")
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--callgrind-target", choices=TARGETS + ("compiled",))
    ap.add_argument("--log")
    ap.add_argument("--variant", default="improved")
    a = ap.parse_args()
    if a.callgrind_target:
        callgrind_target(a.callgrind_target, a.log, a.variant)
        return 0
    from estimator.observers.base import UnknownVariant, observer_class

    variants = []
    for v in a.variants.split(","):
        try:
            observer_class(v)
            variants.append(v)
        except UnknownVariant:
            print(f"(variant {v} not available: skipped)")
    minutes = 60.0 if a.hour else a.minutes
    with tempfile.TemporaryDirectory() as td:
        log = Path(td) / "drive.log"
        t0 = time.perf_counter()
        dur = make_log(log, minutes)
        n_lines = sum(1 for _ in open(log))
        print(f"log: {dur:.0f} s of production-rate driving, {n_lines} frames "
              f"({n_lines / dur:.0f} frames/s), made in {time.perf_counter() - t0:.1f} s")

        # 1. latency
        lat_v = "improved" if "improved" in variants else variants[0]
        print(f"\n1. latency input frame rx -> estimate hand-off to bus.send (event mode, {lat_v}, "
              "virtual bus, sim + daemon threads in one process)")
        for label, sw in (("default GIL switch interval 5 ms", None), ("sys.setswitchinterval(1e-4)", 1e-4)):
            old_sw = sys.getswitchinterval()
            if sw:
                sys.setswitchinterval(sw)
            lat, proc = latency(a.latency_s, lat_v)
            sys.setswitchinterval(old_sw)
            if lat:
                print(f"   {label:<34} rx stamp -> hand-off: median {statistics.median(lat) * 1e3:.3f} ms, "
                      f"p99 {pct(lat, 0.99) * 1e3:.3f} ms, max {lat[-1] * 1e3:.2f} ms | recv() return -> "
                      f"hand-off: median {statistics.median(proc) * 1e3:.3f} ms, p99 {pct(proc, 0.99) * 1e3:.3f}"
                      f" ms ({len(lat)} estimates)")
        print("   goal: p99 <= 0.5 ms")

        # 3 (+2 CPU). throughput
        c0 = time.process_time()
        n_naive, t_naive = naive_loop(log)
        c_naive = time.process_time() - c0
        print(f"\n3. replay throughput over the same {dur:.0f} s log (wall clock; CPU columns = process time, "
              "which a shared machine's load does not inflate)")
        print(f"   {'path':<34} {'frames/s':>10} {'x real time':>12} {'vs naive':>9} {'CPU us/frame':>13} "
              f"{'CPU x real time':>16} {'CPU vs naive':>13}")
        print(f"   {'naive: LogReader + cantools':<34} {n_naive / t_naive:>10.0f} {dur / t_naive:>12.0f} "
              f"{1.0:>9.2f} {c_naive / n_naive * 1e6:>13.1f} {dur / c_naive:>16.0f} {1.0:>13.2f}")
        cpu_rows = []
        runs = [(v, "python") for v in variants]
        if "improved" in variants:
            from estimator.compiled._jit import HAVE_NUMBA

            if HAVE_NUMBA:
                # compile (or load numba's on-disk cache) outside the timed run: a one-time cost per install
                t_c = time.perf_counter()
                replay_once(short_log(log, Path(td)), "improved", out=Path(td) / "warm-out.log", engine="compiled")
                print(f"   (compiled engine: first use / cache load {time.perf_counter() - t_c:.1f} s, not in the "
                      "timed runs)")
                runs.append(("improved", "compiled"))
            else:
                print("   (numba not installed: no compiled-engine row)")
        outs = {}
        for v, engine in runs:
            out = Path(td) / f"out-{v}-{engine}.log"
            res, wall, cpu, p = replay_once(log, v, out=out, engine=engine)
            outs[(v, engine)] = out
            fps = res.frames_in / wall
            label = f"replay --variant {v} --engine {engine}"
            print(f"   {label:<34} {fps:>10.0f} {dur / wall:>12.0f} "
                  f"{fps / (n_naive / t_naive):>9.2f} {cpu / res.frames_in * 1e6:>13.1f} {dur / cpu:>16.0f} "
                  f"{c_naive / cpu:>13.2f}")
            if engine == "python":
                cpu_rows.append((v, cpu / res.frames_in, p.stats["steps"], cpu))
        if ("improved", "compiled") in outs and ("improved", "python") in outs:
            same = outs[("improved", "compiled")].read_bytes() == outs[("improved", "python")].read_bytes()
            print(f"   compiled vs python output log (improved): {'identical bytes' if same else 'DIFFERENT'}")
        print("   goals: improved >= 500x real time (hour log), >= 5x the naive loop")

        print("\n2. CPU time (process_time)")
        for v, per_frame, _steps, _cpu in cpu_rows:
            st, nf, core_cpu = core_only(log, v)
            print(f"   {v:<9} per input frame {per_frame * 1e6:7.1f} us (whole replay) | core alone: "
                  f"{core_cpu / max(st, 1) * 1e6:6.2f} us per observer step ({st} steps), "
                  f"{core_cpu / max(nf, 1) * 1e6:6.1f} us per input frame")
        if not a.no_callgrind:
            lines = open(log).readlines()
            per_s = int(n_lines / dur)
            short, long = Path(td) / "short.log", Path(td) / "long.log"
            short.write_text("".join(lines[:2 * per_s]))           # 2 s and 4 s of log under valgrind
            long.write_text("".join(lines[:4 * per_s]))
            for v in (variants if a.callgrind_all else [lat_v]):
                cg = callgrind(short, long, v)
                if cg is None:
                    print("   (valgrind not available)")
                    break
                r_s, *_ = replay_once(short, v)
                r_l, *_ = replay_once(long, v)
                st_s, nf_s, _ = core_only(short, v)
                st_l, nf_l, _ = core_only(long, v)
                d_frames = r_l.frames_in - r_s.frames_in
                per_frame = (cg["replay.long"] - cg["replay.short"]) / d_frames
                per_step = (cg["core.long"] - cg["core.short"]) / max(st_l - st_s, 1)
                print(f"   callgrind {v:<9} whole replay {per_frame:>8.0f} instr per input frame | core alone "
                      f"(update+advance) {per_step:>7.0f} instr per observer step  (4 s - 2 s log: "
                      f"{d_frames} frames, {st_l - st_s} steps; deterministic)")
                if "compiled.long" in cg:
                    per_c = (cg["compiled.long"] - cg["compiled.short"]) / d_frames
                    print(f"   callgrind {v:<9} compiled replay {per_c:>8.0f} instr per input frame "
                          f"({per_frame / per_c:.1f}x fewer than the reference path; numba code for a generic "
                          "x86-64, NUMBA_CPU_NAME=generic)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
