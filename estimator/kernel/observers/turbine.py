"""Turbine torque from the converter curves, eq. (8): T_t = d(SR) * T_p, T_p = C(SR) * n_e^2.

The paper writes eq. (8) as T_t = T_r(s) C(s) omega_e^2 with s the speed ratio omega_t/omega_e. We use the
calibration's tables over SR = omega_t/omega_e: torque ratio d(SR) and the signed capacity
C(SR) = 1/K(SR)^2 (N m/rpm^2, K in rpm/sqrt(N m), n_e in rpm), negative on the coast branch SR > 1 where
the turbine drives the pump. C is interpolated linearly (it stays finite at SR = 1 where K -> inf).
"""
from __future__ import annotations

try:
    import cython
except ModuleNotFoundError:            # plain Python without Cython installed
    from dbc import _cython_shim as cython

if not cython.compiled:                # compiled: C enum members of the same values (_contract.pxd)
    from estimator.kernel.contract import MAX_NODES

RPM_PER_RAD_S = 60.0 / (2.0 * 3.141592653589793)


class ConverterMap:
    """Steady-state converter map of the calibration: pump torque, torque ratio, speed ratio."""

    def __init__(self, cal, scale: float = 1.0, omega_min: float = 5.0):
        tc = cal.torque_converter
        self.n = len(tc.speed_ratio)
        if self.n > MAX_NODES:
            raise ValueError(f"converter map: {self.n} speed-ratio nodes, at most {MAX_NODES}")
        if not cython.compiled:
            self.sr, self.tr, self.cap = [0.0] * MAX_NODES, [0.0] * MAX_NODES, [0.0] * MAX_NODES
        for i in range(self.n):
            self.sr[i] = float(tc.speed_ratio[i])
            self.tr[i] = float(tc.torque_ratio[i])
            self.cap[i] = float(tc.capacity[i])
        self.scale = scale          # multiplicative capacity correction
        self.omega_min = omega_min  # rad/s: below this engine speed the map gives no torque
        # results of the last point() / turbine(); dT_p: d(T_p)/d(SR) at the point of point() (N m per unit SR)
        self.T_p = self.T_t = self.TR = self.SR = self.dT_p = 0.0

    def index(self, s: float) -> int:
        """bisect_right(sr, s) - 1 for sr[0] < s < sr[-1] (the segment of s)."""
        sr = self.sr
        lo, hi = 0, self.n - 1
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if sr[mid] <= s:
                lo = mid
            else:
                hi = mid
        return lo

    def nodes(self) -> list[float]:
        """The speed-ratio nodes (Python callers)."""
        return [self.sr[i] for i in range(self.n)]

    def interp(self, table, s: float) -> float:
        """Linear interpolation of `table` over the speed-ratio nodes, clamped at both ends."""
        sr = self.sr
        if s <= sr[0]:
            return table[0]
        if s >= sr[self.n - 1]:
            return table[self.n - 1]
        i = self.index(s)
        w = (s - sr[i]) / (sr[i + 1] - sr[i])
        return table[i] + w * (table[i + 1] - table[i])

    def speed_ratio(self, omega_e: float, omega_t: float) -> float:
        return omega_t / omega_e if omega_e > self.omega_min else 0.0

    def torque_ratio(self, s: float) -> float:
        return self.interp(self.tr, s)

    def pump_torque(self, omega_e: float, omega_t: float) -> float:
        """T_p = scale * C(SR) n_e^2 (N m), the converter load on the engine."""
        if not omega_e > self.omega_min:
            return 0.0
        n_e = omega_e * RPM_PER_RAD_S
        return self.scale * self.interp(self.cap, omega_t / omega_e) * n_e * n_e

    def point(self, omega_e: float, omega_t: float) -> None:
        """self.T_p (scale 1), self.TR, self.SR at one operating point, one table search."""
        if not omega_e > self.omega_min:
            self.T_p, self.TR, self.SR, self.dT_p = 0.0, self.tr[0], 0.0, 0.0
            return
        s = omega_t / omega_e
        n_e = omega_e * RPM_PER_RAD_S
        self.SR = s
        sr = self.sr
        if s <= sr[0]:
            self.T_p, self.TR, self.dT_p = self.cap[0] * n_e * n_e, self.tr[0], 0.0
            return
        if s >= sr[self.n - 1]:
            self.T_p, self.TR, self.dT_p = self.cap[self.n - 1] * n_e * n_e, self.tr[self.n - 1], 0.0
            return
        i = self.index(s)
        w = (s - sr[i]) / (sr[i + 1] - sr[i])
        cap, tr = self.cap, self.tr
        self.T_p = (cap[i] + w * (cap[i + 1] - cap[i])) * n_e * n_e
        self.TR = tr[i] + w * (tr[i + 1] - tr[i])
        self.dT_p = (cap[i + 1] - cap[i]) / (sr[i + 1] - sr[i]) * n_e * n_e

    def turbine(self, omega_e: float, omega_t: float) -> None:
        """self.T_p (with scale) and self.T_t of eq. (8) for measured engine and turbine speed (rad/s)."""
        if not omega_e > self.omega_min:
            self.T_p = self.T_t = 0.0
            return
        s = omega_t / omega_e
        n_e = omega_e * RPM_PER_RAD_S
        self.T_p = self.scale * self.interp(self.cap, s) * n_e * n_e
        self.T_t = self.interp(self.tr, s) * self.T_p

    def __call__(self, omega_e: float, omega_t: float) -> tuple[float, float]:
        """(T_p, T_t) of eq. (8) (Python callers: tests, tools)."""
        self.turbine(omega_e, omega_t)
        return self.T_p, self.T_t
