"""`estimator.evaluate.evaluate`'s metrics in one streaming pass with bounded state (pure numpy).

    s = StreamEval(signals=TORQUE_SIGNALS)           # margin 0.5 s, lags within ±0.2 s
    s.add_truth(t, phase, {"T_c": ..., ...})        # blocks of truth samples, t non-decreasing
    s.add_estimates(t, valid, {"T_c": ..., ...})    # blocks of estimates, t non-decreasing (any interleaving)
    metrics = s.finish()                            # the dict evaluate() returns

Same definitions as evaluate() (docs/accuracy.md; the figures come from its `window_figures`,
`window_summary` and `lag_from_curves`), computed from running sums:

- a truth sample is scored once the estimate after it has arrived (causal zero-order hold) and the truth
  has moved `margin` past it (the ±margin dilation of the shift window); until then it waits in a buffer
  (a few seconds of samples: bounded by the distance between the two streams, at most ``max_pending``;
  beyond, the oldest are scored with what is known); the estimates kept are those after the oldest
  pending instant (before any truth: the latest ``max_pending``);
- scale = peak |truth| (a running maximum; NRMSE = sqrt(sum e² / n) / scale at the end);
- dt = median of the truth's sample intervals: a histogram of the exact interval values (a sim log at a
  fixed period has a few dozen distinct ones); above ``max_bins`` distinct values they are rounded to 1 ns
  (then dt is good to 1 ns, not bit for bit);
- lag: the masked cross-correlation of evaluate's `lag_xcorr` expanded into six running sums per candidate
  shift L (pairs, sum of each end, of each end squared, of the product), kept with a look-back of the
  search range; the means are removed at the end. The search range is fixed by the first block's dt
  (±1.25 × max_lag plus a sample); a final dt that would need more gives no lag (None).

Differences from the array form, to rounding: sums in blocks vs numpy's pairwise sums (~1e-15 relative);
the lag's curves from sums instead of FFTs (~1e-12 relative on the correlation, a few 1e-10 relative on the
sub-sample lag); a window whose truth is constant gives no lag (the array form may return a meaningless one).
"""
from __future__ import annotations

import logging
import math
from typing import Iterable, Mapping

import numpy as np

from estimator.evaluate import (_EPS_SCALE, TORQUE_SIGNALS, WINDOWS, _none_if_nan, lag_from_curves,
                                window_figures, window_summary)

__all__ = ["StreamEval", "IntervalMedian"]

log = logging.getLogger("estimator.evaluate")


class IntervalMedian:
    """Median of a stream of numbers with few distinct values (sample intervals): a histogram."""

    def __init__(self, max_bins: int = 1 << 15):
        self.keys = np.zeros(0)
        self.counts = np.zeros(0, dtype=np.int64)
        self.max_bins = max_bins
        self.rounded = False

    def add(self, x: np.ndarray) -> None:
        if x.size == 0:
            return
        if self.rounded:
            x = np.round(x, 9)
        # merge: counts of the old keys plus those of the new values
        new_k, inv = np.unique(np.concatenate([self.keys, x]), return_inverse=True)
        w = np.concatenate([self.counts, np.ones(x.size, dtype=np.int64)])
        self.keys, self.counts = new_k, np.bincount(inv, weights=w, minlength=new_k.size).astype(np.int64)
        if self.keys.size > self.max_bins and not self.rounded:
            self.rounded = True
            new_k, inv = np.unique(np.round(self.keys, 9), return_inverse=True)
            self.keys, self.counts = new_k, np.bincount(inv, weights=self.counts, minlength=new_k.size).astype(np.int64)

    @property
    def n(self) -> int:
        return int(self.counts.sum())

    def median(self) -> float:
        n = self.n
        if n == 0:
            return float("nan")
        cum = np.cumsum(self.counts)
        lo = self.keys[int(np.searchsorted(cum, (n - 1) // 2 + 1))]
        hi = self.keys[int(np.searchsorted(cum, n // 2 + 1))]
        return float(lo) if n % 2 else float((lo + hi) / 2.0)


class _Lag:
    """Running pair sums of one (signal, window) for the lag: per candidate shift L in [-D, D]."""

    __slots__ = ("N", "Pu", "Pv", "Puu", "Pvv", "Puv")

    def __init__(self, D: int):
        for k in self.__slots__:
            setattr(self, k, np.zeros(2 * D + 1))


class _Acc:
    """Running sums of one (signal, window)."""

    __slots__ = ("n", "sq", "mx", "su", "sv", "suu", "svv", "first", "last", "xlo", "xhi", "elo", "ehi", "lag")

    def __init__(self):
        self.n, self.sq, self.mx = 0, 0.0, 0.0
        self.su = self.sv = self.suu = self.svv = 0.0
        self.first = self.last = -1
        self.xlo = self.elo = math.inf
        self.xhi = self.ehi = -math.inf
        self.lag = None


class StreamEval:
    """evaluate() over blocks of truth and estimates (see the module docstring)."""

    def __init__(self, signals: Iterable[str] = TORQUE_SIGNALS, margin: float = 0.5, max_lag: float = 0.2,
                 lags: bool = True, max_pending: int = 1 << 18, block: int = 8192):
        self.signals = tuple(signals)
        self.margin, self.max_lag, self.lags = margin, max_lag, lags
        self.max_pending, self.block = max_pending, block
        S = self.signals
        self.pt = np.zeros(0)                      # pending truth (not yet scored)
        self.pphase = np.zeros(0)
        self.px = {k: np.zeros(0) for k in S}
        self.et = np.zeros(0)                      # estimates some pending truth instant may still hold
        self.ev = np.zeros(0, dtype=bool)
        self.ex = {k: np.zeros(0) for k in S}
        self.shift_t = np.zeros(0)                 # shift-phase instants within margin of the pending ones
        self.t_last = -math.inf
        self.intervals = IntervalMedian()
        self.n_truth = 0                           # truth samples scored (the global index)
        self.n_valid = 0
        self.win_n = {w: 0 for w in WINDOWS}
        self.win_valid = {w: 0 for w in WINDOWS}
        self.scale = {k: 0.0 for k in S}
        self.acc = {(k, w): _Acc() for k in S for w in WINDOWS}
        self.ref: dict[str, tuple[float, float]] = {}   # per signal: (truth, estimate) reference levels
        self.D = None                              # the lag search range (samples), fixed by the first block
        self.look = None                           # look-back of the last D samples: {signal: (u, v)}, masks
        self.forced = 0                            # instants scored before their estimate came (max_pending)
        self.unordered = False

    # ------------------------------------------------------------------------------------ feeding
    def add_truth(self, t, phase, values: Mapping[str, np.ndarray]) -> None:
        t = np.asarray(t, dtype=float)
        if t.size == 0:
            return
        if t[0] < self.t_last or (t.size > 1 and np.any(np.diff(t) < 0)):
            self.unordered = True
        d = np.diff(t) if self.t_last == -math.inf else np.diff(np.concatenate([[self.t_last], t]))
        self.intervals.add(d)
        self.t_last = max(self.t_last, float(t[-1]))
        self.pt = np.concatenate([self.pt, t])
        self.pphase = np.concatenate([self.pphase, np.asarray(phase, dtype=float)])
        for k in self.signals:
            self.px[k] = np.concatenate([self.px[k], np.asarray(values[k], dtype=float)])
        self._advance(False)

    def add_estimates(self, t, valid, values: Mapping[str, np.ndarray]) -> None:
        t = np.asarray(t, dtype=float)
        if t.size == 0:
            return
        if (self.et.size and t[0] < self.et[-1]) or (t.size > 1 and np.any(np.diff(t) < 0)):
            raise ValueError("evaluate: est 't' must be 1-D and non-decreasing")
        self.et = np.concatenate([self.et, t])
        self.ev = np.concatenate([self.ev, np.asarray(valid, dtype=float) > 0.5])
        for k in self.signals:
            self.ex[k] = np.concatenate([self.ex[k], np.asarray(values[k], dtype=float)])
        self._advance(False)
        if not self.pt.size:
            self._drop(0)
            if self.t_last == -math.inf and self.et.size > self.max_pending:    # no truth yet: the latest ones
                j = self.et.size - self.max_pending
                self.et, self.ev = self.et[j:], self.ev[j:]
                self.ex = {k: v[j:] for k, v in self.ex.items()}

    # ------------------------------------------------------------------------------------ scoring
    def _advance(self, final: bool) -> None:
        t = self.pt
        if t.size == 0:
            return
        if final:
            k = t.size
        else:
            k_est = int(np.searchsorted(t, self.et[-1], side="left")) if self.et.size else 0
            k_win = int(np.searchsorted(t + self.margin, self.t_last, side="left"))
            k = min(k_est, k_win)
            if t.size - k > self.max_pending:          # the estimates lag too far: score by what is known
                self.forced += t.size - self.max_pending - k
                k = t.size - self.max_pending
            if k < min(self.block, t.size) and (self.D is None or k < self.block // 8):
                return          # the first block fixes dt's search range; then score in blocks of some size
        while k > 0:
            n = min(k, self.block)
            self._score(n)
            self._drop(n)
            k -= n

    def _score(self, k: int) -> None:
        t, phase = self.pt[:k], self.pphase[:k]
        if self.D is None:
            dt0 = self.intervals.median()
            self.D = int(math.ceil(1.25 * self.max_lag / dt0)) + 1 if dt0 > 0 and math.isfinite(dt0) else 1
        # shift window: a shift-phase instant within ±margin (all of them up to t + margin are known)
        in_shift = (self.pphase == 1) | (self.pphase == 2)
        ts = np.concatenate([self.shift_t, self.pt[in_shift]])
        lo = np.searchsorted(ts, t - self.margin, side="left")
        hi = np.searchsorted(ts, t + self.margin, side="right")
        shift = hi > lo
        wins = {"all": np.ones(k, dtype=bool), "steady": (phase == 0) & ~shift, "shift": shift,
                "torque": phase == 1, "inertia": phase == 2}
        # keep the scored shift instants the next pending ones can still reach
        scored = np.concatenate([self.shift_t, t[in_shift[:k]]])
        t_next = self.pt[k] if self.pt.size > k else t[-1]
        self.shift_t = scored[scored >= t_next - self.margin]
        # causal zero-order hold of the estimates
        idx = np.searchsorted(self.et, t, side="right") - 1
        has = idx >= 0
        ii = np.where(has, idx, 0)
        valid = has & self.ev[ii] if self.et.size else np.zeros(k, dtype=bool)
        self.n_valid += int(valid.sum())
        for w, m in wins.items():
            self.win_n[w] += int(m.sum())
            self.win_valid[w] += int((m & valid).sum())
        base = self.n_truth
        masks = {}
        for name in self.signals:
            x = self.px[name][:k]
            fin = x[np.isfinite(x)]
            if fin.size:
                self.scale[name] = max(self.scale[name], float(np.max(np.abs(fin))))
            xe = np.where(has, self.ex[name][ii], np.nan) if self.et.size else np.full(k, np.nan)
            ok = valid & np.isfinite(xe) & np.isfinite(x)
            if name not in self.ref and ok.any():
                self.ref[name] = (float(x[ok].mean()), float(xe[ok].mean()))
            rx, re = self.ref.get(name, (0.0, 0.0))
            u = np.where(ok, x - rx, 0.0)
            v = np.where(ok, xe - re, 0.0)
            err = xe - x
            for w, wm in wins.items():
                m = wm & ok
                a = self.acc[name, w]
                idxm = np.flatnonzero(m)
                if idxm.size:
                    e = err[m]
                    a.n += int(idxm.size)
                    a.sq += float(np.dot(e, e))
                    a.mx = max(a.mx, float(np.max(np.abs(e))))
                    um, vm = u[m], v[m]
                    a.su += float(um.sum())
                    a.sv += float(vm.sum())
                    a.suu += float(np.dot(um, um))
                    a.svv += float(np.dot(vm, vm))
                    if a.first < 0:
                        a.first = base + int(idxm[0])
                    a.last = base + int(idxm[-1])
                    xm, xem = x[m], xe[m]
                    a.xlo, a.xhi = min(a.xlo, float(xm.min())), max(a.xhi, float(xm.max()))
                    a.elo, a.ehi = min(a.elo, float(xem.min())), max(a.ehi, float(xem.max()))
                masks[name, w] = m
            masks[name] = (u, v)
        if self.lags:
            self._pairs(k, masks)
        self.n_truth += k

    def _pairs(self, k: int, cur: dict) -> None:
        """Add the pairs whose later end is in this block (the earlier end in the block or the look-back)."""
        D = self.D
        if self.look is None:
            self.look = {key: (np.zeros(D), np.zeros(D)) if isinstance(key, str) else np.zeros(D, dtype=bool)
                         for key in cur}
        for name in self.signals:
            u, v = cur[name]
            lu, lv = self.look[name]
            ue, ve = np.concatenate([lu, u]), np.concatenate([lv, v])
            for w in WINDOWS:
                m = cur[name, w]
                me = np.concatenate([self.look[name, w], m])
                a = self.acc[name, w]
                if m.any():
                    fm = me.astype(float)
                    fu, fv = np.where(me, ue, 0.0), np.where(me, ve, 0.0)
                    gm, gu, gv = fm[D:], fu[D:], fv[D:]

                    def cor(F, G):      # [Σ_j F[j - D + s] G[j] for s in 0..D]: s = D - d, the earlier end d back
                        return np.correlate(F, G, "valid")     # (direct sums; no BLAS threads)

                    g = [cor(fm, G) for G in (gm, gv, gv * gv, gu, gu * gu)]  # F = m
                    fwd_u, fwd_uv = cor(fu, gm), cor(fu, gv)                 # F = m u (earlier truth)
                    bwd_v, bwd_uv = cor(fv, gm), cor(fv, gu)                 # F = m v (earlier estimate)
                    fwd_uu = cor(fu * fu, gm)
                    bwd_vv = cor(fv * fv, gm)
                    if a.lag is None:
                        a.lag = _Lag(D)
                    L = a.lag
                    rev = slice(None, None, -1)          # column D-d -> d = 0..D
                    fwd = slice(D, 2 * D + 1)            # L = +d
                    bwd = slice(D, None, -1)             # L = -d (index D-d)
                    N = g[0][rev]
                    L.N[fwd] += N
                    L.N[bwd] += N
                    L.N[D] -= N[0]
                    # forward: truth at the earlier end (u from F), estimate at the later (v from G)
                    L.Pu[fwd] += fwd_u[rev]
                    L.Pv[fwd] += g[1][rev]
                    L.Puu[fwd] += fwd_uu[rev]
                    L.Pvv[fwd] += g[2][rev]
                    L.Puv[fwd] += fwd_uv[rev]
                    # backward: truth at the later end (u from G), estimate at the earlier (v from F)
                    for arr, val in ((L.Pu, g[3]), (L.Pv, bwd_v), (L.Puu, g[4]), (L.Pvv, bwd_vv),
                                     (L.Puv, bwd_uv)):
                        arr[bwd] += val[rev]
                        arr[D] -= val[rev][0]            # d = 0 was added by both
                self.look[name, w] = me[-D:]
            self.look[name] = (ue[-D:], ve[-D:])

    def _drop(self, k: int) -> None:
        self.pt, self.pphase = self.pt[k:], self.pphase[k:]
        for name in self.signals:
            self.px[name] = self.px[name][k:]
        t_next = self.pt[0] if self.pt.size else self.t_last     # (later truth instants come after t_last)
        if self.et.size > 1:    # keep the latest estimate at or before the next instant, and later ones
            j = max(int(np.searchsorted(self.et, t_next, side="right")) - 1, 0)
            if j:
                self.et, self.ev = self.et[j:], self.ev[j:]
                for name in self.signals:
                    self.ex[name] = self.ex[name][j:]

    # ------------------------------------------------------------------------------------ result
    def finish(self) -> dict:
        """Score what is pending; the metrics (evaluate()'s dict)."""
        if self.pt.size:
            if self.D is None and self.intervals.n == 0:
                raise ValueError("evaluate: truth 't' must be a 1-D array of at least 2 samples")
            self._advance(True)
        if self.n_truth < 2:
            raise ValueError("evaluate: truth 't' must be a 1-D array of at least 2 samples")
        if self.forced:
            log.warning("report: %d truth instants scored before their estimate arrived (the estimates lagged "
                        "more than %d truth samples)", self.forced, self.max_pending)
        dt = self.intervals.median()
        nl = int(round(self.max_lag / dt)) if dt > 0 else 0
        out_sig = {}
        for name in self.signals:
            scale = max(self.scale[name], _EPS_SCALE)
            per = {}
            for w in WINDOWS:
                a = self.acc[name, w]
                per[w] = window_figures(a.n, a.sq, a.mx, self.win_n[w], scale)
                per[w]["lag_s"] = _none_if_nan(self._lag(a, nl, dt)) if self.lags else None
            out_sig[name] = {"scale": scale, "windows": per}
        out_win = {w: window_summary(self.win_n[w], self.win_valid[w], dt) for w in WINDOWS}
        return {"signals": out_sig, "windows": out_win, "valid_fraction": float(self.n_valid / self.n_truth),
                "dt": dt, "margin_s": self.margin}

    def _lag(self, a: _Acc, nl: int, dt: float) -> float:
        if a.n < 8 or nl < 1 or a.lag is None:
            return float("nan")
        if not (a.xhi > a.xlo and a.ehi > a.elo):
            return float("nan")              # no variation
        lo, hi = max(0, a.first - nl), min(self.n_truth, a.last + nl + 1)
        nl = min(nl, hi - lo - 1)
        if nl > self.D:
            log.warning("report: the truth's sample interval changed after the first block: no lag")
            return float("nan")
        D, L = self.D, a.lag
        s = slice(D - nl, D + nl + 1)
        mu, nu = a.su / a.n, a.sv / a.n
        N, Pu, Pv, Puu, Pvv, Puv = L.N[s], L.Pu[s], L.Pv[s], L.Puu[s], L.Pvv[s], L.Puv[s]
        r = Puv - nu * Pu - mu * Pv + mu * nu * N
        ea = Puu - 2.0 * mu * Pu + mu * mu * N
        eb = Pvv - 2.0 * nu * Pv + nu * nu * N
        aa = a.suu - mu * a.su
        return lag_from_curves(r, ea, eb, N, a.n, aa, np.arange(-nl, nl + 1), dt)
