"""The sensor model over a drive fed in pieces: `BusStream` (docs/sensors.md, "Long drives").

    stream = BusStream(run.meta, "production", seed, t0=0.0, t_end=run.t_end,
                       dt=grid_step(run.n_rows, run.save_dt))
    for piece in run.chunks(20.0):                      # consecutive SimResults of one drive
        arrays = stream.feed(piece, final=piece is last) # BusArrays: the frames stamped up to the piece's end

`sensors.bus_sample_arrays(result)` is this model fed the whole record at once; fed piece by piece it
gives the same frames, in the same order, with the same values: every random stream (send delays,
noise, stamps) is drawn in send order from one generator per message / signal, the lags and tooth-wheel
angles carry their state from piece to piece, and each piece keeps a short history of the plant grid
(the longest latency + tooth window + max_age, + 0.1 s) so every sample sees the grid it would see in
the whole record. Frames stamped after the end of a piece wait for the next one (stamp jitter can
reorder frames across a piece boundary). Memory: one piece of the grid plus that history.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Mapping, Sequence

import numpy as np

from .results import SimResult
from .sensors import (_SIGNAL_MAP, G_DEFAULT, INPUT_MESSAGES, M_S_TO_KMH, WHEELS, _AXLES, BusArrays, Lag,
                      MessageSamples, SensorModelError, SensorProfile, ToothAngle, ToothRing, _dbc_signals,
                      _messages, _param, _rng, get_profile, quantise, tooth_read)

__all__ = ["BusStream", "grid_step", "drive_pieces"]


def grid_step(n: int, step: float, block: int = 1 << 20) -> float:
    """``np.median(np.diff(np.arange(n) * step))`` — the sensor model's grid step of a plant record of
    n samples — without building the arrays (the spacing varies in its last bits along the grid)."""
    if n < 2:
        return math.nan
    counts: dict[float, int] = {}
    for i0 in range(0, n - 1, block):
        d = np.diff(np.arange(i0, min(n, i0 + block + 1)) * step)
        for v, c in zip(*np.unique(d, return_counts=True)):
            counts[float(v)] = counts.get(float(v), 0) + int(c)
    m = n - 1

    def kth(k):
        seen = 0
        for v in sorted(counts):
            seen += counts[v]
            if seen > k:
                return v
        raise AssertionError("unreachable")

    return float(np.median(np.array([kth((m - 1) // 2), kth(m // 2)])))


class _Schedule:
    """Send times of one message, ``t0 + phase + k·P·(1 + drift) + delay_k``, handed out in order."""

    def __init__(self, message: str, profile: SensorProfile, seed: int, t0: float, t_end: float):
        P = float(profile.periods[message])
        rng = _rng(seed, "schedule", message)
        phase = profile.phase.get(message)
        if phase is None:
            phase = float(rng.uniform(0.0, P))
        drift = float(rng.uniform(-1.0, 1.0)) * profile.clock_ppm * 1e-6
        self.P, self.Pd, self.rng = P, P * (1.0 + drift), rng
        self.base = t0 + phase
        self.n = int(math.floor((t_end - t0 - phase) / self.Pd + 1e-9)) + 1 if t_end - t0 >= phase else 0
        self.sigma = float(profile.jitter.get(message, 0.0))
        self.k = 0
        self.ahead = np.zeros(0)         # drawn, not yet handed out (send time beyond the last piece)

    def upto(self, t_hi: float) -> np.ndarray:
        """The send times <= t_hi not handed out before."""
        if self.k < self.n:
            k1 = min(self.n, max(self.k, int(math.floor((t_hi - self.base) / self.Pd)) + 2))
            ts = self.base + np.arange(self.k, k1) * self.Pd
            if self.sigma > 0 and ts.size:
                ts = ts + np.minimum(np.abs(self.rng.standard_normal(ts.size)) * self.sigma, 0.45 * self.P)
            self.ahead = np.concatenate((self.ahead, ts))
            self.k = k1
        cut = int(np.searchsorted(self.ahead, t_hi, side="right"))
        out, self.ahead = self.ahead[:cut], self.ahead[cut:]
        return out


class BusStream:
    """The sensor model of one drive (one profile, seed, message set), fed its plant record in order.

    ``t0`` / ``t_end``: first and last sample time of the whole record; ``dt``: its grid step (the
    median spacing, as `grid_step` gives it for a plant run). ``sources``: grid signals to keep for
    `grid` (default: those the messages need)."""

    def __init__(self, meta: Mapping, profile: str | SensorProfile = "production", seed: int = 0,
                 truth: bool = True, noise: bool = True, messages: Sequence[str] | None = None, *,
                 t0: float, t_end: float, dt: float, sources: Sequence[str] | None = None):
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise SensorModelError(f"seed must be a non-negative integer, got {seed!r}")
        self.meta = dict(meta)
        self.p = prof = get_profile(profile)
        self.seed, self.noise = int(seed), bool(noise)
        self.t0, self.t_end, self.dt = float(t0), float(t_end), float(dt)
        self.messages = _messages(prof, truth, messages) if sources is None else []
        self._signals = {m: _dbc_signals(m) for m in self.messages}
        for defs in self._signals.values():
            for s in defs:
                if s.name not in _SIGNAL_MAP:
                    raise SensorModelError(f"the sensor model has no source for DBC signal {s.name!r}")
        self.sources = list(dict.fromkeys(sources if sources is not None else
                                          [_SIGNAL_MAP[s.name][1] for d in self._signals.values() for s in d]))
        self._sched = {m: _Schedule(m, prof, self.seed, self.t0, self.t_end) for m in self.messages}
        self._stamp_rng = {m: _rng(self.seed, "stamp", m) for m in self.messages}
        self._stamp_max = {m: -math.inf for m in self.messages}
        self._noise_rng = {(m, s.name): _rng(self.seed, "noise", s.name)
                           for m, d in self._signals.items() for s in d}
        self._teeth: dict[str, tuple[ToothRing, ToothAngle, str]] = {}
        for d in self._signals.values():
            for s in d:
                kind, source, _ = _SIGNAL_MAP[s.name]
                sensor = prof.speed_sensors.get(s.name)
                if kind == "speed" and sensor is not None and s.name not in self._teeth:
                    if not self.noise:  # same ring angle, no random errors
                        sensor = dataclasses.replace(sensor, pitch_error=0.0, edge_jitter=0.0)
                    ring = ToothRing(sensor, _rng(self.seed, "tooth", s.name))
                    self._teeth[s.name] = (ring, ToothAngle(ring), source)
        self._lag_ecu = Lag(self.dt, prof.ecu_torque_tau)
        self._lag_acc = Lag(self.dt, prof.accel_tau)
        ext = max((t.window + t.max_age for t in prof.speed_sensors.values()), default=0.0)
        self.history = max(prof.latency.values(), default=0.0) + ext + 0.1    # s of grid kept
        self.t = np.zeros(0)
        self._grid: dict[str, np.ndarray] = {}
        self._angle: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self._held: dict[str, tuple[np.ndarray, dict]] = {}
        self._p_brake_unit: str | None = None
        self._piece: SimResult | None = None

    @classmethod
    def whole(cls, result: SimResult, profile: str | SensorProfile = "production", seed: int = 0,
              truth: bool = True, noise: bool = True, messages: Sequence[str] | None = None,
              sources: Sequence[str] | None = None) -> "BusStream":
        """The model of a record given whole (its own first/last time and median spacing)."""
        if not isinstance(result, SimResult):
            raise SensorModelError(f"expected a SimResult, got {type(result).__name__}")
        if len(result) < 2:
            raise SensorModelError("SimResult needs at least two samples")
        return cls(result.meta, profile, seed, truth, noise, messages, t0=float(result.t[0]),
                   t_end=float(result.t[-1]), dt=float(np.median(np.diff(result.t))), sources=sources)

    # -------------------------------------------------------------- the grid
    def extend(self, piece: SimResult) -> None:
        """Append the next piece of the record to the grid (and its derived signals, tooth angles)."""
        if not isinstance(piece, SimResult):
            raise SensorModelError(f"expected a SimResult, got {type(piece).__name__}")
        if not len(piece):
            return
        self._piece = piece
        new = {name: self._derive(piece, name) for name in self.sources}
        keep = self.t.size
        self.t = np.concatenate((self.t, piece.t)) if keep else piece.t
        for name, arr in new.items():
            self._grid[name] = np.concatenate((self._grid[name], arr)) if keep else arr
        for sig, (ring, angle, source) in self._teeth.items():
            tt, th = angle.extend(piece.t, np.abs(np.asarray(new[source], dtype=float)))
            if sig in self._angle:
                t_old, th_old = self._angle[sig]
                tt, th = np.concatenate((t_old, tt)), np.concatenate((th_old, th))
            self._angle[sig] = (tt, th)

    def _forget(self, t_keep: float) -> None:
        """Drop the grid before t_keep (what later samples can no longer look at)."""
        i = max(0, min(int(np.searchsorted(self.t, t_keep, side="left")), self.t.size - 2))
        if i:
            self.t = self.t[i:]
            self._grid = {k: v[i:] for k, v in self._grid.items()}
        for sig, (tt, th) in self._angle.items():
            j = max(0, min(int(np.searchsorted(tt, t_keep, side="left")), tt.size - 2))
            if j:
                self._angle[sig] = (tt[j:], th[j:])

    def grid(self, name: str) -> np.ndarray:
        """A grid signal (plant column or derived ``@...`` source) over the grid kept so far."""
        if name not in self._grid:
            raise SensorModelError(f"no grid signal {name!r} kept by this model")
        return self._grid[name]

    def _need(self, piece: SimResult, name: str) -> np.ndarray:
        if name not in piece:
            raise SensorModelError(f"SimResult has no {name!r} (needed by the sensor model)")
        arr = np.asarray(piece[name])
        if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
            bad = int(np.count_nonzero(~np.isfinite(arr)))
            raise SensorModelError(f"SimResult signal {name!r} has {bad} non-finite samples")
        return arr

    def _derive(self, piece: SimResult, name: str) -> np.ndarray:
        if not name.startswith("@"):
            return self._need(piece, name)
        key = name[1:]
        p = self.p
        if key == "T_e_ecu":
            if p.ecu_torque_source == "plant":
                return self._need(piece, "T_e_ecu").astype(float)
            return p.ecu_torque_gain * self._lag_ecu(self._need(piece, "T_e")) + p.ecu_torque_bias
        if key == "a_meas":
            if "a_x" in piece:
                a_x = self._need(piece, "a_x").astype(float)
            elif self.t.size == 0 and float(piece.t[-1]) >= self.t_end:   # a whole record: dv/dt
                a_x = np.gradient(self._need(piece, "v").astype(float), piece.t)
            else:
                raise SensorModelError("SimResult has no 'a_x' (a record fed in pieces needs it)")
            grade = self._need(piece, "grade").astype(float) if "grade" in piece else 0.0
            g = float(_param(self.meta, "g", G_DEFAULT))
            return self._lag_acc(a_x * (1.0 + p.accel_pitch_gain) + g * np.sin(grade) + p.accel_bias)
        if key == "T_c":
            return self._need(piece, "T_c").astype(float) if "T_c" in piece else \
                self._need(piece, "T_c1").astype(float) + self._need(piece, "T_c2").astype(float)
        if key.startswith("omega_wheel_"):
            if key[-2:] in self.driven_wheels():
                return self._need(piece, "omega_w").astype(float)
            return self._need(piece, "v").astype(float) / self.r_w()
        raise SensorModelError(f"unknown derived source {name}")  # pragma: no cover - table error

    # -------------------------------------------------------------- car facts
    def r_w(self) -> float:
        r_w = self.p.r_w if self.p.r_w is not None else _param(self.meta, "r_w")
        if r_w is None:
            raise SensorModelError("tyre radius unknown: SimResult.meta['params'] has no 'r_w' and the "
                                   "profile sets none (SensorProfile(r_w=...))")
        return float(r_w)

    def driven_wheels(self) -> tuple[str, ...]:
        axle = self.p.driven_axle
        if axle == "auto":
            if _param(self.meta, "awd", False):
                axle = "all"
            else:
                axle = str(_param(self.meta, "driven_axle", "front"))
                if axle not in _AXLES[1:]:
                    raise SensorModelError(f"SimResult params driven_axle {axle!r} is not one of front/rear/all")
        return {"front": WHEELS[:2], "rear": WHEELS[2:], "all": WHEELS}[axle]

    def factor(self, signal: str, factor: float) -> float:
        if signal.startswith("WheelSpeed"):
            i = WHEELS.index(signal[-2:])
            return self.r_w() * (1.0 + self.p.wheel_scale_error[i]) * M_S_TO_KMH
        if signal == "BrakePressure" and self.p_brake_unit() == "bar":
            return 1.0
        return factor

    def p_brake_unit(self) -> str:
        """Unit of the plant's ``p_brake``: ``meta["units"]["p_brake"]`` ("Pa" | "bar") when declared;
        otherwise by magnitude of the first piece (the whole record when given whole) — a braking
        pressure in Pa is >= 1e4 (0.1 bar), in bar <= 250, so a record whose maximum is below 1000 is in
        bar (vehicle_sim's kernel works in bar)."""
        if self._p_brake_unit is None:
            units = self.meta.get("units")
            unit = units.get("p_brake") if isinstance(units, Mapping) else None
            if unit is None:
                p = self._need(self._piece, "p_brake")
                unit = "bar" if (p.size and float(np.max(np.abs(p))) < 1000.0) else "Pa"
            if unit not in ("Pa", "bar"):
                raise SensorModelError(f"meta units p_brake must be 'Pa' or 'bar', got {unit!r}")
            self._p_brake_unit = unit
        return self._p_brake_unit

    # -------------------------------------------------------------- frames
    def feed(self, piece: SimResult, final: bool = False) -> BusArrays:
        """The frames of the next piece: every message instance sent up to the piece's end, in send
        order, stamped up to that end (``final``: the record's end; later stamps are not in the log)."""
        self.extend(piece)
        t_hi = self.t_end if final else float(self.t[-1]) if self.t.size else self.t0
        out: dict[str, MessageSamples] = {}
        for m in self.messages:
            ts = self._sched[m].upto(t_hi)
            sigs = {s.name: self._sample(m, s, ts) for s in self._signals[m]}
            stamps = self._stamps(m, ts)
            if m in self._held:
                st0, sig0 = self._held.pop(m)
                stamps = np.concatenate((st0, stamps))
                sigs = {k: np.concatenate((sig0[k], v)) for k, v in sigs.items()}
            cut = int(np.searchsorted(stamps, t_hi, side="right"))
            if cut < stamps.size and not final:
                self._held[m] = (stamps[cut:], {k: v[cut:] for k, v in sigs.items()})
            out[m] = MessageSamples(m, stamps[:cut], {k: v[:cut] for k, v in sigs.items()})
        if not final:
            self._forget(t_hi - self.history)
        return BusArrays(out, self.p.name, self.seed, self.p)

    def _stamps(self, message: str, ts: np.ndarray) -> np.ndarray:
        """Receive time stamps of the frames sent at ``ts`` (``stamp_jitter``; truth frames keep theirs)."""
        sigma = float(self.p.stamp_jitter)
        if sigma <= 0 or message not in INPUT_MESSAGES or not ts.size:
            return ts
        late = np.abs(self._stamp_rng[message].standard_normal(ts.size)) * sigma
        st = np.maximum.accumulate(np.concatenate(([self._stamp_max[message]], ts + late)))[1:]
        self._stamp_max[message] = float(st[-1])
        return st

    def _sample(self, message: str, sig, ts: np.ndarray) -> np.ndarray:
        kind, source, factor = _SIGNAL_MAP[sig.name]
        truth = kind.startswith("truth")
        lat = 0.0 if truth else float(self.p.latency.get(sig.name, 0.0))
        tq = ts - lat
        y = self.grid(source)
        if kind in ("discrete", "truth_discrete", "held"):
            idx = np.clip(np.searchsorted(self.t, tq, side="right") - 1, 0, self.t.size - 1)
            x = np.asarray(y, dtype=float)[idx]
            return quantise(x if kind == "held" else np.rint(x), sig)
        y = np.asarray(y, dtype=float)
        factor = self.factor(sig.name, factor)
        if kind == "speed":
            if sig.name in self._teeth:
                tt, th = self._angle[sig.name]
                x = tooth_read(self._teeth[sig.name][0], tt, th, tq)
                if sig.signed_speed:
                    x = x * np.where(np.interp(tq, self.t, y) < 0.0, -1.0, 1.0)
            else:
                x = np.interp(tq, self.t, y)
                if not sig.signed_speed:
                    x = np.abs(x)
        else:
            x = np.interp(tq, self.t, y)
        x = x * factor
        sd = 0.0 if (truth or not self.noise) else float(self.p.noise.get(sig.name, 0.0))
        if sd > 0:
            x = x + self._noise_rng[(message, sig.name)].standard_normal(x.size) * sd
        return quantise(x, sig)


def drive_pieces(scenario, profile: str | SensorProfile = "production", seed: int = 0, truth: bool = True,
                 seconds: float = 10.0, progress=None, params=None):
    """Plant and sensor model of one drive, piece by piece: yields (SimResult piece, BusArrays of the
    frames stamped up to its end). The frames put together are `bus_sample_arrays(simulate(scenario))`;
    memory is one piece's. ``progress(t_done, t_total)`` after each piece (sim.PlantRun.chunks)."""
    from .sim import PlantRun

    run = PlantRun(scenario, params)
    stream = BusStream(run.meta, profile, seed, truth, t0=0.0, t_end=run.t_end,
                       dt=grid_step(run.n_rows, run.save_dt))
    rows = 0
    for piece in run.chunks(seconds, progress):
        rows += len(piece)
        yield piece, stream.feed(piece, final=rows >= run.n_rows)
