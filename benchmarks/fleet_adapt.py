#!/usr/bin/env python3
"""Online adaptation on the randomised fleet (issue 13 goals "after 60 s of mixed driving").

    PYTHONPATH=. .venv/bin/python benchmarks/fleet_adapt.py --cars 0-9 --seconds 120 [--json F]

Per test car (vehicle_sim.fleet.draw_car: converter K-curve ±10 %, ECU torque gain ±8 % / bias ±5 N·m,
mass ±25 %, grade ±6 %, wheel scale ±2 %, …) one long mixed drive (the fleet's "random" class, `--seconds`
long: throttle steps and ramps, brakes, coast, up- and downshifts, started in motion) through the bus
path, replayed twice with the nominal packaged calibration: `improved` (adaptation off, the default) and
`improved+adapt` (`[adaptation] enabled`). Printed per car and as median / p90 / worst:

* the learnt parameters at the end of the drive (the last `ParameterEst` frame, 0x313, and its valid
  bits) against the car's truth: mass (%), grade (percentage points of sin θ), the ECU torque gain (%)
  and bias (N·m), the wheel-speed scale (percentage points; truth = the ABS's radius error and the car's
  tyre radius against the calibration's), the converter capacity level (% of the
  drive branch: truth = the mean over the car's K nodes below SR 0.95 of (K_nominal / K_car)²);
* T_c NRMSE (the error over the drive after `--settle` seconds, the torque's peak as scale) with and
  without adaptation, and the ratio;
* the goals of issue 13: mass within 5 %, grade within 0.5 points, ECU bias within 2 % (the gain), T_c
  on a converter off its map within 1.3x the nominal-map error (here: adaptation on vs off on the same
  car is printed; the nominal-map reference is tests/test_obs_adaptation.py's);
* what the valid bits claim (estimator/kernel/adaptation.claims(): |learnt - true| within the claim) against
  the truth, over every ParameterEst frame of the drive: the (car, parameter) pairs valid but off by more
  than the claim at the end and at any time, the share of frames valid and valid but off.

``--friction``: each car's clutches slip with a real friction level off the TCU's model (vehicle_sim params
mu_level_c1/c2, drawn per car uniform in +-15 %), the TCU's ClutchCommand on the bus, and a third replay with
the signal map ours_cmd: the learnt friction scales (the last ClutchFrictionEst frame, 0x315) against the truth,
the time from which each stays within 3 %, and what their valid bits claim (5 %) over every frame. The two
replays above use the map `ours`, which does not map the command (their figures are those without it).

``--logs DIR`` keeps the simulated bus logs (the plant is the slow part) and replays them on the next run;
``--set KEY=VALUE`` sets an [adaptation] key for the adaptive replay (e.g. ``apply_converter=false``).

The estimator never sees the drawn car: the truth columns come from the plant side of this script only.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import fleet as fleet_bench  # noqa: E402
from benchmarks import fleet_bounds, harness  # noqa: E402

#: learnt parameter -> (bus signal, valid bit, bus value -> the unit of the table)
PARAMS = {
    "mass_pct": ("VehicleMassEst", "MassValid"),
    "grade_pp": ("RoadGradeEst", "GradeValid"),
    "conv_pct": ("ConverterCapacityDev", "ConverterScaleValid"),
    "ecu_gain_pct": ("EngineTorqueGainDev", "EngineTorqueGainValid"),
    "ecu_bias_Nm": ("EngineTorqueBiasEst", "EngineTorqueBiasValid"),
    "wheel_pp": ("WheelSpeedScaleEst", "WheelScaleValid"),
}
GOALS = {"mass_pct": 5.0, "grade_pp": 0.5, "ecu_gain_pct": 2.0}


def _claims() -> dict:
    """What a set valid bit claims, |learnt - true| within this, in the table's units (the kernel's CLAIM_*:
    docs/observers.md "Adaptation" item 4)."""
    from estimator.kernel.adaptation import claims

    m, g, k, e, b, w, _f = claims()
    return {"mass_pct": 100 * m, "grade_pp": 100 * g, "conv_pct": 100 * k, "ecu_gain_pct": 100 * e, "ecu_bias_Nm": b,
            "wheel_pp": 100 * w}


def car_truth(car, scenario) -> dict:
    """What the car really is, in the units of the ParameterEst signals (plant side only)."""
    from vehicle_sim import fleet
    from vehicle_sim.params import default_params

    K = np.asarray(car.params.conv_K_nodes[:-1], float)
    sr = np.asarray(fleet.CONVERTER_NODES[:-1], float)
    K0 = fleet.nominal_K(sr)
    keep = sr < 0.95
    prof = car.profile
    grade = scenario.grade[0][1] if isinstance(scenario.grade, tuple) else scenario.grade
    return {"mass_t": car.params.m_v / 1000.0, "grade_pct": 100.0 * math.sin(float(grade)),
            "conv_pct": 100.0 * (float(np.mean((K0[keep] / K[keep]) ** 2)) - 1.0),
            "ecu_gain_pct": 100.0 * (prof.ecu_torque_gain - 1.0), "ecu_bias_Nm": float(prof.ecu_torque_bias),
            # what the estimator sees: the ABS's radius error and the car's own tyre radius against the
            # calibration's (nominal) one, ω_w,meas = (1 + β) ω_w
            "wheel_pct": 100.0 * ((1.0 + float(np.mean(prof.wheel_scale_error))) * car.params.r_w
                                  / default_params().r_w - 1.0)}


def tc_error(truth: dict, est: dict, settle: float) -> float:
    """RMS of the held valid T_c estimate's error after `settle` s, over the drive's peak |T_c|."""
    t = np.asarray(truth["t"], float)
    x = np.asarray(truth["T_c"], float)
    xe, valid = harness.held_estimates(truth, est, "T_c")
    m = valid & (t >= t[0] + settle) & np.isfinite(xe)
    if not m.any():
        return math.inf
    return float(np.sqrt(np.mean((xe[m] - x[m]) ** 2)) / max(np.max(np.abs(x)), 1e-9))


def to_scale(truth: dict, est: dict, settle: float) -> float:
    """T_o's scale error (%): the least-squares gain of the held valid estimate on the truth after
    `settle` s, minus 1 — the road-load law (eq. 22) reads its mass through T_o, so a T_o that reads
    x % high gives a mass x % high."""
    t = np.asarray(truth["t"], float)
    x = np.asarray(truth["T_o"], float)
    xe, valid = harness.held_estimates(truth, est, "T_o")
    m = valid & (t >= t[0] + settle) & np.isfinite(xe)
    den = float(np.sum(x[m] ** 2))
    return 100.0 * (float(np.sum(xe[m] * x[m])) / den - 1.0) if den > 0 else math.nan


def friction_levels(seed: int) -> tuple:
    """The car's clutch friction levels against the TCU's model (--friction): uniform in +-15 %, per car."""
    rng = np.random.default_rng([seed, 7919])
    return tuple(float(x) for x in 1.0 + rng.uniform(-0.15, 0.15, 2))


def replay_friction(log, adaptation: dict | None) -> list:
    """The drive replayed with the signal map ours_cmd and [adaptation] enabled (+ `adaptation` keys): every
    ClutchFrictionEst frame as (t, decoded)."""
    import can

    from benchmarks.harness import with_adaptation
    from estimator.calibration import Section
    from estimator.kernel.pipeline import Pipeline
    from estimator.service.replay import run_replay
    from estimator.service.setup import load_setup
    from dataclasses import replace

    s = load_setup(None, {"estimator": {"variant": "improved"}, "files": {"signal_map": "ours_cmd"}})
    cal = with_adaptation(s.calibration)
    if adaptation:
        cal = replace(cal, adaptation=Section("adaptation", {**cal.adaptation.as_dict(), **adaptation}))
    p = Pipeline(s.config, cal, s.codec, out_codec=s.out_codec)
    with tempfile.TemporaryDirectory(prefix="fleet-fric-") as d:
        out = Path(d) / "est.log"
        run_replay([str(log)], p, out_path=str(out))
        with can.CanutilsLogReader(str(out)) as reader:
            return [(m.timestamp, s.out_codec.decode(p.fric_id, bytes(m.data))) for m in reader
                    if m.arbitration_id == p.fric_id]


def run_car(job: dict) -> dict:
    import dataclasses

    import vehicle_sim
    from vehicle_sim import fleet

    seed, seconds, settle = job["car"], job["seconds"], job["settle"]
    car = fleet.draw_car(seed)
    sc = fleet.fleet_scenario("random", seed, random_duration=seconds)
    row = {"car": seed, "truth": car_truth(car, sc)}
    params, prof, tag = car.params, car.profile, ""
    if job.get("friction"):
        lv = friction_levels(seed)
        params = dataclasses.replace(params, mu_level_c1=lv[0], mu_level_c2=lv[1])
        prof = prof.replace(periods={**prof.periods, "ClutchCommand": 0.010},
                            jitter={**prof.jitter, "ClutchCommand": 2e-4})
        row["truth"]["friction"] = lv
        tag = "-cmd"
    with tempfile.TemporaryDirectory(prefix="fleet-adapt-") as d:
        log = Path(job["logs"] or d) / f"car{seed}-{seconds:g}s{tag}.log"
        if not log.exists():            # (--logs: the bus log of a previous run is replayed again)
            res = vehicle_sim.simulate(sc, params=params)
            tmp = log.with_name(log.stem + ".part.log")
            harness.write_bus_log(res, prof, fleet_bench.sensor_seed(seed, "random"), tmp)
            tmp.replace(log)
        if job.get("friction"):
            row["friction"] = replay_friction(log, job.get("set"))
        for name, variant in (("off", "improved"), ("on", "improved" + fleet_bounds.ADAPT_SUFFIX)):
            est, truth, extras = fleet_bounds.replay_with_extras(log, variant, adaptation=job.get("set"))
            row[f"tc_{name}"] = tc_error(truth, est, settle)
            row[f"to_scale_{name}"] = to_scale(truth, est, settle)
            if name == "on":
                row["learnt"] = extras["params"]
                row["series"] = [(t, p) for t, p in extras["params_all"]]
        row["duration"] = float(truth["t"][-1] - truth["t"][0])
    return row


def errors(row: dict, p: dict | None = None) -> dict:
    """Learnt minus true, per parameter, of the ParameterEst frame p (the last one by default); None where
    its valid bit is 0 (not learnt)."""
    p, tr = (row["learnt"] if p is None else p) or {}, row["truth"]
    if not p:
        return {k: None for k in PARAMS}

    def ok(bit):
        return bool(p.get(bit))

    out = {
        "mass_pct": 100.0 * (p["VehicleMassEst"] / tr["mass_t"] - 1.0) if ok("MassValid") else None,
        "grade_pp": p["RoadGradeEst"] - tr["grade_pct"] if ok("GradeValid") else None,
        "conv_pct": p["ConverterCapacityDev"] - tr["conv_pct"] if ok("ConverterScaleValid") else None,
        "ecu_gain_pct": p["EngineTorqueGainDev"] - tr["ecu_gain_pct"] if ok("EngineTorqueGainValid") else None,
        "ecu_bias_Nm": p["EngineTorqueBiasEst"] - tr["ecu_bias_Nm"] if ok("EngineTorqueBiasValid") else None,
        "wheel_pp": p["WheelSpeedScaleEst"] - tr["wheel_pct"] if ok("WheelScaleValid") else None,
    }
    return out


def claims(rows: list[dict]) -> dict:
    """Per parameter, what its valid bit claims against the truth (CLAIMS): over the (car, parameter) pairs,
    valid at the end / valid at the end but off by more than the claim / off by more than the claim while
    valid in any frame of the drive; over the frames, the share valid and the share valid but off."""
    out = {}
    for k, tol in _claims().items():
        end = end_bad = any_bad = frames = f_valid = f_bad = 0
        for r in rows:
            e = errors(r)[k]
            end += e is not None
            end_bad += e is not None and abs(e) > tol
            bad = False
            for _t, p in r.get("series", []):
                x = errors(r, p)[k]
                frames += 1
                f_valid += x is not None
                if x is not None and abs(x) > tol:
                    f_bad += 1
                    bad = True
            any_bad += bad
        out[k] = {"claim": tol, "cars": len(rows), "valid_end": end, "wrong_end": end_bad, "wrong_any": any_bad,
                  "frames": frames, "frames_valid": f_valid, "frames_wrong": f_bad}
    return out


def format_claims(c: dict) -> str:
    lines = ["| learnt | claim (valid: within) | valid at the end | valid but off, at the end | valid but off, "
             "any time | frames valid | frames valid but off |", "|---|---|---|---|---|---|---|"]
    for k, x in c.items():
        n, f = x["cars"], max(x["frames"], 1)
        lines.append(f"| {k} | {x['claim']:g} | {x['valid_end']} of {n} | {x['wrong_end']} of {n} | "
                     f"{x['wrong_any']} of {n} | {100 * x['frames_valid'] / f:.0f} % | "
                     f"{100 * x['frames_wrong'] / f:.1f} % |")
    tot = sum(x["wrong_end"] for x in c.values()), sum(x["cars"] for x in c.values())
    lines.append("")
    lines.append(f"(car, parameter) valid at the end but off by more than the claim: {tot[0]} of {tot[1]} "
                 f"({100 * tot[0] / max(tot[1], 1):.0f} %); off while valid at any time: "
                 f"{sum(x['wrong_any'] for x in c.values())} of {tot[1]}")
    return "\n".join(lines)


def _f(x, nd=1):
    return "—" if x is None else ("inf" if not math.isfinite(x) else f"{x:+.{nd}f}")


def summary(rows: list[dict]) -> str:
    lines = ["| car | mass % | grade pp | converter % | ECU gain % | ECU bias N·m | wheel pp | T_c off / on % "
             "| T_o scale off / on % |", "|---|---|---|---|---|---|---|---|---|"]
    errs = []
    for r in rows:
        e = errors(r)
        errs.append(e)
        lines.append(f"| {r['car']} | " + " | ".join(_f(e[k]) for k in PARAMS)
                     + f" | {100 * r['tc_off']:.1f} / {100 * r['tc_on']:.1f} | {_f(r['to_scale_off'])} / "
                     f"{_f(r['to_scale_on'])} |")
    lines.append("")
    lines.append("| learnt (valid at the end) | cars learnt | |error| median | p90 | worst | goal | within goal |")
    lines.append("|---|---|---|---|---|---|---|")
    for k in PARAMS:
        v = [abs(e[k]) for e in errs if e[k] is not None]
        if not v:
            lines.append(f"| {k} | 0 of {len(rows)} | — | — | — | {GOALS.get(k, '—')} | — |")
            continue
        g = GOALS.get(k)
        lines.append(f"| {k} | {len(v)} of {len(rows)} | {np.median(v):.2f} | {fleet_bench.p90(v):.2f} | "
                     f"{max(v):.2f} | {g if g is not None else '—'} | "
                     f"{sum(1 for x in v if g is not None and x <= g) if g is not None else '—'} |")
    off = [r["tc_off"] for r in rows]
    on = [r["tc_on"] for r in rows]
    ratio = [b / a for a, b in zip(off, on) if a > 0 and math.isfinite(a) and math.isfinite(b)]
    lines.append("")
    lines.append(f"T_c NRMSE after the settle time, adaptation off: median {100 * np.median(off):.2f} %, p90 "
                 f"{100 * fleet_bench.p90(off):.2f} %; on: median {100 * np.median(on):.2f} %, p90 "
                 f"{100 * fleet_bench.p90(on):.2f} %; on / off per car: median {np.median(ratio):.2f}, "
                 f"worst {max(ratio):.2f}")
    return "\n".join(lines)


def friction_summary(rows: list[dict]) -> str:
    """The learnt clutch friction scales (--friction) against the truth: per car the error at the end, the
    time from which it stays within 3 %, the valid bits; then what the bits claim over every frame."""
    from estimator.kernel.adaptation import claims

    claim = 100.0 * claims()[6]
    lines = ["| car | level c1 / c2 | error c1 / c2 at the end (%) | 1-sigma c1 / c2 (%) | within 3 % from (s) "
             "| valid at the end | frames valid | frames valid but off > claim |", "|---|---|---|---|---|---|---|---|"]
    errs, t_in, n_frames, n_valid, n_bad = [], [], 0, 0, 0
    for r in rows:
        fr, lv = r.get("friction") or [], r["truth"].get("friction")
        if not fr or lv is None:
            continue
        tr = [100.0 * (x - 1.0) for x in lv]
        last = fr[-1][1]
        e = [last[f"Clutch{k}FrictionScaleDev"] - tr[k - 1] for k in (1, 2)]
        errs += [abs(x) for x in e]
        since = []
        for k in (1, 2):
            t0 = None
            for t, p in fr:
                ok = abs(p[f"Clutch{k}FrictionScaleDev"] - tr[k - 1]) <= 3.0
                t0 = (t if t0 is None else t0) if ok else None
            since.append(t0)
            t_in.append(t0 if t0 is not None else math.inf)
        for _t, p in fr:
            for k in (1, 2):
                n_frames += 1
                if p[f"Clutch{k}FrictionValid"]:
                    n_valid += 1
                    n_bad += abs(p[f"Clutch{k}FrictionScaleDev"] - tr[k - 1]) > claim
        lines.append(f"| {r['car']} | {lv[0]:.3f} / {lv[1]:.3f} | {e[0]:+.1f} / {e[1]:+.1f} | "
                     f"{last['Clutch1FrictionSigma']:.1f} / {last['Clutch2FrictionSigma']:.1f} | "
                     + " / ".join("—" if x is None else f"{x - fr[0][0] + 1.0:.0f}" for x in since)
                     + f" | {last['Clutch1FrictionValid']} / {last['Clutch2FrictionValid']} | "
                     f"{n_valid} | {n_bad} |")
    if errs:
        fin = [x for x in t_in if math.isfinite(x)]
        lines.append("")
        lines.append(f"|error| at the end over {len(errs)} clutches: median {np.median(errs):.2f} %, p90 "
                     f"{fleet_bench.p90(errs):.2f} %, worst {max(errs):.2f} %; within 3 % (and staying) by the end: "
                     f"{len(fin)} of {len(t_in)}; frames valid {n_valid} of {n_frames}, valid but off by more than "
                     f"the claim ({claim:g} %): {n_bad}")
    return "\n".join(lines)


def _setting(text: str) -> tuple:
    """KEY=VALUE of --set: the value as TOML reads it (true, 0.17, ...)."""
    import tomllib

    k, sep, v = text.partition("=")
    if not sep or not k.strip():
        raise ValueError(f"--set wants KEY=VALUE, got {text!r}")
    try:
        return k.strip(), tomllib.loads(f"x = {v.strip()}")["x"]
    except tomllib.TOMLDecodeError:
        raise ValueError(f"--set {k.strip()}: {v.strip()!r} is not a TOML value") from None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cars", default="0-9", help="test car seeds (e.g. 0-9)")
    ap.add_argument("--seconds", type=float, default=120.0, help="length of each mixed drive")
    ap.add_argument("--settle", type=float, default=60.0, help="score T_c after this many seconds")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", default="")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="an [adaptation] calibration key for the adaptive replay (e.g. apply_converter=true)")
    ap.add_argument("--friction", action="store_true",
                    help="clutch friction off the TCU's model (+-15 %) and the TCU's command on the bus: the "
                         "clutch friction law (a third replay, signal map ours_cmd)")
    ap.add_argument("--logs", default="", help="keep the simulated bus logs in this directory and replay "
                                               "them again on the next run (the plant is the slow part)")
    a = ap.parse_args(argv)
    try:
        seeds = fleet_bench.parse_seeds(a.cars)
    except ValueError:
        print(f"fleet_adapt: --cars must be seeds like 0-9 or 1,2,5, got {a.cars!r}", file=sys.stderr)
        return 2
    if a.settle >= a.seconds:
        print("fleet_adapt: --settle must be shorter than --seconds", file=sys.stderr)
        return 2
    try:
        sets = dict(_setting(x) for x in a.set)
    except ValueError as e:
        print(f"fleet_adapt: {e}", file=sys.stderr)
        return 2
    if a.logs:
        Path(a.logs).mkdir(parents=True, exist_ok=True)
    jobs = [{"car": s, "seconds": a.seconds, "settle": a.settle, "logs": a.logs, "set": sets,
             "friction": a.friction} for s in seeds]
    rows = harness.map_jobs(run_car, jobs, a.workers)
    print(f"## Adaptation on the fleet: {len(rows)} test cars, one {a.seconds:g} s mixed drive each, "
          f"nominal calibration; learnt - true at the end of the drive\n")
    print(summary(rows))
    c = claims(rows)
    print("\n### What the valid bits claim\n")
    print(format_claims(c))
    if a.friction:
        print("\n### Clutch friction scales (the TCU's command on the bus)\n")
        print(friction_summary(rows))
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
