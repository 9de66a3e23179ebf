"""Sensor model: what a car puts on the bus, computed from a plant `SimResult`.

Pure and deterministic: same (result, profile, seed, truth, noise) -> identical output. Every number of
the two named profiles is justified in docs/sensors.md.

Pipeline per message (vectorised with numpy, one message at a time, then merged in time order):

1. send times ``t_k = t0 + phase + k * period * (1 + drift) + delay_k`` (phase seeded in [0, period),
   sender clock drift seeded within ±``clock_ppm``, delay_k >= 0 half-normal: a frame leaves late,
   never early);
2. each signal is the *sensor's* view of the truth at ``t_k - latency``:
   - speed sensors (engine, turbine, input shafts, output shaft, four wheels) with a tooth model: the
     shaft angle ``theta = ∫|omega| dt`` is integrated on the plant grid, tooth edges sit at
     ``k * 2π/N + pitch_error[k mod N]``; the ECU counts the edges in its window and divides the
     nominal angle between the first and last counted edge by the time between them (edge timing
     with timer jitter); with fewer than two edges in the window the last two edges are used if not
     older than ``max_age``, else the speed is 0 (a real ABS/TCU reports 0 below a minimum speed);
   - ECU engine torque ``EngineTorqueActual``: an ECU *model estimate*, gain + bias error and a
     first-order lag on the plant's T_e (or the plant's own ``T_e_ecu`` if the profile says so);
   - accelerometer: ``a_x*(1 + pitch_gain) + g*sin(grade) + bias``, low-passed, + white noise — the
     specific force a body-fixed sensor measures (grade from the plant's ``grade`` in rad);
   - pedal, brake pressure: sampled with latency + white noise; gears: zero-order hold;
3. white noise (DBC units), then quantisation to the DBC factor and clamping to the DBC range (read
   from the DBC with cantools); integer signals come out as Python ints.

Truth messages (SimTruthClutch, SimTruthDriveline) are sampled at their send times without latency or
noise, quantised by the DBC.

Wheel speeds: the driven axle (front by default) from ``omega_w``, the undriven axle from ``v / r_w``
(free-rolling wheels carry no drive slip); each wheel reports ``omega * r_abs`` with the ABS's nominal
rolling radius ``r_abs = r_w * (1 + wheel_scale_error)``. ``OutputShaftSpeed`` is ``omega_out`` (before
the final drive, docs/conventions.md) and the only signed speed: the output-speed sensor is
direction-sensing; the others report magnitudes.

Relation to the paper (Han, Choi, Oh): eqs. (22)-(25) use the output speed ω_o and the wheel speed
ω_ω as "measurable values in production cars". Neither is on a bus as written: the paper's ω_o is after
the final drive (docs/conventions.md) while the TCU measures the transmission output *before* it
(``OutputShaftSpeed``, ω_o = OutputShaftSpeed·2π/60 / i_f), and the ABS reports a circumferential speed
``ω_wheel·r_abs`` per wheel, not ω_ω — with the ABS's own tyre radius r_abs ≠ r_w and, on a driven
wheel, the tyre's drive slip between ω_ω·r_w and the vehicle speed v of eq. (7). The accelerometer sees
the inclination term of eq. (7), g·sin(θ_road), on top of dv/dt. The paper's T_e(α, ω_e) of eq. (1) is
a steady-state map; the bus's ``EngineTorqueActual`` is the ECU's own estimate of it, with the errors
modelled here.
"""
from __future__ import annotations

import dataclasses
import math
import zlib
from dataclasses import dataclass, field
from typing import Iterator, Mapping, NamedTuple, Sequence

import numpy as np

from .results import SimResult

__all__ = [
    "BusSample",
    "BusArrays",
    "MessageSamples",
    "SensorModelError",
    "SensorProfile",
    "ToothSensor",
    "PRODUCTION",
    "PAPER",
    "PROFILES",
    "get_profile",
    "bus_samples",
    "bus_sample_arrays",
    "first_order_lag",
    "tooth_speed",
    "INPUT_MESSAGES",
    "TRUTH_MESSAGES",
    "REFERENCE_SIGNALS",
    "truth_reference",
    "bus_errors",
]

BASE_INPUTS = ("EngineData", "TransmissionSpeeds", "TransmissionOutput", "WheelSpeeds", "ChassisData")
#: optional input messages: sent only by a profile that gives their period (PRODUCTION_CMD; issue 13)
OPTIONAL_INPUTS = ("ClutchCommand",)
INPUT_MESSAGES = BASE_INPUTS + OPTIONAL_INPUTS
TRUTH_MESSAGES = ("SimTruthClutch", "SimTruthDriveline")
WHEELS = ("FL", "FR", "RL", "RR")
_AXLES = ("auto", "front", "rear", "all")

RAD_S_TO_RPM = 60.0 / (2.0 * math.pi)
M_S_TO_KMH = 3.6
PA_TO_BAR = 1e-5
G_DEFAULT = 9.81


class SensorModelError(ValueError):
    """Bad input to the sensor model (missing truth signal, bad profile value, unknown profile)."""


class BusSample(NamedTuple):
    """One message instance: send time (s), DBC message name, signals in DBC physical units."""

    t: float
    message: str
    signals: dict


# ---------------------------------------------------------------------------------------------- profile
@dataclass(frozen=True)
class ToothSensor:
    """Incremental (Hall / inductive) speed sensor reading a toothed wheel.

    teeth        teeth per revolution of the shaft it reads
    window       s, the ECU counts the edges of the last `window` before the sample instant
    max_age      s, with < 2 edges in the window the last two edges are used if the older one is younger
                 than this; otherwise the speed is reported 0 (sets the minimum detectable speed
                 2π/(teeth·max_age))
    pitch_error  std of each tooth edge's angular position, as a fraction of the pitch (ring tolerance;
                 a fixed pattern per sensor, mean-free over one revolution)
    edge_jitter  s, std of each edge's time stamp (sensor switching + capture-timer jitter)
    method       "edge_timing": nominal angle between first and last counted edge / time between them
                 (what ABS/TCU speed algorithms do); "count": edges counted in the window × pitch /
                 window (coarse: ±1 edge quantisation, for comparison)
    """

    teeth: int
    window: float
    max_age: float = 0.1
    pitch_error: float = 0.0
    edge_jitter: float = 0.0
    method: str = "edge_timing"

    def __post_init__(self) -> None:
        if int(self.teeth) != self.teeth or self.teeth < 1:
            raise SensorModelError(f"ToothSensor.teeth must be a positive integer, got {self.teeth!r}")
        if not (self.window > 0 and self.max_age >= self.window):
            raise SensorModelError(f"ToothSensor needs window > 0 and max_age >= window "
                                   f"(got window={self.window}, max_age={self.max_age})")
        if not (0.0 <= self.pitch_error < 0.1) or self.edge_jitter < 0:
            raise SensorModelError("ToothSensor needs 0 <= pitch_error < 0.1 and edge_jitter >= 0")
        if self.method not in ("edge_timing", "count"):
            raise SensorModelError(f"ToothSensor.method must be 'edge_timing' or 'count', got {self.method!r}")


def _md(**kw) -> dict:
    return dict(kw)


@dataclass(frozen=True)
class SensorProfile:
    """Every knob of the sensor model. Build variants with ``profile.replace(...)``.

    periods        message -> send period, s (messages missing here are not sent)
    phase          message -> fixed phase offset, s; messages not listed get a seeded phase in [0, period)
    jitter         message -> std of the half-normal send delay, s (clipped to 0.45·period)
    clock_ppm      bound of each sender's seeded clock drift, ppm (uniform in ±clock_ppm)
    latency        DBC signal -> sensor/processing latency, s (value = sensor view of truth at t − latency)
    noise          DBC signal -> std of white noise in DBC physical units, added before quantisation
    speed_sensors  DBC speed signal -> ToothSensor; speed signals not listed are sampled instantaneously
    wheel_scale_error  (FL, FR, RL, RR): r_abs / r_w − 1, the ABS's nominal tyre radius vs the true one
    driven_axle    "auto" | "front" | "rear" | "all": which wheels read ``omega_w`` (the others read v/r_w);
                   "auto" = the plant's ``params.awd`` (True -> "all") or ``params.driven_axle``, else front
    r_w            true tyre radius, m; None = from result.meta["params"]["r_w"]
    ecu_torque_source  "model": EngineTorqueActual = gain·lag(T_e) + bias; "plant": the plant's T_e_ecu
    ecu_torque_gain, ecu_torque_bias (N·m), ecu_torque_tau (s)
    accel_bias (m/s²), accel_tau (s, sensor-cluster low-pass), accel_pitch_gain (body pitch: fraction
                   of a_x added by the tilt of the sensor axis)
    stamp_jitter   s, std of the half-normal delay between a frame's send time and the time stamp the
                   receiving node gives it (gateway / USB-adapter buffering): input messages only, values
                   unchanged, each message's stamps kept in order (a delayed frame holds back the next ones:
                   bursts and gaps, as a buffered receiver sees them); 0 = stamps are the send times
    """

    name: str
    periods: Mapping[str, float]
    phase: Mapping[str, float] = field(default_factory=dict)
    jitter: Mapping[str, float] = field(default_factory=dict)
    clock_ppm: float = 0.0
    latency: Mapping[str, float] = field(default_factory=dict)
    noise: Mapping[str, float] = field(default_factory=dict)
    speed_sensors: Mapping[str, ToothSensor] = field(default_factory=dict)
    wheel_scale_error: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    driven_axle: str = "auto"
    r_w: float | None = None
    ecu_torque_source: str = "model"
    ecu_torque_gain: float = 1.0
    ecu_torque_bias: float = 0.0
    ecu_torque_tau: float = 0.0
    accel_bias: float = 0.0
    accel_tau: float = 0.0
    accel_pitch_gain: float = 0.0
    stamp_jitter: float = 0.0

    def __post_init__(self) -> None:
        for m, p in self.periods.items():
            if not (p > 0 and math.isfinite(p)):
                raise SensorModelError(f"profile {self.name!r}: period of {m} must be > 0, got {p!r}")
        for what in ("jitter", "latency", "noise", "phase"):
            for k, v in getattr(self, what).items():
                if not (v >= 0 and math.isfinite(v)):
                    raise SensorModelError(f"profile {self.name!r}: {what}[{k}] must be >= 0, got {v!r}")
        if self.driven_axle not in _AXLES:
            raise SensorModelError(f"driven_axle must be one of {', '.join(_AXLES)}, got {self.driven_axle!r}")
        if len(self.wheel_scale_error) != 4:
            raise SensorModelError("wheel_scale_error needs 4 values (FL, FR, RL, RR)")
        if self.ecu_torque_source not in ("model", "plant"):
            raise SensorModelError(f"ecu_torque_source must be 'model' or 'plant', got {self.ecu_torque_source!r}")
        if self.clock_ppm < 0 or self.ecu_torque_tau < 0 or self.accel_tau < 0:
            raise SensorModelError("clock_ppm, ecu_torque_tau and accel_tau must be >= 0")
        if not (self.stamp_jitter >= 0 and math.isfinite(self.stamp_jitter)):
            raise SensorModelError(f"stamp_jitter must be >= 0, got {self.stamp_jitter!r}")
        if self.r_w is not None and not self.r_w > 0:
            raise SensorModelError(f"r_w must be > 0, got {self.r_w!r}")

    def replace(self, **changes) -> "SensorProfile":
        return dataclasses.replace(self, **changes)

    def noiseless(self) -> "SensorProfile":
        """Same profile without any random error: white noise, tooth pitch errors and edge jitter off
        (latency, send jitter, quantisation, tooth windows, ECU/scale/bias errors stay)."""
        sensors = {k: dataclasses.replace(s, pitch_error=0.0, edge_jitter=0.0)
                   for k, s in self.speed_sensors.items()}
        return self.replace(name=self.name + "-noiseless", noise={}, speed_sensors=sensors)

    @classmethod
    def ideal(cls, period: float = 1e-3, name: str = "ideal") -> "SensorProfile":
        """Every message every `period` (the optional inputs not), truth values at the send time, only DBC
        quantisation."""
        return cls(name=name, periods={m: period for m in BASE_INPUTS + TRUTH_MESSAGES},
                   phase={m: 0.0 for m in BASE_INPUTS + TRUTH_MESSAGES})


_TCU_SPEED = dict(window=0.010, max_age=0.10, pitch_error=0.002, edge_jitter=2e-6)

#: Production car, 500 kbit/s bus. Justification of every number: docs/sensors.md.
PRODUCTION = SensorProfile(
    name="production",
    periods=_md(EngineData=0.010, TransmissionSpeeds=0.010, TransmissionOutput=0.010,
                WheelSpeeds=0.020, ChassisData=0.020, SimTruthClutch=0.010, SimTruthDriveline=0.010),
    jitter=_md(EngineData=2e-4, TransmissionSpeeds=2e-4, TransmissionOutput=2e-4,
               WheelSpeeds=3e-4, ChassisData=3e-4),
    clock_ppm=50.0,
    latency=_md(EngineSpeed=0.002, EngineTorqueActual=0.010, AcceleratorPedal=0.005,
                TurbineSpeed=0.002, InputShaft1Speed=0.002, InputShaft2Speed=0.002,
                OutputShaftSpeed=0.002, GearActual=0.0, GearTarget=0.0,
                WheelSpeedFL=0.005, WheelSpeedFR=0.005, WheelSpeedRL=0.005, WheelSpeedRR=0.005,
                BrakePressure=0.005, LongitudinalAccel=0.005),
    noise=_md(EngineTorqueActual=1.5, AcceleratorPedal=0.0, BrakePressure=0.3, LongitudinalAccel=0.03),
    speed_sensors=_md(
        EngineSpeed=ToothSensor(teeth=60, window=0.010, max_age=0.10, pitch_error=0.002, edge_jitter=2e-6),
        TurbineSpeed=ToothSensor(teeth=32, **_TCU_SPEED),
        InputShaft1Speed=ToothSensor(teeth=36, **_TCU_SPEED),
        InputShaft2Speed=ToothSensor(teeth=36, **_TCU_SPEED),
        OutputShaftSpeed=ToothSensor(teeth=24, **_TCU_SPEED),
        **{f"WheelSpeed{w}": ToothSensor(teeth=48, window=0.020, max_age=0.08, pitch_error=0.005,
                                          edge_jitter=2e-6) for w in WHEELS},
    ),
    wheel_scale_error=(0.015, 0.015, 0.005, 0.005),
    driven_axle="auto",
    ecu_torque_gain=1.04,
    ecu_torque_bias=-4.0,
    ecu_torque_tau=0.020,
    accel_bias=0.05,
    accel_tau=0.010,
    accel_pitch_gain=0.03,
)

#: The paper's simulation conditions (Section 5: observers at 1 ms on plant states): every message every
#: 1 ms, no latency, no send jitter, instantaneous speeds, exact engine torque — only DBC quantisation.
#: 1 ms for every message exceeds a 500 kbit/s bus: virtual / vcan only.
PAPER = SensorProfile(
    name="paper",
    periods={m: 0.001 for m in BASE_INPUTS + TRUTH_MESSAGES},
    phase={m: 0.0 for m in BASE_INPUTS + TRUTH_MESSAGES},
)

#: PRODUCTION with the TCU's ClutchCommand (issue 13): each clutch's commanded torque capacity as the TCU's
#: 10 ms clutch task holds it, sent at that period (no latency: the TCU sends its own command), quantised by
#: the DBC (0.5 N m). The plant's mu_level_c1/c2 make the real torque differ from it.
PRODUCTION_CMD = PRODUCTION.replace(name="production-cmd",
                                    periods={**PRODUCTION.periods, "ClutchCommand": 0.010},
                                    jitter={**PRODUCTION.jitter, "ClutchCommand": 2e-4})

PROFILES: dict[str, SensorProfile] = {"production": PRODUCTION, "paper": PAPER, "production-cmd": PRODUCTION_CMD}


def get_profile(profile: str | SensorProfile) -> SensorProfile:
    if isinstance(profile, SensorProfile):
        return profile
    try:
        return PROFILES[profile]
    except (KeyError, TypeError):
        raise SensorModelError(f"unknown sensor profile {profile!r} (have: {', '.join(PROFILES)})") from None


# ---------------------------------------------------------------------------------------------- DBC
@dataclass(frozen=True)
class _SigDef:
    name: str
    scale: float
    offset: float
    minimum: float
    maximum: float
    is_int: bool
    signed_speed: bool


_DBC_CACHE: dict = {}


def _dbc_signals(message: str) -> list[_SigDef]:
    """Payload signals of a DBC message (CRC/counter are the codec's)."""
    if not _DBC_CACHE:
        from dbc import load_database

        db = load_database()
        for m in db.messages:
            defs = []
            for s in m.signals:
                if s.name.endswith("CRC") or s.name.endswith("Counter"):
                    continue
                lo = s.minimum if s.minimum is not None else -math.inf
                hi = s.maximum if s.maximum is not None else math.inf
                is_int = (float(s.scale) == 1.0 and float(s.offset) == 0.0 and not s.is_float)
                defs.append(_SigDef(s.name, float(s.scale), float(s.offset), float(lo), float(hi),
                                    is_int, lo < 0))
            _DBC_CACHE[m.name] = defs
    try:
        return _DBC_CACHE[message]
    except KeyError:
        raise SensorModelError(f"message {message!r} is not in the DBC") from None


def quantise(x: np.ndarray, sig: _SigDef) -> np.ndarray:
    """Round to the DBC resolution and clamp to the DBC range (ints for integer signals)."""
    raw = np.round((np.asarray(x, dtype=float) - sig.offset) / sig.scale)
    lo = math.ceil((sig.minimum - sig.offset) / sig.scale - 1e-9)
    hi = math.floor((sig.maximum - sig.offset) / sig.scale + 1e-9)
    raw = np.clip(raw, lo, hi)
    if sig.is_int:
        return raw.astype(np.int64)
    inv = 1.0 / sig.scale
    if abs(inv - round(inv)) < 1e-9:   # 0.1, 0.25, 0.03125 ...: raw / 10 is the correctly rounded 0.1*raw
        return raw / round(inv) + sig.offset
    return raw * sig.scale + sig.offset


# ---------------------------------------------------------------------------------------------- helpers
class Lag:
    """First-order lag ``tau·y' + y = x`` on a uniform grid (ZOH-exact: y[n] = a·y[n−1] + (1−a)·x[n],
    a = exp(−dt/tau)), fed in consecutive pieces: ``lag(x1)``, ``lag(x2)``, … give the same numbers as
    one call on the concatenation. Starts in steady state (y[−1] = the first sample) unless y0 is given.

    Vectorised by blocks of B samples counted from the first sample: within a block the zero-state
    response is a scaled cumulative sum (a^−k stays below e^20); block-to-block carries run in a short
    Python loop (N/B iterations). A piece that ends inside a block keeps that block's running sum."""

    def __init__(self, dt: float, tau: float, y0: float | None = None):
        self.off = tau <= 0 or math.exp(-dt / tau) == 0.0
        self._prev = None if y0 is None else float(y0)     # the lag's output before the current block
        self._k, self._S = 0, 0.0                           # position in the current block, its running sum
        if self.off:
            return
        a = self._a = math.exp(-dt / tau)
        B = self._B = int(max(1, min(8192, math.floor(20.0 * tau / dt))))
        k = np.arange(B).astype(float)
        self._a_neg = a ** (-k)                  # a^-k, <= e^20
        self._a_pos = a ** k                     # a^k
        self._gain = (1.0 - a) * self._a_pos     # zero-state response factor
        self._carry = self._a_pos * a            # a^(k+1)
        self._aB = a ** B

    def __call__(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if self.off or x.size == 0:
            return x.copy()
        if self._prev is None:
            self._prev = float(x[0])
        head = min(x.size, self._B - self._k) if self._k else 0
        parts = [self._finish_block(x[:head])] if head else []
        rest = x[head:]
        if rest.size:
            parts.append(self._blocks(rest))
        return np.concatenate(parts) if len(parts) > 1 else parts[0]

    def _finish_block(self, x: np.ndarray) -> np.ndarray:
        """Samples that continue the block begun by the previous piece."""
        k0, k1 = self._k, self._k + x.size
        S = np.cumsum(np.concatenate(([self._S], x * self._a_neg[k0:k1])))[1:]
        z = self._gain[k0:k1] * S
        y = z + self._carry[k0:k1] * self._prev
        self._advance(k1, S[-1], z[-1])
        return y

    def _blocks(self, x: np.ndarray) -> np.ndarray:
        """Samples from a block start on: whole blocks and a last, possibly partial one."""
        B, n = self._B, x.size
        nb = -(-n // B)
        xp = np.zeros(nb * B)
        xp[:n] = x
        S = np.cumsum(xp.reshape(nb, B) * self._a_neg[None, :], axis=1)
        z = self._gain[None, :] * S
        prev = np.empty(nb)
        y_prev = self._prev
        for j in range(nb):
            prev[j] = y_prev
            y_prev = z[j, -1] + self._aB * y_prev
        y = (z + self._carry[None, :] * prev[:, None]).reshape(-1)[:n]
        tail = n - (nb - 1) * B                  # samples in the last block
        self._prev = prev[-1]
        self._k = 0
        self._advance(tail, S[-1, tail - 1], z[-1, tail - 1])
        return y

    def _advance(self, k: int, S: float, z_last: float) -> None:
        if k == self._B:                          # block complete: carry into the next one
            self._prev = z_last + self._aB * self._prev
            self._k, self._S = 0, 0.0
        else:
            self._k, self._S = k, float(S)


def first_order_lag(x: np.ndarray, dt: float, tau: float, y0: float | None = None) -> np.ndarray:
    """`Lag` over one array: ``tau·y' + y = x``, steady state at the start unless y0 is given."""
    return Lag(dt, tau, y0)(x)


class ToothRing:
    """The fixed pattern of one tooth wheel and its sensor: edge k at angle ``k·p + e[k mod N]``
    (p = 2π/N, e the ring's pitch errors), timer jitter per edge, the angle θ0 at the record start.
    `rng` None = no pitch error, jitter or angle offset (θ0 = p/2)."""

    def __init__(self, sensor: ToothSensor, rng: np.random.Generator | None = None):
        self.sensor = sensor
        self.N = N = int(sensor.teeth)
        self.p = p = 2.0 * math.pi / N
        if rng is not None:
            self.theta0 = float(rng.uniform(0.0, p))
            e = rng.standard_normal(N) * sensor.pitch_error * p
            e -= e.mean()
            self.e = np.clip(e, -0.4 * p, 0.4 * p)
            self.jit = rng.standard_normal(4099) * sensor.edge_jitter
        else:
            self.theta0, self.e, self.jit = 0.5 * p, np.zeros(N), np.zeros(1)

    def angle(self, k):
        return k * self.p + self.e[np.mod(k, self.N)]


class ToothAngle:
    """θ(t) = ∫|ω| dt + θ0 on the plant grid (trapezoidal), continued piece by piece with the same
    numbers as over the whole record. The sensor ran before the record started: the first piece gets
    a history at its first speed, one window + max_age long, so the first samples are not artefacts
    of the record start."""

    def __init__(self, ring: ToothRing):
        self.ring = ring
        self._last = None            # (t, |ω|, running integral) of the last sample so far

    def extend(self, t: np.ndarray, w_abs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(t, θ) of the new samples (the first piece: with the history point in front)."""
        t = np.asarray(t, dtype=float)
        w = np.abs(np.asarray(w_abs, dtype=float))
        if self._last is None:
            s = self.ring.sensor
            t_new = np.concatenate(([t[0] - (s.window + s.max_age)], t))
            w_new = np.concatenate(([w[0]], w))
            S = np.empty(t_new.size)
            S[0] = 0.0
            np.cumsum(0.5 * (w_new[1:] + w_new[:-1]) * np.diff(t_new), out=S[1:])
        else:
            t_l, w_l, S_l = self._last
            tt, ww = np.concatenate(([t_l], t)), np.concatenate(([w_l], w))
            S = np.cumsum(np.concatenate(([S_l], 0.5 * (ww[1:] + ww[:-1]) * np.diff(tt))))[1:]
            t_new = t
            w_new = w
        self._last = (float(t_new[-1]), float(w_new[-1]), float(S[-1]))
        return t_new, S + self.ring.theta0


def tooth_read(ring: ToothRing, t_grid: np.ndarray, theta: np.ndarray, t_s: np.ndarray) -> np.ndarray:
    """Speed (rad/s, >= 0) the sensor reports at instants `t_s` from the shaft angle θ on `t_grid`
    (a stretch of `ToothAngle`'s output that reaches back one window + max_age before `t_s`).

    The ECU counts the edges of the last ``window`` and divides the nominal angle between the first and
    last of them by the time between them (edge time = θ⁻¹(edge angle) + the edge's fixed timer jitter,
    so an edge keeps its time stamp in every window that sees it); with fewer than two edges in the
    window the last two edges, if not older than ``max_age``; else 0."""
    sensor, p, N = ring.sensor, ring.p, ring.N
    t_s = np.asarray(t_s, dtype=float)
    if t_s.size == 0:
        return np.zeros(0)
    angle, jit = ring.angle, ring.jit

    def edge_time(k):
        tt = np.interp(angle(k), theta, t_grid)
        return tt + jit[np.mod(k, jit.size)]

    def last_edge_at_or_before(th):
        k = np.floor(th / p).astype(np.int64) + 1
        for _ in range(2):
            k = np.where(angle(k) > th, k - 1, k)
        return k

    def first_edge_at_or_after(th):
        k = np.floor(th / p).astype(np.int64) - 1
        for _ in range(2):
            k = np.where(angle(k) < th, k + 1, k)
        return k

    th_s = np.interp(t_s, t_grid, theta)
    th_w = np.interp(t_s - sensor.window, t_grid, theta)
    k_hi = last_edge_at_or_before(th_s)
    k_lo = first_edge_at_or_after(th_w)
    valid_hi = angle(k_hi) >= ring.theta0       # an edge that happened inside the record
    n = k_hi - k_lo                               # pitches between first and last counted edge
    if sensor.method == "count":
        counted = np.maximum(n + 1, 0)
        return np.where(valid_hi, counted * p / sensor.window, 0.0)

    t_hi = edge_time(k_hi)
    t_lo = edge_time(k_lo)
    with np.errstate(divide="ignore", invalid="ignore"):
        w_win = n * p / (t_hi - t_lo)
        # fallback: fewer than two edges in the window -> the last two edges, if young enough
        t_prev = edge_time(k_hi - 1)
        w_fb = p / (t_hi - t_prev)
        # no new edge for longer than the last period: the shaft is at most this fast (ABS practice)
        w_fb = np.minimum(w_fb, np.where(t_s > t_hi, p / np.maximum(t_s - t_hi, 1e-12), np.inf))
    ok_fb = valid_hi & (angle(k_hi - 1) >= ring.theta0) & (t_prev >= t_s - sensor.max_age) & (t_hi > t_prev)
    use_win = (n >= 1) & (t_hi > t_lo)
    w = np.where(use_win, w_win, np.where(ok_fb, w_fb, 0.0))
    return np.where(np.isfinite(w), w, 0.0)


def tooth_speed(t_grid: np.ndarray, omega_abs: np.ndarray, t_s: np.ndarray, sensor: ToothSensor,
                rng: np.random.Generator | None = None) -> np.ndarray:
    """Speed (rad/s, >= 0) a tooth-wheel sensor reports at instants `t_s`, from |omega| on `t_grid`
    (`ToothRing` seeded by `rng`, `ToothAngle` over the whole grid, `tooth_read`)."""
    if np.asarray(t_s).size == 0:
        return np.zeros(0)
    ring = ToothRing(sensor, rng)
    tg, theta = ToothAngle(ring).extend(t_grid, omega_abs)
    return tooth_read(ring, tg, theta, t_s)


def _stable_id(*parts: str) -> list[int]:
    return [zlib.crc32(p.encode()) for p in parts]


def _rng(seed: int, *parts: str) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed)] + _stable_id(*parts)))


def _param(result: SimResult | Mapping, key: str, default=None):
    """A plant parameter from ``meta["params"]`` (a dict, one nested level, or a params object) of a
    SimResult or of its meta."""
    meta = result.meta if isinstance(result, SimResult) else result
    params = meta.get("params", {})
    if not isinstance(params, Mapping) and hasattr(params, key):
        return getattr(params, key)
    if isinstance(params, Mapping):
        if key in params:
            return params[key]
        for v in params.values():
            if isinstance(v, Mapping) and key in v:
                return v[key]
    if key in meta:
        return meta[key]
    return default


# ---------------------------------------------------------------------------------------------- model
# DBC signal -> (kind, source, factor to DBC units). kinds: speed (rad/s, tooth-capable), analog,
# discrete (zero-order hold, integers), held (zero-order hold of a value a controller holds between its
# task steps), truth / truth_discrete (no latency, no noise). Sources starting with "@"
# are derived on the plant grid by bus_model.BusStream._derive().
_SIGNAL_MAP: dict[str, tuple[str, str, float]] = {
    "EngineSpeed": ("speed", "omega_e", RAD_S_TO_RPM),
    "EngineTorqueActual": ("analog", "@T_e_ecu", 1.0),
    "AcceleratorPedal": ("analog", "pedal", 100.0),
    "TurbineSpeed": ("speed", "omega_t", RAD_S_TO_RPM),
    "InputShaft1Speed": ("speed", "omega_s1", RAD_S_TO_RPM),
    "InputShaft2Speed": ("speed", "omega_s2", RAD_S_TO_RPM),
    "GearActual": ("discrete", "gear_actual", 1.0),
    "OutputShaftSpeed": ("speed", "omega_out", RAD_S_TO_RPM),
    "GearTarget": ("discrete", "gear_target", 1.0),
    **{f"WheelSpeed{w}": ("speed", f"@omega_wheel_{w}", math.nan) for w in WHEELS},
    "BrakePressure": ("analog", "p_brake", PA_TO_BAR),
    "LongitudinalAccel": ("analog", "@a_meas", 1.0),
    "Clutch1TorqueCmd": ("held", "cmd_c1", 1.0),
    "Clutch2TorqueCmd": ("held", "cmd_c2", 1.0),
    "TrueShiftPhase": ("truth_discrete", "phase", 1.0),
    "TrueClutch1Torque": ("truth", "T_c1", 1.0),
    "TrueClutch2Torque": ("truth", "T_c2", 1.0),
    "TrueClutchTorqueLumped": ("truth", "@T_c", 1.0),
    "TrueOutputShaftTorque": ("truth", "T_o", 1.0),
    "TrueTurbineTorque": ("truth", "T_t", 1.0),
    "TrueLoadTorque": ("truth", "T_L", 1.0),
}


# ---------------------------------------------------------------------------------------------- output
@dataclass(frozen=True)
class MessageSamples:
    """All instances of one message: ``t`` (s) and one array per signal (DBC physical units)."""

    message: str
    t: np.ndarray
    signals: dict[str, np.ndarray]

    def __len__(self) -> int:
        return int(self.t.size)


@dataclass(frozen=True)
class BusArrays:
    """Columnar form of :func:`bus_samples`: one `MessageSamples` per message, plus the merge order."""

    messages: dict[str, MessageSamples]
    profile: str
    seed: int
    sensor_profile: SensorProfile | None = None   # the full profile the samples were made with

    def __len__(self) -> int:
        return sum(len(m) for m in self.messages.values())

    def merged_order(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t, message_index, row) of every sample in send order (ties: message order of `messages`)."""
        names = list(self.messages)
        if not names:
            return np.zeros(0), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
        t = np.concatenate([self.messages[n].t for n in names])
        mi = np.concatenate([np.full(len(self.messages[n]), i, dtype=np.int64) for i, n in enumerate(names)])
        row = np.concatenate([np.arange(len(self.messages[n]), dtype=np.int64) for n in names])
        order = np.lexsort((mi, t))
        return t[order], mi[order], row[order]

    def iter_samples(self) -> Iterator[BusSample]:
        """BusSample objects in send order (lazily: no list of millions of dicts needed)."""
        names = list(self.messages)
        per_msg = []
        for n in names:
            m = self.messages[n]
            keys = list(m.signals)
            cols = [m.signals[k].tolist() for k in keys]
            per_msg.append((n, keys, m.t.tolist(), cols))
        t, mi, row = self.merged_order()
        for i, r in zip(mi.tolist(), row.tolist()):
            n, keys, tl, cols = per_msg[i]
            yield BusSample(tl[r], n, {k: c[r] for k, c in zip(keys, cols)})

    def to_list(self) -> list[BusSample]:
        names = list(self.messages)
        flat: list[BusSample] = []
        for n in names:
            m = self.messages[n]
            keys = tuple(m.signals)
            cols = [m.signals[k].tolist() for k in keys]
            flat.extend([BusSample(t, n, dict(zip(keys, row))) for t, row in zip(m.t.tolist(), zip(*cols))])
        if len(names) <= 1:
            return flat
        t = np.concatenate([self.messages[n].t for n in names])
        mi = np.concatenate([np.full(len(self.messages[n]), i, dtype=np.int64) for i, n in enumerate(names)])
        order = np.lexsort((mi, t))
        return [flat[i] for i in order.tolist()]


def _messages(profile: SensorProfile, truth: bool, messages: Sequence[str] | None) -> list[str]:
    wanted = list(INPUT_MESSAGES) + (list(TRUTH_MESSAGES) if truth else [])
    if messages is not None:
        unknown = [m for m in messages if m not in INPUT_MESSAGES + TRUTH_MESSAGES]
        if unknown:
            raise SensorModelError(f"unknown message(s) {unknown} (have: "
                                   f"{', '.join(INPUT_MESSAGES + TRUTH_MESSAGES)})")
        wanted = [m for m in wanted if m in messages]
    return [m for m in wanted if m in profile.periods]


def bus_sample_arrays(result: SimResult, profile: str | SensorProfile = "production", seed: int = 0,
                      truth: bool = True, noise: bool = True,
                      messages: Sequence[str] | None = None) -> BusArrays:
    """Columnar bus samples: per message the send times and quantised physical signal arrays (the
    model of `bus_model.BusStream`, fed the whole record)."""
    from .bus_model import BusStream

    return BusStream.whole(result, profile, seed, truth, noise, messages).feed(result, final=True)


# ---------------------------------------------------------------------------------------------- diagnostics
#: input signals with a continuous ideal-sensor reference (gears are discrete, pedal/brake trivial)
REFERENCE_SIGNALS = ("EngineSpeed", "TurbineSpeed", "InputShaft1Speed", "InputShaft2Speed", "OutputShaftSpeed",
                     "WheelSpeedFL", "WheelSpeedFR", "WheelSpeedRL", "WheelSpeedRR", "EngineTorqueActual",
                     "AcceleratorPedal", "BrakePressure", "LongitudinalAccel")


def truth_reference(result: SimResult, signal: str, t_query=None,
                    profile: str | SensorProfile = "production") -> np.ndarray:
    """What an *ideal* sensor would put in `signal` (DBC units) at `t_query` (default: the plant grid):
    the truth without latency, window, noise, quantisation or sensor error — wheel speeds are the true
    circumferential ω·r_w of that wheel (driven/undriven per `profile.driven_axle`), EngineTorqueActual
    is T_e, LongitudinalAccel the true specific force a_x + g·sin(grade)."""
    prof = get_profile(profile)
    ideal = prof.replace(ecu_torque_source="model", ecu_torque_gain=1.0, ecu_torque_bias=0.0,
                         ecu_torque_tau=0.0, accel_bias=0.0, accel_tau=0.0, accel_pitch_gain=0.0,
                         wheel_scale_error=(0.0, 0.0, 0.0, 0.0))
    if signal not in REFERENCE_SIGNALS:
        raise SensorModelError(f"no ideal reference for {signal!r} (have: {', '.join(REFERENCE_SIGNALS)})")
    from .bus_model import BusStream

    kind, source, factor = _SIGNAL_MAP[signal]
    model = BusStream.whole(result, ideal, 0, noise=False, sources=[source])
    model.extend(result)
    y = np.asarray(model.grid(source), dtype=float) * model.factor(signal, factor)
    if kind == "speed" and signal != "OutputShaftSpeed":
        y = np.abs(y)
    return y if t_query is None else np.interp(np.asarray(t_query, dtype=float), result.t, y)


def bus_errors(result: SimResult, arrays: "BusArrays", profile: str | SensorProfile | None = None,
               delay: float | Mapping[str, float] = 0.0, t_min: float = 0.0) -> dict[str, dict[str, float]]:
    """Bus value − ideal reference (:func:`truth_reference`) per input signal: bias, std, p99 of |error|,
    n. `delay` (s, scalar or per signal) compares with the reference at t − delay; samples before
    `t_min` are skipped. Pure diagnostics for docs/sensors.md and tests."""
    if profile is None:
        profile = arrays.sensor_profile if arrays.sensor_profile is not None else arrays.profile
    prof = get_profile(profile)
    out: dict[str, dict[str, float]] = {}
    for m in arrays.messages.values():
        for sig, vals in m.signals.items():
            if sig not in REFERENCE_SIGNALS:
                continue
            d = float(delay.get(sig, 0.0)) if isinstance(delay, Mapping) else float(delay)
            sel = m.t >= t_min
            e = np.asarray(vals, dtype=float)[sel] - truth_reference(result, sig, m.t[sel] - d, prof)
            if e.size:
                out[sig] = {"bias": float(e.mean()), "std": float(e.std()),
                            "p99": float(np.percentile(np.abs(e), 99)), "n": int(e.size)}
    return out


def bus_samples(result: SimResult, profile: str | SensorProfile = "production", seed: int = 0,
                truth: bool = True, noise: bool = True,
                messages: Sequence[str] | None = None) -> list[BusSample]:
    """What the car puts on the bus (+ simulation truth), as BusSample(t, message, signals), sorted by t.

    `profile`: "production" | "paper" | a SensorProfile. `noise=False` switches every random error off
    (white noise, pitch errors, edge jitter); timing jitter, latency, quantisation and systematic errors
    stay. `truth=False` leaves the SimTruth* messages out. `messages` selects a subset.
    """
    return bus_sample_arrays(result, profile, seed, truth, noise, messages).to_list()
