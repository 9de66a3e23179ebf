"""Speed of EstimatorCore per variant: microseconds per 1 ms observer step on production-bus data.

Replays one plant scenario's production-profile measurements (vehicle_sim -> sensors -> signal map,
via benchmarks/harness.py) through a fresh EstimatorCore per variant, repeated ``--repeat`` times (min
taken), and prints side by side in one run:

* us/step (process CPU time, so waiting for a shared core does not count) and the real-time factor of
  each variant (1 step = 1 ms of driving),
* the same numbers for a fixed pure-Python reference loop (so a loaded machine shows as a slow
  reference, and the ratio variant/reference is comparable between runs),
* the projection for one hour of driving (3.6 M steps) and the 500x goal (7.2 s per hour).

    .venv/bin/python benchmarks/core_speed.py [--scenario city-cycle] [--variants improved,paper]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))


def reference_loop(n: int = 200_000) -> float:
    """Seconds per iteration of a small fixed float/dict workload (machine-speed yardstick)."""
    d = {"a": 1.0, "b": 2.0}
    t0 = time.process_time()
    x = 0.0
    for i in range(n):
        x += d["a"] * 0.5 + d["b"] * (i & 7)
        d["a"] = x * 1e-9
    return (time.process_time() - t0) / n


def replay(core, meas) -> int:
    """Feed measurements as the service does: update a frame's samples, advance to its time."""
    steps = 0
    i, n = 0, len(meas)
    update, advance = core.update, core.advance
    while i < n:
        t = meas[i][0]
        while i < n and meas[i][0] == t:
            update(meas[i][1], t, meas[i][2])
            i += 1
        steps += len(advance(t))
    return steps


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", default="city-cycle")
    ap.add_argument("--variants", default="improved,paper")
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args(argv)
    import harness
    from estimator.calibration import load_calibration
    from estimator.kernel.core import EstimatorCore

    _, meas = harness.simulate_case(harness.Case(a.scenario, "production", 0))
    cal = load_calibration()
    ref = min(reference_loop() for _ in range(a.repeat))
    print(f"scenario {a.scenario}: {len(meas)} samples, {meas[-1][0] - meas[0][0]:.1f} s of driving")
    print(f"reference loop: {ref * 1e6:.3f} us/iteration")
    print(f"{'variant':10s} {'us/step':>8s} {'x ref':>7s} {'RTF':>7s} {'s/hour':>7s} {'500x goal (<=7.2 s/h)':>22s}")
    for v in [x for x in a.variants.split(",") if x]:
        best = float("inf")
        steps = 0
        for _ in range(a.repeat):
            core = EstimatorCore(cal, v)
            t0 = time.process_time()
            steps = replay(core, meas)
            best = min(best, time.process_time() - t0)
        us = best / steps * 1e6
        per_hour = us * 3.6
        print(f"{v:10s} {us:8.2f} {us / (ref * 1e6):7.1f} {1e3 / us:7.0f} {per_hour:7.1f} "
              f"{'met' if per_hour <= 7.2 else 'not met':>22s}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
