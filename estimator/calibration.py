"""Calibration of the estimator: the nominal car and the observer gains, from a TOML file.

``load_calibration(path=None)`` reads the packaged ``data/default_calibration.toml`` when ``path`` is
None. The keys of ``[driveline]``, ``[vehicle]`` and ``[torque_converter]`` are fixed (issue 3 item 7,
written by tools outside the project); every other key has a default. Bad files raise
:class:`CalibrationError` with a one-line message naming the key.

Pure apart from reading the one file; the estimator knows the car only through this.
"""
from __future__ import annotations

import hashlib
import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from estimator.errors import CalibrationError, located

G = 9.81  # m/s^2


# (key, kind, default) ; kind: "pos" > 0, "nonneg" >= 0, "float", "bool", "str:a|b", "posvec", "vec"
_REQUIRED = object()
SCHEMA: dict[str, list[tuple[str, str, Any]]] = {
    "driveline": [
        ("J_e", "pos", _REQUIRED), ("J_t", "pos", _REQUIRED), ("J_o", "pos", _REQUIRED),
        ("J_w", "nonneg", _REQUIRED), ("gear_ratios", "posvec", _REQUIRED), ("i_f", "pos", _REQUIRED),
        ("k_o", "pos", _REQUIRED), ("b_o", "nonneg", _REQUIRED), ("r_w", "pos", _REQUIRED),
        ("J_s1", "nonneg", 0.0), ("J_s2", "nonneg", 0.0),
    ],
    "vehicle": [
        ("m_v", "pos", _REQUIRED), ("K_rr", "nonneg", _REQUIRED), ("C_d", "nonneg", _REQUIRED),
        ("A_f", "nonneg", _REQUIRED), ("rho_air", "nonneg", _REQUIRED),
        ("driven_axle", "str:front|rear", _REQUIRED),
    ],
    "torque_converter": [
        ("speed_ratio", "vec", _REQUIRED), ("torque_ratio", "posvec", _REQUIRED),
        ("K_factor", "vec", None), ("capacity_factor", "vec", None),
    ],
    "uio": [("omega_n", "pos", 60.0), ("zeta", "pos", 0.9)],
    "smo": [("omega_n", "pos", 20.0), ("zeta", "pos", 0.9), ("delta_T", "pos", 1000.0),
            ("l1", "pos", 100.0)],
    "improved": [
        ("omega_n_c", "pos", 100.0), ("zeta_c", "pos", 0.9), ("omega_n_o", "pos", 2.0),
        ("zeta_o", "pos", 1.0), ("twist_error_clip", "pos", 150.0), ("omega_n_beta", "pos", 0.5), ("omega_low", "nonneg", 4.0), ("omega_low_loop", "pos", 100.0), ("freeze_twist_loop_in_shift", "bool", False),("omega_n_L", "pos", 2.0), ("slip_lock", "pos", 3.0),
        ("scale_bias_limit", "nonneg", 0.05), ("use_engine_torque", "bool", True),
        ("ecu_rate", "nonneg", 0.2), ("kappa_limit", "nonneg", 0.2),
        ("ecu_max_speed_ratio", "pos", 0.95), ("map_uncertainty", "nonneg", 0.05),
        ("map_uncertainty_coast", "nonneg", 0.2), ("ecu_rate_coast", "nonneg", 2.0), ("kappa_limit_coast", "nonneg", 1.0), ("ecu_uncertainty", "nonneg", 0.05),
        ("delay_powertrain", "nonneg", 0.0), ("delay_wheels", "nonneg", 0.0),
        ("slope_filter_powertrain", "pos", 1.0), ("slope_filter_wheels", "pos", 0.3),
    ],
    "validity": [("timeout", "pos", 0.1), ("settle_time", "nonneg", 0.25)],
}
#: sections other modules may add (kalman etc.) are kept as plain dicts in ``Calibration.extra``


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
    extra: dict[str, dict[str, Any]]
    hash: str           # sha256 hex of the file bytes
    source: str         # path or "<default>"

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


def _check(section: str, key: str, kind: str, value: Any) -> Any:
    where = f"[{section}] {key}"
    if kind == "bool":
        if not isinstance(value, bool):
            raise CalibrationError(f"calibration {where}: expected true/false, got {value!r}")
        return value
    if kind.startswith("str:"):
        choices = kind[4:].split("|")
        if value not in choices:
            raise CalibrationError(f"calibration {where}: expected one of {choices}, got {value!r}")
        return value
    if kind in ("vec", "posvec"):
        if not isinstance(value, list) or not value:
            raise CalibrationError(f"calibration {where}: expected a non-empty list of numbers")
        out = []
        for i, x in enumerate(value):
            if isinstance(x, bool) or not isinstance(x, (int, float)):
                raise CalibrationError(f"calibration {where}[{i}]: expected a number, got {x!r}")
            x = float(x)
            if math.isnan(x):
                raise CalibrationError(f"calibration {where}[{i}]: nan")
            if kind == "posvec" and not (x > 0 and math.isfinite(x)):
                raise CalibrationError(f"calibration {where}[{i}]: must be finite and > 0, got {x}")
            out.append(x)
        return out
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise CalibrationError(f"calibration {where}: expected a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise CalibrationError(f"calibration {where}: must be finite, got {value}")
    if kind == "pos" and not value > 0:
        raise CalibrationError(f"calibration {where}: must be > 0, got {value}")
    if kind == "nonneg" and value < 0:
        raise CalibrationError(f"calibration {where}: must be >= 0, got {value}")
    return value


def _converter(tc: dict[str, Any]) -> None:
    sr = tc["speed_ratio"]
    n = len(sr)
    if n < 2:
        raise CalibrationError("calibration [torque_converter] speed_ratio: needs at least 2 points")
    if any(b <= a for a, b in zip(sr, sr[1:])):
        raise CalibrationError("calibration [torque_converter] speed_ratio: must be strictly increasing")
    if sr[0] != 0.0:
        raise CalibrationError("calibration [torque_converter] speed_ratio: must start at 0")
    if not math.isfinite(sr[-1]):
        raise CalibrationError("calibration [torque_converter] speed_ratio: must be finite")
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
        for i, (s, k) in enumerate(zip(sr, K)):
            if not k > 0:
                raise CalibrationError(f"calibration [torque_converter] K_factor[{i}]: must be > 0 (inf allowed)")
            c = 0.0 if math.isinf(k) else 1.0 / (k * k)
            cap.append(-c if s > 1.0 else c)
    else:
        if len(C) != n:
            raise CalibrationError(
                f"calibration [torque_converter] capacity_factor: {len(C)} points, speed_ratio has {n}")
        cap = [float(c) for c in C]
        if any(not math.isfinite(c) for c in cap):
            raise CalibrationError("calibration [torque_converter] capacity_factor: must be finite")
    # signed capacity C(SR) in N m / rpm^2: T_p = C(SR) * n_e^2 (negative = coast, SR > 1)
    tc["capacity"] = cap


def calibration_from_dict(data: dict[str, Any], *, raw: bytes = b"", source: str = "<dict>") -> Calibration:
    """Validate a parsed TOML document (dict of tables) into a :class:`Calibration`."""
    if not isinstance(data, dict):
        raise CalibrationError("calibration: top level must be a table")
    sections: dict[str, dict[str, Any]] = {}
    for sec, keys in SCHEMA.items():
        table = data.get(sec, {})
        if not isinstance(table, dict):
            raise CalibrationError(f"calibration [{sec}]: must be a table")
        known = {k for k, _, _ in keys}
        out: dict[str, Any] = {k: v for k, v in table.items() if k not in known}  # extra keys kept as is
        for key, kind, default in keys:
            if key not in table:
                if default is _REQUIRED:
                    raise CalibrationError(f"calibration [{sec}] {key}: missing (required key)")
                if default is not None:
                    out[key] = default
                continue
            try:
                out[key] = _check(sec, key, kind, table[key])
            except CalibrationError as e:
                e.field = (sec, key)
                raise
        sections[sec] = out
    _converter(sections["torque_converter"])
    gears = sections["driveline"]["gear_ratios"]
    if any(b >= a for a, b in zip(gears, gears[1:])):
        raise CalibrationError("calibration [driveline] gear_ratios: must be strictly decreasing (1st gear first)")
    if len(gears) < 2:
        raise CalibrationError("calibration [driveline] gear_ratios: needs at least 2 gears")
    extra = {k: v for k, v in data.items() if k not in SCHEMA}
    return Calibration(
        **{sec: Section(sec, vals) for sec, vals in sections.items()},
        extra=extra, hash=hashlib.sha256(raw).hexdigest(), source=source)


def default_calibration_path() -> Path:
    return Path(str(resources.files("estimator") / "data" / "default_calibration.toml"))


def load_calibration(path: str | Path | None = None) -> Calibration:
    """Load and validate a calibration TOML (the packaged default when ``path`` is None)."""
    p = default_calibration_path() if path is None else Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise CalibrationError(f"calibration {p}: cannot read ({exc.strerror or exc})") from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise CalibrationError(f"calibration {p}: not UTF-8 text") from None
    except tomllib.TOMLDecodeError as exc:
        raise CalibrationError(f"calibration {p}: TOML syntax error: {exc}") from None
    try:
        return calibration_from_dict(data, raw=raw, source="<default>" if path is None else str(p))
    except CalibrationError as e:     # "FILE, line N: calibration [section] key: ..."
        raise located(e, p, raw.decode("utf-8")) from None
