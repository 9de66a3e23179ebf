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
from estimator.kernel.contract import CLUTCH_MSG, OUTPUT_MSG, STATUS_MSG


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

    def frame(self) -> bytes:
        """Encode the signals' current values with the next alive counter."""
        c = self.counter
        self.counter = (c + 1) & 0x0F
        encode(self.layout, c, self.buf)
        return bytes(self.buf[:self.layout.length])


class OutputFrames:
    """Encoder + collector of the pipeline's output frames."""

    def __init__(self, codec, clutch_id: int, output_id: int, status_id: int):
        self.clutch = OurMessage(codec, CLUTCH_MSG, clutch_id)
        self.output = OurMessage(codec, OUTPUT_MSG, output_id)
        self.status = OurMessage(codec, STATUS_MSG, status_id)
        c, o, s = self.clutch, self.output, self.status
        self.c_valid, self.c_step = c.signal("EstimateValid"), c.signal("ClutchEstStep")
        self.c_T_c, self.c_T_c1 = c.signal("ClutchTorqueLumpedEst"), c.signal("Clutch1TorqueEst")
        self.c_T_c2 = c.signal("Clutch2TorqueEst")
        self.o_valid, self.o_step = o.signal("OutputEstValid"), o.signal("OutputEstStep")
        self.o_T_o, self.o_T_L = o.signal("OutputShaftTorqueEst"), o.signal("LoadTorqueEst")
        self.s_state, self.s_variant = s.signal("EstimatorState"), s.signal("EstimatorVariant")
        self.s_mask, self.s_e2e = s.signal("InputTimeoutMask"), s.signal("E2EErrorCount")
        self.s_dbc, self.s_cal = s.signal("DbcHash"), s.signal("CalibrationHash")
        self.s_drop = s.by_name.get("RxDropCount")      # (an older output DBC lacks it)
        self.frames = []            # (t_us, arbitration_id, is_extended, data) in emission order
        self.n_tx = 0

    def estimate(self, t_us: int, valid_c: int, valid_o: int, step: int, T_c: float, T_c1: float, T_c2: float,
                 T_o: float, T_L: float) -> None:
        """One observer step: ClutchTorqueEst (EstimateValid = valid_c: T_c, T_c1, T_c2) and
        OutputTorqueEst (OutputEstValid = valid_o: T_o, T_L), each frame with its own validity."""
        self.c_valid.value = valid_c
        self.c_step.value = step
        self.c_T_c.value = T_c
        self.c_T_c1.value = T_c1
        self.c_T_c2.value = T_c2
        self._emit(self.clutch, t_us)
        self.o_valid.value = valid_o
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

    def _emit(self, m: OurMessage, t_us: int) -> None:
        self.frames.append((t_us, m.frame_id, m.extended, m.frame()))
        self.n_tx += 1

    def take(self) -> list:
        """The frames emitted since the last take (and forget them)."""
        out = self.frames
        self.frames = []
        return out

    @property
    def counters(self) -> dict[str, int]:
        return {CLUTCH_MSG: self.clutch.counter, OUTPUT_MSG: self.output.counter, STATUS_MSG: self.status.counter}

    @counters.setter
    def counters(self, values: dict) -> None:
        self.clutch.counter = values.get(CLUTCH_MSG, 0) & 0x0F
        self.output.counter = values.get(OUTPUT_MSG, 0) & 0x0F
        self.status.counter = values.get(STATUS_MSG, 0) & 0x0F

    def saturations(self) -> dict[str, int]:
        out = {}
        for m in (self.clutch, self.output, self.status):
            for s in m.layout.payload:
                if s.saturations:
                    out[s.name] = s.saturations
        return out
