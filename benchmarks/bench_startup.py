"""Start-up of `estimator replay` as a user runs it: a process replaying a 2000-frame candump log (5 s of
driving: start-up dominated), its CPU (user + sys of the child) and wall, median of interleaved runs; next
to `python -c pass`, this tree with the codec cache off (CTE_CACHE_DIR=: the DBC parsed by cantools), and
optionally another checkout (--before DIR, e.g. an older commit unpacked with its compiled modules). Then
`-X importtime` of the replay (this tree, cache warm): self time per top-level package (min of the runs):
what the start-up still imports.

    .venv/bin/python benchmarks/bench_startup.py [--runs 9] [--before DIR] [--importtime-runs 5]
"""
from __future__ import annotations

import argparse
import collections
import os
import statistics
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


sys.path.insert(0, str(ROOT / "benchmarks"))


def tiny_log(path: Path, frames: int = 2000) -> None:
    """The first `frames` lines of the benchmark's 10-minute drive (bench_service.py makes it once)."""
    from bench_service import cached_log

    src, _ = cached_log(10.0)
    with open(src) as f, open(path, "w") as out:
        for _, line in zip(range(frames), f):
            out.write(line)


def replay_cmd(log: Path, out: Path) -> list[str]:
    return [sys.executable, "-m", "estimator", "replay", str(log), "--out", str(out), "--log-level", "error"]


def run(cmd, root: Path, env: dict) -> tuple[float, float, str]:
    """(wall s, child CPU s, stderr) of `cmd` run in checkout `root` (its sources first on the path)."""
    from bench_service import timed

    return timed(cmd, env=dict(os.environ, PYTHONPATH=str(root), **env), cwd=root)


def importtime(cmd, root: Path, env: dict, runs: int) -> dict[str, float]:
    """Self time (s) per top-level package, the minimum over `runs` runs of `python -X importtime`."""
    best: dict[str, float] = {}
    for _ in range(runs):
        _, _, err = run([cmd[0], "-X", "importtime", *cmd[1:]], root, env)
        per: collections.Counter = collections.Counter()
        for line in err.splitlines():
            parts = line.split("|")
            if not line.startswith("import time:") or len(parts) != 3 or "self [us]" in line:
                continue
            per[parts[2].strip().split(".")[0]] += int(parts[0].split(":")[1]) / 1e6
        for k, v in per.items():
            best[k] = min(best.get(k, v), v)
    return best


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=9, help="interleaved runs of each process (median taken)")
    ap.add_argument("--before", type=Path, metavar="DIR", help="another checkout to time the same way")
    ap.add_argument("--importtime-runs", type=int, default=5)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as td:
        td = Path(td)
        log, out = td / "tiny.log", td / "out.log"
        tiny_log(log)
        cache = {"CTE_CACHE_DIR": str(td / "cache")}
        modes = {"python -c pass": ([sys.executable, "-c", "pass"], ROOT, {})}
        if a.before:
            modes[f"before ({a.before})"] = (replay_cmd(log, out), a.before.resolve(), {})
        modes["this tree, codec cache off"] = (replay_cmd(log, out), ROOT, {"CTE_CACHE_DIR": ""})
        modes["this tree, codec cache warm"] = (replay_cmd(log, out), ROOT, cache)
        run(replay_cmd(log, out), ROOT, cache)          # writes the cache record (and the bytecode)
        cpu = {k: [] for k in modes}
        wall = {k: [] for k in modes}
        for _ in range(a.runs):
            for k, (cmd, root, env) in modes.items():
                w, c, _ = run(cmd, root, env)
                wall[k].append(w)
                cpu[k].append(c)
        print(f"== start-up: `estimator replay` of a 2000-frame candump log as a process ({a.runs} interleaved "
              f"runs, median; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores) ==")
        for k in modes:
            print(f"   {k:<40} CPU {statistics.median(cpu[k]) * 1e3:5.0f} ms (min {min(cpu[k]) * 1e3:4.0f})   "
                  f"wall {statistics.median(wall[k]) * 1e3:5.0f} ms")
        per = importtime(replay_cmd(log, out), ROOT, cache, a.importtime_runs)
        top = sorted(per.items(), key=lambda kv: -kv[1])
        print(f"\n== what it imports (this tree, cache warm; -X importtime self time by top-level package, min of "
              f"{a.importtime_runs} runs; {sum(per.values()) * 1e3:.0f} ms in all) ==")
        print("   " + ", ".join(f"{k} {v * 1e3:.1f}" for k, v in top[:24]) + " ms")
        for name in ("cantools", "can", "numpy", "asyncio"):
            print(f"   {name}: {'imported' if name in per else 'not imported'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
