"""Long drives as a user runs them: `vehicle-sim --duration S --log FILE` as a process, per duration its
peak RSS (that child alone: os.wait4 in a small wrapper), wall time, user + system CPU, frames and log size.

    nice -n 10 .venv/bin/python benchmarks/bench_longdrive.py [--scenario city-cycle] [--durations 60,600,3600]

A first run of 1 s warms numba's cache (a plant source changed: the kernel compiles once, ≈ 70 MB more
peak); the figures are of warm runs. Goal (issue 14 item 6): an hour's drive within 300 MB peak RSS,
flat in the duration. On a shared machine compare the CPU seconds; wall time follows the load.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

VSIM = str(Path(sys.executable).parent / "vehicle-sim")


# The child is started by a small wrapper: Linux carries the RSS high-water mark of the process that
# execs into the new program's ru_maxrss (with vfork, the parent's: a pytest process of 300 MB would
# report every child at >= 300 MB).
_WRAP = ("import os, subprocess, sys, time\n"
         "t0 = time.perf_counter()\n"
         "p = subprocess.Popen(sys.argv[1:], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)\n"
         "err = p.stderr.read()\n"
         "_, st, ru = os.wait4(p.pid, 0)\n"
         "print(os.waitstatus_to_exitcode(st), ru.ru_maxrss, ru.ru_utime + ru.ru_stime, time.perf_counter() - t0)\n"
         "sys.stdout.write(err.decode(errors='replace'))\n")


def peak_rss(argv) -> dict:
    """Run `argv` as a process; its peak RSS (MB, that process alone), CPU s, wall s, exit code, stderr."""
    r = subprocess.run([sys.executable, "-S", "-c", _WRAP, *map(str, argv)], capture_output=True, text=True)
    head, _, err = r.stdout.partition("\n")
    code, rss, cpu, wall = head.split()
    return {"code": int(code), "peak_rss_mb": round(int(rss) / 1024, 1), "cpu_s": round(float(cpu), 2),
            "wall_s": round(float(wall), 2), "stderr": err.strip()}


def run(scenario: str, duration: float, log: Path) -> dict:
    m = peak_rss([VSIM, "--scenario", scenario, "--duration", f"{duration:g}", "-q", "--log", log])
    if m["code"] != 0:
        raise SystemExit(f"bench_longdrive: vehicle-sim failed: {m['stderr']}")
    with open(log, "rb") as f:
        frames = sum(chunk.count(b"\n") for chunk in iter(lambda: f.read(1 << 20), b""))
    return {"scenario": scenario, "duration_s": duration, "peak_rss_mb": m["peak_rss_mb"], "wall_s": m["wall_s"],
            "cpu_s": m["cpu_s"], "frames": frames, "log_mb": round(log.stat().st_size / 1e6, 1),
            "load_1min": round(os.getloadavg()[0], 1)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="city-cycle")
    ap.add_argument("--durations", default="60,600,3600", help="s of drive, comma-separated")
    ap.add_argument("--json", help="also write the rows here")
    a = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as d:
        log = Path(d) / "drive.log"
        run(a.scenario, 1.0, log)                       # warm numba's cache
        for s in (float(x) for x in a.durations.split(",") if x):
            r = run(a.scenario, s, log)
            rows.append(r)
            print(json.dumps(r), flush=True)
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
