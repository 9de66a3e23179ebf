#!/usr/bin/env python3
"""What a validity rule would do, offline, on runs recorded by ``benchmarks/cw_diagnose.py --dump DIR``
(issue 11 item 3; the table in docs/accuracy.md "What the confidently-wrong intervals are").

    CTE_PURE_PYTHON=1 PYTHONPATH=$PWD python benchmarks/cw_diagnose.py --cars 1000-1004 --dump /tmp/cw
    PYTHONPATH=$PWD python benchmarks/cw_whatif.py /tmp/cw

Each rule is an extra condition on the recorded frame flags (EstimateValid, SplitEstValid, OutputEstValid),
evaluated on the observer state recorded at each estimate frame (10 ms, not the observer's 1 ms step: an
approximation of the rule built into the kernel). Printed per rule: the confidently-wrong intervals (T_c..T_o
and T_L), the valid share of the shift windows after the first second (T_c's flag: min / median, windows
below 95 %), the split's and T_o's share of the shift windows (min / median / mean) and the NRMSE as
benchmarks/fleet.py computes it (median / p90 over the runs).

The claim of every rule is the fleet's criterion: ``CLAIM`` x the largest |estimate| so far, at least
``FLOOR`` N m. The "converter map" rules are the kernel's T_c claim ([validity] claim_sigmas, docs/observers.md
"Validity") with other factors, on the recorded sig_t / peak_c (a dump made with the packaged claim_sigmas
already has it applied in its flags: record with ``claim_sigmas = 0`` to see it from the start).
"""
from __future__ import annotations

import glob
import math
import pickle
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import fleet, harness  # noqa: E402

CLAIM, FLOOR, Z95 = 0.25, 5.0, 1.96
SIG = ("T_c", "T_c1", "T_c2", "T_o")


def load(d: str) -> list[dict]:
    runs = []
    for p in sorted(glob.glob(str(Path(d) / "*.pkl"))):
        with open(p, "rb") as f:
            r = pickle.load(f)
        rows = r["rows"]
        n = min(len(rows), len(r["est"]["t"]))
        r["st"] = {k: np.array([x[k] for x in rows[:n]], dtype=float) for k in rows[0] if k != "late"}
        r["est"] = {k: np.asarray(v)[:n] for k, v in r["est"].items()}
        runs.append(r)
    return runs


def peak(x) -> np.ndarray:
    return np.maximum.accumulate(np.abs(np.nan_to_num(x)))


def claim(x) -> np.ndarray:
    return np.maximum(CLAIM * peak(x), FLOOR)


def split_residual(st: dict, cal, modes=(3,)) -> np.ndarray:
    """|T_c1 - T_c1 of eqs. (16)-(17)| of the active pair in a shift (0 elsewhere): the clip of a torque-phase
    split (mode 3) or, with modes 1 and 2, the implied torque of the clutch set to 0."""
    r = [float(x) for x in cal.driveline.gear_ratios]
    i_f = cal.driveline.i_f
    out = np.zeros(len(st["t"]))
    for k in range(len(out)):
        ga, gt = st["ga"][k], st["gt"][k]
        if int(st["mode"][k]) not in modes or not (ga == ga and gt == gt) or ga == gt:
            continue
        ga, gt = int(ga), int(gt)
        if ga % 2 == gt % 2 or not (1 <= ga <= len(r) and 1 <= gt <= len(r)):
            continue
        g1, g2 = (ga, gt) if ga % 2 else (gt, ga)
        T_in = (st["T_o"][k] + st["J_o"][k] * st["b_oo"][k]) / i_f
        u1 = (T_in - r[g2 - 1] * st["T_c"][k]) / (r[g1 - 1] - r[g2 - 1])
        out[k] = abs(st["T_c1"][k] - u1)
    return out


def rules(cal) -> dict:
    """name -> f(st) = (extra T_c, split, T_o conditions)."""
    d = cal.driveline

    def ones(st):
        return np.ones(len(st["t"]), dtype=bool)

    def split_claim(st):
        return np.maximum(CLAIM * np.minimum(peak(st["T_c1"]), peak(st["T_c2"])), FLOOR)

    def ecu(st):
        tce = st["TR"] * (st["T_ecu"] - d.J_e * st["dw_e"]) - d.J_t * st["dw_t"]
        e = np.nan_to_num(st["T_c"] - tce)
        lp, a = np.zeros_like(e), 0.0
        for j in range(len(e)):
            a += 0.2 * (e[j] - a)
            lp[j] = a
        return ~((np.abs(lp) > claim(st["T_c"]) + 5.0 * st["TR"]) & (np.abs(st["dw_e"]) < 400.0))

    def map_claim(z, tol=1.0):
        """T_c invalid while z x the converter map's 1-sigma of T_t (the kernel's sig_t, [validity] claim_sigmas;
        scaled by tol) exceeds the claim of T_c's scale (the kernel's peak_c)."""
        def f(st):
            if "sig_t" not in st:
                return ones(st), ones(st), ones(st)
            c = np.maximum(CLAIM * st["peak_c"], FLOOR)
            return z * tol * st["sig_t"] <= c, ones(st), ones(st)
        return f

    out = {
        "none": lambda st: (ones(st), ones(st), ones(st)),
        "torque-phase split outside [0, T_c] by more than the claim (the kernel's)":
            lambda st: (ones(st), split_residual(st, cal) <= split_claim(st), ones(st)),
        "... and the implied torque of a clutch set to 0, every shift":
            lambda st: (ones(st), split_residual(st, cal, (1, 2, 3)) * (st["shifting"] > 0.5) <= split_claim(st),
                        ones(st)),
        "1.96 sigma > claim: split": lambda st: (ones(st), Z95 * np.maximum(st["sig_c1"], st["sig_c2"])
                                                 <= claim(st["T_c"]), ones(st)),
        "1.96 sigma > claim: T_c": lambda st: (Z95 * st["sig_c"] <= claim(st["T_c"]), ones(st), ones(st)),
        "1.96 sigma > claim: T_o": lambda st: (ones(st), ones(st), Z95 * st["sig_o"] <= claim(st["T_o"])),
        "T_c against the ECU's (eq. 1) beyond claim + 5 N m": lambda st: (ecu(st), ones(st), ones(st)),
        "coast branch: 1.96 x 20 % x |T_c| > claim":
            lambda st: (~((st["sr"] > 1.0) & (Z95 * 0.2 * np.abs(st["T_c"]) > claim(st["T_c"]))), ones(st),
                        ones(st)),
    }
    for z in (1.0, 1.5, 2.0, 2.5, 3.0):
        out[f"converter map: {z} x sig_t > claim of T_c (claim_sigmas = {z})"] = map_claim(z)
    return out


def score(r: dict, rule) -> tuple:
    from estimator.evaluate import windows

    est, truth = dict(r["est"]), r["truth"]
    dc, ds, do = rule(r["st"])
    vc = est["valid_c"].astype(bool) & dc
    vs = est.get("valid_s", est["valid_c"]).astype(bool) & ds & vc
    vo = est["valid_o"].astype(bool) & do
    est.update(valid_c=vc, valid_s=vs, valid_o=vo, valid=vc & vs & vo)
    cw = {s: len(harness.confidently_wrong(truth, est, s)) for s in SIG + ("T_L",)}
    shares = [x["share"] for x in harness.shift_window_valid_shares(truth, est)]
    t = np.asarray(truth["t"], dtype=float)
    w = windows(t, np.asarray(truth["phase"]), 0.5)["shift"] & (t >= t[0] + 1.0)
    own = {}
    for s, flag in (("split", "T_c1"), ("T_o", "T_o")):
        v = harness.held_estimates(truth, est, flag)[1]
        own[s] = float(v[w].mean()) if w.any() else None
    m = fleet.own_flag_metrics(truth, est, SIG)         # each signal on its own flag, as the fleet scores it
    nr = {}
    for s in SIG:
        x = m["signals"][s]["windows"]["shift"]["nrmse"]
        nr[s] = None if not m["windows"]["shift"]["n"] else (math.inf if x is None else x)
    return cw, shares, own, nr


def main(argv=None) -> int:
    from estimator.calibration import load_calibration

    argv = sys.argv[1:] if argv is None else argv
    if not argv:
        print(__doc__.split("\n\n")[1])
        return 2
    runs = load(argv[0])
    for name, rule in rules(load_calibration()).items():
        cw, shares, own, nr = {}, [], {"split": [], "T_o": []}, {s: [] for s in SIG}
        for r in runs:
            c, sh, o, n = score(r, rule)
            for k, v in c.items():
                cw[k] = cw.get(k, 0) + v
            shares += sh
            for k, v in o.items():
                if v is not None:
                    own[k].append(v)
            for s in SIG:
                if n[s] is not None:
                    nr[s].append(n[s])
        print(f"{name}\n  CW T_c..T_o {sum(cw[s] for s in SIG)} {dict((s, cw[s]) for s in SIG)}, T_L {cw['T_L']}")
        print(f"  T_c flag, shift windows: min {100 * min(shares):.1f} / median {100 * np.median(shares):.1f} %, "
              f"{sum(1 for x in shares if x < 0.95)} of {len(shares)} below 95 %")
        print("  " + ", ".join(f"{k} {100 * min(v):.0f} / {100 * np.median(v):.0f} / {100 * np.mean(v):.0f} %"
                               for k, v in own.items()))
        print("  NRMSE median/p90 " + " ".join(f"{s} {100 * np.median(nr[s]):.1f}/{100 * fleet.p90(nr[s]):.1f}"
                                               for s in SIG))
    return 0


if __name__ == "__main__":
    sys.exit(main())
