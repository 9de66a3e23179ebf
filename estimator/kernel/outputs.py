"""Our frames: ClutchTorqueEst + OutputTorqueEst (one step, same step counter) and EstimatorStatus,
encoded through the one bit layout (dbc/layout.py) of the output DBC, each message with its own alive
counter, collected in emission order as (t_us, arbitration_id, is_extended, data bytes).

Out-of-range values saturate at the DBC limits (counted per signal: `saturations()`); NaN/inf never reach
the bus (the pipeline sends zeros marked invalid).
"""
from __future__ import annotations

try:
    import cython
except ModuleNotFoundError:            # plain Python without Cython installed
    from dbc import _cython_shim as cython

from dbc.layout import MessageLayout

if not cython.compiled:                # compiled: cimported C functions (outputs.pxd)
    from dbc.layout import encode
from estimator.kernel.contract import (BOUNDS_MSG, CLUTCH_CMD1, CLUTCH_CMD2, CLUTCH_MSG, DIAG_MSG, FRICTION_MSG,
                                       OUTPUT_MSG, PARAM_MSG, PLAUS_MSG, STATUS_MSG)
from estimator.kernel.adaptation import ParameterEstimates
from estimator.kernel.bounds import EstimateBounds
from estimator.kernel.diagnostics import ClutchDiagnostics

#: a frame in the compiled kernel's output records (OutputFrames.take_records): the stamp in µs (8 bytes,
#: little-endian two's complement), the arbitration ID (4 bytes, little-endian), is_extended (1 byte), the
#: data length n (1 byte), then the n data bytes
RECORD_HEAD = 14


class OurMessage:
    """One of our messages: its layout, ID, alive counter, and its signals by name."""

    def __init__(self, codec, name: str, frame_id: int):
        self.layout = MessageLayout(codec.message(name))
        self.name = name
        self.frame_id = frame_id
        self.extended = frame_id > 0x7FF
        self.counter = 0
        self.by_name = {s.name: s for s in self.layout.payload}
        if not cython.compiled:
            self.buf = bytearray(64)

    def signal(self, name: str):
        try:
            return self.by_name[name]
        except KeyError:
            raise ValueError(f"output DBC: {self.name} has no signal {name}") from None

    def encode_next(self) -> int:
        """Encode the signals' current values with the next alive counter into `buf`; the frame's length."""
        c = self.counter
        self.counter = (c + 1) & 0x0F
        encode(self.layout, c, self.buf)
        return self.layout.length

    def frame(self) -> bytes:
        """Encode the signals' current values with the next alive counter: the frame's bytes."""
        n = self.encode_next()
        if cython.compiled:             # a C array's slice is a new bytes object already
            return self.buf[:n]
        return bytes(self.buf[:n])


def extra_ids(codec, out_codec, tx_ids, available=()) -> dict:
    """{name: ID} of the optional messages (issue 13) the output DBC has, when the configured IDs of our
    three messages (`tx_ids`, in CLUTCH, OUTPUT, STATUS order) are the output DBC's own (a bus that moved
    them has its own ID plan: the optional IDs may not be free there), except one whose ID is a different
    message of the input DBC (never collide with the car's own frames). ClutchFrictionEst only when the bus
    carries both clutch commands (`available`: the measurement indices the signal map maps): a map without
    them sends what it sent before."""
    out = {}
    for name, fid in zip((CLUTCH_MSG, OUTPUT_MSG, STATUS_MSG), tx_ids):
        if name not in out_codec or out_codec.message(name).frame_id != fid:
            return out
    for name in (BOUNDS_MSG, DIAG_MSG, PARAM_MSG, FRICTION_MSG):
        if name not in out_codec:
            continue
        if name == FRICTION_MSG and not (CLUTCH_CMD1 in available and CLUTCH_CMD2 in available):
            continue
        fid = out_codec.message(name).frame_id
        if fid in tx_ids or (codec is not out_codec and fid in codec and codec.message(fid).name != name):
            continue
        out[name] = fid
    return out


def plausibility_id(out_codec, tx_id) -> int:
    """EstimatorPlausibility's ID as sent (issue 12): `tx_id` (tx.plausibility_id) when the output DBC has
    the message and an ID is given, else -1: not sent (an older output DBC lacks it). The one decision:
    OutputFrames sends by it, `estimator verify` (cli._optional_tx_ids) expects by it."""
    return tx_id if PLAUS_MSG in out_codec and tx_id >= 0 else -1


class OutputFrames:
    """Encoder + collector of the pipeline's output frames."""

    def __init__(self, codec, clutch_id: int, output_id: int, status_id: int, extra_ids=None, plaus_id: int = -1):
        """`extra_ids`: {message name: ID} of the optional messages to send (TorqueEstBounds,
        ClutchDiagnostics: issue 13); one the output DBC lacks is not sent. `plaus_id`: EstimatorPlausibility's
        ID (-1: not sent)."""
        self.clutch = OurMessage(codec, CLUTCH_MSG, clutch_id)
        self.output = OurMessage(codec, OUTPUT_MSG, output_id)
        self.status = OurMessage(codec, STATUS_MSG, status_id)
        c, o, s = self.clutch, self.output, self.status
        self.c_valid, self.c_step = c.signal("EstimateValid"), c.signal("ClutchEstStep")
        self.c_T_c, self.c_T_c1 = c.signal("ClutchTorqueLumpedEst"), c.signal("Clutch1TorqueEst")
        self.c_T_c2 = c.signal("Clutch2TorqueEst")
        self.c_split = c.by_name.get("SplitEstValid")   # (an older output DBC lacks it)
        self.o_valid, self.o_step = o.signal("OutputEstValid"), o.signal("OutputEstStep")
        self.o_T_o, self.o_T_L = o.signal("OutputShaftTorqueEst"), o.signal("LoadTorqueEst")
        self.o_load = o.by_name.get("LoadEstValid")     # (an older output DBC lacks it)
        self.s_state, self.s_variant = s.signal("EstimatorState"), s.signal("EstimatorVariant")
        self.s_mask, self.s_e2e = s.signal("InputTimeoutMask"), s.signal("E2EErrorCount")
        self.s_dbc, self.s_cal = s.signal("DbcHash"), s.signal("CalibrationHash")
        self.s_drop = s.by_name.get("RxDropCount")      # (an older output DBC lacks it)
        # ---- optional messages (issue 13): None when not sent
        extra_ids = extra_ids or {}
        self.bounds = self.diag = self.params = self.friction = None
        if BOUNDS_MSG in extra_ids and BOUNDS_MSG in codec:
            b = self.bounds = OurMessage(codec, BOUNDS_MSG, extra_ids[BOUNDS_MSG])
            self.b_step, self.b_T_c = b.signal("BoundsStep"), b.signal("ClutchTorqueLumpedSigma")
            self.b_T_c1, self.b_T_c2 = b.signal("Clutch1TorqueSigma"), b.signal("Clutch2TorqueSigma")
            self.b_T_o, self.b_T_L = b.signal("OutputShaftTorqueSigma"), b.signal("LoadTorqueSigma")
        if DIAG_MSG in extra_ids and DIAG_MSG in codec:
            g = self.diag = OurMessage(codec, DIAG_MSG, extra_ids[DIAG_MSG])
            self.d_e_ok, self.d_th_ok = g.signal("ShiftEnergyValid"), g.signal("ThermalLoadValid")
            self.d_count = g.signal("ShiftCount")
            self.d_E1, self.d_E2 = g.signal("Clutch1ShiftSlipEnergy"), g.signal("Clutch2ShiftSlipEnergy")
            self.d_th1, self.d_th2 = g.signal("Clutch1ThermalLoad"), g.signal("Clutch2ThermalLoad")
        # EstimatorPlausibility (an older output DBC lacks it, or no ID given: not sent)
        plaus_id = plausibility_id(codec, plaus_id)
        self.plaus = OurMessage(codec, PLAUS_MSG, plaus_id) if plaus_id >= 0 else None
        if self.plaus is not None:
            pm = self.plaus
            self.p_mask, self.p_na = pm.signal("ImplausibleMask"), pm.signal("NotAvailableCount")
            self.p_rate, self.p_incons = pm.signal("RateErrorCount"), pm.signal("InconsistentCount")
            self.p_frozen = pm.signal("FrozenCount")
        if PARAM_MSG in extra_ids and PARAM_MSG in codec:
            q = self.params = OurMessage(codec, PARAM_MSG, extra_ids[PARAM_MSG])
            self.p_m_ok, self.p_g_ok = q.signal("MassValid"), q.signal("GradeValid")
            self.p_k_ok, self.p_e_ok = q.signal("ConverterScaleValid"), q.signal("EngineTorqueGainValid")
            self.p_b_ok = q.signal("EngineTorqueBiasValid")
            self.p_w_ok, self.p_mass = q.signal("WheelScaleValid"), q.signal("VehicleMassEst")
            self.p_grade, self.p_kappa = q.signal("RoadGradeEst"), q.signal("ConverterCapacityDev")
            self.p_gain, self.p_bias = q.signal("EngineTorqueGainDev"), q.signal("EngineTorqueBiasEst")
            self.p_wheel = q.signal("WheelSpeedScaleEst")
        if FRICTION_MSG in extra_ids and FRICTION_MSG in codec:     # (sent with ParameterEst: param_frame)
            f = self.friction = OurMessage(codec, FRICTION_MSG, extra_ids[FRICTION_MSG])
            self.f_ok1, self.f_ok2 = f.signal("Clutch1FrictionValid"), f.signal("Clutch2FrictionValid")
            self.f_c1, self.f_c2 = f.signal("Clutch1FrictionScaleDev"), f.signal("Clutch2FrictionScaleDev")
            self.f_s1, self.f_s2 = f.signal("Clutch1FrictionSigma"), f.signal("Clutch2FrictionSigma")
        self.frames = []            # (t_us, arbitration_id, is_extended, data) in emission order (plain Python)
        self.records = bytearray(4096)  # compiled: the same frames as records (RECORD_HEAD), no object each
        self.rec_len = 0
        self.n_records = 0
        self.n_tx = 0

    def estimate(self, t_us: int, valid_c: int, valid_o: int, step: int, T_c: float, T_c1: float, T_c2: float,
                 T_o: float, T_L: float, split_valid: int = -1, load_valid: int = -1) -> None:
        """One observer step: ClutchTorqueEst (EstimateValid = valid_c: T_c; SplitEstValid = split_valid:
        T_c1, T_c2, default valid_c when -1) and OutputTorqueEst (OutputEstValid = valid_o: T_o; LoadEstValid
        = load_valid: T_L, default valid_o when -1), each estimate with its own validity. An output not
        available on the bus is sent invalid (and 0)."""
        if split_valid < 0:
            split_valid = valid_c
        if load_valid < 0:
            load_valid = valid_o
        self.c_valid.value = valid_c
        if self.c_split is not None:
            self.c_split.value = split_valid
        self.c_step.value = step
        self.c_T_c.value = T_c
        self.c_T_c1.value = T_c1
        self.c_T_c2.value = T_c2
        self._emit(self.clutch, t_us)
        self.o_valid.value = valid_o
        if self.o_load is not None:
            self.o_load.value = load_valid
        self.o_step.value = step
        self.o_T_o.value = T_o
        self.o_T_L.value = T_L
        self._emit(self.output, t_us)

    def status_frame(self, t_us: int, state: int, variant: int, mask: int, e2e: int, dbc_hash: int,
                     cal_hash: int, rx_dropped: int) -> None:
        self.s_state.value = state
        self.s_variant.value = variant
        self.s_mask.value = mask
        self.s_e2e.value = e2e
        self.s_dbc.value = dbc_hash
        self.s_cal.value = cal_hash
        if self.s_drop is not None:
            self.s_drop.value = rx_dropped if rx_dropped < 127 else 127
        self._emit(self.status, t_us)

    def bounds_frame(self, t_us: int, step: int, b: EstimateBounds) -> None:
        """1-sigma bounds of the estimate of step `step` (N m; saturating at the DBC limits)."""
        if self.bounds is None:
            return
        self.b_step.value = step
        self.b_T_c.value = b.sigma_c
        self.b_T_c1.value = b.sigma_c1
        self.b_T_c2.value = b.sigma_c2
        self.b_T_o.value = b.sigma_o
        self.b_T_L.value = b.sigma_L
        self._emit(self.bounds, t_us)

    def diag_frame(self, t_us: int, d: ClutchDiagnostics) -> None:
        """Clutch diagnostics: the last completed shift's slip energies (kJ), shift count, thermal load."""
        if self.diag is None:
            return
        self.d_e_ok.value = 1 if d.has_shift and d.last_shift_ok else 0
        self.d_th_ok.value = 1 if d.thermal_valid() else 0
        self.d_count.value = d.shift_count & 0xFF
        self.d_E1.value = d.last_E1 * 1e-3
        self.d_E2.value = d.last_E2 * 1e-3
        self.d_th1.value = d.load1()
        self.d_th2.value = d.load2()
        self._emit(self.diag, t_us)
    def plausibility_frame(self, t_us: int, mask: int, na: int, rate: int, incons: int, frozen: int) -> None:
        """EstimatorPlausibility: inputs implausible now (mask), failure onsets by kind (saturating)."""
        self.p_mask.value = mask
        self.p_na.value = na if na < 1023 else 1023
        self.p_rate.value = rate if rate < 1023 else 1023
        self.p_incons.value = incons if incons < 1023 else 1023
        self.p_frozen.value = frozen if frozen < 1023 else 1023
        self._emit(self.plaus, t_us)

    def param_frame(self, t_us: int, p: ParameterEstimates) -> None:
        """The learnt parameters (issue 13 item 3), each with its validity; mass in t; grade, the scales'
        deviations from 1 in %; then the clutch friction scales (ClutchFrictionEst) when it is sent."""
        if self.params is None:
            return
        self.p_mass.value = 1e-3 * p.mass
        self.p_grade.value = 100.0 * p.grade
        self.p_kappa.value = 100.0 * (p.kappa - 1.0)
        self.p_gain.value = 100.0 * (p.gain - 1.0)
        self.p_bias.value = p.bias
        self.p_wheel.value = 100.0 * p.wheel_scale
        # a value outside its signal's range is sent clamped: never valid
        self.p_m_ok.value = 1 if p.mass_ok and self.p_mass.in_range(self.p_mass.value) else 0
        self.p_g_ok.value = 1 if p.grade_ok and self.p_grade.in_range(self.p_grade.value) else 0
        self.p_k_ok.value = 1 if p.kappa_ok and self.p_kappa.in_range(self.p_kappa.value) else 0
        self.p_e_ok.value = 1 if p.gain_ok and self.p_gain.in_range(self.p_gain.value) else 0
        self.p_b_ok.value = 1 if p.bias_ok and self.p_bias.in_range(self.p_bias.value) else 0
        self.p_w_ok.value = 1 if p.wheel_ok and self.p_wheel.in_range(self.p_wheel.value) else 0
        self._emit(self.params, t_us)
        if self.friction is None:
            return
        self.f_c1.value = 100.0 * (p.friction1 - 1.0)
        self.f_c2.value = 100.0 * (p.friction2 - 1.0)
        self.f_s1.value = 100.0 * p.sigma_f1
        self.f_s2.value = 100.0 * p.sigma_f2
        self.f_ok1.value = 1 if p.f1_ok and self.f_c1.in_range(self.f_c1.value) else 0
        self.f_ok2.value = 1 if p.f2_ok and self.f_c2.in_range(self.f_c2.value) else 0
        self._emit(self.friction, t_us)

    def _emit(self, m: OurMessage, t_us: int) -> None:
        if cython.compiled:
            self._record(m, t_us)
        else:                           # m.frame(), inlined (plain Python: two calls less a frame)
            c = m.counter
            m.counter = (c + 1) & 0x0F
            encode(m.layout, c, m.buf)
            self.frames.append((t_us, m.frame_id, m.extended, bytes(m.buf[:m.layout.length])))
        self.n_tx += 1

    def _record(self, m: OurMessage, t_us: int) -> None:
        """The next frame of `m` appended to `records` (compiled)."""
        head = RECORD_HEAD
        n = m.encode_next()
        o = self.rec_len
        while o + head + n > len(self.records):
            self.records.extend(bytes(len(self.records)))
        r = self.records                # (compiled: its bytes, taken after it grew)
        for k in range(8):
            r[o + k] = (t_us >> (8 * k)) & 0xFF
        fid = m.frame_id
        for k in range(4):
            r[o + 8 + k] = (fid >> (8 * k)) & 0xFF
        r[o + 12] = 1 if m.extended else 0
        r[o + 13] = n
        for k in range(n):
            r[o + head + k] = m.buf[k]
        self.rec_len = o + head + n
        self.n_records += 1

    def take(self) -> list:
        """The frames emitted since the last take as (t_us, arbitration_id, is_extended, data) tuples (and
        forget them)."""
        if not cython.compiled:
            out = self.frames
            self.frames = []
            return out
        out = []
        head = RECORD_HEAD
        r = self.records
        o = 0
        for _ in range(self.n_records):
            u = 0
            for k in range(8):
                u = (u << 8) | r[o + 7 - k]
            aid = r[o + 8] | (r[o + 9] << 8) | (r[o + 10] << 16) | (r[o + 11] << 24)
            n = r[o + 13]
            out.append((cython.cast(cython.longlong, u), aid, r[o + 12] != 0, r[o + head:o + head + n]))
            o += head + n
        self.rec_len = 0
        self.n_records = 0
        return out

    def take_records(self) -> tuple:
        """(records, count) of the frames emitted since the last take, as RECORD_HEAD + data each, in
        emission order (and forget them): for a shell that writes them without a Python object per frame
        (compiled kernel only; plain Python keeps tuples: take())."""
        out = self.records[:self.rec_len]
        n = self.n_records
        self.rec_len = 0
        self.n_records = 0
        return out, n

    @property
    def counters(self) -> dict[str, int]:
        out = {CLUTCH_MSG: self.clutch.counter, OUTPUT_MSG: self.output.counter, STATUS_MSG: self.status.counter}
        for m in (self.bounds, self.diag, self.params, self.friction):
            if m is not None:
                out[m.name] = m.counter
        if self.plaus is not None:
            out[PLAUS_MSG] = self.plaus.counter
        return out

    @counters.setter
    def counters(self, values: dict) -> None:
        self.clutch.counter = values.get(CLUTCH_MSG, 0) & 0x0F
        self.output.counter = values.get(OUTPUT_MSG, 0) & 0x0F
        self.status.counter = values.get(STATUS_MSG, 0) & 0x0F
        for m in (self.bounds, self.diag, self.params, self.friction):
            if m is not None:
                m.counter = values.get(m.name, 0) & 0x0F
        if self.plaus is not None:
            self.plaus.counter = values.get(PLAUS_MSG, 0) & 0x0F

    def saturations(self) -> dict[str, int]:
        out = {}
        for m in (self.clutch, self.output, self.status, self.bounds, self.diag, self.plaus, self.params,
                  self.friction):
            if m is None:
                continue
            for s in m.layout.payload:
                if s.saturations:
                    out[s.name] = s.saturations
        return out
