"""Bounded plot series of a stream: a min/max envelope per time bin and the spans of a flag (pure numpy).

    env = Envelope(("T_c", "T_o"))          # at most 2 x n_bins bins; bins double in width as the log grows
    env.add(t, {"T_c": x, "T_o": y})        # blocks, t non-decreasing
    env.series()                            # {"t": ..., "T_c": ..., "T_o": ...}: 4 points a bin
    sp = Spans(); sp.add(t, on); sp.spans() # [(t0, t1), ...] as estimator.plot.spans gives them

Each bin keeps its first and last sample, minimum and maximum (M4 aggregation): drawn as a line, 4 points
a bin cover every pixel column the raw series would (n_bins >= the figure's width in pixels: 2048 bins for
the report's 880-pixel figures). Spans closer than a bin are merged once there are more than 4 x n_bins.
"""
from __future__ import annotations

from typing import Iterable, Mapping

import numpy as np

__all__ = ["Envelope", "Spans"]


class Envelope:
    def __init__(self, keys: Iterable[str], n_bins: int = 2048, width: float = 0.01):
        self.keys = tuple(keys)
        self.cap = 2 * n_bins
        self.width = width
        self.t0 = None
        self.cnt = np.zeros(self.cap, dtype=np.int64)
        self.tf = np.zeros(self.cap)
        self.tl = np.zeros(self.cap)
        self.st = {k: np.full((4, self.cap), np.nan) for k in self.keys}    # first, min, max, last

    def _merge(self) -> None:
        """Pairs of bins into one (the width doubles)."""
        h = self.cap // 2
        a, b = slice(0, None, 2), slice(1, None, 2)
        ca, cb = self.cnt[a], self.cnt[b]
        both, only_b = (ca > 0) & (cb > 0), (ca == 0) & (cb > 0)
        tf = np.where(ca > 0, self.tf[a], self.tf[b])
        tl = np.where(cb > 0, self.tl[b], self.tl[a])
        for k, s in self.st.items():
            f = np.where(only_b, s[0, b], s[0, a])
            lo = np.where(both, np.fmin(s[1, a], s[1, b]), np.where(only_b, s[1, b], s[1, a]))
            hi = np.where(both, np.fmax(s[2, a], s[2, b]), np.where(only_b, s[2, b], s[2, a]))
            last = np.where(cb > 0, s[3, b], s[3, a])
            s[:, :h] = (f, lo, hi, last)
            s[:, h:] = np.nan
        self.cnt[:h], self.cnt[h:] = ca + cb, 0
        self.tf[:h], self.tl[:h] = tf, tl
        self.width *= 2

    def add(self, t, values: Mapping[str, np.ndarray]) -> None:
        t = np.asarray(t, dtype=float)
        if t.size == 0:
            return
        if self.t0 is None:
            self.t0 = float(t[0])
        while float(t.max()) - self.t0 >= self.cap * self.width:
            self._merge()
        b = np.clip(((t - self.t0) / self.width).astype(np.int64), 0, self.cap - 1)
        order = np.argsort(b, kind="stable")
        b, t = b[order], t[order]
        starts = np.flatnonzero(np.concatenate([[True], b[1:] != b[:-1]]))
        ends = np.concatenate([starts[1:], [b.size]]) - 1
        bins = b[starts]
        old = self.cnt[bins] > 0
        self.tf[bins] = np.where(old, self.tf[bins], t[starts])
        self.tl[bins] = t[ends]
        for k in self.keys:
            x = np.asarray(values[k], dtype=float)[order]
            s = self.st[k]
            with np.errstate(invalid="ignore"):
                lo, hi = np.fmin.reduceat(x, starts), np.fmax.reduceat(x, starts)
            s[0, bins] = np.where(old, s[0, bins], x[starts])
            s[1, bins] = np.where(old, np.fmin(s[1, bins], lo), lo)
            s[2, bins] = np.where(old, np.fmax(s[2, bins], hi), hi)
            s[3, bins] = x[ends]
        self.cnt[bins] += ends - starts + 1

    def series(self) -> dict[str, np.ndarray]:
        """{"t", key...}: per occupied bin its first, extreme, other extreme and last sample (4 points; the
        extremes in the order the bin runs: down when its last value is below its first)."""
        occ = np.flatnonzero(self.cnt > 0)
        tf, tl = self.tf[occ], self.tl[occ]
        t = np.stack([tf, tf + (tl - tf) / 3.0, tf + 2.0 * (tl - tf) / 3.0, tl], axis=1).ravel()
        out = {"t": t}
        for k, s in self.st.items():
            f, lo, hi, last = (s[i, occ] for i in range(4))
            down = last < f
            out[k] = np.stack([f, np.where(down, hi, lo), np.where(down, lo, hi), last], axis=1).ravel()
        return out


class Spans:
    """(start, end) of the runs of a flag sampled at t (a run ends at its next sample, or at the last)."""

    def __init__(self, cap: int = 8192):
        self.out: list[list[float]] = []
        self.open: float | None = None
        self.t_last = None
        self.cap = cap
        self.gap = 0.0

    def add(self, t, on) -> None:
        t = np.asarray(t, dtype=float)
        on = np.asarray(on, dtype=bool)
        if t.size == 0:
            return
        prev = np.concatenate([[self.open is not None], on[:-1]])
        for i in np.flatnonzero(on != prev):
            if on[i]:
                self.open = float(t[i])
            else:
                self._close(float(t[i]))
        self.t_last = float(t[-1])

    def _close(self, end: float) -> None:
        start, self.open = self.open, None
        if self.out and start - self.out[-1][1] <= self.gap:
            self.out[-1][1] = end
        else:
            self.out.append([start, end])
        while len(self.out) > self.cap:          # bounded: merge the spans closest together
            self.gap = max(2 * self.gap, 1e-3)
            merged = [self.out[0]]
            for a, b in self.out[1:]:
                if a - merged[-1][1] <= self.gap:
                    merged[-1][1] = b
                else:
                    merged.append([a, b])
            self.out = merged

    def spans(self) -> list[tuple[float, float]]:
        out = [(a, b) for a, b in self.out]
        if self.open is not None:
            out.append((self.open, self.t_last))
        return out
