"""`estimator replay --report` / `estimator report` in bounded memory: what the report scores and draws,
collected as the log streams.

    rc = ReportCollector(TruthCollector(codec))     # run_replay(..., score=True) makes it (res.scored)
    ... rc.row(estimate_row); rc.block() after each block of the replay; rc.finish()
    rc.metrics()        # estimator.evaluate.evaluate()'s dict (estimator/evaluate_stream.py)
    rc.plot_data()      # estimator.plot.PlotData of bounded series (estimator/envelope.py)

State: the running sums of the metrics, a few seconds of pending samples, 2 x 2048 envelope bins per
series and the shift / invalid spans (merged when more than 8192): nothing grows with the log.
"""
from __future__ import annotations

import math

import numpy as np

from estimator.service.replay import TRUTH_CLUTCH, TRUTH_DRIVELINE, TruthCollector

__all__ = ["ReportCollector"]

#: clutch-truth instants waiting for the driveline sample after them (beyond: scored with the last one)
MAX_PENDING = 1 << 17


class ReportCollector:
    """What `replay --report` scores and draws, as the log streams (bounded memory): the estimate rows
    (EstimateCollector's sink) and the SimTruth columns (TruthCollector.take) go block by block into
    estimator.evaluate_stream.StreamEval (evaluate()'s metrics) and into min/max envelopes + spans for the
    figures (estimator.envelope). Truth is on the SimTruthClutch instants, the driveline truth interpolated
    onto them as TruthCollector.arrays does (each instant waits for the driveline sample after it)."""

    def __init__(self, truth: TruthCollector, metrics: bool = True):
        """`metrics=False`: only the figures' series (`estimator plot`), no StreamEval."""
        from estimator.envelope import Envelope, Spans
        from estimator.evaluate import TORQUE_SIGNALS
        from estimator.evaluate_stream import StreamEval

        self.truth = truth
        self.signals = TORQUE_SIGNALS
        self.eval = StreamEval(self.signals) if metrics else None
        self.rows: list = []
        self.n_est = 0
        self.n_clutch = self.n_driveline = 0
        self.env_truth = Envelope(("phase",) + self.signals)
        self.env_est = {True: Envelope(self.signals), False: Envelope(self.signals)}
        self.phase_spans = {1: Spans(), 2: Spans()}
        self.invalid = Spans()
        self._c = {k: np.zeros(0) for k in ("t", "phase", "T_c", "T_c1", "T_c2")}   # clutch truth pending
        self._d = {k: np.zeros(0) for k in ("t", "T_o", "T_L")}                    # driveline truth kept

    def row(self, r) -> None:
        """EstimateCollector's sink: one estimate row (EST_FIELDS order)."""
        self.rows.append(r)
        if len(self.rows) >= 4096:
            self._estimates()

    def _estimates(self) -> None:
        if not self.rows:
            return
        a = np.array(self.rows, dtype=float)
        self.rows = []
        self.n_est += a.shape[0]
        t, valid = a[:, 0], a[:, 2] > 0.5
        vals = {k: a[:, 3 + i] for i, k in enumerate(self.signals)}
        if self.eval is not None:
            self.eval.add_estimates(t, valid, vals)
        for flag, env in self.env_est.items():
            sel = valid == flag
            if sel.any():
                env.add(t[sel], {k: v[sel] for k, v in vals.items()})
        self.invalid.add(t, ~valid)

    def block(self, final: bool = False) -> None:
        """After each block of the replay (truth first: an estimate's truth instants are in by then)."""
        got = self.truth.take()
        c, d = got[TRUTH_CLUTCH], got[TRUTH_DRIVELINE]
        self.n_clutch += len(c["t"])
        self.n_driveline += len(d["t"])
        for k, src in (("t", "t"), ("phase", "TrueShiftPhase"), ("T_c", "TrueClutchTorqueLumped"),
                       ("T_c1", "TrueClutch1Torque"), ("T_c2", "TrueClutch2Torque")):
            self._c[k] = np.concatenate([self._c[k], np.frombuffer(c[src], dtype=float)])
        for k, src in (("t", "t"), ("T_o", "TrueOutputShaftTorque"), ("T_L", "TrueLoadTorque")):
            self._d[k] = np.concatenate([self._d[k], np.frombuffer(d[src], dtype=float)])
        self._truth(final)
        self._estimates()

    def _truth(self, final: bool) -> None:
        t, td = self._c["t"], self._d["t"]
        if not t.size or not td.size:
            return
        k = t.size if final else int(np.searchsorted(t, td[-1], side="right"))
        k = max(k, t.size - MAX_PENDING)     # the driveline truth stopped: the rest held at its last value
        if not k:
            return
        tk = t[:k]
        vals = {name: self._c[name][:k] for name in ("T_c", "T_c1", "T_c2")}
        for name in ("T_o", "T_L"):      # np.interp over the kept samples: those bracketing every pending instant
            vals[name] = np.interp(tk, td, self._d[name])
        phase = self._c["phase"][:k]
        if self.eval is not None:
            self.eval.add_truth(tk, phase, vals)
        self.env_truth.add(tk, {"phase": phase, **vals})
        for p, sp in self.phase_spans.items():
            sp.add(tk, phase == p)
        self._c = {name: v[k:] for name, v in self._c.items()}
        t_next = self._c["t"][0] if self._c["t"].size else math.inf
        j = max(int(np.searchsorted(td, t_next, side="right")) - 1, 0)
        if j:
            self._d = {name: v[j:] for name, v in self._d.items()}

    def finish(self) -> None:
        self.block(final=True)

    @property
    def has_truth(self) -> bool:
        """As TruthCollector's bool: more than one frame of each SimTruth message."""
        return self.n_clutch > 1 and self.n_driveline > 1

    def metrics(self) -> dict:
        return self.eval.finish()

    def plot_data(self):
        """estimator.plot.PlotData of the bounded series: envelopes and spans (a few thousand points)."""
        from estimator.plot import PlotData

        parts = []
        for flag, env in self.env_est.items():
            s = env.series()
            s["valid"] = np.full(s["t"].shape, flag)
            parts.append(s)
        order = np.argsort(np.concatenate([p["t"] for p in parts]), kind="stable")
        est = {k: np.concatenate([p[k] for p in parts])[order] for k in parts[0]}
        return PlotData(est, self.env_truth.series(),
                        spans={"phase": {p: sp.spans() for p, sp in self.phase_spans.items()},
                               "invalid": self.invalid.spans()})
