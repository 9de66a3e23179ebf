#!/usr/bin/env python3
"""Error budget of the fleet (issue 11/13): which of a drawn car's deviations drives an estimate's error.

Oracle runs, benchmark side only: for every (car, class) of the fleet the car is drawn as usual
(vehicle_sim.fleet.draw_car) and then ONE group of its deviations is set back to the nominal car
(``--oracles``); the drive is simulated and replayed through the real bus path exactly as
benchmarks/fleet.py does, the estimator always with the nominal packaged calibration. The drop of the
shift-window NRMSE against the unchanged car (``base``) is what that group costs; ``nominal`` (every group
reset) is what the estimator does on the car it was calibrated for, with the fleet's drives (grade, wound-up
start); ``only_X`` keeps group X drawn and resets every other one (X's cost on its own).

    PYTHONPATH=$PWD nice -n 10 python benchmarks/fleet_budget.py --cars 0-4 --variants improved \\
        --oracles base,converter,ecu,inertia,latency,jitter,rest,nominal --json /tmp/budget.json

``--cache DIR`` keeps the simulated candump logs (keyed by oracle, car, class), so a later run with another
calibration (``--set improved.map_uncertainty=0.1``, for tuning on the tuning cars) replays without
simulating again. ``--set`` changes only what the replay's estimator is given: it never reads the plant.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import fleet as fb, harness  # noqa: E402

#: the groups of deviations a car draws (vehicle_sim/fleet.py) -> what "nominal" is for each
GROUPS = ("converter", "ecu", "ecu_gain", "ecu_lag", "inertia", "latency", "jitter", "rest")


def nominal_group(car, group: str):
    """``car`` with the deviations of ``group`` set back to the nominal car / the production bus."""
    from vehicle_sim.fleet import INERTIAS
    from vehicle_sim.params import default_params
    from vehicle_sim.sensors import PRODUCTION

    P = default_params()
    p, prof = car.params, car.profile
    if group == "converter":
        p = p.with_(conv_sr_nodes=P.conv_sr_nodes, conv_K_nodes=P.conv_K_nodes)
    elif group == "ecu":            # what the estimator assumes of EngineTorqueActual: exact, no lag
        prof = prof.replace(ecu_torque_gain=1.0, ecu_torque_bias=0.0, ecu_torque_tau=0.0)
    elif group == "ecu_gain":       # gain and bias exact, the drawn lag kept
        prof = prof.replace(ecu_torque_gain=1.0, ecu_torque_bias=0.0)
    elif group == "ecu_lag":        # the drawn gain and bias kept, no lag
        prof = prof.replace(ecu_torque_tau=0.0)
    elif group == "inertia":
        p = p.with_(**{n: getattr(P, n) for n in INERTIAS})
    elif group == "latency":
        prof = prof.replace(latency=dict(PRODUCTION.latency))
    elif group == "jitter":
        prof = prof.replace(stamp_jitter=PRODUCTION.stamp_jitter)
    elif group == "rest":           # mass, tyre radius, shafts, clutch friction, wheel-speed scale
        names = ("m_v", "r_w", "k_o", "b_o", "k_in", "zeta_in", "mu_k", "mu_s", "mu_d", "mu_e", "omega_mu", "mu_max")
        p = p.with_(**{n: getattr(P, n) for n in names})
        prof = prof.replace(wheel_scale_error=PRODUCTION.wheel_scale_error)
    else:
        raise ValueError(f"unknown group {group!r} (have: {', '.join(GROUPS)})")
    return replace(car, params=p, profile=prof)


def oracle_car(car, oracle: str):
    if oracle == "base":
        return car
    if oracle == "nominal":
        for g in ("converter", "ecu", "inertia", "latency", "jitter", "rest"):
            car = nominal_group(car, g)
        return car
    if oracle.startswith("only_"):
        keep = oracle[5:]
        for g in ("converter", "ecu", "inertia", "latency", "jitter", "rest"):
            if g != keep and not (keep.startswith("ecu") and g == "ecu"):
                car = nominal_group(car, g)
        if keep not in ("converter", "ecu", "inertia", "latency", "jitter", "rest"):
            raise ValueError(f"unknown oracle {oracle!r}")
        return car
    if "+" in oracle:
        for g in oracle.split("+"):
            car = nominal_group(car, g)
        return car
    return nominal_group(car, oracle)


def _calibration(sets):
    """The packaged calibration with ``section.key=value`` overrides (estimator side only)."""
    from estimator.calibration import Section, load_calibration

    cal = load_calibration()
    for s in sets:
        key, val = s.split("=", 1)
        sec, name = key.split(".", 1)
        old = getattr(cal, sec)
        low = val.strip().lower()
        v = (low == "true") if low in ("true", "false") else float(val)
        cal = replace(cal, **{sec: Section(sec, {**old.as_dict(), name: v})})
    return cal


def replay(log, variant: str, sets) -> tuple[dict, dict]:
    """harness.replay_service with an optionally changed calibration (public API only)."""
    from estimator.kernel.pipeline import Pipeline
    from estimator.service.replay import run_replay
    from estimator.service.setup import load_setup

    base, adapt = (variant[:-6], True) if variant.endswith("+adapt") else (variant, False)
    s = load_setup(None, {"estimator": {"variant": base}})
    cal = _calibration(sets) if sets else s.calibration
    if adapt:
        cal = harness.with_adaptation(cal)
    p = Pipeline(s.config, cal, s.codec, out_codec=s.out_codec)
    res = run_replay([str(log)], p, collect=True)
    return res.estimates, res.truth


def run_job(job: dict) -> list[dict]:
    import vehicle_sim
    from vehicle_sim import fleet

    seed, cls, oracle = job["car"], job["class"], job["oracle"]
    cache = Path(job["cache"])
    log = cache / f"{oracle}-{seed}-{fleet.CLASSES.index(cls)}.log"
    if not log.exists():
        car = oracle_car(fleet.draw_car(seed), oracle)
        sc = fleet.fleet_scenario(cls, seed)
        res = vehicle_sim.simulate(sc, params=car.params)
        tmp = log.with_name(log.stem + ".part.log")
        harness.write_bus_log(res, car.profile, fb.sensor_seed(seed, cls), tmp)
        os.replace(tmp, log)
    rows = []
    for v in job["variants"]:
        try:
            est, truth = replay(log, v, job["sets"])
            sc = fb.score(truth, est)
            rows.append({"car": seed, "class": cls, "oracle": oracle, "variant": v, "metrics": sc["metrics"],
                         "confidently_wrong": sc["confidently_wrong"], "valid_shares": sc["valid_shares"],
                         "error": None})
        except Exception as exc:  # a broken run is a row with an error
            rows.append({"car": seed, "class": cls, "oracle": oracle, "variant": v, "metrics": None,
                         "confidently_wrong": [], "valid_shares": [], "error": f"{type(exc).__name__}: {exc}"})
    return rows


def table(rows, oracles, classes, variants, signal="T_c") -> str:
    """Median / p90 shift NRMSE % of ``signal`` per oracle (rows) and class (columns), and all."""
    out = []
    for v in variants:
        head = ["oracle (reset to nominal)"] + list(classes) + ["all med / p90", "CW T_c..T_o"]
        out += [f"\n{v}, {signal}: median shift NRMSE % per class; all: median / p90\n",
                "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for o in oracles:
            rs = [r for r in rows if r["oracle"] == o and r["variant"] == v]
            if not rs:
                continue
            cells = [o]
            for c in classes:
                st = fb.stats([fb.nrmse_of(r, signal) for r in rs if r["class"] == c])
                cells.append(fb._pct(st["median"]))
            st = fb.stats([fb.nrmse_of(r, signal) for r in rs])
            cells.append(f"{fb._pct(st['median'])} / {fb._pct(st['p90'])}")
            cells.append(str(sum(1 for r in rs for iv in r["confidently_wrong"] if iv["signal"] in fb.GOAL_SIGNALS)))
            out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


def summary(rows, oracles, variants) -> str:
    """Median / p90 shift NRMSE % per oracle for every goal signal (all classes pooled)."""
    out = []
    for v in variants:
        head = ["oracle"] + [f"{s} med / p90" for s in fb.GOAL_SIGNALS] + ["CW T_c..T_o"]
        out += [f"\n{v}: all classes pooled, shift NRMSE %\n", "| " + " | ".join(head) + " |",
                "|" + "---|" * len(head)]
        for o in oracles:
            rs = [r for r in rows if r["oracle"] == o and r["variant"] == v]
            if not rs:
                continue
            cells = [o]
            for s in fb.GOAL_SIGNALS:
                st = fb.stats([fb.nrmse_of(r, s) for r in rs])
                cells.append(f"{fb._pct(st['median'])} / {fb._pct(st['p90'])}")
            cells.append(str(sum(1 for r in rs for iv in r["confidently_wrong"] if iv["signal"] in fb.GOAL_SIGNALS)))
            out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


def main(argv=None) -> int:
    from vehicle_sim import fleet

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cars", default="0-4")
    ap.add_argument("--classes", default=",".join(fleet.CLASSES))
    ap.add_argument("--variants", default="improved")
    ap.add_argument("--oracles", default="base,converter,ecu,inertia,latency,jitter,rest,nominal")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="override a calibration value for the replay (estimator side)")
    ap.add_argument("--cache", default="", help="directory of the simulated logs (kept; default: a temp dir)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", default="")
    a = ap.parse_args(argv)
    seeds = fb.parse_seeds(a.cars)
    classes = [c.strip() for c in a.classes.split(",") if c.strip()]
    variants = [v for v in a.variants.split(",") if v]
    oracles = [o for o in a.oracles.split(",") if o]
    for o in oracles:
        oracle_car(fleet.draw_car(seeds[0]), o)         # unknown names fail here, before any run
    import tempfile

    tmp = None
    if a.cache:
        Path(a.cache).mkdir(parents=True, exist_ok=True)
        cache = a.cache
    else:
        tmp = tempfile.TemporaryDirectory(prefix="budget-")
        cache = tmp.name
    jobs = [{"car": s, "class": c, "oracle": o, "variants": variants, "cache": cache, "sets": a.set}
            for o in oracles for s in seeds for c in classes]
    t0 = time.perf_counter()
    rows = [r for rs in harness.map_jobs(run_job, jobs, a.workers) for r in rs]
    wall = time.perf_counter() - t0
    for r in rows:
        if r["error"]:
            print(f"budget: car {r['car']} {r['class']} {r['oracle']} {r['variant']}: {r['error']}", file=sys.stderr)
    print(f"## Error budget: cars {a.cars}, {len(classes)} classes, oracles {', '.join(oracles)}"
          + (f", calibration {' '.join(a.set)}" if a.set else ""))
    print(summary(rows, oracles, variants))
    for s in ("T_c",):
        print(table(rows, oracles, classes, variants, s))
    print(f"\n{len(rows)} runs in {wall:.0f} s wall ({a.workers} workers, load {os.getloadavg()[0]:.1f})")
    if a.json:
        fb.write_json({"command": "benchmarks/fleet_budget.py " + " ".join(argv or sys.argv[1:]),
                       "rows": rows, "wall_s": wall}, a.json)
    if tmp is not None:
        tmp.cleanup()
    return 1 if any(r["error"] for r in rows) else 0


if __name__ == "__main__":
    sys.exit(main())
