"""What `estimator monitor` shows, computed from frames only (pure: frame timestamps, no clock, no I/O).

    st = MonitorState.from_setup(setup, history=10.0)
    st.feed(msg)               # any can.Message seen on the bus (ours are decoded, the rest counted)
    st.signals["T_c"]          # SignalTrack: last value, valid, history of (t, value, valid)
    st.status, st.gear, st.phase_text(), st.rates(), st.timeouts()

A pure consumer of the bus: our estimate/status frames are decoded with the output DBC (dbc/codec.py),
the gears with the input DBC through the signal map, the shift phase from SimTruth frames when a
simulator sends them. It never reaches into a running estimator.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

SIGNALS = (("T_c", "ClutchTorqueLumpedEst"), ("T_c1", "Clutch1TorqueEst"), ("T_c2", "Clutch2TorqueEst"),
           ("T_o", "OutputShaftTorqueEst"), ("T_L", "LoadTorqueEst"))
STATES = {0: "init", 1: "ok", 2: "degraded", 3: "fault", 4: "silent"}
VARIANTS = {0: "paper", 1: "improved", 2: "kalman"}
PHASES = {0: "none", 1: "torque phase", 2: "inertia phase"}
RATE_WINDOW = 1.0      # s of frame time the rates are counted over


@dataclass
class SignalTrack:
    value: float | None = None
    valid: bool = False
    history: deque = field(default_factory=deque)     # (t, value, valid)

    def add(self, t: float, value: float, valid: bool, keep: float) -> None:
        self.value, self.valid = value, valid
        self.history.append((t, value, valid))
        while self.history and self.history[0][0] < t - keep:
            self.history.popleft()


class MonitorState:
    def __init__(self, out_codec, tx_ids: dict[str, int], *, in_codec=None, gear_signals=None,
                 mask_bits: dict[str, int] | None = None, input_ids=(), history: float = 10.0):
        """`tx_ids`: {"ClutchTorqueEst": id, "OutputTorqueEst": id, "EstimatorStatus": id};
        `gear_signals`: {"gear_actual" | "gear_target": (message, signal, factor, offset)} of the input DBC;
        `mask_bits`: InputTimeoutMask bit of each input message; `input_ids`: the estimator's input frames
        (counted in the rates)."""
        self.codec = out_codec
        self.in_codec = in_codec or out_codec
        self.keep = float(history)
        self.ids = {tx_ids["ClutchTorqueEst"]: "clutch", tx_ids["OutputTorqueEst"]: "output",
                    tx_ids["EstimatorStatus"]: "status"}
        self._spec = {"clutch": out_codec.message("ClutchTorqueEst"), "output": out_codec.message("OutputTorqueEst"),
                      "status": out_codec.message("EstimatorStatus")}
        self.truth_id = out_codec.message("SimTruthClutch").frame_id if "SimTruthClutch" in out_codec else None
        self.gear_by_id: dict[int, list] = {}
        for meas, (msg, sig, k, off) in (gear_signals or {}).items():
            if msg in self.in_codec:
                self.gear_by_id.setdefault(self.in_codec.message(msg).frame_id, []).append((meas, sig, k, off))
        self.mask_names = {b: m for m, b in (mask_bits or {}).items()}
        self.input_ids = frozenset(input_ids) | frozenset(self.gear_by_id)
        self.signals = {name: SignalTrack() for name, _ in SIGNALS}
        self.status: dict = {}
        self.gear: dict[str, int] = {}
        self.phase: int | None = None
        self.phase_t: float | None = None
        self.t_last: float | None = None
        self.step: int | None = None
        self.counts = {"estimates": 0, "status": 0, "inputs": 0, "other": 0, "crc_errors": 0, "unpaired": 0,
                       "undecodable": 0}
        self._times = {k: deque() for k in ("estimates", "status", "inputs", "all")}
        self._pending = None

    @classmethod
    def from_setup(cls, setup, history: float = 10.0) -> "MonitorState":
        """From `estimator.service.setup.load_setup(...)`: our IDs (config [tx]), the output DBC, the
        input DBC's gear signals (signal map) and the InputTimeoutMask bits (as the daemon assigns them)."""
        from estimator.service.inputs import InputStage

        tx = setup.config.tx
        ids = {"ClutchTorqueEst": tx.clutch_id, "OutputTorqueEst": tx.output_id, "EstimatorStatus": tx.status_id}
        gears = {m.measurement: (m.message, m.signal, m.factor, m.offset)
                 for m in setup.signal_map.mappings.values() if m.measurement in ("gear_actual", "gear_target")}
        stage = InputStage(setup.codec, setup.signal_map)
        return cls(setup.out_codec or setup.codec, ids, in_codec=setup.codec, gear_signals=gears,
                   mask_bits=stage.bits, input_ids=stage.input_ids, history=history)

    @property
    def ids_of_interest(self) -> list[int]:
        """IDs a receive filter may pass (ours, the gear messages, SimTruthClutch)."""
        return sorted(set(self.ids) | set(self.input_ids) | ({self.truth_id} if self.truth_id is not None else set()))

    # ------------------------------------------------------------------------------------------ feed
    def _count(self, kind: str | None, t: float) -> None:
        for k in ((kind, "all") if kind else ("all",)):
            q = self._times[k]
            q.append(t)
            while q and q[0] < t - RATE_WINDOW:
                q.popleft()

    def feed(self, msg) -> None:
        t = float(msg.timestamp or 0.0)
        if self.t_last is None or t > self.t_last:
            self.t_last = t
        role = self.ids.get(msg.arbitration_id)
        data = bytes(msg.data or b"")
        if role is not None:
            spec = self._spec[role]
            if len(data) < spec.length:
                self.counts["undecodable"] += 1
                return
            if spec.e2e is not None and not self.codec.e2e_ok_many(spec.name, np.frombuffer(data[:spec.length],
                                                                                            np.uint8)[None, :])[0]:
                self.counts["crc_errors"] += 1
                return
            d = self.codec.decode_spec(spec, data)
            if role == "clutch":
                self._pending = (t, d)
            elif role == "output":
                self._pair(t, d)
            else:
                self.counts["status"] += 1
                self._count("status", t)
                self.status = {"state": STATES.get(int(d["EstimatorState"]), str(d["EstimatorState"])),
                               "variant": VARIANTS.get(int(d["EstimatorVariant"]), str(d["EstimatorVariant"])),
                               "mask": int(d["InputTimeoutMask"]), "e2e_errors": int(d["E2EErrorCount"]),
                               "dbc_hash": int(d["DbcHash"]), "cal_hash": int(d["CalibrationHash"]), "t": t}
            return
        if self.truth_id is not None and msg.arbitration_id == self.truth_id:
            try:
                self.phase = int(self.codec.decode(msg.arbitration_id, data)["TrueShiftPhase"])
                self.phase_t = t
            except ValueError:
                pass
            self.counts["other"] += 1
            self._count(None, t)
            return
        gears = self.gear_by_id.get(msg.arbitration_id)
        if gears:
            try:
                d = self.in_codec.decode(msg.arbitration_id, data)
                for meas, sig, k, off in gears:
                    if sig in d:
                        self.gear[meas] = int(round(k * d[sig] + off))
            except ValueError:
                pass
            self.counts["inputs"] += 1
            self._count("inputs", t)
            return
        if msg.arbitration_id in self.input_ids:
            self.counts["inputs"] += 1
            self._count("inputs", t)
            return
        self.counts["other"] += 1
        self._count(None, t)

    def _pair(self, t: float, o: dict) -> None:
        p, self._pending = self._pending, None
        if p is None or p[1]["ClutchEstStep"] != o["OutputEstStep"]:
            self.counts["unpaired"] += 1
            return
        tc, c = p
        valid = bool(c["EstimateValid"]) and bool(o["OutputEstValid"])
        both = {**c, **o}
        for name, sig in SIGNALS:
            self.signals[name].add(tc, float(both[sig]), valid, self.keep)
        self.step = int(c["ClutchEstStep"])
        self.counts["estimates"] += 1
        self._count("estimates", t)

    # ------------------------------------------------------------------------------------------ read
    def rates(self) -> dict[str, float]:
        """Frames per second of frame time over the last RATE_WINDOW s: estimates, status, inputs, all."""
        out = {}
        for k, q in self._times.items():
            if not q or self.t_last is None:
                out[k] = 0.0
                continue
            n = sum(1 for x in q if x >= self.t_last - RATE_WINDOW)
            out[k] = n / RATE_WINDOW
        return out

    def timeouts(self) -> list[str]:
        """Input messages the last status frame reports timed out (InputTimeoutMask)."""
        mask = self.status.get("mask", 0)
        return [self.mask_names.get(b, f"bit {b}") for b in range(8) if mask >> b & 1]

    def phase_text(self) -> str:
        """Shift phase: from SimTruth (a simulator's bus) while it is fresh, else from the gear signals."""
        if self.phase is not None and self.t_last is not None and self.phase_t >= self.t_last - 0.5:
            return PHASES.get(self.phase, str(self.phase)) + " (sim truth)"
        ga, gt = self.gear.get("gear_actual"), self.gear.get("gear_target")
        if ga is not None and gt is not None and ga != gt:
            return f"shifting {ga} -> {gt}"
        return "none" if ga is not None else "—"


_BARS = "▁▂▃▄▅▆▇█"


def sparkline(history, width: int, t_end: float | None, span: float) -> str:
    """The last `span` s of (t, value, valid) as `width` block characters (last value per column;
    '·' where the estimate was invalid, ' ' where nothing arrived)."""
    if not history or t_end is None:
        return " " * width
    t0 = t_end - span
    cols: list = [None] * width
    for t, v, ok in history:
        if t < t0:
            continue
        i = min(width - 1, int((t - t0) / span * width))
        cols[i] = (v, ok)
    vals = [c[0] for c in cols if c is not None and c[1]]
    if not vals:
        return "".join(" " if c is None else "·" for c in cols)
    lo, hi = min(vals), max(vals)
    rng = hi - lo or 1.0
    out = []
    for c in cols:
        if c is None:
            out.append(" ")
        elif not c[1]:
            out.append("·")
        else:
            out.append(_BARS[min(7, int((c[0] - lo) / rng * 8))])
    return "".join(out)
