#!/usr/bin/env python3
"""Accuracy benchmark: every variant x sensor profile x named scenario, plus robustness rows.

    .venv/bin/python benchmarks/accuracy.py                       # full table (minutes), 2 workers
    .venv/bin/python benchmarks/accuracy.py --robustness          # + calibration-vs-plant rows
    .venv/bin/python benchmarks/accuracy.py --short --write-baseline   # benchmarks/baseline_accuracy.json

Prints markdown tables (shift window: torque + inertia phase ± 0.5 s; steady window) and the goals of
issue 3 next to the achieved figures; ``--json PATH`` writes every metric. Each case is simulated once
and all variants run on the same bus samples.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import harness  # noqa: E402
from estimator import report  # noqa: E402

VARIANTS = ("paper", "improved", "kalman")
PROFILES = ("paper", "production")
BASELINE_PATH = ROOT / "benchmarks" / "baseline_accuracy.json"
SIGNALS = ("T_c", "T_c1", "T_c2", "T_o")


def run_job(job: dict) -> list[dict]:
    """One case (scenario x profile x perturbation) through every requested variant."""
    from estimator.calibration import load_calibration

    case = harness.case_from_job(job)
    cal = harness.perturbed_calibration(load_calibration(), job.get("cal_perturbation"))
    t0 = time.perf_counter()
    res, meas = harness.simulate_case(case)
    truth = harness.truth_dict(res)
    t_sim = time.perf_counter() - t0
    rows = []
    for v in job["variants"]:
        t1 = time.perf_counter()
        try:
            est, metrics = harness.evaluate_run(truth, meas, cal, v)
            err = None
            if job.get("figures"):
                report.plot_figures(truth, est, job["figures"],
                                    prefix=f"{v}_{case.profile}_{case.name}_".replace(" ", "").replace("%", "pct"))
        except Exception as exc:  # a broken variant is a row with an error, not a dead benchmark
            metrics, err = None, f"{type(exc).__name__}: {exc}"
        rows.append({"variant": v, "profile": case.profile, "scenario": job["scenario"],
                     "perturbation": job.get("label", "nominal"), "metrics": metrics, "error": err,
                     "seconds_sim": t_sim, "seconds_est": time.perf_counter() - t1})
    return rows


def run_jobs(jobs: list[dict], workers: int) -> list[dict]:
    return [r for rows in harness.map_jobs(run_job, jobs, workers) for r in rows]


def _nrmse(row, sig, win):
    m = row.get("metrics")
    if not m:
        return None
    return m["signals"].get(sig, {}).get("windows", {}).get(win, {}).get("nrmse")


def _lag(row, sig, win):
    m = row.get("metrics")
    if not m:
        return None
    return m["signals"].get(sig, {}).get("windows", {}).get(win, {}).get("lag_s")


def goals(rows: list[dict]) -> list[dict]:
    """The goals of issue 3 with the achieved figures (worst case over scenarios)."""
    out = []

    def worst(vals):
        vals = [v for v in vals if v is not None and math.isfinite(v)]
        return max(vals) if vals else None

    nom = [r for r in rows if r["perturbation"] == "nominal" and r["profile"] == "production"]
    imp = [r for r in nom if r["variant"] == "improved"]
    kal = {r["scenario"]: r for r in nom if r["variant"] == "kalman"}
    for sig, lim in (("T_o", 0.03), ("T_c", 0.03), ("T_c1", 0.08), ("T_c2", 0.08)):
        w = worst([_nrmse(r, sig, "shift") for r in imp])
        out.append({"goal": f"improved/production shift {sig} NRMSE <= {100 * lim:.0f} %", "limit": lim,
                    "achieved": w, "met": w is not None and w <= lim})
    for sig in ("T_c", "T_o"):
        w = worst([_lag(r, sig, "shift") for r in imp])
        out.append({"goal": f"improved/production shift {sig} lag <= 20 ms", "limit": 0.020,
                    "achieved": w, "met": w is not None and w <= 0.020})
    w = worst([_nrmse(r, "T_o", "steady") for r in imp])
    out.append({"goal": "improved/production steady T_o NRMSE <= 2 %", "limit": 0.02, "achieved": w,
                "met": w is not None and w <= 0.02})
    ratios = []
    for r in imp:
        k = kal.get(r["scenario"])
        if not k:
            continue
        for sig in SIGNALS:
            for win in ("shift", "steady"):
                a, b = _nrmse(r, sig, win), _nrmse(k, sig, win)
                if a is not None and b:
                    ratios.append(a / b)
    w = worst(ratios)
    out.append({"goal": "improved <= 0.7 x tuned kalman on every signal (shift, steady)", "limit": 0.7,
                "achieved": w, "met": w is not None and w <= 0.7})
    # robustness: perturbed / nominal, per signal in the shift window
    rob = [r for r in rows if r["perturbation"] != "nominal" and r["variant"] == "improved"]
    if rob:
        base = {(r["scenario"], r["profile"]): r for r in imp}
        for group in ("mass", "inertia", "r_w"):
            ratios = []
            for r in rob:
                if not r["perturbation"].startswith(group):
                    continue
                b = base.get((r["scenario"], r["profile"]))
                for sig in SIGNALS:
                    a, n = _nrmse(r, sig, "shift"), _nrmse(b, sig, "shift") if b else None
                    if a is not None and n:
                        ratios.append(a / n)
            w = worst(ratios)
            out.append({"goal": f"improved under the {group} rows <= 2 x nominal error (shift)", "limit": 2.0,
                        "achieved": w, "met": w is not None and w <= 2.0})
    return out


def format_goals(gs: list[dict]) -> str:
    lines = ["| goal | achieved (worst) | met |", "|---|---|---|"]
    for g in gs:
        a = g["achieved"]
        if a is None:
            txt = "—"
        elif "lag" in g["goal"]:
            txt = f"{1000 * a:.1f} ms"
        elif "x " in g["goal"]:
            txt = f"{a:.2f} x"
        else:
            txt = f"{100 * a:.2f} %"
        lines.append(f"| {g['goal']} | {txt} | {'yes' if g['met'] else 'no'} |")
    return "\n".join(lines)


def robustness_table(rows: list[dict]) -> str:
    head = ["perturbation", "variant", "scenario"] + [f"{s} shift %" for s in SIGNALS] + ["T_o steady %"]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r["perturbation"], r["variant"], r["scenario"]]
        cells += [report.pct(_nrmse(r, s, "shift")) for s in SIGNALS]
        cells.append(report.pct(_nrmse(r, "T_o", "steady")))
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--profiles", default=",".join(PROFILES))
    ap.add_argument("--scenarios", default="", help="comma list (default: every named scenario)")
    ap.add_argument("--short", action="store_true", help="the short standard suite of the baseline test")
    ap.add_argument("--robustness", action="store_true", help="add the calibration-vs-plant rows")
    ap.add_argument("--robustness-scenarios", default="", help="comma list (default: the short suite's)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", default="", help="write all metrics here")
    ap.add_argument("--figures", default="", help="write the Figs. 2-8 analogues of every run into this dir")
    ap.add_argument("--write-baseline", action="store_true", help=f"write {BASELINE_PATH.name} (with --short)")
    a = ap.parse_args(argv)
    variants = [v for v in a.variants.split(",") if v]
    if a.short:
        jobs = harness.short_suite_jobs(variants)
    else:
        from vehicle_sim import scenarios

        names = [s for s in a.scenarios.split(",") if s] or list(scenarios.names())
        unknown = sorted(set(names) - set(scenarios.names()))
        if unknown:
            print(f"accuracy: unknown scenario(s) {', '.join(unknown)}", file=sys.stderr)
            return 2
        jobs = [{"scenario": s, "profile": p, "seed": a.seed, "variants": variants}
                for p in a.profiles.split(",") if p for s in names]
    if a.robustness:
        rs = [s for s in a.robustness_scenarios.split(",") if s] or list(harness.SHORT_SCENARIOS)
        jobs += harness.robustness_jobs(rs, variants, seed=a.seed)
    if a.figures:
        for j in jobs:
            j["figures"] = a.figures
    t0 = time.perf_counter()
    rows = run_jobs(jobs, a.workers)
    wall = time.perf_counter() - t0
    nominal = [r for r in rows if r["perturbation"] == "nominal"]
    errs = [r for r in rows if r["error"]]
    for r in errs:
        print(f"accuracy: {r['variant']}/{r['profile']}/{r['scenario']}/{r['perturbation']}: {r['error']}",
              file=sys.stderr)
    ok = [r for r in nominal if r["metrics"]]
    print("## Shift window (torque + inertia phase ± 0.5 s), NRMSE % of the scenario peak\n")
    print(report.markdown_results(ok, window="shift", signals=SIGNALS))
    print("\n## Steady driving (phase 0, outside the shift windows)\n")
    print(report.markdown_results(ok, window="steady", signals=SIGNALS, lag_signal="T_o"))
    rob = [r for r in rows if r["perturbation"] != "nominal" and r["metrics"]]
    if rob:
        print("\n## Robustness: plant (or calibration) perturbed away from the calibration, production\n")
        print(robustness_table(rob))
    gs = goals(rows)
    print("\n## Goals of issue 3\n")
    print(format_goals(gs))
    cpu = sum(r["seconds_sim"] / max(1, len(variants)) + r["seconds_est"] for r in rows)
    print(f"\n{len(jobs)} cases x {len(variants)} variants in {wall:.0f} s wall ({cpu:.0f} s CPU, "
          f"{a.workers} workers)")
    doc = {"command": "benchmarks/accuracy.py " + " ".join(argv if argv is not None else sys.argv[1:]),
           "rows": rows, "goals": gs}
    if a.json:
        report.write_json(doc, a.json)
        print(f"wrote {a.json}")
    if a.write_baseline:
        if not a.short:
            print("accuracy: --write-baseline needs --short (the suite the test re-runs)", file=sys.stderr)
            return 2
        report.write_json(harness.baseline_from_rows(rows), BASELINE_PATH)
        print(f"wrote {BASELINE_PATH}")
    return 1 if errs else 0


if __name__ == "__main__":
    sys.exit(main())
