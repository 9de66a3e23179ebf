"""Helpers shared by the variants: measured wheel-side speeds and the calibrated road load."""
from __future__ import annotations

from estimator.calibration import G
from estimator.kernel.contract import V_W_FL, V_W_FR, V_W_RL, V_W_RR  # (wheel_indices: Python-level)


def wheel_indices(cal) -> tuple[int, int]:
    """Measurement indices of the driven axle's wheel speeds."""
    return (V_W_FL, V_W_FR) if cal.vehicle.driven_axle == "front" else (V_W_RL, V_W_RR)


class RoadLoad:
    """T_L of eq. (7) at the wheels for speed v (m/s) and grade term g sin(theta) (m/s^2)."""

    def __init__(self, cal, m_v: float | None = None):
        ve, d = cal.vehicle, cal.driveline
        self.r_w = d.r_w
        self.m_v = ve.m_v if m_v is None else m_v
        self.F_rr = ve.K_rr * self.m_v * G
        self.c_aero = 0.5 * ve.rho_air * ve.C_d * ve.A_f

    def at(self, v: float, g_sin: float = 0.0) -> float:
        # rolling resistance fades in over the first 0.1 m/s so that T_L is continuous through 0
        rr = self.F_rr * (max(-1.0, min(1.0, v * 10.0)))
        return self.r_w * (self.m_v * g_sin + rr + self.c_aero * v * abs(v))
