#!/usr/bin/env python3
"""Bounded memory (issue 12 item 4), measured as a user meets it.

    .venv/bin/python benchmarks/memory.py                        # replay RSS 10 min vs 2 h + 1 h daemon soak
    .venv/bin/python benchmarks/memory.py --short 10 --long 120 --no-soak   # the replay part (minutes of log)
    .venv/bin/python benchmarks/memory.py --no-soak --variants report       # one variant of the command
    .venv/bin/python benchmarks/memory.py --soak 3600 --no-replay

Replay: `estimator replay LOG --out OUT [--csv CSV | --report DIR]` as a process on a 10-minute
and a 2-hour production-rate log (the vehicle-sim city-cycle drive with its SimTruth frames, tiled in time);
peak RSS of the process (`ru_maxrss` of os.wait4). Goal: long / short <= 1.2 for each variant of the command.

Daemon soak: the live daemon (`Daemon`, the shell `estimator run` runs) on a python-can virtual bus in this
process, fed the same drive as fast as it keeps up (clock "frames": the bus carries drive time), for
`--soak` s of drive time; RSS (/proc/self/status VmRSS) sampled after warm-up and at the end. Goal: growth
< 1 MB after warm-up. (tests/faults/test_faults_memory.py runs both in CI time.)
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

RATIO_GOAL = 1.2
SOAK_GOAL_MB = 1.0


# ------------------------------------------------------------------------------------------- logs
def drive_lines(scenario: str = "city-cycle") -> tuple[list[tuple[int, str]], int]:
    """A vehicle-sim drive (with truth) as (µs stamp, rest of the line) and its length in µs."""
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "drive.log"
        subprocess.run([sys.executable, "-m", "vehicle_sim", "--scenario", scenario, "--log", str(p)], check=True,
                       cwd=ROOT, capture_output=True)
        rows = []
        for ln in p.read_text().splitlines():
            stamp, rest = ln.split(" ", 1)
            sec, frac = stamp.strip("()").split(".")
            rows.append((int(sec) * 1_000_000 + int(frac), rest))
    period = rows[-1][0] - rows[0][0] + 10_000
    return rows, period


def tiled_log(path: Path, minutes: float, rows, period: int) -> int:
    """The drive repeated back to back (stamps offset by its length) to `minutes` of log; frames written.
    At each seam the alive counters jump once (a counted counter error per message), as in any long log."""
    reps = max(1, round(minutes * 60e6 / period))
    with open(path, "w", buffering=1 << 20) as f:
        for r in range(reps):
            off = r * period
            f.writelines(f"({(us + off) // 1_000_000}.{(us + off) % 1_000_000:06d}) {rest}\n" for us, rest in rows)
    return reps * len(rows)


# ----------------------------------------------------------------------------------------- replay
def peak_rss_mb(cmd: list[str]) -> tuple[float, int, str]:
    """(peak RSS in MB of that process alone, exit code, stderr tail) of `cmd`, started through
    bench_longdrive's wrapper (a child's ru_maxrss starts at the RSS of the process that execs it)."""
    from benchmarks.bench_longdrive import peak_rss

    m = peak_rss(cmd)
    return m["peak_rss_mb"], m["code"], m["stderr"].splitlines()[-1] if m["stderr"] else ""


VARIANTS = ("out", "csv", "report")


def replay_section(short: float, long: float, tmp: Path, variants=VARIANTS) -> list[dict]:
    rows, period = drive_lines()
    logs = {}
    for minutes in (short, long):
        p = tmp / f"drive-{minutes:g}min.log"
        n = tiled_log(p, minutes, rows, period)
        logs[minutes] = p
        print(f"   log {p.name}: {n} frames, {p.stat().st_size / 1e6:.0f} MB", flush=True)
    extras = {"out": ("--out only", []), "csv": ("--csv", ["--csv", str(tmp / "est.csv")]),
              "report": ("--report", ["--report", str(tmp / "report")])}
    out = []
    for name, extra in (extras[v] for v in variants):
        res = {}
        for minutes, log in logs.items():
            cmd = [sys.executable, "-m", "estimator", "replay", str(log), "--out", str(tmp / "est.log"), *extra]
            rss, code, tail = peak_rss_mb(cmd)
            if code != 0:
                raise SystemExit(f"{' '.join(cmd)}: exit {code}: {tail}")
            res[minutes] = rss
        out.append({"command": name, "short_mb": res[short], "long_mb": res[long], "ratio": res[long] / res[short]})
    return out


# ------------------------------------------------------------------------------------------- soak
def rss_mb() -> float:
    for ln in Path("/proc/self/status").read_text().splitlines():
        if ln.startswith("VmRSS:"):
            return int(ln.split()[1]) / 1024.0
    return float("nan")


def soak(seconds: float, warmup: float = 60.0, every: float = 60.0, drive=None) -> dict:
    """The daemon on a virtual bus for `seconds` of drive time (as fast as it keeps up; `drive`: what
    drive_lines() gave, made if None). RSS samples [(drive time s, MB)], growth after `warmup` s of drive."""
    import can

    from estimator.service.daemon import Daemon, open_bus
    from estimator.service.setup import load_setup

    rows, period = drive if drive is not None else drive_lines()
    frames = []
    for us, rest in rows:
        _chan, frame = rest.split(" ", 1)
        cid, data = frame.split("#")
        frames.append((us, int(cid, 16), bytes.fromhex(data)))
    channel = f"memory-soak-{os.getpid()}"
    s = load_setup(None, {"bus": {"interface": "virtual", "channel": channel}})
    bus_cfg = s.config.bus
    d = Daemon(s.config, s.calibration, s.codec, install_signals=False, clock="frames",
               bus_factory=lambda ch, f: open_bus(bus_cfg, ch, f, virtual_preserve=True))
    th = threading.Thread(target=d.run, daemon=True)
    th.start()
    if not d.ready.wait(10):
        raise SystemExit("daemon did not start")
    bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)  # its queue gets our estimates
    samples, sent, k, t_drive = [], 0, 0, 0.0
    inputs = d.pipeline.inputs.input_ids          # the daemon's receive filters pass only these
    n_in = 0
    next_sample = warmup

    def wait_for(n: int) -> None:                 # as fast as the daemon keeps up; never for ever
        last, t_last = d.pipeline.n_frames_rx, time.monotonic()
        while d.pipeline.n_frames_rx < n:
            if d.pipeline.n_frames_rx != last:
                last, t_last = d.pipeline.n_frames_rx, time.monotonic()
            elif time.monotonic() - t_last > 10.0 or not th.is_alive():
                raise RuntimeError(f"soak: the daemon took no frame for 10 s ({d.pipeline.n_frames_rx} of {n})")
            time.sleep(0.001)

    t0 = time.perf_counter()
    try:
        while t_drive < seconds:
            off = k * period
            for us, cid, data in frames:
                t_drive = (us + off) / 1e6
                bus.send(can.Message(timestamp=t_drive, arbitration_id=cid, data=data, is_extended_id=cid > 0x7FF))
                sent += 1
                n_in += cid in inputs
                if sent % 256 == 0:
                    wait_for(n_in - 512)
                    while bus.recv(0) is not None:                 # (a consumer of the estimates)
                        pass
                if t_drive >= next_sample:
                    samples.append((round(t_drive, 1), rss_mb()))
                    next_sample += every
                if t_drive >= seconds:
                    break
            k += 1
        wait_for(n_in)
        samples.append((round(t_drive, 1), rss_mb()))
    finally:
        d.request_stop()
        th.join(5)
        bus.shutdown()
    wall = time.perf_counter() - t0
    growth = samples[-1][1] - samples[0][1] if len(samples) > 1 else 0.0
    return {"drive_s": t_drive, "wall_s": wall, "frames": sent, "samples": samples, "growth_mb": growth,
            "estimates": d.pipeline.n_estimates, "internal_errors": d.errors.get("internal_error", 0)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--short", type=float, default=10.0, help="minutes of the short log (default 10)")
    ap.add_argument("--long", type=float, default=120.0, help="minutes of the long log (default 120)")
    ap.add_argument("--soak", type=float, default=3600.0, help="s of drive time of the daemon soak (0: none)")
    ap.add_argument("--warmup", type=float, default=60.0, help="s of drive time before the first RSS sample")
    ap.add_argument("--no-soak", action="store_true", help="the replay part only (= --soak 0)")
    ap.add_argument("--variants", default=",".join(VARIANTS),
                    help=f"replay variants, comma-separated from {','.join(VARIANTS)} (default all)")
    ap.add_argument("--no-replay", action="store_true")
    a = ap.parse_args()
    variants = [v for v in a.variants.split(",") if v]
    bad = [v for v in variants if v not in VARIANTS]
    if bad:
        ap.error(f"--variants: unknown {', '.join(bad)} (choose from {', '.join(VARIANTS)})")
    if a.no_soak:
        a.soak = 0.0
    print(f"## Memory (load {os.getloadavg()[0]:.1f}, {os.cpu_count()} CPUs)", flush=True)
    ok = True
    if not a.no_replay:
        with tempfile.TemporaryDirectory() as tmp:
            rows = replay_section(a.short, a.long, Path(tmp), variants)
        print(f"\n| `estimator replay` | {a.short:g} min log | {a.long:g} min log | ratio | goal <= {RATIO_GOAL} |")
        print("|---|---|---|---|---|")
        for r in rows:
            met = r["ratio"] <= RATIO_GOAL
            ok &= met
            print(f"| {r['command']} | {r['short_mb']:.1f} MB | {r['long_mb']:.1f} MB | {r['ratio']:.2f} | "
                  f"{'yes' if met else 'no'} |")
    if a.soak > 0:
        r = soak(a.soak, a.warmup)
        met = r["growth_mb"] < SOAK_GOAL_MB
        ok &= met
        print(f"\ndaemon soak: {r['drive_s']:.0f} s of drive ({r['frames']} frames, {r['estimates']} estimates) in "
              f"{r['wall_s']:.0f} s wall; RSS {r['samples'][0][1]:.1f} MB at {r['samples'][0][0]:g} s -> "
              f"{r['samples'][-1][1]:.1f} MB at the end: growth {r['growth_mb']:+.2f} MB "
              f"(goal < {SOAK_GOAL_MB:g} MB: {'yes' if met else 'no'}); internal errors {r['internal_errors']}")
        print("   samples (drive s, MB): " + ", ".join(f"{t:g}: {m:.1f}" for t, m in r["samples"]))
    print(f"\nload after: {os.getloadavg()[0]:.1f}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
