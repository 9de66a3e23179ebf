"""Calibration of the estimator: the nominal car and the observer gains, from a TOML file.

``load_calibration(path=None)`` reads the packaged ``data/default_calibration.toml`` when ``path`` is
None. The keys of ``[driveline]``, ``[vehicle]`` and ``[torque_converter]`` describe the car and are fixed
(issue 3 item 7, written by tools outside the project): a user's file gives them. The gains of ``[uio]``,
``[smo]``, ``[improved]`` and ``[validity]`` a user's file may leave out: **every missing gain is taken
from the packaged file**, the one source of default numbers (no second copy here), so a file with only
the car's keys behaves exactly as the packaged calibration.

Every key has a physical range (``SCHEMA``, stated in the packaged file's comment of the key); a value
outside it, a wrong type or a missing car key raises :class:`CalibrationError` with one line naming the
key and its range. Unknown keys and sections are ignored with a warning naming the nearest known one
(``Calibration.warnings``; a misspelt gain would otherwise silently keep its default).

Pure apart from reading the files; the estimator knows the car only through this.
"""
from __future__ import annotations

import difflib
import functools
import hashlib
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from estimator.errors import CalibrationError, located

G = 9.81  # m/s^2
INF = math.inf


@dataclass(frozen=True)
class Key:
    """One calibration key: its type and physical range (``lo``..``hi``, ``lo_open``: lo excluded)."""
    name: str
    kind: str = "num"          # "num" | "vec" (list of numbers, each in the range) | "bool" | "str"
    lo: float = -INF
    hi: float = INF
    unit: str = ""
    lo_open: bool = False
    choices: tuple[str, ...] = ()
    optional: bool = False     # car keys only: may be left out ...
    absent: Any = None         # ... and then mean this (None: the key stays absent)
    inf_ok: bool = False       # vec: +inf allowed (K_factor at SR 1)
    size: tuple[int, int] = (1, 1000)   # vec: number of entries

    def range_text(self) -> str:
        """The range as the error messages and the packaged file's comments state it: ``[0.1, 2] m``."""
        if self.kind == "bool":
            return "true or false"
        if self.kind == "str":
            return "one of " + ", ".join(self.choices)
        text = f"{'(' if self.lo_open else '['}{_num(self.lo)}, {_num(self.hi)}]"
        return text + (f" {self.unit}" if self.unit else "") + (" or inf" if self.inf_ok else "")

    def contains(self, x: float) -> bool:
        if self.inf_ok and x == INF:
            return True
        return (x > self.lo if self.lo_open else x >= self.lo) and x <= self.hi


def _num(x: float) -> str:
    return f"{x:g}".replace("e+0", "e").replace("e+", "e").replace("e-0", "e-")


def _k(name, lo, hi, unit="", **kw) -> Key:
    return Key(name, "num", lo, hi, unit, **kw)


_BOOL = functools.partial(Key, kind="bool")

#: The car (given by the user's file) and the gains (missing ones from the packaged file), with the
#: physical range of every key: generous enough for any road vehicle with a DCT / converter, narrow
#: enough that no value inside makes the observers divide by ~0 or overflow.
CAR_SECTIONS = ("driveline", "vehicle", "torque_converter")
GAIN_SECTIONS = ("uio", "smo", "improved", "validity", "diagnostics", "bounds", "plausibility",
                 "adaptation")
SCHEMA: dict[str, tuple[Key, ...]] = {
    "driveline": (
        _k("J_e", 0.01, 20.0, "kg m^2"), _k("J_t", 0.001, 5.0, "kg m^2"), _k("J_o", 0.001, 500.0, "kg m^2"),
        _k("J_s1", 0.0, 1.0, "kg m^2", optional=True, absent=0.0),     # absent: lumped into J_o
        _k("J_s2", 0.0, 1.0, "kg m^2", optional=True, absent=0.0),
        _k("J_w", 0.0, 500.0, "kg m^2"),
        Key("gear_ratios", "vec", 0.2, 20.0, size=(2, 13)),       # GearActual 1..13 (14 invalid, 15 R)
        _k("i_f", 1.0, 20.0), _k("k_o", 100.0, 1e6, "N m/rad"), _k("b_o", 0.0, 1e4, "N m s/rad"),
        _k("r_w", 0.1, 2.0, "m"),
    ),
    "vehicle": (
        _k("m_v", 100.0, 60000.0, "kg"), _k("K_rr", 0.0, 0.1), _k("C_d", 0.0, 2.0), _k("A_f", 0.0, 20.0, "m^2"),
        _k("rho_air", 0.0, 2.0, "kg/m^3"), Key("driven_axle", "str", choices=("front", "rear")),
    ),
    "torque_converter": (
        Key("speed_ratio", "vec", 0.0, 5.0, size=(2, 200)), Key("torque_ratio", "vec", 0.5, 5.0, size=(2, 200)),
        Key("K_factor", "vec", 10.0, 1e5, "rpm/sqrt(N m)", inf_ok=True, optional=True, size=(2, 200)),
        Key("capacity_factor", "vec", -0.01, 0.01, "N m/rpm^2", optional=True, size=(2, 200)),
    ),
    "uio": (_k("omega_n", 1.0, 2000.0, "rad/s"), _k("zeta", 0.1, 5.0)),
    "smo": (_k("omega_n", 0.1, 1000.0, "rad/s"), _k("zeta", 0.1, 5.0), _k("delta_T", 1.0, 1e7, "N m/s"),
            _k("l1", 0.1, 1e5, "1/s")),
    "improved": (
        _k("omega_n_c", 1.0, 5000.0, "rad/s"), _k("zeta_c", 0.1, 5.0), _k("omega_n_o", 0.01, 500.0, "rad/s"),
        _k("zeta_o", 0.1, 5.0), _k("twist_error_clip", 1.0, 1e5, "N m"), _BOOL("freeze_twist_loop_in_shift"),
        _k("omega_low_loop", 0.1, 1e4, "rad/s"), _k("omega_low", 0.0, 50.0, "rad/s"),
        _k("omega_n_beta", 0.01, 50.0, "rad/s"), _k("omega_n_L", 0.01, 500.0, "rad/s"),
        _k("slip_lock", 0.01, 100.0, "rad/s"), _k("scale_bias_limit", 0.0, 0.5), _BOOL("use_engine_torque"),
        _k("ecu_rate", 0.0, 100.0, "1/s"), _k("ecu_max_speed_ratio", 0.1, 1.0), _k("kappa_limit", 0.0, 1.0),
        _k("map_uncertainty", 0.0, 10.0), _k("ecu_uncertainty", 0.0, 10.0),
        _k("map_uncertainty_coast", 0.0, 10.0), _k("ecu_rate_coast", 0.0, 100.0, "1/s"),
        _k("kappa_limit_coast", 0.0, 1.0),
        _k("slope_filter_powertrain", 0.0, 1.0, lo_open=True), _k("slope_filter_wheels", 0.0, 1.0, lo_open=True),
        _k("slope_min_interval", 0.0, 0.1, "s"),
        # the engine-side balance (eq. 1) fused with the map (eq. 8) by their variances; the stamp filter
        _BOOL("ecu_fusion"), _BOOL("ecu_fusion_coast"), _k("fusion_map_uncertainty", 0.0, 10.0), _k("fusion_map_uncertainty_coast", 0.0, 10.0),
        _k("ecu_bias_uncertainty", 0.0, 1000.0, "N m"), _k("ecu_inertia_uncertainty", 0.0, 10.0),
        _k("ecu_lag", 0.0, 1.0, "s"), _k("ecu_lag_uncertainty", 0.0, 10.0), _k("ecu_fusion_rate", 0.0, 1000.0, "1/s"),
        _k("map_speed_ratio_uncertainty", 0.0, 1.0), _k("map_timing_uncertainty", 0.0, 1.0, "s"),
        _k("stamp_filter", 0.0, 1.0),
    ),
    "validity": (_k("timeout", 0.001, 10.0, "s"), _k("settle_time", 0.0, 60.0, "s"),
                 _k("hold_time", 0.0, 60.0, "s"), _k("residual_T_o", 0.0, 1e5, "N m"),
                 _k("residual_T_o_rel", 0.0, 10.0), _k("omega_residual", 0.01, 1000.0, "rad/s"),
                 _k("open_loop_max", 0.0, 60.0, "s"), _k("scale_bias_settle", 0.0, 60.0, "s"),
                 _k("claim_fraction", 0.0, 10.0), _k("claim_floor", 0.0, 1e5, "N m"),
                 _k("load_mass_tolerance", 0.0, 1.0), _k("claim_sigmas", 0.0, 100.0),
                 _k("converter_tolerance", 0.0, 10.0), _k("converter_tolerance_coast", 0.0, 10.0),
                 _k("split_timing_uncertainty", 0.0, 1.0, "s"), _k("stiffness_tolerance", 0.0, 10.0)),
    # clutch diagnostics (issue 13 item 4; estimator/kernel/diagnostics.py)
    "diagnostics": (
        _k("slip_min", 0.0, 100.0, "rad/s"), _k("max_gap", 0.001, 10.0, "s"),
        _k("shift_end_power", 0.0, 1e6, "W"), _k("shift_end_hold", 0.0, 10.0, "s"),
        _k("shift_max_duration", 0.1, 60.0, "s"), _k("heat_capacity", 1.0, 1e6, "J/K"),
        _k("thermal_time_constant", 0.1, 1e5, "s"), _k("thermal_reference", 1.0, 1000.0, "K"),
        _k("thermal_settle", 0.0, 1e5, "s"),
    ),
    # 1-sigma bounds of the estimates (issue 13 item 2; estimator/kernel/bounds.py)
    "bounds": (
        _k("floor_clutch", 0.0, 1e4, "N m"), _k("rel_clutch", 0.0, 10.0), _k("lag_clutch", 0.0, 10.0, "s"),
        _k("rel_clutches", 0.0, 10.0), _k("lag_clutches", 0.0, 10.0, "s"), _k("rel_split", 0.0, 10.0),
        _k("floor_output", 0.0, 1e5, "N m"), _k("rel_output", 0.0, 10.0), _k("lag_output", 0.0, 10.0, "s"),
        _k("floor_load", 0.0, 1e5, "N m"), _k("rel_load", 0.0, 10.0), _k("lag_load", 0.0, 10.0, "s"),
        _k("rate_decay", 0.001, 100.0, "s"),
    ),
    "plausibility": (     # estimator/kernel/plausibility.py, docs/dbc.md "Plausibility"; 0 = check off
        _k("max_rate_powertrain", 0.0, 1e6, "rad/s^2"), _k("max_rate_input_shafts", 0.0, 1e7, "rad/s^2"),
        _k("max_rate_wheels", 0.0, 1e5, "m/s^2"),
        _k("frozen_time", 0.0, 60.0, "s"), _k("frozen_move_powertrain", 0.0, 1000.0, "rad/s"),
        _k("frozen_move_wheels", 0.0, 100.0, "m/s"), _k("still_powertrain", 0.0, 1000.0, "rad/s"),
        _k("still_wheels", 0.0, 100.0, "m/s"), _k("debounce", 0.0, 60.0, "s"), _k("lock_settle", 0.0, 60.0, "s"),
        _k("lock_min_speed", 0.0, 2000.0, "rad/s"), _k("lock_tolerance", 0.0, 2000.0, "rad/s"),
        _k("ratio_min_speed", 0.0, 2000.0, "rad/s"), _k("ratio_tolerance", 0.0, 1.0),
        _k("wheel_min_speed", 0.0, 100.0, "m/s"), _k("wheel_tolerance", 0.0, 1.0),
    ),
    # online adaptation of the car's uncertain parameters (issue 13; estimator/kernel/adaptation.py)
    "adaptation": (
        _BOOL("enabled"), _BOOL("apply_converter"), _k("kappa_sigma", 0.001, 1.0), _k("kappa_limit", 0.0, 0.9),
        _k("kappa_walk", 0.0, 1.0, "1/s"), _k("offset_walk", 0.0, 1e10, "N^2 m^2/s"),
        _k("noise_abs", 0.1, 1e5, "N m"), _k("noise_rel", 0.0, 10.0), _k("min_interval", 0.0, 1.0, "s"),
        _k("ecu_gain_sigma", 0.001, 1.0), _k("ecu_bias_sigma", 0.01, 1000.0, "N m"),
        _k("ecu_gain_walk", 0.0, 1.0, "1/s"), _k("ecu_bias_walk", 0.0, 1e4, "N^2 m^2/s"),
        _k("ecu_max_engine_accel", 0.0, 1e4, "rad/s^2"), _k("ecu_noise", 0.01, 1e4, "N m"),
        _k("wheel_scale_sigma", 0.0001, 0.5), _k("map_level_sigma", 0.001, 1.0), _k("stiffness_sigma", 0.001, 1.0),
        _k("mass_sigma", 0.001, 1.0), _k("grade_sigma", 0.0001, 0.5), _k("grade_walk", 0.0, 1.0, "1/s"),
        _k("grade_accel_filter", 0.001, 100.0, "rad/s"), _k("road_filter", 0.01, 1000.0, "rad/s"),
        _k("road_interval", 0.0, 10.0, "s"), _k("road_noise_abs", 0.1, 1e5, "N m"), _k("road_noise_rel", 0.0, 10.0),
        _k("brake_pressure_max", 0.0, 1e7, "Pa"),
        _k("clutch_sigma", 0.001, 1.0), _k("clutch_limit", 0.0, 0.9), _k("clutch_walk", 0.0, 1.0, "1/s"),
        _k("clutch_lag", 0.0, 1.0, "s"), _k("clutch_noise_abs", 0.1, 1e5, "N m"), _k("clutch_noise_rel", 0.0, 10.0),
        _k("clutch_min_torque", 0.0, 1e4, "N m"), _k("clutch_settle", 0.0, 10.0, "s"),
        _k("clutch_slip_min", 0.0, 1000.0, "rad/s"), _BOOL("clutch_split_prior"),
    ),
}
#: keys that moved out of the calibration: (section, key) -> (range, where they are now). Still read (range
#: checked) into ``Calibration.legacy`` with a warning; used only where the new place does not set them.
DEPRECATED: dict[tuple[str, str], tuple[Key, str]] = {
    ("improved", "delay_powertrain"): (_k("delay_powertrain", 0.0, 0.2, "s"), "[delays] powertrain"),
    ("improved", "delay_wheels"): (_k("delay_wheels", 0.0, 0.2, "s"), "[delays] wheels"),
}
#: other tables a calibration may carry, read by their own modules (kept in ``Calibration.extra``)
EXTRA_SECTIONS = ("kalman",)


class Section:
    """Read-only attribute view of one TOML table (validated)."""

    def __init__(self, name: str, values: dict[str, Any]):
        object.__setattr__(self, "_name", name)
        object.__setattr__(self, "_values", dict(values))

    def __getattr__(self, key: str) -> Any:
        if key.startswith("__"):          # copy/pickle protocol probes before _values exists
            raise AttributeError(key)
        try:
            return self._values[key]
        except KeyError:
            raise AttributeError(f"calibration [{self._name}] has no key {key!r}") from None

    def __setattr__(self, key, value):  # pragma: no cover - immutability guard
        raise AttributeError("Calibration sections are read-only")

    def get(self, key: str, default: Any = None) -> Any:
        return self._values.get(key, default)

    def __copy__(self):
        return self

    def __deepcopy__(self, memo):
        return self          # immutable

    def __reduce__(self):
        return (Section, (self._name, self._values))

    def as_dict(self) -> dict[str, Any]:
        return dict(self._values)

    def __repr__(self) -> str:
        return f"Section({self._name}, {self._values})"


@dataclass(frozen=True)
class Calibration:
    driveline: Section
    vehicle: Section
    torque_converter: Section
    uio: Section
    smo: Section
    improved: Section
    validity: Section
    diagnostics: Section
    bounds: Section
    plausibility: Section
    adaptation: Section
    extra: dict[str, dict[str, Any]]
    hash: str           # sha256 hex of the file bytes
    source: str         # path or "<default>"
    warnings: tuple[str, ...] = ()   # unknown keys / sections (ignored), deprecated keys, one line each
    legacy: dict[str, float] = field(default_factory=dict)   # deprecated keys still given (DEPRECATED)
    #: the packaged Kalman tuning (data/kalman_tuning.toml's [kalman], load_kalman_tuning) as plain numbers: the
    #: base of the calibration's own [kalman] table (extra), read here so the kalman observer does no file I/O
    kalman_tuning: dict[str, float] = field(default_factory=dict)

    # ---- derived quantities used by several observers -------------------------------------------
    @property
    def n_gears(self) -> int:
        return len(self.driveline.gear_ratios)

    def gear_ratio(self, gear: int) -> float:
        """i_n of forward gear ``gear`` (1..N); raises ValueError otherwise."""
        if not 1 <= gear <= self.n_gears:
            raise ValueError(f"gear {gear} outside 1..{self.n_gears}")
        return self.driveline.gear_ratios[gear - 1]

    @staticmethod
    def clutch_of(gear: int) -> int:
        """Clutch (1 or 2) that drives forward gear ``gear``: odd gears on clutch 1."""
        return 1 if gear % 2 else 2

    def J_o_gear(self, gear: int) -> float:
        """Gear-dependent J_o (eq. 5, wheel side): J_o + J_s,k (i_n i_f)^2 of the engaged input shaft."""
        d = self.driveline
        if not 1 <= gear <= self.n_gears:
            return d.J_o
        J_s = d.J_s1 if gear % 2 else d.J_s2
        return d.J_o + J_s * (self.gear_ratio(gear) * d.i_f) ** 2

    @property
    def J_v(self) -> float:
        """J_v = J_w + m_v r_w^2 (eq. 6)."""
        return self.driveline.J_w + self.vehicle.m_v * self.driveline.r_w ** 2

    def road_load(self, v: float, grade_force: float = 0.0) -> float:
        """T_L of eq. (7) on flat road plus ``grade_force`` (N) for the grade part, N m at the wheels."""
        ve = self.vehicle
        F = ve.K_rr * ve.m_v * G + 0.5 * ve.rho_air * ve.C_d * ve.A_f * v * v + grade_force
        if v < 0.0:
            F -= 2.0 * ve.K_rr * ve.m_v * G
        return self.driveline.r_w * F


def _number(where: str, x: Any) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise CalibrationError(f"calibration {where}: expected a number, got {x!r}")
    x = float(x)
    if math.isnan(x):
        raise CalibrationError(f"calibration {where}: nan (not a number)")
    return x


def _check(section: str, key: Key, value: Any) -> Any:
    where = f"[{section}] {key.name}"
    if key.kind == "bool":
        if not isinstance(value, bool):
            raise CalibrationError(f"calibration {where}: expected true/false, got {value!r}")
        return value
    if key.kind == "str":
        if value not in key.choices:
            raise CalibrationError(f"calibration {where}: expected one of {list(key.choices)}, got {value!r}")
        return value
    if key.kind == "vec":
        if not isinstance(value, list) or not value:
            raise CalibrationError(f"calibration {where}: expected a non-empty list of numbers")
        lo, hi = key.size
        if not lo <= len(value) <= hi:
            raise CalibrationError(f"calibration {where}: {len(value)} entries, expected {lo} to {hi}")
        out = [_number(f"{where}[{i}]", x) for i, x in enumerate(value)]
        for i, x in enumerate(out):
            if not key.contains(x):
                raise CalibrationError(f"calibration {where}[{i}] = {_num(x)}: outside its range {key.range_text()}")
        return out
    x = _number(where, value)
    if not key.contains(x):
        raise CalibrationError(f"calibration {where} = {_num(x)}: outside its range {key.range_text()}")
    return x


def _converter(tc: dict[str, Any]) -> None:
    sr = tc["speed_ratio"]
    n = len(sr)
    if any(b <= a for a, b in zip(sr, sr[1:])):
        raise CalibrationError("calibration [torque_converter] speed_ratio: must be strictly increasing")
    if sr[0] != 0.0:
        raise CalibrationError("calibration [torque_converter] speed_ratio: must start at 0")
    if len(tc["torque_ratio"]) != n:
        raise CalibrationError(
            f"calibration [torque_converter] torque_ratio: {len(tc['torque_ratio'])} points, speed_ratio has {n}")
    K, C = tc.get("K_factor"), tc.get("capacity_factor")
    if (K is None) == (C is None):
        raise CalibrationError(
            "calibration [torque_converter]: give exactly one of K_factor (rpm/sqrt(N m)) or capacity_factor")
    if K is not None:
        if len(K) != n:
            raise CalibrationError(f"calibration [torque_converter] K_factor: {len(K)} points, speed_ratio has {n}")
        cap = []
        for s, k in zip(sr, K):
            c = 0.0 if math.isinf(k) else 1.0 / (k * k)
            cap.append(-c if s > 1.0 else c)
    else:
        if len(C) != n:
            raise CalibrationError(
                f"calibration [torque_converter] capacity_factor: {len(C)} points, speed_ratio has {n}")
        cap = list(C)
    # signed capacity C(SR) in N m / rpm^2: T_p = C(SR) * n_e^2 (negative = coast, SR > 1)
    tc["capacity"] = cap


def _nearest(name: str, known, fmt: str = "{}") -> str:
    near = difflib.get_close_matches(name, list(known), n=1, cutoff=0.6)
    return f" (did you mean {fmt.format(near[0])}?)" if near else ""


def _section(sec: str, table: dict[str, Any], packaged: dict[str, Any] | None, warnings: list,
             legacy: dict[str, float]) -> dict:
    keys = {k.name: k for k in SCHEMA[sec]}
    out: dict[str, Any] = {}
    for name in table:
        if (sec, name) in DEPRECATED:
            key, now = DEPRECATED[(sec, name)]
            try:
                legacy[name] = _check(sec, key, table[name])
            except CalibrationError as e:
                e.field = (sec, name)
                raise
            warnings.append(f"calibration [{sec}] {name}: deprecated, a sensor latency is a property of the "
                            f"car's bus: set {now} in the signal map (used only while the map does not)")
        elif name not in keys:
            warnings.append(f"calibration [{sec}] {name}: unknown key, ignored{_nearest(name, keys)}")
    for name, key in keys.items():
        if name in table:
            try:
                out[name] = _check(sec, key, table[name])
            except CalibrationError as e:
                e.field = (sec, name)
                raise
        elif packaged is not None:              # a gain: the packaged file's value
            out[name] = packaged[name]
        elif key.optional:
            if key.absent is not None:
                out[name] = key.absent
        else:
            raise CalibrationError(f"calibration [{sec}] {name}: missing (required key, {key.range_text()})")
    return out


def calibration_from_dict(data: dict[str, Any], *, raw: bytes = b"", source: str = "<dict>") -> Calibration:
    """Validate a parsed TOML document (dict of tables) into a :class:`Calibration`; gains it leaves out
    are those of the packaged file."""
    return _from_dict(data, packaged_gains(), raw=raw, source=source)


def _from_dict(data: dict[str, Any], gains: dict[str, dict] | None, *, raw: bytes, source: str) -> Calibration:
    if not isinstance(data, dict):
        raise CalibrationError("calibration: top level must be a table")
    warnings: list[str] = []
    legacy: dict[str, float] = {}
    sections: dict[str, dict[str, Any]] = {}
    for sec in SCHEMA:
        table = data.get(sec, {})
        if not isinstance(table, dict):
            raise CalibrationError(f"calibration [{sec}]: must be a table")
        sections[sec] = _section(sec, table, gains.get(sec) if gains is not None else None, warnings, legacy)
    _converter(sections["torque_converter"])
    gears = sections["driveline"]["gear_ratios"]
    if any(b >= a for a, b in zip(gears, gears[1:])):
        raise CalibrationError("calibration [driveline] gear_ratios: must be strictly decreasing (1st gear first)")
    extra = {}
    for k, v in data.items():
        if k in SCHEMA:
            continue
        if k not in EXTRA_SECTIONS:
            near = _nearest(k, (*SCHEMA, *EXTRA_SECTIONS), "[{}]")
            warnings.append(f"calibration [{k}]: unknown section, ignored{near}")
            continue
        extra[k] = v
    return Calibration(
        **{sec: Section(sec, vals) for sec, vals in sections.items()},
        extra=extra, hash=hashlib.sha256(raw).hexdigest(), source=source, warnings=tuple(warnings),
        legacy=legacy, kalman_tuning=dict(_packaged_kalman_tuning()))


def kalman_tuning_path() -> Path:
    return Path(__file__).resolve().with_name("data") / "kalman_tuning.toml"     # as default_calibration_path


def load_kalman_tuning(path: str | Path | None = None):
    """The Kalman variant's noise tuning (``KalmanTuning``) from a TOML ``[kalman]`` table: the packaged file
    (written by tools/tune_kalman.py) when ``path`` is None, the built-in defaults if that is absent.

    Unknown keys, non-numbers or an unreadable file raise ValueError with a one-line message."""
    from estimator.kalman_tuning import KalmanTuning, tuning_from_dict

    p = kalman_tuning_path() if path is None else Path(path)
    if path is None and not p.exists():
        return KalmanTuning()
    try:
        data = tomllib.loads(p.read_text())
    except (OSError, tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"kalman tuning {p}: cannot read ({exc})") from None
    return tuning_from_dict(data.get("kalman", {}), where=str(p))


@functools.lru_cache(maxsize=1)
def _packaged_kalman_tuning() -> dict[str, float]:
    return load_kalman_tuning().as_dict()


def default_calibration_path() -> Path:
    return Path(__file__).resolve().with_name("data") / "default_calibration.toml"   # (as config.py; not
    # importlib.resources: its import, with zipfile and tempfile, cost ≈ 15 ms of every start-up)


def _read(p: Path) -> tuple[bytes, dict]:
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise CalibrationError(f"calibration {p}: cannot read ({exc.strerror or exc})") from None
    try:
        return raw, tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise CalibrationError(f"calibration {p}: not UTF-8 text") from None
    except tomllib.TOMLDecodeError as exc:
        raise CalibrationError(f"calibration {p}: TOML syntax error: {exc}") from None


@functools.lru_cache(maxsize=1)
def _packaged() -> Calibration:
    """The packaged calibration, validated as a complete file: every gain present (it is their source)."""
    raw, data = _read(default_calibration_path())
    for sec in GAIN_SECTIONS:
        table = data.get(sec)
        missing = [k.name for k in SCHEMA[sec] if not isinstance(table, dict) or k.name not in table]
        if missing:
            raise CalibrationError(f"packaged calibration [{sec}] lacks {', '.join(missing)} (it is the source "
                                   "of every default gain)")
    return _from_dict(data, None, raw=raw, source="<default>")


def packaged_gains() -> dict[str, dict[str, Any]]:
    """The gains of the packaged calibration, {section: {key: value}} (the defaults of every other file)."""
    cal = _packaged()
    return {sec: getattr(cal, sec).as_dict() for sec in GAIN_SECTIONS}


def load_calibration(path: str | Path | None = None) -> Calibration:
    """Load and validate a calibration TOML (the packaged default when ``path`` is None)."""
    if path is None:
        return _packaged()
    p = Path(path)
    raw, data = _read(p)
    try:
        return calibration_from_dict(data, raw=raw, source=str(p))
    except CalibrationError as e:     # "FILE, line N: calibration [section] key: ..."
        raise located(e, p, raw.decode("utf-8")) from None
