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

INPUT_MESSAGES = ("EngineData", "TransmissionSpeeds", "TransmissionOutput", "WheelSpeeds", "ChassisData")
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
        """Every message every `period`, truth values at the send time, only DBC quantisation."""
        return cls(name=name, periods={m: period for m in INPUT_MESSAGES + TRUTH_MESSAGES},
                   phase={m: 0.0 for m in INPUT_MESSAGES + TRUTH_MESSAGES})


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
    periods={m: 0.001 for m in INPUT_MESSAGES + TRUTH_MESSAGES},
    phase={m: 0.0 for m in INPUT_MESSAGES + TRUTH_MESSAGES},
)

PROFILES: dict[str, SensorProfile] = {"production": PRODUCTION, "paper": PAPER}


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
def first_order_lag(x: np.ndarray, dt: float, tau: float, y0: float | None = None) -> np.ndarray:
    """First-order lag ``tau·y' + y = x`` on a uniform grid (ZOH-exact: y[n] = a·y[n−1] + (1−a)·x[n],
    a = exp(−dt/tau)), starting in steady state (y[−1] = x[0]) unless y0 is given.

    Vectorised by blocks: within a block of B samples the zero-state response is a scaled cumulative
    sum (a^−k stays below e^20), block-to-block carries run in a short Python loop (N/B iterations).
    """
    x = np.asarray(x, dtype=float)
    n = x.size
    if tau <= 0 or n == 0:
        return x.copy()
    a = math.exp(-dt / tau)
    y_prev = float(x[0]) if y0 is None else float(y0)
    if a == 0.0:
        return x.copy()
    B = int(max(1, min(8192, math.floor(20.0 * tau / dt))))
    nb = -(-n // B)
    xp = np.zeros(nb * B)
    xp[:n] = x
    xb = xp.reshape(nb, B)
    k = np.arange(B)
    a_neg = a ** (-k.astype(float))          # a^-k, <= e^20
    a_pos = a ** (k.astype(float))           # a^k
    z = (1.0 - a) * a_pos[None, :] * np.cumsum(xb * a_neg[None, :], axis=1)   # zero-state, per block
    carry_gain = a_pos * a                    # a^(k+1)
    aB = a ** B
    prev = np.empty(nb)
    for j in range(nb):
        prev[j] = y_prev
        y_prev = z[j, -1] + aB * y_prev
    y = z + carry_gain[None, :] * prev[:, None]
    return y.reshape(-1)[:n]


def _cumtrapz(y: np.ndarray, t: np.ndarray) -> np.ndarray:
    out = np.empty_like(y, dtype=float)
    out[0] = 0.0
    np.cumsum(0.5 * (y[1:] + y[:-1]) * np.diff(t), out=out[1:])
    return out


def tooth_speed(t_grid: np.ndarray, omega_abs: np.ndarray, t_s: np.ndarray, sensor: ToothSensor,
                rng: np.random.Generator | None = None) -> np.ndarray:
    """Speed (rad/s, >= 0) a tooth-wheel sensor reports at instants `t_s`, from |omega| on `t_grid`.

    The shaft angle theta(t) = ∫|omega| dt + theta_0 (theta_0 seeded in [0, pitch)); edge k sits at angle
    ``A_k = k·p + e[k mod N]`` (p = 2π/N, e the ring's fixed pitch-error pattern); its time stamp is
    ``theta^−1(A_k)`` plus timer jitter (a fixed pseudo-random value per edge, so an edge keeps its time
    stamp in every window that sees it). `rng` None = no pitch error, jitter or angle offset.
    """
    N = int(sensor.teeth)
    p = 2.0 * math.pi / N
    t_grid = np.asarray(t_grid, dtype=float)
    t_s = np.asarray(t_s, dtype=float)
    if t_s.size == 0:
        return np.zeros(0)
    if rng is not None:
        theta0 = float(rng.uniform(0.0, p))
        e = rng.standard_normal(N) * sensor.pitch_error * p
        e -= e.mean()
        e = np.clip(e, -0.4 * p, 0.4 * p)
        jit_table = rng.standard_normal(4099) * sensor.edge_jitter
    else:
        theta0, e, jit_table = 0.5 * p, np.zeros(N), np.zeros(1)
    # the sensor ran before the record started: prepend a history at the first speed, long enough
    # for one full window + max_age, so the first samples are not artefacts of the record start
    w_abs = np.abs(np.asarray(omega_abs, dtype=float))
    hist = sensor.window + sensor.max_age
    t_grid = np.concatenate(([t_grid[0] - hist], t_grid))
    w_abs = np.concatenate(([w_abs[0]], w_abs))
    theta = _cumtrapz(w_abs, t_grid) + theta0

    def angle(k):
        return k * p + e[np.mod(k, N)]

    def edge_time(k):
        tt = np.interp(angle(k), theta, t_grid)
        return tt + jit_table[np.mod(k, jit_table.size)]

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
    valid_hi = angle(k_hi) >= theta[0]          # an edge that happened inside the record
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
    ok_fb = valid_hi & (angle(k_hi - 1) >= theta[0]) & (t_prev >= t_s - sensor.max_age) & (t_hi > t_prev)
    use_win = (n >= 1) & (t_hi > t_lo)
    w = np.where(use_win, w_win, np.where(ok_fb, w_fb, 0.0))
    return np.where(np.isfinite(w), w, 0.0)


def _stable_id(*parts: str) -> list[int]:
    return [zlib.crc32(p.encode()) for p in parts]


def _rng(seed: int, *parts: str) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed)] + _stable_id(*parts)))


def _param(result: SimResult, key: str, default=None):
    """A plant parameter from ``meta["params"]`` (a dict, one nested level, or a params object)."""
    params = result.meta.get("params", {})
    if not isinstance(params, Mapping) and hasattr(params, key):
        return getattr(params, key)
    if isinstance(params, Mapping):
        if key in params:
            return params[key]
        for v in params.values():
            if isinstance(v, Mapping) and key in v:
                return v[key]
    if key in result.meta:
        return result.meta[key]
    return default


# ---------------------------------------------------------------------------------------------- model
# DBC signal -> (kind, source, factor to DBC units). kinds: speed (rad/s, tooth-capable), analog,
# discrete (zero-order hold), truth / truth_discrete (no latency, no noise). Sources starting with "@"
# are derived on the plant grid by _Model.grid().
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
    "TrueShiftPhase": ("truth_discrete", "phase", 1.0),
    "TrueClutch1Torque": ("truth", "T_c1", 1.0),
    "TrueClutch2Torque": ("truth", "T_c2", 1.0),
    "TrueClutchTorqueLumped": ("truth", "@T_c", 1.0),
    "TrueOutputShaftTorque": ("truth", "T_o", 1.0),
    "TrueTurbineTorque": ("truth", "T_t", 1.0),
    "TrueLoadTorque": ("truth", "T_L", 1.0),
}


class _Model:
    """Per-call context: the result, profile, seed and cached grid quantities."""

    def __init__(self, result: SimResult, profile: SensorProfile, seed: int, noise: bool):
        if not isinstance(result, SimResult):
            raise SensorModelError(f"expected a SimResult, got {type(result).__name__}")
        if len(result) < 2:
            raise SensorModelError("SimResult needs at least two samples")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise SensorModelError(f"seed must be a non-negative integer, got {seed!r}")
        self.r = result
        self.p = profile
        self.seed = int(seed)
        self.noise = bool(noise)
        self.t = result.t
        self.dt = float(np.median(np.diff(result.t)))
        self._cache: dict[str, np.ndarray] = {}

    def need(self, name: str) -> np.ndarray:
        if name not in self.r:
            raise SensorModelError(f"SimResult has no {name!r} (needed by the sensor model)")
        arr = np.asarray(self.r[name])
        if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
            bad = int(np.count_nonzero(~np.isfinite(arr)))
            raise SensorModelError(f"SimResult signal {name!r} has {bad} non-finite samples")
        return arr

    def r_w(self) -> float:
        r_w = self.p.r_w if self.p.r_w is not None else _param(self.r, "r_w")
        if r_w is None:
            raise SensorModelError("tyre radius unknown: SimResult.meta['params'] has no 'r_w' and the "
                                   "profile sets none (SensorProfile(r_w=...))")
        return float(r_w)

    def grid(self, name: str) -> np.ndarray:
        if not name.startswith("@"):
            return self.need(name)
        if name in self._cache:
            return self._cache[name]
        key = name[1:]
        if key == "T_e_ecu":
            if self.p.ecu_torque_source == "plant":
                out = self.need("T_e_ecu").astype(float)
            else:
                lag = first_order_lag(self.need("T_e"), self.dt, self.p.ecu_torque_tau)
                out = self.p.ecu_torque_gain * lag + self.p.ecu_torque_bias
        elif key == "a_meas":
            if "a_x" in self.r:
                a_x = self.need("a_x").astype(float)
            else:
                a_x = np.gradient(self.need("v").astype(float), self.t)
            grade = self.need("grade").astype(float) if "grade" in self.r else 0.0
            g = float(_param(self.r, "g", G_DEFAULT))
            f = a_x * (1.0 + self.p.accel_pitch_gain) + g * np.sin(grade) + self.p.accel_bias
            out = first_order_lag(f, self.dt, self.p.accel_tau)
        elif key == "T_c":
            out = self.need("T_c").astype(float) if "T_c" in self.r else \
                self.need("T_c1").astype(float) + self.need("T_c2").astype(float)
        elif key.startswith("omega_wheel_"):
            w = key[-2:]
            if w in self.driven_wheels():
                out = self.need("omega_w").astype(float)
            else:
                out = self.need("v").astype(float) / self.r_w()
        else:  # pragma: no cover - internal table error
            raise SensorModelError(f"unknown derived source {name}")
        self._cache[name] = out
        return out

    def driven_wheels(self) -> tuple[str, ...]:
        axle = self.p.driven_axle
        if axle == "auto":
            if _param(self.r, "awd", False):
                axle = "all"
            else:
                axle = str(_param(self.r, "driven_axle", "front"))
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
        otherwise by magnitude — a braking pressure in Pa is >= 1e4 (0.1 bar), in bar <= 250, so a record
        whose maximum is below 1000 is in bar (vehicle_sim's kernel works in bar)."""
        unit = self.r.meta.get("units", {}).get("p_brake") if isinstance(self.r.meta.get("units"), Mapping) \
            else None
        if unit is None:
            p = self.need("p_brake")
            unit = "bar" if (p.size and float(np.max(np.abs(p))) < 1000.0) else "Pa"
        if unit not in ("Pa", "bar"):
            raise SensorModelError(f"meta units p_brake must be 'Pa' or 'bar', got {unit!r}")
        return unit

    # -------------------------------------------------------------- send times
    def send_times(self, message: str) -> np.ndarray:
        P = float(self.p.periods[message])
        rng = _rng(self.seed, "schedule", message)
        phase = self.p.phase.get(message)
        if phase is None:
            phase = float(rng.uniform(0.0, P))
        drift = float(rng.uniform(-1.0, 1.0)) * self.p.clock_ppm * 1e-6
        t0, t1 = float(self.t[0]), float(self.t[-1])
        Pd = P * (1.0 + drift)
        n = int(math.floor((t1 - t0 - phase) / Pd + 1e-9)) + 1 if t1 - t0 >= phase else 0
        ts = t0 + phase + np.arange(max(n, 0)) * Pd
        sigma = float(self.p.jitter.get(message, 0.0))
        if sigma > 0 and ts.size:
            delay = np.minimum(np.abs(rng.standard_normal(ts.size)) * sigma, 0.45 * P)
            ts = ts + delay
        return ts[ts <= t1]

    def stamps(self, message: str, ts: np.ndarray) -> np.ndarray:
        """Receive time stamps of the frames sent at ``ts`` (``stamp_jitter``; truth frames keep theirs)."""
        sigma = float(self.p.stamp_jitter)
        if sigma <= 0 or message not in INPUT_MESSAGES or not ts.size:
            return ts
        late = np.abs(_rng(self.seed, "stamp", message).standard_normal(ts.size)) * sigma
        return np.maximum.accumulate(ts + late)

    # -------------------------------------------------------------- one signal
    def sample(self, message: str, sig: _SigDef, ts: np.ndarray) -> np.ndarray:
        try:
            kind, source, factor = _SIGNAL_MAP[sig.name]
        except KeyError:
            raise SensorModelError(f"the sensor model has no source for DBC signal {sig.name!r}") from None
        truth = kind.startswith("truth")
        lat = 0.0 if truth else float(self.p.latency.get(sig.name, 0.0))
        tq = ts - lat
        y = self.grid(source)
        if kind in ("discrete", "truth_discrete"):
            idx = np.clip(np.searchsorted(self.t, tq, side="right") - 1, 0, self.t.size - 1)
            return quantise(np.rint(np.asarray(y, dtype=float)[idx]), sig)
        y = np.asarray(y, dtype=float)
        factor = self.factor(sig.name, factor)
        if kind == "speed":
            sensor = self.p.speed_sensors.get(sig.name)
            if sensor is not None:
                if not self.noise:  # same ring angle, no random errors
                    sensor = dataclasses.replace(sensor, pitch_error=0.0, edge_jitter=0.0)
                x = tooth_speed(self.t, np.abs(y), tq, sensor, _rng(self.seed, "tooth", sig.name))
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
            x = x + _rng(self.seed, "noise", sig.name).standard_normal(x.size) * sd
        return quantise(x, sig)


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
    """Columnar bus samples: per message the send times and quantised physical signal arrays."""
    prof = get_profile(profile)
    model = _Model(result, prof, seed, noise)
    out: dict[str, MessageSamples] = {}
    for m in _messages(prof, truth, messages):
        ts = model.send_times(m)
        sigs = {s.name: model.sample(m, s, ts) for s in _dbc_signals(m)}
        stamps = model.stamps(m, ts)
        keep = stamps <= float(result.t[-1])          # stamped after the record's end: not in the log
        if not keep.all():
            stamps, sigs = stamps[keep], {k: v[keep] for k, v in sigs.items()}
        out[m] = MessageSamples(m, stamps, sigs)
    return BusArrays(out, prof.name, int(seed), prof)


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
    model = _Model(result, ideal, 0, False)
    kind, source, factor = _SIGNAL_MAP[signal]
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
