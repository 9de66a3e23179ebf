#!/usr/bin/env python3
"""Fit the noise covariances of the ``kalman`` baseline on TRAINING scenarios and write its tuning file.

    .venv/bin/python tools/tune_kalman.py                 # writes estimator/data/kalman_tuning.toml
    .venv/bin/python tools/tune_kalman.py --dry-run       # prints before/after only
    .venv/bin/python tools/tune_kalman.py --fleet 1000-1005 --step 0.5   # train on the fleet's tuning cars

Training data: ``vehicle_sim.scenarios.random_scenario(seed)`` for the seeds ``--seeds`` (never the named
evaluation suite), production sensor profile, sensor seed = scenario seed — or, with ``--fleet CARS``, the
randomised fleet's TUNING cars (``vehicle_sim.fleet.TUNING_SEEDS``, disjoint from the test cars) in every
scenario class, each drive through the real bus path (candump log written once, replayed through the
service for every candidate: ``benchmarks.harness.replay_service``), as benchmarks/fleet.py scores them.

Objective: mean NRMSE of T_c, T_c1, T_c2, T_o over the shift and steady windows
(``benchmarks.harness.mean_nrmse``), averaged over the training runs. Search: deterministic coordinate descent on the log10 noise intensities
(each coordinate tried at ±step in a fixed order, the better side kept; the step halves when a full
sweep brings nothing), at most ``--max-evals`` objective evaluations, the two sides evaluated in
parallel on 2 workers. Same effort budget as the ``improved`` variant's gains got.
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import fields
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import harness  # noqa: E402
from estimator.calibration import kalman_tuning_path, load_kalman_tuning as load_tuning  # noqa: E402
from estimator.kernel.observers.kalman import KalmanTuning  # noqa: E402

TUNING_PATH = kalman_tuning_path()

#: coordinates searched, in this order (the rest keep their current values)
COORDS = ("log_q_Tc", "log_q_Tc_shift", "log_r_t", "log_q_w", "log_r_o", "log_r_s", "log_r_w", "log_q_L",
          "log_r_a", "log_q_g", "log_q_p", "log_r_e", "log_r_open", "log_q_b", "log_q_L_brake")
BOUNDS = (-12.0, 14.0)

_DATA: list = []      # (truth, meas) of the training runs, or candump log paths (--fleet); filled before fork
_CAL = None


def _run_metrics(item, tuning_dict):
    """evaluate() metrics of the kalman variant on one training item (a (truth, meas) pair or a log)."""
    if isinstance(item, (str, Path)):
        from estimator.evaluate import evaluate

        est, truth = harness.replay_service(item, "kalman", tuning_dict)
        return evaluate(truth, est, lags=False)
    truth, meas = item
    return harness.evaluate_run(truth, meas, harness.with_kalman_tuning(_CAL, tuning_dict), "kalman", lags=False)[1]


def _objective(tuning_dict: dict) -> float:
    vals = []
    for item in _DATA:
        try:
            m = _run_metrics(item, tuning_dict)
            v = harness.mean_nrmse(m)
        except (FloatingPointError, ValueError, ArithmeticError, OverflowError):
            v = math.inf
        vals.append(v if math.isfinite(v) else 10.0)    # a diverging filter is just very bad
    return sum(vals) / len(vals)


def load_training(seeds, profile: str):
    from vehicle_sim import scenarios

    data = []
    for s in seeds:
        case = harness.Case(scenarios.random_scenario(s), profile=profile, seed=s)
        res, meas = harness.simulate_case(case)
        data.append((harness.truth_dict(res), meas))
    return data


def load_fleet_training(cars, out_dir: Path) -> list[str]:
    """Candump logs of the fleet's tuning cars in every scenario class (benchmarks/fleet.py's drives)."""
    from benchmarks import fleet as fleet_bench
    from vehicle_sim import fleet

    bad = sorted(set(cars) & set(fleet.TEST_SEEDS))
    if bad:
        raise SystemExit(f"tune_kalman: cars {bad} are fleet TEST cars; train on the tuning cars "
                         f"{fleet.TUNING_SEEDS[0]}-{fleet.TUNING_SEEDS[-1]}")
    logs = []
    for car in cars:
        for cls in fleet.CLASSES:
            path = out_dir / f"car{car}-{cls.replace(' ', '_')}.log"
            fleet_bench.write_drive_log(car, cls, path)
            logs.append(str(path))
    return logs


def write_tuning(tuning: KalmanTuning, path: Path, header: list[str]) -> None:
    lines = ["# Noise intensities of the kalman baseline (log10; see estimator/observers/kalman.py)."]
    lines += ["# " + h for h in header]
    lines += ["", "[kalman]"]
    for f in fields(KalmanTuning):
        lines.append(f"{f.name} = {getattr(tuning, f.name):.4f}")
    path.write_text("\n".join(lines) + "\n")


def main(argv=None) -> int:
    global _DATA, _CAL
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", default="101,102,103,104", help="random_scenario seeds (training set)")
    ap.add_argument("--profile", default="production")
    ap.add_argument("--fleet", default="", metavar="CARS",
                    help="train on these fleet tuning cars (e.g. 1000-1005) in every scenario class instead")
    ap.add_argument("--max-evals", type=int, default=60)
    ap.add_argument("--step", type=float, default=1.0, help="initial log10 step")
    ap.add_argument("--min-step", type=float, default=0.25)
    ap.add_argument("--from-defaults", action="store_true", help="start from the built-in defaults")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default=str(TUNING_PATH))
    ap.add_argument("--dry-run", action="store_true")
    a = ap.parse_args(argv)
    try:
        seeds = [int(s) for s in a.seeds.split(",") if s]
    except ValueError:
        print(f"tune_kalman: --seeds must be comma-separated integers, got {a.seeds!r}", file=sys.stderr)
        return 2
    from estimator.calibration import load_calibration

    _CAL = load_calibration()
    t0 = time.perf_counter()
    tmp = None
    if a.fleet:
        import tempfile

        from benchmarks.fleet import parse_seeds

        try:
            cars = parse_seeds(a.fleet)
        except ValueError:
            print(f"tune_kalman: --fleet must be car seeds like 1000-1005, got {a.fleet!r}", file=sys.stderr)
            return 2
        tmp = tempfile.TemporaryDirectory(prefix="tune-kalman-")
        _DATA = load_fleet_training(cars, Path(tmp.name))
        training = f"--fleet {a.fleet}"
        print(f"training: fleet tuning cars {cars} x every scenario class = {len(_DATA)} drives through the bus "
              f"path, logs written in {time.perf_counter() - t0:.0f} s")
    else:
        _DATA = load_training(seeds, a.profile)
        training = f"--seeds {a.seeds} --profile {a.profile}"
        print(f"training: random_scenario seeds {seeds}, profile {a.profile}, "
              f"{sum(float(tr['t'][-1]) for tr, _ in _DATA):.0f} s simulated in {time.perf_counter() - t0:.0f} s")
    start = KalmanTuning() if a.from_defaults else load_tuning()
    cur = start.as_dict()
    import multiprocessing as mp

    pool = mp.get_context("fork").Pool(min(2, a.workers)) if a.workers > 1 else None
    evals = 0

    def run(cands):
        nonlocal evals
        evals += len(cands)
        return pool.map(_objective, cands) if pool else [_objective(c) for c in cands]

    def header(note):
        return [f"Written by tools/tune_kalman.py {training} --max-evals {a.max_evals} --step {a.step:g}"
                f"{' --from-defaults' if a.from_defaults else ''}",
                f"training objective (mean NRMSE of T_c,T_c1,T_c2,T_o over shift+steady): "
                f"{100 * f_start:.3f} % -> {100 * f_cur:.3f} % {note}"]

    f_start = run([cur])[0]
    f_cur = f_start
    print(f"start: mean NRMSE {100 * f_start:.3f} %")
    step = a.step
    try:
        while step >= a.min_step - 1e-12 and evals < a.max_evals:
            improved = False
            for c in COORDS:
                if evals + 2 > a.max_evals:
                    break
                cands = []
                for sgn in (+1, -1):
                    d = dict(cur)
                    d[c] = min(max(cur[c] + sgn * step, BOUNDS[0]), BOUNDS[1])
                    cands.append(d)
                fs = run(cands)
                j = min(range(2), key=lambda i: (fs[i], i))
                if fs[j] < f_cur - 1e-6:
                    cur, f_cur = cands[j], fs[j]
                    improved = True
                    print(f"  [{evals:3d}] {c} -> {cur[c]:+.2f}: {100 * f_cur:.3f} %", flush=True)
                    if not a.dry_run:   # checkpoint: an interrupted search keeps its best point
                        write_tuning(KalmanTuning(**cur), Path(a.out), header(f"(interrupted at {evals})"))
            if evals + 2 > a.max_evals:
                break                       # budget spent (not a converged step)
            if not improved:
                step /= 2.0
                print(f"  step -> {step:g}")
    finally:
        if pool:
            pool.close()
            pool.join()
        if tmp is not None:
            tmp.cleanup()
    best = KalmanTuning(**cur)
    print(f"before: {100 * f_start:.3f} %   after: {100 * f_cur:.3f} %   ({evals} evaluations, "
          f"{time.perf_counter() - t0:.0f} s)")
    for k, v in cur.items():
        if v != start.as_dict()[k]:
            print(f"  {k}: {start.as_dict()[k]:+.2f} -> {v:+.2f}")
    if not a.dry_run:
        write_tuning(best, Path(a.out), header(f"in {evals} evaluations"))
        print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
