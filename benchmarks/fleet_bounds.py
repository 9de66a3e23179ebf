"""The bound and clutch-diagnostic columns of the fleet (issue 13 items 2 and 4), used by benchmarks/fleet.py.

* Bounds: the 1-sigma of every estimate (`TorqueEstBounds`, decoded from the replay's output) held onto the
  truth instants like the estimates (causal zero-order hold); over the instants where the estimate is
  valid: **coverage** = share with |estimate - truth| <= 1.96 sigma (goal 90-98 %), **sharpness** = mean
  of the 95 % half-width 1.96 sigma as % of the run's peak |truth| (the NRMSE scale). Pooled over the
  instants of every run of a class (per window: shift, all).
* Clutch diagnostics: the slip energy of each shift event as the estimator sends it
  (`ClutchDiagnostics`, frame at which ShiftCount changes) against the same event rule
  (estimator/kernel/diagnostics.py) run on the plant's truth (T_ck, omega_t - omega_sk, its gears at
  1 ms); events matched by time (the truth event that closed within [-0.6, +0.2] s of the frame). Error
  of the event's total energy E_1 + E_2 in % of the truth; missed / spurious events; peak thermal load
  index (estimate vs truth).
"""
from __future__ import annotations

import math
import tempfile
from pathlib import Path
from typing import Mapping

import numpy as np

Z95 = 1.959963984540054
BOUND_SIGNALS = {"T_c": "ClutchTorqueLumpedSigma", "T_c1": "Clutch1TorqueSigma", "T_c2": "Clutch2TorqueSigma",
                 "T_o": "OutputShaftTorqueSigma", "T_L": "LoadTorqueSigma"}
COVERAGE_GOAL = (0.90, 0.98)
MATCH_WINDOW = (-0.6, 0.2)


# ------------------------------------------------------------------------------------------ truth
def truth_shift_energies(res, cal=None) -> dict:
    """The event rule of the kernel on the plant's truth: [{t, E1, E2}] per closed event + peak loads (%)."""
    from estimator.calibration import load_calibration
    from estimator.kernel.diagnostics import ClutchDiagnostics

    d = ClutchDiagnostics.from_calibration(cal or load_calibration())
    wt = np.asarray(res["omega_t"], dtype=float)
    s1, s2 = wt - np.asarray(res["omega_s1"], dtype=float), wt - np.asarray(res["omega_s2"], dtype=float)
    T1, T2 = np.asarray(res["T_c1"], dtype=float), np.asarray(res["T_c2"], dtype=float)
    ga, gt = np.asarray(res["gear_actual"], dtype=float), np.asarray(res["gear_target"], dtype=float)
    events, peak1, peak2 = [], 0.0, 0.0
    for k, t in enumerate(np.asarray(res.t, dtype=float).tolist()):
        n = d.shift_count
        d.update(t, True, float(T1[k]), float(T2[k]), float(s1[k]), float(s2[k]), float(ga[k]), float(gt[k]))
        if d.shift_count != n:
            events.append({"t": t, "E1": d.last_E1, "E2": d.last_E2})
        peak1, peak2 = max(peak1, d.load1()), max(peak2, d.load2())
    return {"events": events, "peak_load": [peak1, peak2]}


# ------------------------------------------------------------------------------------------ replay
#: a variant name ending in this runs the variant with [adaptation] enabled (issue 13: "improved+adapt")
ADAPT_SUFFIX = "+adapt"


def replay_with_extras(log_path, variant: str, kalman_tuning: Mapping[str, float] | None = None,
                       adaptation: Mapping | None = None):
    """harness.replay_service's replay (public API only), keeping the output log to decode the optional
    messages. Returns (estimates, truth, extras) with extras = {"bounds": {t, sigma per signal},
    "diag": rows (t, count, E1, E2, energy_ok, load1, load2, load_ok), "params": the last ParameterEst
    frame decoded (None without one), "params_all": every ParameterEst frame as (t, decoded)}. ``adaptation``:
    [adaptation] keys set on top of the calibration (with the "+adapt" variants)."""
    import can

    from benchmarks.harness import with_adaptation, with_kalman_tuning
    from estimator.kernel.pipeline import Pipeline
    from estimator.service.replay import run_replay
    from estimator.service.setup import load_setup

    base, adapt = (variant[:-len(ADAPT_SUFFIX)], True) if variant.endswith(ADAPT_SUFFIX) else (variant, False)
    s = load_setup(None, {"estimator": {"variant": base}})
    cal = s.calibration if kalman_tuning is None else with_kalman_tuning(s.calibration, kalman_tuning)
    if adapt:
        cal = with_adaptation(cal)
        if adaptation:
            from dataclasses import replace

            from estimator.calibration import Section
            cal = replace(cal, adaptation=Section("adaptation", {**cal.adaptation.as_dict(), **adaptation}))
    p = Pipeline(s.config, cal, s.codec, out_codec=s.out_codec)
    with tempfile.TemporaryDirectory(prefix="fleet-out-") as d:
        out = Path(d) / "est.log"
        res = run_replay([str(log_path)], p, collect=True, out_path=str(out))
        if res.truth is None:
            raise ValueError(f"{log_path}: no SimTruth frames to score against")
        codec = s.out_codec
        b_id, g_id = p.bounds_id, p.diag_id
        q_id = codec.message("ParameterEst").frame_id if "ParameterEst" in codec else -1
        brows, grows, qrows = [], [], []
        with can.CanutilsLogReader(str(out)) as reader:
            for m in reader:
                if m.arbitration_id == b_id:
                    x = codec.decode(b_id, bytes(m.data))
                    brows.append([m.timestamp] + [x[n] for n in BOUND_SIGNALS.values()])
                elif m.arbitration_id == g_id:
                    x = codec.decode(g_id, bytes(m.data))
                    grows.append((m.timestamp, x["ShiftCount"], 1e3 * x["Clutch1ShiftSlipEnergy"],
                                  1e3 * x["Clutch2ShiftSlipEnergy"], x["ShiftEnergyValid"], x["Clutch1ThermalLoad"],
                                  x["Clutch2ThermalLoad"], x["ThermalLoadValid"]))
                elif m.arbitration_id == q_id:
                    qrows.append((m.timestamp, codec.decode(q_id, bytes(m.data))))
    a = np.array(brows, dtype=float).reshape(-1, 1 + len(BOUND_SIGNALS))
    bounds = {"t": a[:, 0], **{s_: a[:, 1 + i] for i, s_ in enumerate(BOUND_SIGNALS)}}
    params = qrows[-1][1] if qrows else None
    return res.estimates, res.truth, {"bounds": bounds, "diag": grows, "params": params, "params_all": qrows}


# ------------------------------------------------------------------------------------------ scores
def bound_scores(truth: Mapping, est: Mapping, bounds: Mapping) -> dict:
    """Per signal and window (shift, all): valid instants n, inside the 95 % bound, sum of 1.96 sigma,
    the run's peak |truth| (pooled by aggregate())."""
    from benchmarks.harness import held_estimates
    from estimator.evaluate import resample_zoh, windows

    t = np.asarray(truth["t"], dtype=float)
    win = windows(t, np.asarray(truth["phase"]), 0.5)
    masks = {"shift": np.asarray(win["shift"], dtype=bool), "all": np.ones(t.size, dtype=bool)}
    out = {}
    for s in BOUND_SIGNALS:
        x = np.asarray(truth[s], dtype=float)
        xe, valid = held_estimates(truth, est, s)
        sig, has = resample_zoh(bounds["t"], np.asarray(bounds[s], dtype=float), t)
        ok = valid & has & np.isfinite(sig) & np.isfinite(x)
        half = Z95 * np.nan_to_num(sig)
        inside = np.abs(xe - x) <= half
        scale = float(np.max(np.abs(x[np.isfinite(x)]))) if np.isfinite(x).any() else 0.0
        out[s] = {w: {"n": int((ok & m).sum()), "inside": int((ok & m & inside).sum()),
                      "half_sum": float(half[ok & m].sum()), "scale": scale} for w, m in masks.items()}
    return out


def diag_scores(diag_rows, truth_diag: Mapping) -> dict:
    """Estimated shift events matched to the truth's; errors of E_1 + E_2; peak loads."""
    est_events, last = [], 0
    for t, count, e1, e2, ok, _l1, _l2, _lok in diag_rows:
        if count != last:
            last = count
            est_events.append({"t": t, "E1": e1, "E2": e2, "ok": bool(ok)})
    tev = list(truth_diag["events"])
    used, matched, spurious = set(), [], 0
    for e in est_events:
        best = None
        for j, te in enumerate(tev):
            dtm = te["t"] - e["t"]
            if j in used or not (MATCH_WINDOW[0] <= dtm <= MATCH_WINDOW[1]):
                continue
            if best is None or abs(dtm) < abs(tev[best]["t"] - e["t"]):
                best = j
        if best is None:
            spurious += 1
            continue
        used.add(best)
        te = tev[best]
        E, e_ = te["E1"] + te["E2"], e["E1"] + e["E2"]
        matched.append({"t": te["t"], "E_true": E, "E_est": e_, "ok": e["ok"],
                        "err": (e_ - E) / E if E > 100.0 else None})
    peak_est = [max((r[5] for r in diag_rows), default=0.0), max((r[6] for r in diag_rows), default=0.0)]
    return {"matched": matched, "missed": len(tev) - len(used), "spurious": spurious,
            "peak_load_est": peak_est, "peak_load_true": list(truth_diag["peak_load"])}


def score_extras(truth, est, extras, truth_diag) -> dict:
    return {"bounds": bound_scores(truth, est, extras["bounds"]), "diag": diag_scores(extras["diag"], truth_diag)}


# ------------------------------------------------------------------------------------------ aggregate
def aggregate_extras(rows: list[dict]) -> dict:
    """Pooled coverage / sharpness per signal and window; diagnostic energy errors."""
    b = {}
    for s in BOUND_SIGNALS:
        b[s] = {}
        for w in ("shift", "all"):
            parts = [r["bounds"][s][w] for r in rows if r.get("bounds")]
            n = sum(p["n"] for p in parts)
            inside = sum(p["inside"] for p in parts)
            # sharpness: mean over runs of (mean half-width / peak), weighted by the run's instants
            sh = [(p["half_sum"] / p["n"]) / p["scale"] * p["n"] for p in parts if p["n"] and p["scale"] > 0]
            b[s][w] = {"n": n, "coverage": inside / n if n else None,
                       "sharpness": sum(sh) / n if n and sh else None}
    m = [x for r in rows if r.get("diag") for x in r["diag"]["matched"]]
    errs = [abs(x["err"]) for x in m if x["err"] is not None]
    signed = [x["err"] for x in m if x["err"] is not None]
    d = {"events": len(m), "missed": sum(r["diag"]["missed"] for r in rows if r.get("diag")),
         "spurious": sum(r["diag"]["spurious"] for r in rows if r.get("diag")),
         "flagged_ok": sum(1 for x in m if x["ok"]),
         "abs_err_median": float(np.median(errs)) if errs else None,
         "abs_err_p90": float(np.percentile(errs, 90, method="inverted_cdf")) if errs else None,
         "bias_median": float(np.median(signed)) if signed else None,
         "peak_load_est": max((r["diag"]["peak_load_est"][i] for r in rows if r.get("diag") for i in (0, 1)),
                              default=None),
         "peak_load_true": max((r["diag"]["peak_load_true"][i] for r in rows if r.get("diag") for i in (0, 1)),
                               default=None)}
    return {"bounds": b, "diag": d}


def _p(x, nd=1) -> str:
    return "—" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{100 * x:.{nd}f}"


def format_bounds(agg: dict, classes, variants, window: str = "shift") -> str:
    head = ["class", "variant"] + [f"{s} cover / ±width %" for s in BOUND_SIGNALS]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for first, a in _cells(agg, classes, variants):
        cells = first + [f"{_p(a['bounds'][s][window]['coverage'])} / {_p(a['bounds'][s][window]['sharpness'])}"
                         for s in BOUND_SIGNALS]
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


def _cells(agg: dict, classes, variants):
    """([class or "", variant], the run group's extras) per table row, classes then "all"."""
    for c in list(classes) + ["all"]:
        for v in variants:
            a = agg.get(v, {}).get(c, {}).get("extras")
            if a:
                yield [c if v == variants[0] else "", v], a


def format_diag(agg: dict, classes, variants) -> str:
    head = ["class", "variant", "shift events", "missed / spurious", "flagged valid", "|E err| med / p90 %",
            "bias med %", "peak load est / true %"]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for first, a in _cells(agg, classes, variants):
        d = a["diag"]
        pe, pt = d["peak_load_est"], d["peak_load_true"]
        out.append("| " + " | ".join(first + [
            str(d["events"]), f"{d['missed']} / {d['spurious']}", str(d["flagged_ok"]),
            f"{_p(d['abs_err_median'])} / {_p(d['abs_err_p90'])}", _p(d["bias_median"]),
            "—" if pe is None else f"{pe:.1f} / {pt:.1f}"]) + " |")
    return "\n".join(out)
