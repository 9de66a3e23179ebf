"""Service speed as a user meets it, printed side by side in one run (issue 10, "Goals").

1. replay as the CLI runs it: `estimator replay LOG --out OUT` as a process (wall and CPU of the child,
   start-up included), the first run and the median of the warm ones, for a 10-minute and (--hour) a
   1-hour production-rate drive, each variant; next to the naive loop as a process in the same run
   (python-can's LogReader + cantools decode_message per frame: no checks, no observers); the plain-Python
   kernel (CTE_PURE_PYTHON=1: what an install without a C compiler runs) beside the former reference engine
   (--former REV, default a8d4b27: the pure-Python Pipeline when issue 10 was filed; run from a git worktree),
   alternating, with the goal line plain CPU <= former CPU (--plain-only: just these and the naive loop).
2. in-process: the pipeline's CPU per input frame (scalar front end: can.Message in, can.Message out, as
   the daemon calls it) and the replay engine's (batch front end: run_replay of the 10-minute log, --out
   written, best of three, no process start-up).
3. live: the real daemon in a thread on python-can's virtual bus, inputs paced at real time (~400
   frames/s), every_input mode: the daemon thread's CPU per frame and % of one core (time.thread_time in
   the thread), the sender thread's own share apart, and recv() -> send() latency (median / p99).

    .venv/bin/python benchmarks/bench_service.py [--hour] [--variants improved,paper,kalman]
        [--warm 3] [--former REV|none] [--plain-max-min MIN] [--plain-only] [--live-s 20] [--skip-process]
        [--skip-live]

Goals (issue 10): replay process wall vs naive: 1-hour >= 8x, 10-minute >= 3x (first run included); plain
Python no slower than the former reference; pipeline CPU <= 20 us per input frame; daemon <= 5 % of a core
at 400 frames/s; recv -> send p99 <= 0.5 ms.
"""
from __future__ import annotations

import argparse
import os
import resource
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
#: the reference engine of the issue's plain-Python goal (pure-Python Pipeline, before the one kernel source)
FORMER_REFERENCE = "a8d4b27"
CACHE = ROOT / ".cache" / "bench"
NAIVE = r"""
import sys, can, cantools
db = cantools.database.load_file(sys.argv[2])
n = 0
for m in can.LogReader(sys.argv[1]):
    try:
        db.decode_message(m.arbitration_id, m.data)
    except KeyError:
        pass
    n += 1
print(n)
"""


# ------------------------------------------------------------------------------------------ logs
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


def cached_log(minutes: float) -> tuple[Path, float]:
    CACHE.mkdir(parents=True, exist_ok=True)
    p = CACHE / f"drive-{minutes:g}min.log"
    meta = p.with_suffix(".seconds")
    if not p.exists() or not meta.exists():
        t0 = time.perf_counter()
        secs = make_log(p, minutes)
        meta.write_text(f"{secs}\n")
        print(f"   (made {p.name}: {secs:.0f} s of driving in {time.perf_counter() - t0:.0f} s)")
    return p, float(meta.read_text())


def n_frames(path: Path) -> int:
    with open(path, "rb") as f:
        return sum(buf.count(b"\n") for buf in iter(lambda: f.read(1 << 22), b""))


# ----------------------------------------------------------------------------------- processes
def timed(cmd, env=None, cwd=ROOT) -> tuple[float, float, str]:
    """(wall s, child CPU s, stderr) of one process, in a user's environment: bytecode caches written and
    read (PYTHONDONTWRITEBYTECODE dropped: with it every start-up recompiles the package, +0.1-0.2 s)."""
    env = dict(os.environ if env is None else env)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    p = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(map(str, cmd))} exited {p.returncode}: {p.stderr[-500:]}")
    return wall, (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime), p.stderr


def first_and_warm(cmd, warm: int, env=None, cwd=ROOT) -> dict:
    runs = [timed(cmd, env, cwd) for _ in range(1 + warm)]
    walls = [w for w, _, _ in runs]
    cpus = [c for _, c, _ in runs]
    return {"first": walls[0], "warm": statistics.median(walls[1:]) if warm else walls[0],
            "cpu": statistics.median(cpus[1:]) if warm else cpus[0], "stderr": runs[-1][2]}


def estimator_cmd(log: Path, out: Path, variant: str) -> list[str]:
    return [sys.executable, "-m", "estimator", "replay", str(log), "--out", str(out), "--variant", variant,
            "--log-level", "error"]


def former_worktree(rev: str) -> Path:
    """A worktree of the former commit (its reference engine), beside the cache."""
    wt = CACHE / f"former-{rev}"
    if not wt.exists():
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "-f", "--detach", str(wt), rev], check=True,
                       capture_output=True)
    return wt


def process_section(minutes_list, variants, warm: int, former: str | None, plain_max: float = 1e9) -> list[dict]:
    rows = []
    print("\n== 1. replay as the CLI runs it (process wall, start-up included; first run | median of warm) ==")
    print(f"   load average now: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    from dbc import _compiled

    print(f"   kernel: {_compiled.status()}")
    try:
        from dbc import codec_cache

        d = codec_cache.cache_dir()
        n = len(list(d.glob("*.json"))) if d is not None and d.is_dir() else 0
        print(f"   codec cache (dbc/codec_cache.py): {d if d else 'off'}, {n} records before the runs "
              "(a replay of a DBC without one parses it with cantools once and writes it)")
    except ImportError:                 # a tree from before the cache (--former, a baseline)
        print("   codec cache: none in this tree (every replay parses the DBC with cantools)")
    with tempfile.TemporaryDirectory() as td:
        out = Path(td) / "out.log"
        for minutes in minutes_list:
            log, secs = cached_log(minutes)
            nf = n_frames(log)
            naive = first_and_warm([sys.executable, "-c", NAIVE, str(log), str(ROOT / "dbc" / "clutch_torque.dbc")],
                                   warm)
            print(f"\n   {minutes:g}-minute log: {nf} frames, {secs:.0f} s of driving")
            print(f"   {'what':<34} {'first s':>8} {'warm s':>8} {'CPU s':>7} {'x real':>7} {'x naive':>8} "
                  f"{'x naive CPU':>11}")

            def row(name, r):
                ratio = naive["warm"] / r["warm"]
                print(f"   {name:<34} {r['first']:8.2f} {r['warm']:8.2f} {r['cpu']:7.2f} {secs / r['warm']:7.0f} "
                      f"{ratio:8.2f} {naive['cpu'] / r['cpu']:11.2f}  (first run {naive['first'] / r['first']:.2f}x)")
                rows.append({"log_min": minutes, "what": name, **{k: v for k, v in r.items() if k != "stderr"},
                             "x_real": secs / r["warm"], "x_naive_warm": ratio, "x_naive_cpu": naive["cpu"] / r["cpu"],
                             "x_naive_first": naive["first"] / r["first"], "frames": nf})

            row("naive python-can + cantools loop", naive)
            for v in variants:
                if v == "kalman" and minutes > 10:
                    print(f"   {'estimator replay, kalman':<34} (skipped on the long log: numpy per step)")
                    continue
                row(f"estimator replay, {v}", first_and_warm(estimator_cmd(log, out, v), warm))
            if minutes > plain_max:
                print(f"   {'  plain Python kernel':<34} (skipped on this log: --plain-max-min {plain_max:g})")
                continue
            plain_section(log, out, warm, former, row)
    return rows


def plain_section(log: Path, out: Path, warm: int, former: str | None, row) -> None:
    """The plain-Python kernel (CTE_PURE_PYTHON=1) next to the former reference engine (`former`, the
    pure-Python Pipeline of the issue's time) on the same log, runs alternating, and the goal line:
    plain CPU <= former CPU (issue 10: "the plain-Python fallback no slower than today's reference")."""
    plain_env = dict(os.environ, CTE_PURE_PYTHON="1")
    plain_cmd = estimator_cmd(log, out, "improved")
    if not former:
        row("  same, plain Python kernel (improved)", first_and_warm(plain_cmd, min(warm, 1), env=plain_env))
        return
    wt = former_worktree(former)
    former_env = dict(os.environ, PYTHONPATH=str(wt))
    former_cmd = estimator_cmd(log, out, "improved") + ["--engine", "python"]
    plain, ref = [], []
    for _ in range(1 + max(1, min(warm, 2))):         # alternating: both see the same load
        plain.append(timed(plain_cmd, plain_env, ROOT))
        ref.append(timed(former_cmd, former_env, wt))

    def summary(runs) -> dict:
        return {"first": runs[0][0], "warm": statistics.median(r[0] for r in runs[1:]),
                "cpu": statistics.median(r[1] for r in runs[1:]), "stderr": runs[-1][2]}

    p, f = summary(plain), summary(ref)
    row("  same, plain Python kernel (improved)", p)
    row(f"  former reference ({former}), improved", f)
    verdict = "met" if p["cpu"] <= f["cpu"] else "NOT met"
    print(f"   plain Python kernel vs former reference {former}: CPU {p['cpu']:.2f} s vs {f['cpu']:.2f} s "
          f"(x{p['cpu'] / f['cpu']:.2f}; runs {', '.join(f'{r[1]:.1f}' for r in plain)} vs "
          f"{', '.join(f'{r[1]:.1f}' for r in ref)} s), goal <= x1.00: {verdict}")


# ----------------------------------------------------------------------------------- in-process
def frames_of(seconds: float):
    from vehicle_sim import scenarios, sensors, simulate
    from vehicle_sim.cli import iter_messages

    res = simulate(scenarios.get("city-cycle", duration=seconds))
    arr = sensors.bus_sample_arrays(res, "production", seed=1, truth=False)
    return list(iter_messages(arr, Codec()))


def in_process_section(variants, seconds: float = 30.0) -> None:
    from estimator.kernel.pipeline import Pipeline
    from estimator.service.setup import load_setup

    print(f"\n== 2. in-process: pipeline CPU per input frame ({seconds:g} s of city-cycle, scalar front end:"
          " can.Message in, frames out, a tick every 10 ms) ==")
    frames = frames_of(seconds)
    for v in variants:
        s = load_setup(None, {"estimator": {"variant": v}})
        p = Pipeline.from_setup(s)
        c0 = time.process_time()
        next_tick = frames[0].timestamp + 0.01
        for m in frames:
            p.on_frame(m)
            if m.timestamp >= next_tick:
                p.on_tick(m.timestamp)
                next_tick += 0.01
        p.finish()
        cpu = time.process_time() - c0
        print(f"   {v:<9} {cpu / len(frames) * 1e6:7.1f} us CPU per input frame "
              f"({len(frames)} frames, {p.n_frames_tx} out)")
    batch_section(variants)


def batch_section(variants, minutes: float = 10.0, repeat: int = 3) -> None:
    """The replay engine in-process (batch front end: the candump log's bytes scanned into the kernel,
    the output log written): CPU per input frame, best of `repeat`, without the process start-up."""
    from estimator.kernel.pipeline import Pipeline
    from estimator.service.replay import run_replay
    from estimator.service.setup import load_setup

    log, _ = cached_log(minutes)
    print(f"\n   replay engine in-process ({minutes:g}-minute log, batch front end, --out written; best of {repeat}):")
    with tempfile.TemporaryDirectory() as td:
        for v in variants:
            if v == "kalman":
                continue
            best = float("inf")
            for _ in range(repeat):
                p = Pipeline.from_setup(load_setup(None, {"estimator": {"variant": v}}))
                c0 = time.process_time()
                res = run_replay([log], p, out_path=Path(td) / "out.log", collect=False)
                best = min(best, time.process_time() - c0)
            print(f"   {v:<9} {best / res.frames_in * 1e6:7.2f} us CPU per input frame ({res.frames_in} frames)")


# ----------------------------------------------------------------------------------------- live
def live_section(seconds: float, variant: str = "improved") -> None:
    from vehicle_sim import scenarios, sensors, simulate
    from vehicle_sim.cli import send_on_bus

    from estimator.service.daemon import Daemon
    from estimator.service.setup import load_setup

    print(f"\n== 3. live: the daemon in a thread on python-can's virtual bus, {seconds:g} s of inputs paced at "
          "real time ==")
    res = simulate(scenarios.get("city-cycle", duration=seconds))
    arr = sensors.bus_sample_arrays(res, "production", 0, truth=False)
    ch = f"bench-live-{os.getpid()}"
    lat: list[float] = []
    last_rx = [0.0]
    cpu = {}

    bus_cpu = [0.0]

    class TimedBus:
        """python-can's virtual bus, with the CPU its recv/send take in the daemon's thread counted apart
        (on SocketCAN these are a syscall each; the virtual bus deep-copies every frame it sends)."""

        def __init__(self, channel, filters):
            self.bus = can.Bus(interface="virtual", channel=channel, can_filters=filters)

        def recv(self, timeout=None):
            c0 = time.thread_time()
            m = self.bus.recv(timeout)
            last_rx[0] = time.perf_counter()
            bus_cpu[0] += time.thread_time() - c0
            return m

        def send(self, msg, timeout=None):
            if msg.arbitration_id == 0x300:
                lat.append(time.perf_counter() - last_rx[0])
            c0 = time.thread_time()
            self.bus.send(msg, timeout)
            bus_cpu[0] += time.thread_time() - c0

        def set_filters(self, f):
            self.bus.set_filters(f)

        def shutdown(self):
            self.bus.shutdown()

    for mode in ("period", "every_input"):
        lat.clear()
        bus_cpu[0] = 0.0
        s = load_setup(None, {"bus": {"interface": "virtual", "channel": ch}, "estimator": {"variant": variant},
                              "tx": {"mode": mode}})
        d = Daemon(s.config, s.calibration, s.codec, install_signals=False, bus_factory=TimedBus)

        def run_daemon():
            c0 = time.thread_time()
            d.run()
            cpu["daemon"] = time.thread_time() - c0

        th = threading.Thread(target=run_daemon, daemon=True)
        th.start()
        d.ready.wait(10)
        sim = can.Bus(interface="virtual", channel=ch)
        t0 = time.perf_counter()
        c0 = time.thread_time()
        n = send_on_bus(arr, Codec(), sim, speed=1.0)
        cpu["sender"] = time.thread_time() - c0
        wall = time.perf_counter() - t0
        time.sleep(0.2)
        d.request_stop()
        th.join(5)
        sim.shutdown()
        rx = d.pipeline.n_frames_rx
        lat.sort()
        med = statistics.median(lat) * 1e3 if lat else float("nan")
        p99 = lat[int(0.99 * (len(lat) - 1))] * 1e3 if lat else float("nan")
        own = cpu["daemon"] - bus_cpu[0]
        print(f"   {mode:<12} {rx} of {n} frames read over {wall:.1f} s ({n / wall:.0f} frames/s): daemon thread "
              f"{cpu['daemon'] / rx * 1e6:.0f} us CPU per frame = {cpu['daemon'] / wall * 100:.1f} % of a core, of "
              f"which the virtual bus's recv/send {bus_cpu[0] / wall * 100:.1f} % -> the daemon's own "
              f"{own / rx * 1e6:.0f} us per frame = {own / wall * 100:.1f} % (goal <= 5 %); the sender thread "
              f"{cpu['sender'] / wall * 100:.1f} %; recv -> send median {med:.3f} ms, p99 {p99:.3f} ms "
              f"({len(lat)} estimates)")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--hour", action="store_true", help="also the 1-hour log")
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--warm", type=int, default=3, help="warm runs after the first (median taken)")
    ap.add_argument("--former", metavar="REV", default=FORMER_REFERENCE,
                    help="the former reference engine timed beside the plain-Python kernel (default "
                         f"{FORMER_REFERENCE}: the pure-Python Pipeline when issue 10 was filed; 'none': not run)")
    ap.add_argument("--plain-only", action="store_true",
                    help="section 1 with only the naive loop, the plain-Python kernel and the former reference")
    ap.add_argument("--plain-max-min", type=float, default=1e9, metavar="MIN",
                    help="the plain-Python kernel (and --former) only on logs up to MIN minutes")
    ap.add_argument("--live-s", type=float, default=20.0)
    ap.add_argument("--skip-process", action="store_true")
    ap.add_argument("--skip-live", action="store_true")
    a = ap.parse_args()
    variants = [v for v in a.variants.split(",") if v]
    former = None if a.former.lower() == "none" else a.former
    if a.plain_only:
        process_section([10.0], [], a.warm, former)
        return 0
    if not a.skip_process:
        process_section([10.0] + ([60.0] if a.hour else []), variants, a.warm, former, a.plain_max_min)
    in_process_section(variants)
    if not a.skip_live:
        live_section(a.live_s)
    print(f"\n   load average at the end: {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
