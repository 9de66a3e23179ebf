"""The Kalman variant's noise tuning as plain data (estimator/kernel/observers/kalman.py uses it).

Apart from the filter so that reading the tuning with the calibration (estimator.calibration.load_kalman_tuning)
imports neither numpy nor the filter: a replay of the other variants pays nothing for it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any, Mapping

__all__ = ["KalmanTuning", "tuning_from_dict"]


# --------------------------------------------------------------------------------------------------
# tuning (noise covariances, log10 so the tuner searches them on a log scale)
@dataclass(frozen=True)
class KalmanTuning:
    """log10 of the noise intensities. Process: spectral densities (unit²/s); measurement: variances."""

    log_q_Tc: float = 3.5          # (N m)²/s, clutch torque random walk, steady driving
    log_q_Tc_shift: float = 5.0    # (N m)²/s, clutch torque random walk during a shift
    log_q_L: float = 4.0           # (N m)²/s, load deviation random walk
    log_q_L_brake: float = 7.0     # (N m)²/s, load deviation random walk while braking
    log_q_p: float = 2.0           # (N m)²/s, pump-torque correction random walk
    log_q_b: float = -7.0          # 1/s, wheel-speed scale bias random walk
    log_q_w: float = 0.0           # (N m)² s, white torque noise on each speed equation (model error)
    log_r_e: float = -2.0          # (rad/s)², engine speed
    log_r_t: float = -3.0          # (rad/s)², turbine speed
    log_r_o: float = -3.0          # (rad/s)², output speed after the final drive
    log_r_w: float = -3.0          # (rad/s)², wheel speed
    log_r_s: float = -2.0          # (rad/s)², input-shaft speed (as i_k·i_f·ω_o of the engaged gear)
    log_r_open: float = 0.0        # (N m)², released-clutch pseudo-measurement T_ck = 0
    log_q_g: float = -3.0          # (m/s²)²/s, accelerometer offset (grade + sensor bias) random walk
    log_r_a: float = -2.0          # (m/s²)², longitudinal acceleration

    def q(self, name: str) -> float:
        return 10.0 ** getattr(self, "log_" + name)

    def as_dict(self) -> dict[str, float]:
        return {f.name: float(getattr(self, f.name)) for f in fields(self)}

    def with_(self, **kw: float) -> "KalmanTuning":
        return replace(self, **kw)


def tuning_from_dict(table: Mapping[str, Any], where: str = "<dict>", base: KalmanTuning | None = None
                     ) -> KalmanTuning:
    """``base`` (default: the built-in defaults) with the entries of ``table`` replaced.

    Unknown keys or non-numbers raise ValueError with a one-line message."""
    known = {f.name for f in fields(KalmanTuning)}
    kw = {}
    for k, v in table.items():
        if k not in known:
            raise ValueError(f"kalman tuning {where}: unknown key {k!r}")
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ValueError(f"kalman tuning {where}: {k} must be a finite number, got {v!r}")
        kw[k] = float(v)
    return replace(KalmanTuning() if base is None else base, **kw)
