"""Fuzz campaign of issue 12 at full size: >= 1 M mutated log lines through `estimator replay` and >= 500
mutated (config, calibration) pairs through `estimator check-config` (+ a replay of whatever it accepts).

    .venv/bin/python benchmarks/fuzz.py [--lines 1000000] [--plain-lines 200000] [--setups 500]
                                        [--seed 0] [--rate 0.05] [--chunk 20000] [--keep DIR]

Phases: (1) the kernel as installed (compiled by Cython when built, docs/compiling.md) on `--lines` lines,
every mutation kind (frame faults with good syntax, new values with valid CRC and counter, time jitter /
late frames / jumps / outlier stamps, text faults) with and without `--no-e2e`; (2) the plain-Python kernel
(`CTE_PURE_PYTHON=1`, each log replayed by a child process) on `--plain-lines` lines of every kind; (3) five
logs with one 10 MB line each; (4) `--setups` mutated setups; (5) every numeric calibration key at each end of its range
(and all at once) through `check-config`, which must accept and run it. Logs are windows of a 120 s
city drive made by vehicle-sim (accepted setups replay its first 4 s).
Everything runs in this process through `estimator.cli.main` (as the tests do) with a watchdog per
run (a hang is counted, not waited for).

Prints per phase: runs, lines, exit codes, internal errors (exit 1), tracebacks, hangs, the mutations
made by kind, each failure with the log or setup that made it (kept), for setups the refusals by reason
and how many accepted setups replayed with 0 % valid estimates (not a failure: e.g. a settle time longer
than the drive). Exit status 1 if anything failed. Goal (issue 12): 0 internal errors, 0 hangs,
0 tracebacks over >= 1 M lines and >= 500 setups.

The mutators and the runner are the fault suite's (tests/faults/fuzzing.py, faultlib.py): one
implementation for the CI-sized test and this campaign.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "faults"))

from faultlib import estimator, read_frames, write_lines  # noqa: E402
from fuzzing import (KINDS, LineMutator, Tally, corner_calibrations, fuzz_replays, fuzz_setups,  # noqa: E402
                     kinds_of)


def _print(name: str, t: Tally, wall: float) -> None:
    print(f"\n== {name}: {t.summary()}; {wall:.0f} s wall")
    if t.kinds:
        print("   mutations: " + ", ".join(f"{k} {n}" for k, n in sorted(t.kinds.items())))
    for k, n in t.notes.items():
        print(f"   {k}: {n}")
    for what, where, last in t.bad[:30]:
        print(f"   FAIL {what}: {where}\n        {last}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--lines", type=int, default=1_000_000, help="lines through the kernel as installed")
    ap.add_argument("--plain-lines", type=int, default=200_000,
                    help="lines through the plain-Python kernel (CTE_PURE_PYTHON=1, child processes)")
    ap.add_argument("--setups", type=int, default=500)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rate", type=float, default=0.05, help="share of the lines mutated")
    ap.add_argument("--chunk", type=int, default=20_000, help="frames per mutated log")
    ap.add_argument("--keep", metavar="DIR", help="work directory (kept); default: a temporary one")
    a = ap.parse_args(argv)

    from vehicle_sim.cli import main as sim_main

    work = Path(a.keep) if a.keep else Path(tempfile.mkdtemp(prefix="cte-fuzz-"))
    work.mkdir(parents=True, exist_ok=True)
    drive = work / "city.log"
    if not drive.exists():
        assert sim_main(["--scenario", "city-cycle", "--duration", "120", "--seed", str(a.seed),
                         "--log", str(drive)]) == 0
    base = read_frames(drive)
    print(f"fuzz: base drive {drive} ({len(base)} frames); work directory {work}")
    failed = False
    every = kinds_of(*KINDS)

    half = a.lines // 2
    from dbc._compiled import status

    kernel = f"kernel ({status()})"
    for label, extra, n, seed in ((kernel, (), a.lines - half, a.seed * 10 + 1),
                                  (f"{kernel} --no-e2e", ("--no-e2e",), half, a.seed * 10 + 2)):
        t0 = time.monotonic()
        t = fuzz_replays(base, work, seed=seed, kinds=every, lines=n, chunk=a.chunk, rate=a.rate, extra=extra,
                         timeout=120)
        _print(f"{label}, every kind, {a.rate:.0%} of lines mutated", t, time.monotonic() - t0)
        failed |= not t.ok

    if a.plain_lines:
        t0 = time.monotonic()
        os.environ["CTE_PURE_PYTHON"] = "1"          # read by the child processes at import
        try:
            t = fuzz_replays(base, work, seed=a.seed * 10 + 3, kinds=every, lines=a.plain_lines, chunk=a.chunk,
                             rate=a.rate, process=True, timeout=300)
        finally:
            del os.environ["CTE_PURE_PYTHON"]
        _print("plain-Python kernel (CTE_PURE_PYTHON=1, child processes), every kind", t, time.monotonic() - t0)
        failed |= not t.ok

    t0 = time.monotonic()
    t = Tally()
    for k in range(5):                              # one 10 MB line in a window of the drive
        mut = LineMutator(a.seed * 100 + k, ("long",), rate=0.0, long_line=10_000_000)
        lines = mut.lines(base[:5000])
        lines.insert(2500 + k, mut._long(base[0])[0])
        t.kinds["long (10 MB)"] += 1
        log = write_lines(work / f"long-{k}.log", lines)
        run = estimator("replay", log, "--out", work / f"long-{k}.out.log", timeout=300)
        t.add(run, log, len(lines))
        log.unlink()
    _print("10 MB lines", t, time.monotonic() - t0)
    failed |= not t.ok

    t0 = time.monotonic()
    refused: Counter = Counter()
    short = write_lines(work / "short.log", [f for f in base if f.t < 4.0])
    t = fuzz_setups(work, short, seed=a.seed * 10 + 4, n=a.setups,
                    default_config=(ROOT / "estimator/data/default_config.toml").read_text(),
                    default_calibration=(ROOT / "estimator/data/default_calibration.toml").read_text(),
                    refused=refused)
    _print(f"{a.setups} fuzzed setups (check-config, then a replay of 4 s of the drive if accepted)", t,
           time.monotonic() - t0)
    accepted = t.runs - a.setups
    print(f"   accepted {accepted}, refused {a.setups - accepted}; refusals by reason (top 15):")
    for reason, n in refused.most_common(15):
        print(f"     {n:4d}  {reason}")
    failed |= not t.ok

    from estimator.calibration import SCHEMA

    t0 = time.monotonic()
    t = Tally()
    corners = corner_calibrations((ROOT / "estimator/data/default_calibration.toml").read_text(), SCHEMA)
    for k, (label, text) in enumerate(corners):
        cal = work / f"corner-{k}.toml"
        cal.write_text(text)
        run = estimator("check-config", "--calibration", cal, timeout=120)
        t.add(run, f"{label} ({cal})")
        if run.code != 0:                          # inside every range: must be accepted and run
            t.bad.append(("a calibration inside the ranges refused", f"{label} ({cal})",
                          (run.stderr.strip().splitlines() or [""])[-1][:300]))
        elif any(ln.startswith("warning: trial") for ln in run.stdout.splitlines()):
            t.notes["accepted, no valid estimate in the trial"] += 1
    _print(f"{len(corners)} calibrations at the ends of the key ranges (check-config's trial)", t,
           time.monotonic() - t0)
    failed |= not t.ok
    print("\nfuzz: " + ("FAILURES above" if failed else "no internal error, traceback or hang"))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
