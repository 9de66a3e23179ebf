#!/usr/bin/env python3
"""The randomised test fleet (issue 11 item 1): cars drawn around the nominal car x scenario classes x
variants, every run through the real bus path, scored against the plant's truth frames.

    .venv/bin/python benchmarks/fleet.py --json /tmp/fleet.json           # 50 test cars (minutes)
    .venv/bin/python benchmarks/fleet.py --reduced                         # the CI fleet of the test
    .venv/bin/python benchmarks/fleet.py --reduced --write-baseline        # benchmarks/fleet_baseline.json

Per run: vehicle_sim.fleet.draw_car(seed) (plant + bus) and fleet_scenario(class, seed) -> simulate ->
plant checks -> sensor model -> frames by the one codec -> candump log (temp) -> the service's replay
in-process (benchmarks.harness.replay_service, public API only) -> estimator.evaluate on the decoded
estimates vs the SimTruth frames. The estimator always runs the nominal packaged calibration.

Prints per scenario class, variant and signal the median / p90 / worst shift-window NRMSE, the valid
share of each shift window after the first second, the "confidently wrong" intervals, and the goals of
issue 11 item 5 next to the achieved figures. Definitions: docs/accuracy.md, "The fleet".
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import fleet_bounds, harness  # noqa: E402

VARIANTS = ("paper", "improved", "kalman")
SIGNALS = ("T_c", "T_c1", "T_c2", "T_o", "T_L")
GOAL_SIGNALS = ("T_c", "T_c1", "T_c2", "T_o")
WINDOWS = ("shift", "all")
BASELINE_PATH = ROOT / "benchmarks" / "fleet_baseline.json"
#: the reduced fleet of the regression test (tests/test_fleet_baseline.py): test cars 0..4, every class
REDUCED_SEEDS = tuple(range(5))
#: goals of issue 11 item 5 (improved, production-like fleet, nominal calibration)
P90_GOALS = {"T_c": 0.04, "T_o": 0.04, "T_c1": 0.10, "T_c2": 0.10}
KALMAN_RATIO_GOAL = 0.7
#: the pair also scored on the instants where both are valid (`common_scores`)
COMMON_PAIR = ("improved", "kalman")
VALID_SHARE_GOAL = 0.95


def sensor_seed(car_seed: int, cls: str) -> int:
    from vehicle_sim.fleet import CLASSES

    return 16 * int(car_seed) + CLASSES.index(cls)


def _trim(metrics: dict) -> dict:
    """The numbers of estimator.evaluate the fleet keeps per run: NRMSE + valid share of each window."""
    out = {}
    for s, d in metrics["signals"].items():
        out[s] = {w: {"nrmse": d["windows"][w]["nrmse"], "valid_fraction": d["windows"][w]["valid_fraction"],
                      "n": d["windows"][w]["n"]} for w in ("all", "shift", "steady")}
        out[s]["scale"] = d["scale"]
    return {"signals": out, "windows": {w: metrics["windows"][w] for w in ("all", "shift", "steady")}}


def simulate_drive(car_seed: int, cls: str):
    """(car, scenario, SimResult, plant problems) of one fleet drive."""
    import vehicle_sim
    from vehicle_sim import fleet

    car = fleet.draw_car(car_seed)
    sc = fleet.fleet_scenario(cls, car_seed)
    res = vehicle_sim.simulate(sc, params=car.params)
    return car, sc, res, fleet.plant_problems(res, sc, cls, car.params)


def write_drive_log(car_seed: int, cls: str, path) -> dict:
    """Simulate one drive and write its candump log; returns what the run record needs."""
    car, sc, res, problems = simulate_drive(car_seed, cls)
    n = harness.write_bus_log(res, car.profile, sensor_seed(car_seed, cls), path)
    return {"car": car_seed, "class": cls, "scenario": sc.name, "duration": float(res.t[-1]), "frames": n,
            "plant_problems": problems, "grade": float(sc.grade[0][1]), "twist0": float(sc.twist0),
            "stamp_jitter_s": car.profile.stamp_jitter,
            "truth_diag": fleet_bounds.truth_shift_energies(res)}      # issue 13: clutch diagnostics


#: which frame flag scores which signal (benchmarks.harness.frame_flag): T_c EstimateValid, T_c1/T_c2
#: SplitEstValid, T_o OutputEstValid, T_L LoadEstValid; the per-signal valid shares of the shift windows
SHARE_SIGNALS = ("T_c", "T_c1", "T_o", "T_L")


def own_flag_metrics(truth: dict, est: dict, signals=SIGNALS) -> dict:
    """estimator.evaluate of each signal over the instants where *its own* frame flag claims it
    (benchmarks.harness.frame_flag; the overall ``valid`` = T_c's and T_o's together would score T_c only where
    T_o is valid too, and T_L wherever T_o is). Windows as evaluate's (their sizes do not depend on a flag)."""
    from estimator.evaluate import evaluate

    out = None
    for s in signals:
        x, valid = harness.held_estimates(truth, est, s)
        e = {"t": truth["t"], s: x, "valid": valid}
        m = evaluate(truth, e, signals=(s,), lags=False)
        if out is None:
            out = m
        else:
            out["signals"][s] = m["signals"][s]
    return out


def score(truth: dict, est: dict) -> dict:
    """Fleet scores of one run: evaluate's NRMSE of each signal on its own flag's instants, the valid shares
    (T_c's flag: the goal; and each signal's own), the confidently-wrong intervals."""
    m = own_flag_metrics(truth, est)
    cw = [iv for s in SIGNALS for iv in harness.confidently_wrong(truth, est, s)]
    return {"metrics": _trim(m), "valid_shares": harness.shift_window_valid_shares(truth, est),
            "valid_shares_by_signal": {s: harness.shift_window_valid_shares(truth, est, signal=s)
                                       for s in SHARE_SIGNALS},
            "confidently_wrong": cw}


def common_scores(truth: dict, ests: dict) -> dict:
    """{variant: {signal: shift NRMSE}} of the variants in ``ests`` scored on the same truth instants:
    those where every one of them claims its estimate valid. Each variant's own validity decides which
    instants its usual NRMSE counts; a variant that is valid only where the drive is easy is scored on
    an easier subset — this puts the comparison with the Kalman baseline on one footing."""
    from estimator.evaluate import evaluate

    t = np.asarray(truth["t"], dtype=float)
    out = {v: {} for v in ests}
    for s in GOAL_SIGNALS:
        held = {v: harness.held_estimates(truth, e, s) for v, e in ests.items()}
        both = np.logical_and.reduce([h[1] for h in held.values()])
        flag = both.astype(float)
        for v, (x, _valid) in held.items():
            e = {"t": t, s: np.where(both, x, 0.0), "valid": flag, "valid_c": flag, "valid_o": flag}
            w = evaluate(truth, e, signals=(s,), lags=False)["signals"][s]["windows"]["shift"]
            out[v][s] = w["nrmse"]
    return out


def run_job(job: dict) -> list[dict]:
    """One (car, class): simulate once, one log, every variant replayed on it."""
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="fleet-") as d:
        log = Path(d) / "drive.log"
        info = write_drive_log(job["car"], job["class"], log)
        t_sim = time.perf_counter() - t0
        rows, kept = [], {}
        for v in job["variants"]:
            t1 = time.perf_counter()
            try:
                est, truth, extras = fleet_bounds.replay_with_extras(      # issue 13: + bounds, diagnostics
                    log, v, job.get("kalman_tuning") if v == "kalman" else None)
                row = {**info, "variant": v, **score(truth, est), "error": None,
                       **fleet_bounds.score_extras(truth, est, extras, info["truth_diag"])}
                if v in COMMON_PAIR:
                    kept[v] = (truth, est)
            except Exception as exc:  # a broken run is a row with an error, not a dead benchmark
                row = {**info, "variant": v, "metrics": None, "valid_shares": [], "confidently_wrong": [],
                       "error": f"{type(exc).__name__}: {exc}"}
            row["seconds_sim"], row["seconds_replay"] = t_sim, time.perf_counter() - t1
            rows.append(row)
        if len(kept) == len(COMMON_PAIR):
            common = common_scores(kept[COMMON_PAIR[0]][0], {v: kept[v][1] for v in COMMON_PAIR})
            for r in rows:
                if r["variant"] in common:
                    r["common_nrmse"] = common[r["variant"]]
    return rows


def jobs_for(seeds, classes, variants) -> list[dict]:
    return [{"car": s, "class": c, "variants": list(variants)} for s in seeds for c in classes]


def run_jobs(jobs: list[dict], workers: int = 2) -> list[dict]:
    return [r for rows in harness.map_jobs(run_job, jobs, workers) for r in rows]


# ------------------------------------------------------------------------------------------ statistics
def nrmse_of(row: dict, signal: str, window: str = "shift") -> float | None:
    """NRMSE of a run; None when the window is empty; inf when it has no valid estimate (a run that
    never claims validity there scores as the worst, not as absent)."""
    m = row.get("metrics")
    if not m:
        return math.inf
    w = m["signals"][signal][window]
    if not m["windows"][window]["n"]:
        return None
    return math.inf if w["nrmse"] is None else float(w["nrmse"])


def p90(vals) -> float:
    """Nearest-rank 90th percentile (the value at rank ceil(0.9 n)): defined with inf entries too."""
    v = sorted(vals)
    return v[max(0, math.ceil(0.9 * len(v)) - 1)] if v else math.nan


def stats(vals) -> dict:
    v = [x for x in vals if x is not None]
    if not v:
        return {"n": 0, "median": None, "p90": None, "worst": None}
    return {"n": len(v), "median": float(np.median(v)), "p90": float(p90(v)), "worst": float(max(v))}


def aggregate(rows: list[dict], classes, variants) -> dict:
    """{variant: {class | "all": {"nrmse": {window: {signal: stats}}, "valid": …, "cw": …}}}."""
    out: dict = {}
    for v in variants:
        out[v] = {}
        for c in list(classes) + ["all"]:
            rs = [r for r in rows if r["variant"] == v and (c == "all" or r["class"] == c)]
            if not rs:
                continue
            nr = {w: {s: stats([nrmse_of(r, s, w) for r in rs]) for s in SIGNALS} for w in WINDOWS}
            shares = [x["share"] for r in rs for x in r["valid_shares"]]
            cw = [iv for r in rs for iv in r["confidently_wrong"]]
            by_sig = {}
            for s in SHARE_SIGNALS:
                x = [w["share"] for r in rs for w in r.get("valid_shares_by_signal", {}).get(s, [])]
                if x:
                    by_sig[s] = {"min": float(min(x)), "median": float(np.median(x)), "mean": float(np.mean(x)),
                                 "below_goal": int(sum(1 for y in x if y < VALID_SHARE_GOAL)), "windows": len(x)}
            out[v][c] = {
                "runs": len(rs),
                "nrmse": nr,
                "valid": {"windows": len(shares), "median": float(np.median(shares)) if shares else None,
                          "min": float(min(shares)) if shares else None,
                          "below_goal": int(sum(1 for x in shares if x < VALID_SHARE_GOAL))},
                "valid_by_signal": by_sig,
                "cw": {s: sum(1 for iv in cw if iv["signal"] == s) for s in SIGNALS},
                "cw_runs": sum(1 for r in rs if any(iv["signal"] in GOAL_SIGNALS for iv in r["confidently_wrong"])),
                "extras": fleet_bounds.aggregate_extras(rs),          # issue 13: bounds, diagnostics
            }
            com = {s: [r["common_nrmse"][s] for r in rs if r.get("common_nrmse") and r["common_nrmse"][s] is not None]
                   for s in GOAL_SIGNALS}
            if any(com.values()):
                out[v][c]["common"] = {s: float(np.median(x)) if x else None for s, x in com.items()}
    return out


def goals(agg: dict) -> list[dict]:
    """Goals of issue 11 item 5 for `improved` over the whole fleet, with how far off they are."""
    imp, kal = agg.get("improved", {}).get("all"), agg.get("kalman", {}).get("all")
    out = []
    if not imp:
        return out
    for s, lim in P90_GOALS.items():
        a = imp["nrmse"]["shift"][s]["p90"]
        out.append({"goal": f"p90 shift NRMSE {s} <= {100 * lim:.0f} %", "limit": lim, "achieved": a,
                    "unit": "%", "met": a is not None and a <= lim})
    if kal:
        for s in SIGNALS:
            a, b = imp["nrmse"]["shift"][s]["median"], kal["nrmse"]["shift"][s]["median"]
            r = a / b if a is not None and b else None
            out.append({"goal": f"median shift NRMSE {s} <= {KALMAN_RATIO_GOAL} x tuned kalman", "limit":
                        KALMAN_RATIO_GOAL, "achieved": r, "unit": "x", "met": r is not None and r <= KALMAN_RATIO_GOAL})
        for s in GOAL_SIGNALS:
            a, b = imp.get("common", {}).get(s), kal.get("common", {}).get(s)
            if a is None or b is None:
                continue
            r = a / b if b else None
            out.append({"goal": f"… the same on the instants both are valid, {s} (reported)", "limit":
                        KALMAN_RATIO_GOAL, "achieved": r, "unit": "x", "met": r is not None and r <= KALMAN_RATIO_GOAL,
                        "note": f"median {100 * a:.1f} vs {100 * b:.1f} %"})
    n_cw = sum(imp["cw"][s] for s in GOAL_SIGNALS)
    out.append({"goal": "confidently-wrong intervals (T_c, T_c1, T_c2, T_o) = 0", "limit": 0, "achieved": n_cw,
                "unit": "count", "met": n_cw == 0})
    out.append({"goal": "… and on T_L (reported, the load estimate)", "limit": 0, "achieved": imp["cw"]["T_L"],
                "unit": "count", "met": imp["cw"]["T_L"] == 0})
    va = imp["valid"]
    out.append({"goal": f"valid share >= {100 * VALID_SHARE_GOAL:.0f} % of every shift window after 1 s",
                "limit": VALID_SHARE_GOAL, "achieved": va["min"], "unit": "%",
                "met": va["min"] is not None and va["min"] >= VALID_SHARE_GOAL,
                "note": f"{va['below_goal']} of {va['windows']} windows below"})
    return out


def _pct(x) -> str:
    if x is None:
        return "—"
    if not math.isfinite(x):
        return "inf"
    return f"{100 * x:.1f}"


def format_goals(gs: list[dict]) -> str:
    lines = ["| goal (improved, whole fleet) | achieved | met | short by |", "|---|---|---|---|"]
    for g in gs:
        a, lim = g["achieved"], g["limit"]
        if g["unit"] == "%":
            txt = _pct(a) + " %"
            gap = abs(a - lim) if a is not None else None
            off = "" if g["met"] or a is None else (f"{_pct(gap)} points" if math.isfinite(a) else "no valid "
                                                   "estimate in a window")
        elif g["unit"] == "x":
            txt = "—" if a is None else f"{a:.2f} x"
            off = "" if g["met"] or a is None else f"{a / lim:.2f} x the goal"
        else:
            txt = str(a)
            off = "" if g["met"] else f"{a} intervals"
        if g.get("note"):
            off = (off + "; " if off else "") + g["note"]
        lines.append(f"| {g['goal']} | {txt} | {'yes' if g['met'] else 'no'} | {off} |")
    return "\n".join(lines)


def format_table(agg: dict, classes, variants, window: str = "shift") -> str:
    """Median / p90 / worst NRMSE % per class, variant, signal; valid share; confidently-wrong count."""
    head = ["class", "variant"] + [f"{s} med/p90/worst" for s in SIGNALS] + ["valid min/med %", "CW T_c..T_o / T_L"]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for c in list(classes) + ["all"]:
        for v in variants:
            a = agg.get(v, {}).get(c)
            if not a:
                continue
            cells = [c if v == variants[0] else "", f"**{v}**" if v == "improved" else v]
            for s in SIGNALS:
                st = a["nrmse"][window][s]
                cells.append("—" if not st["n"] else f"{_pct(st['median'])} / {_pct(st['p90'])} / {_pct(st['worst'])}")
            va = a["valid"]
            cells.append("—" if not va["windows"] else f"{_pct(va['min'])} / {_pct(va['median'])}")
            cells.append(f"{sum(a['cw'][s] for s in GOAL_SIGNALS)} / {a['cw']['T_L']}")
            out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


def format_valid_by_signal(agg: dict, classes, variants) -> str:
    """Valid share of the shift windows after the first second by each signal's own flag: min / median / mean %,
    windows below the goal."""
    head = ["class", "variant"] + [f"{s} ({harness.frame_flag(s)}) min/med/mean, < 95 %" for s in SHARE_SIGNALS]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for c in list(classes) + ["all"]:
        for v in variants:
            a = agg.get(v, {}).get(c)
            if not a or not a.get("valid_by_signal"):
                continue
            cells = [c if v == variants[0] else "", f"**{v}**" if v == "improved" else v]
            for s in SHARE_SIGNALS:
                x = a["valid_by_signal"].get(s)
                cells.append("—" if not x else f"{_pct(x['min'])} / {_pct(x['median'])} / {_pct(x['mean'])}, "
                             f"{x['below_goal']} of {x['windows']}")
            out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


def worst_cases(rows: list[dict], n: int = 15, variant: str | None = None, signals=GOAL_SIGNALS) -> list[dict]:
    """The confidently-wrong intervals (of ``variant``, or all; of ``signals``) ranked by error/peak x
    duration."""
    cases = []
    for r in rows:
        if variant is not None and r["variant"] != variant:
            continue
        for iv in r["confidently_wrong"]:
            if iv["signal"] not in signals:
                continue
            cases.append({"car": r["car"], "class": r["class"], "variant": r["variant"],
                          "stamp_jitter_ms": 1e3 * r["stamp_jitter_s"], "twist0": r["twist0"], **iv})
    cases.sort(key=lambda c: -(c["max_err"] / c["scale"]) * c["duration"])
    return cases[:n]


def format_worst(cases: list[dict]) -> str:
    lines = ["| car | class | variant | signal | t0…t1 s | max err / peak | truth → est N·m | phase | jitter ms |",
             "|---|---|---|---|---|---|---|---|---|"]
    for c in cases:
        lines.append(f"| {c['car']} | {c['class']} | {c['variant']} | {c['signal']} | {c['t0']:.2f}…{c['t1']:.2f} "
                     f"| {100 * c['max_err'] / c['scale']:.0f} % | {c['truth']:.0f} → {c['estimate']:.0f} "
                     f"| {c['phase']} | {c['stamp_jitter_ms']:.1f} |")
    return "\n".join(lines)


def baseline_doc(agg: dict, seeds, classes, variants, command: str) -> dict:
    """What tests/test_fleet_baseline.py holds: p90 shift NRMSE per variant/class/signal and the
    confidently-wrong count per variant, of the fleet that was run (the reduced one)."""
    p = {v: {c: {s: agg[v][c]["nrmse"]["shift"][s]["p90"] for s in SIGNALS} for c in agg[v]} for v in agg}
    cw = {v: sum(agg[v]["all"]["cw"][s] for s in GOAL_SIGNALS) for v in agg}
    return {"note": "p90 of the shift-window NRMSE of the reduced fleet (inf = a class with a window "
                    "without any valid estimate); regenerate: " + command,
            "seeds": list(seeds), "classes": list(classes), "variants": list(variants), "p90": p,
            "confidently_wrong": cw}


def _json_safe(x):
    if isinstance(x, float):
        return x if math.isfinite(x) else ("inf" if x > 0 else "-inf")
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    if isinstance(x, (np.floating, np.integer)):
        return _json_safe(x.item())
    return x


def write_json(doc, path) -> None:
    Path(path).write_text(json.dumps(_json_safe(doc), indent=1, allow_nan=False) + "\n")


def read_json(path) -> dict:
    def fix(x):
        if x == "inf":
            return math.inf
        if isinstance(x, dict):
            return {k: fix(v) for k, v in x.items()}
        if isinstance(x, list):
            return [fix(v) for v in x]
        return x

    return fix(json.loads(Path(path).read_text()))


def parse_seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        if "-" in part:
            a, b = part.split("-", 1)
            out.extend(range(int(a), int(b) + 1))
        else:
            out.append(int(part))
    return out


def main(argv=None) -> int:
    from vehicle_sim import fleet

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cars", default="", help="car seeds, e.g. 0-49 (default: the 50 test cars, "
                    f"{fleet.TEST_SEEDS[0]}-{fleet.TEST_SEEDS[-1]})")
    ap.add_argument("--reduced", action="store_true",
                    help=f"the reduced fleet of the regression test (cars {REDUCED_SEEDS[0]}-{REDUCED_SEEDS[-1]})")
    ap.add_argument("--classes", default=",".join(fleet.CLASSES))
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--kalman-tuning", default="", metavar="TOML",
                    help="a [kalman] tuning file for the kalman variant instead of the packaged one (before/after)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", default="", help="write every run and the aggregates here")
    ap.add_argument("--write-baseline", action="store_true", help=f"write {BASELINE_PATH.name} (with --reduced)")
    ap.add_argument("--from-json", nargs="+", metavar="JSON", default=None,
                    help="no runs: re-aggregate the rows of earlier --json outputs (e.g. variants run apart); "
                    "with --cars/--reduced only those cars' rows")
    a = ap.parse_args(argv)
    try:
        seeds = list(REDUCED_SEEDS) if a.reduced else (parse_seeds(a.cars) if a.cars else list(fleet.TEST_SEEDS))
    except ValueError:
        print(f"fleet: --cars must be seeds like 0-49 or 1,2,5, got {a.cars!r}", file=sys.stderr)
        return 2
    overlap = sorted(set(seeds) & set(fleet.TUNING_SEEDS))
    if overlap:
        print(f"fleet: warning: cars {overlap} are Kalman tuning cars (not a held-out test)", file=sys.stderr)
    classes = [c.strip() for c in a.classes.split(",") if c.strip()]
    bad = [c for c in classes if c not in fleet.CLASSES]
    variants = [v for v in a.variants.split(",") if v]
    if bad:
        print(f"fleet: unknown class(es) {bad} (have: {', '.join(fleet.CLASSES)})", file=sys.stderr)
        return 2
    jobs = jobs_for(seeds, classes, variants)
    if a.kalman_tuning:
        import tomllib

        try:
            tuning = tomllib.loads(Path(a.kalman_tuning).read_text())["kalman"]
        except (OSError, KeyError, tomllib.TOMLDecodeError) as e:
            print(f"fleet: cannot read a [kalman] table from {a.kalman_tuning}: {e}", file=sys.stderr)
            return 2
        for j in jobs:
            j["kalman_tuning"] = tuning
    t0 = time.perf_counter()
    if a.from_json:
        rows = [r for path in a.from_json for r in read_json(path)["rows"]]
        if a.reduced or a.cars:          # a part of the earlier runs (the runs are deterministic)
            rows = [r for r in rows if r["car"] in set(seeds)]
        seeds = sorted({r["car"] for r in rows})
        variants = [v for v in VARIANTS if any(r["variant"] == v for r in rows)]
        classes = [c for c in fleet.CLASSES if any(r["class"] == c for r in rows)]
    else:
        rows = run_jobs(jobs, a.workers)
    wall = time.perf_counter() - t0
    errs = [r for r in rows if r["error"]]
    for r in errs:
        print(f"fleet: car {r['car']} {r['class']} {r['variant']}: {r['error']}", file=sys.stderr)
    phys = {(r["car"], r["class"]): r["plant_problems"] for r in rows if r["plant_problems"]}
    agg = aggregate(rows, classes, variants)
    gs = goals(agg)
    print(f"## Fleet: {len(seeds)} cars x {len(classes)} classes x {len(variants)} variants, nominal calibration\n")
    print("NRMSE % over the shift window (torque + inertia phase ± 0.5 s) of the run's peak |truth|: "
          "median / p90 / worst over the runs; valid share of each shift window after the first second "
          "(min / median); confidently-wrong intervals.\n")
    print(format_table(agg, classes, variants))
    print("\nEach signal is scored on the instants its own frame flag claims it valid: T_c EstimateValid, T_c1/T_c2 "
          "SplitEstValid, T_o OutputEstValid, T_L LoadEstValid; the valid share column is T_c's (EstimateValid).\n")
    print("\n## Valid share of the shift windows after the first second, by each signal's own flag\n")
    print(format_valid_by_signal(agg, classes, variants))
    print("\n## Bounds (issue 13 item 2): share of truth inside the 95 % bound / mean ± half-width 1.96 sigma "
          "as % of peak, shift window, pooled over the valid instants of the runs (goal 90-98 %)\n")
    print(fleet_bounds.format_bounds(agg, classes, variants))
    print("\n## Bounds, whole drive\n")
    print(fleet_bounds.format_bounds(agg, classes, variants, "all"))
    print("\n## Clutch diagnostics (issue 13 item 4): slip energy per shift event (E_1 + E_2) vs the plant's truth, "
          "peak thermal load index\n")
    print(fleet_bounds.format_diag(agg, classes, variants))
    print("\n## Goals of issue 11 item 5\n")
    print(format_goals(gs))
    wc = {v: worst_cases(rows, 40, v) for v in variants}
    wc_load = {v: worst_cases(rows, 10, v, ("T_L",)) for v in variants}
    for v, n in (("improved", 15), ("kalman", 6), ("paper", 4)):
        if wc.get(v):
            print(f"\n## Worst confidently-wrong intervals, {v}, T_c..T_o (error / peak x duration)\n")
            print(format_worst(wc[v][:n]))
    if wc_load.get("improved"):
        print("\n## Worst confidently-wrong intervals, improved, T_L\n")
        print(format_worst(wc_load["improved"][:5]))
    print(f"\nplant problems: {len(phys)} of {len(rows) // max(1, len(variants))} drives"
          + "".join(f"\n  car {k[0]} {k[1]}: {'; '.join(v)}" for k, v in sorted(phys.items())))
    cpu = sum(r["seconds_replay"] for r in rows) + sum(r["seconds_sim"] for r in rows) / max(1, len(variants))
    print(f"{len(rows)} runs in {wall:.0f} s wall ({cpu:.0f} s CPU, {a.workers} workers, load "
          f"{os.getloadavg()[0]:.1f})")
    cmd = "benchmarks/fleet.py " + " ".join(argv if argv is not None else sys.argv[1:])
    if a.json:
        write_json({"command": cmd, "seeds": seeds, "tuning_seeds": list(fleet.TUNING_SEEDS), "classes": classes,
                    "variants": variants, "ranges": fleet.RANGES, "aggregate": agg, "goals": gs,
                    "worst_confidently_wrong": wc, "worst_confidently_wrong_T_L": wc_load, "cars": [fleet.describe(fleet.draw_car(s)) for s in seeds],
                    "rows": rows, "wall_s": wall}, a.json)
        print(f"wrote {a.json}")
    if a.write_baseline:
        if not a.reduced:
            print("fleet: --write-baseline needs --reduced (the fleet the test re-runs)", file=sys.stderr)
            return 2
        write_json(baseline_doc(agg, seeds, classes, variants, ".venv/bin/python benchmarks/fleet.py --reduced "
                                "--write-baseline"), BASELINE_PATH)
        print(f"wrote {BASELINE_PATH}")
    return 1 if errs or phys else 0


if __name__ == "__main__":
    sys.exit(main())
