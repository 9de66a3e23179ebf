#!/usr/bin/env python3
"""`estimator plot` in bounded memory (issue 12 item 4), measured as a user meets it.

    nice -n 10 .venv/bin/python benchmarks/plot_memory.py                  # 10 min vs 2 h of log
    .venv/bin/python benchmarks/plot_memory.py --short 3 --long 18         # quicker

Logs: benchmarks/memory.py's production-rate drive (vehicle-sim city-cycle with SimTruth, tiled in time).
Two commands, each as a process (peak RSS = ru_maxrss of that process alone, benchmarks/bench_longdrive.py):
`input`: `estimator plot DRIVE.log --out page.png` (inputs only: replayed first, speeds from the bus,
truth from the log); `estimates`: `estimator plot EST.log --truth DRIVE.log --out page.png` (the estimate
log `estimator replay` wrote). Goal: long / short <= 1.2 for each.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import memory  # noqa: E402
from benchmarks.bench_longdrive import peak_rss  # noqa: E402

EST = [sys.executable, "-m", "estimator"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--short", type=float, default=10.0, help="minutes of the short log")
    ap.add_argument("--long", type=float, default=120.0, help="minutes of the long log")
    a = ap.parse_args(argv)
    rows, period = memory.drive_lines()
    res: dict = {"input": {}, "estimates": {}}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for minutes in (a.short, a.long):
            drive, est, page = tmp / f"drive-{minutes:g}.log", tmp / f"est-{minutes:g}.log", tmp / "page.png"
            n = memory.tiled_log(drive, minutes, rows, period)
            subprocess.run(EST + ["replay", str(drive), "--out", str(est)], check=True, capture_output=True,
                           cwd=ROOT)
            print(f"   {minutes:g} min: {n} frames, {drive.stat().st_size / 1e6:.0f} MB", flush=True)
            for name, cmd in (("input", ["plot", str(drive), "--out", str(page)]),
                              ("estimates", ["plot", str(est), "--truth", str(drive), "--out", str(page)])):
                m = peak_rss(EST + cmd)
                if m["code"] != 0:
                    raise SystemExit(f"{' '.join(cmd)}: exit {m['code']}: {m['stderr'][-300:]}")
                res[name][minutes] = m
                print(f"   {name:9s} {minutes:g} min: {m['peak_rss_mb']} MB, {m['cpu_s']} s CPU, {m['wall_s']} s "
                      f"(load {os.getloadavg()[0]:.1f})", flush=True)
            drive.unlink()
            est.unlink()
    print(f"\n| `estimator plot` | {a.short:g} min log | {a.long:g} min log | ratio (goal <= 1.2) |")
    print("|---|---|---|---|")
    ok = True
    for name, r in res.items():
        ratio = r[a.long]["peak_rss_mb"] / r[a.short]["peak_rss_mb"]
        ok &= ratio <= 1.2
        print(f"| {name} | {r[a.short]['peak_rss_mb']} MB | {r[a.long]['peak_rss_mb']} MB | {ratio:.2f} |")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
