#!/usr/bin/env python3
"""List the "confidently wrong" intervals of a fleet variant with the observer's state in them (issue 11
item 3): for each interval (docs/accuracy.md "The fleet") the car, class, signal, time, duration, error vs
peak, and what `improved` was doing at its start and at its worst instant — carrier mode, gears, shift,
the twist loop's residual against its band, UIO corrections, converter scale, the 1-sigma bound.

    CTE_PURE_PYTHON=1 PYTHONPATH=$PWD python benchmarks/cw_diagnose.py --cars 0-4 [--classes tip-out]
        [--signals T_c,T_c1,T_c2,T_o] [--json /tmp/cw.json]

Diagnostics only: the replay is the fleet's (benchmarks/fleet.py: same drive, log, packaged setup); the
state is read from the observer at every estimate frame through a recording wrapper of the pipeline's
bounds hook, so it needs the plain-Python kernel (CTE_PURE_PYTHON=1; a compiled class cannot be wrapped).
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import fleet, harness  # noqa: E402

FIELDS = ("ga", "gt", "mode", "shifting", "ok", "ok_c", "ok_o", "ok_o_state", "need_ref", "res_o", "res_lim",
          "res_mag", "n_uio", "since_init", "low", "kappa", "kappa_c", "beta", "T_c", "T_c1", "T_c2", "T_o",
          "T_L", "sig_c", "sig_c1", "sig_c2", "sig_o", "sig_L", "innov", "sr")


class Recorder:
    """Stands in for the pipeline's EstimateBounds: records the observer's state, then delegates."""

    def __init__(self, inner, rows: list):
        self.inner, self.rows = inner, rows

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def update_from(self, core, valid: bool) -> None:
        from estimator.kernel.contract import GEAR_ACTUAL, GEAR_TARGET, T_E_ECU

        self.inner.update_from(core, valid)
        o, b, m = core.observer, self.inner, core.meas
        v = m.value
        r = {"t": core.last_t, "valid": bool(valid), "valid_c": bool(core.valid_T_c),
             "valid_o": bool(core.valid_T_o), "ga": v[GEAR_ACTUAL], "gt": v[GEAR_TARGET], "T_ecu": v[T_E_ECU]}
        for k in ("mode_kind", "shifting", "ok", "ok_c", "ok_o", "ok_o_state", "need_ref", "res_o", "res_lim",
                  "res_mag", "n_uio", "low", "kappa", "kappa_c", "kappa_ecu", "kappa_ecu_c", "beta", "T_c", "T_c1",
                  "T_c2", "T_o", "T_L", "mode_ia", "mode_ib", "b_oo", "b_ww", "a_o", "a_w", "T_t", "t_beta",
                  "t_closed", "drift", "dth", "sig_t", "peak_c", "ok_m", "sig_ref", "peak_o", "sig_s", "rate_c",
                  "T_c_cl", "u_cl", "pending", "pair_ia", "pair_ib", "ok_s", "peak_1", "peak_2"):
            r["mode" if k == "mode_kind" else k] = float(getattr(o, k, np.nan))
        r["since_init"] = core.last_t - getattr(o, "t_init", np.nan)
        r["J_o"] = float(getattr(o, "_J_o_now", np.nan))
        if hasattr(o, "tr"):
            r["w_e"], r["w_t"], r["w_s1"], r["w_s2"] = o.tr_e.y, o.tr_t.y, o.tr_s1.y, o.tr_s2.y
            r["dw_e"], r["dw_t"] = o.tr_e.slope, o.tr_t.slope
            r["sr"], r["TR"], r["T_p"] = float(o.tc.SR), float(o.tc.TR), float(o.tc.T_p)
            if hasattr(o, "prior_cn"):      # the map's share left in the coast scale at this SR (1 on the drive side)
                i, w = o._coast_node(r["sr"])
                pn = o.prior_cn
                r["map_share"] = pn[i] + w * (pn[i + 1] - pn[i]) if r["sr"] > 1.0 else 1.0
        r["late"] = [bool(m.late(i)) for i in range(5)]
        r["sig_c"], r["sig_c1"], r["sig_c2"], r["sig_o"], r["sig_L"] = (b.sigma_c, b.sigma_c1, b.sigma_c2,
                                                                        b.sigma_o, b.sigma_L)
        self.rows.append(r)


def replay_recording(log, variant: str):
    from estimator.kernel.pipeline import Pipeline
    from estimator.service.replay import run_replay
    from estimator.service.setup import load_setup

    s = load_setup(None, {"estimator": {"variant": variant}})
    p = Pipeline(s.config, s.calibration, s.codec, out_codec=s.out_codec)
    rows: list = []
    p.bounds = Recorder(p.bounds, rows)
    res = run_replay([str(log)], p, collect=True)
    return res.estimates, res.truth, rows


def state_at(rows: list, t: float) -> dict:
    ts = np.array([r["t"] for r in rows])
    k = int(np.searchsorted(ts, t, side="right")) - 1
    return rows[max(k, 0)]


def run(job: dict) -> list[dict]:
    out = []
    with tempfile.TemporaryDirectory(prefix="cwdiag-") as d:
        log = Path(d) / "drive.log"
        info = fleet.write_drive_log(job["car"], job["class"], log)
        est, truth, rows = replay_recording(log, job["variant"])
        if job.get("dump"):             # for offline what-if analysis of validity rules
            import pickle

            with open(Path(job["dump"]) / f"{job['car']}_{job['class']}.pkl", "wb") as f:
                pickle.dump({"info": info, "est": dict(est), "truth": dict(truth), "rows": rows}, f)
        for s in job["signals"]:
            x = np.asarray(truth[s], dtype=float)
            t = np.asarray(truth["t"], dtype=float)
            xe = harness.held_estimates(truth, est, s)[0]
            for iv in harness.confidently_wrong(truth, est, s):
                a = int(np.argmin(np.abs(t - iv["t0"])))
                b = int(np.argmin(np.abs(t - iv["t1"]))) + 1
                worst_t = t[a + int(np.argmax(np.abs(xe[a:b] - x[a:b])))]
                out.append({"car": job["car"], "class": job["class"], "jitter_ms": 1e3 * info["stamp_jitter_s"],
                            "twist0": info["twist0"], **iv, "at_start": state_at(rows, iv["t0"]),
                            "at_worst": state_at(rows, worst_t), "worst_t": float(worst_t),
                            "before": state_at(rows, iv["t0"] - 0.05)})
    return out


def fmt(c: dict) -> str:
    def st(r):
        return (f"g{r['ga']:.0f}>{r['gt']:.0f} m{r['mode']:.0f}{'S' if r['shifting'] else ''} "
                f"okc{int(r['ok_c'])} oko{int(r['ok_o'])} res {r['res_o']:.0f}/{r['res_lim']:.0f} "
                f"mag {r['res_mag']:.0f} nu{r['n_uio']:.0f} init+{r['since_init']:.2f} sr{r['sr']:.2f} "
                f"k{r['kappa']:.2f}/{r['kappa_c']:.2f} sig c{r['sig_c']:.0f} c1 {r['sig_c1']:.0f} "
                f"c2 {r['sig_c2']:.0f} o {r['sig_o']:.0f} | Tc {r['T_c']:.0f} Tc1 {r['T_c1']:.0f} "
                f"Tc2 {r['T_c2']:.0f} To {r['T_o']:.0f}")
    return (f"{c['car']} {c['class'][:18]:18} {c['signal']:4} {c['t0']:.2f}..{c['t1']:.2f} {c['duration']:.2f}s "
            f"{100 * c['max_err'] / c['scale']:4.0f}% of {c['scale']:.0f} {c['truth']:.0f}->{c['estimate']:.0f} "
            f"ph{c['phase']} jit {c['jitter_ms']:.1f}\n    start: {st(c['at_start'])}\n    worst: "
            f"{st(c['at_worst'])}")


def main(argv=None) -> int:
    from vehicle_sim.fleet import CLASSES

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cars", default="0-4")
    ap.add_argument("--classes", default=",".join(CLASSES))
    ap.add_argument("--variant", default="improved")
    ap.add_argument("--signals", default="T_c,T_c1,T_c2,T_o")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", default="")
    ap.add_argument("--dump", default="", metavar="DIR", help="pickle each run's estimates, truth and states here")
    a = ap.parse_args(argv)
    jobs = [{"car": s, "class": c, "variant": a.variant, "signals": a.signals.split(","),
             "dump": a.dump}
            for s in fleet.parse_seeds(a.cars) for c in a.classes.split(",")]
    if a.dump:
        Path(a.dump).mkdir(parents=True, exist_ok=True)
    cases = [c for cs in harness.map_jobs(run, jobs, a.workers) for c in cs]
    for c in cases:
        print(fmt(c))
    by = {}
    for c in cases:
        by[c["class"]] = by.get(c["class"], 0) + 1
    print(f"\n{len(cases)} intervals; by class {by}")
    if a.json:
        Path(a.json).write_text(json.dumps(fleet._json_safe(cases), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
