"""A small synthetic DCT driveline of our own for the observer tests (independent of vehicle_sim).

Engine + converter (the calibration's own map, optionally scaled) + turbine, two viscous-coupling clutches
T_ck = c_k(t) (omega_t - i_k i_f omega_o) whose engagement c_k(t) ramps through a 1->2 upshift (torque
phase, then the inertia phase follows from the physics), a lumped output inertia J_o, the compliant shaft
k_o, b_o (eq. 11) and the vehicle J_v with the eq. (7) load. Clutch coupling integrated semi-implicitly
(it is stiff), the rest explicit, 0.1 ms. Also a bus-sampling helper (ideal 1 ms or production-like).

The file's tests check the model itself (torque balance, the shift happens) so the observer tests
stand on something verified.
"""
from __future__ import annotations

import math
import random

import numpy as np
import pytest

from estimator.calibration import G, load_calibration
from estimator.kernel.observers.turbine import ConverterMap


def simulate(cal=None, T_end=4.0, dt=1e-4, t_shift=1.5, pedal=0.5, grade=0.0, v0=8.0, mass_scale=1.0,
             map_scale=1.0, t_torque=0.2, shift=True, T_e_fn=None, c_lock=2000.0, cap_max=800.0, wind=0.85):
    """Simulate a drive in 1st with (optionally) a power-on 1->2 upshift at ``t_shift``.

    Clutches: locked = stiff viscous coupling c_lock (implicit) while its torque is inside the capacity,
    else slipping at capacity x sgn(slip); re-lock when the slip crosses zero. Upshift: torque phase of
    ``t_torque`` s (capacity of clutch 2 ramps 0 -> T0, clutch 1's ramps T0 -> 0, T0 = T_c at the start),
    inertia phase with clutch 2 at 1.8 T0 and the engine torque halved until clutch 2 locks.
    The drive starts in motion at ``v0`` with the shaft wound to ``wind`` x the steady twist of the input
    torque (the vehicle takes ~85 % of it at the default speed: a start near steady state).
    """
    cal = cal or load_calibration()
    d, ve = cal.driveline, cal.vehicle
    i1, i2, i_f = d.gear_ratios[0], d.gear_ratios[1], d.i_f
    r = (d.gear_ratios[0] * i_f, d.gear_ratios[1] * i_f)
    ii = (i1, i2)
    J_e, J_t = d.J_e, d.J_t
    J_o = cal.J_o_gear(1)
    m = ve.m_v * mass_scale
    J_v = d.J_w + m * d.r_w ** 2
    tc = ConverterMap(cal, scale=map_scale)
    w_w = v0 / d.r_w
    w_o = w_w
    w_t = r[0] * w_o
    w_e = w_t / 0.9
    dth = wind * r[0] * tc(w_e, w_t)[1] / d.k_o
    locked = [True, False]
    T0 = None
    phase = 0
    gear = 1
    T_c_prev = 0.0
    n = int(round(T_end / dt))
    out = {k: np.empty(n) for k in ("t", "omega_e", "omega_t", "omega_s1", "omega_s2", "omega_out",
                                    "omega_o", "omega_w", "T_t", "T_c", "T_c1", "T_c2", "T_o", "T_L",
                                    "T_e", "phase", "gear_actual", "gear_target", "a_x", "domega_o")}
    for j in range(n):
        t = j * dt
        if shift and t >= t_shift and phase == 0 and gear == 1:
            phase, T0 = 1, max(T_c_prev, 10.0)
        if phase == 1:
            x = (t - t_shift) / t_torque
            if x >= 1.0:
                phase = 2
            cap = [max(0.0, 1.0 - x) * T0 * 1.05, min(1.0, x) * T0]
        if phase == 2:
            cap = [0.0, 1.8 * T0]
        if phase == 0:
            cap = [cap_max, 0.0] if gear == 1 else [0.0, cap_max]
        T_e = T_e_fn(t) if T_e_fn else 40.0 + 300.0 * pedal
        if phase == 2:
            T_e *= 0.5          # engine torque intervention in the inertia phase
        T_p, T_t = tc(w_e, w_t)
        th = math.atan(grade)
        v = d.r_w * w_w
        T_L = d.r_w * (m * G * math.sin(th) + ve.K_rr * m * G * math.cos(th)
                       + 0.5 * ve.rho_air * ve.C_d * ve.A_f * v * abs(v))
        T_o = d.k_o * dth + d.b_o * (w_o - w_w)
        slip = [w_t - r[0] * w_o, w_t - r[1] * w_o]
        for _ in range(3):
            # unknowns (w_t+, w_o+); locked clutch: T = c (w_t+ - r w_o+), slipping: cap sgn(slip)
            a11, a12, a21, a22 = 1.0, 0.0, 0.0, 1.0
            b1 = w_t + dt / J_t * T_t
            b2 = w_o - dt / J_o * T_o
            Tfix = [0.0, 0.0]
            for k in (0, 1):
                if locked[k]:
                    c = c_lock
                    a11 += dt / J_t * c
                    a12 -= dt / J_t * c * r[k]
                    a21 -= dt / J_o * i_f * ii[k] * c
                    a22 += dt / J_o * i_f * ii[k] * c * r[k]
                else:
                    Tfix[k] = cap[k] * (1.0 if slip[k] > 0 else -1.0 if slip[k] < 0 else 0.0)
                    b1 -= dt / J_t * Tfix[k]
                    b2 += dt / J_o * i_f * ii[k] * Tfix[k]
            det = a11 * a22 - a12 * a21
            w_t_n = (b1 * a22 - a12 * b2) / det
            w_o_n = (a11 * b2 - a21 * b1) / det
            Tc = [c_lock * (w_t_n - r[k] * w_o_n) if locked[k] else Tfix[k] for k in (0, 1)]
            broke = [k for k in (0, 1) if locked[k] and abs(Tc[k]) > cap[k]]
            if not broke:
                break
            for k in broke:
                locked[k] = False
        T_c1, T_c2 = Tc
        T_in = i_f * (i1 * T_c1 + i2 * T_c2)
        rec = out
        rec["t"][j] = t
        rec["omega_e"][j] = w_e
        rec["omega_t"][j] = w_t
        rec["omega_s1"][j] = r[0] * w_o
        rec["omega_s2"][j] = r[1] * w_o
        rec["omega_out"][j] = i_f * w_o
        rec["omega_o"][j] = w_o
        rec["omega_w"][j] = w_w
        rec["T_t"][j] = T_t
        rec["T_c1"][j] = T_c1
        rec["T_c2"][j] = T_c2
        rec["T_c"][j] = T_c_prev = T_c1 + T_c2
        rec["T_o"][j] = T_o
        rec["T_L"][j] = T_L
        rec["T_e"][j] = T_e
        rec["phase"][j] = phase
        rec["gear_actual"][j] = gear
        rec["gear_target"][j] = 2 if phase else gear
        dw_w = (T_o - T_L) / J_v
        rec["a_x"][j] = d.r_w * dw_w + G * math.sin(th)
        rec["domega_o"][j] = (T_in - T_o) / J_o
        # advance
        w_e += dt * (T_e - T_p) / J_e
        dth += dt * (w_o - w_w)
        w_w += dt * dw_w
        w_t, w_o = w_t_n, w_o_n
        for k in (0, 1):
            s_new = w_t - r[k] * w_o
            if not locked[k] and cap[k] > 0 and s_new * slip[k] <= 0.0:
                locked[k] = True
        if phase == 2 and locked[1]:
            phase, gear = 0, 2
            J_o = cal.J_o_gear(2)
    return out


SIGNALS = ("omega_e", "omega_t", "omega_s1", "omega_s2", "omega_out")


def bus(sim, cal=None, profile="paper", seed=0, wheel_scale=1.0, ecu_bias=1.0, ecu_lag=0.0):
    """Samples (t, name, value) from a simulate() result, sorted by time.

    ``paper``: every signal every 1 ms, exact. ``production``: powertrain 10 ms, wheels/chassis 20 ms,
    each frame with +-1 ms jitter, speeds quantised to 0.25 rpm / 0.03125 km/h, a little noise.
    """
    cal = cal or load_calibration()
    rng = random.Random(seed)
    t = sim["t"]
    dtp = t[1] - t[0]
    T_end = t[-1]
    prod = profile == "production"
    frames = [
        (0.010 if prod else 0.001, ("omega_e", "T_e_ecu", "pedal")),
        (0.010 if prod else 0.001, ("omega_t", "omega_s1", "omega_s2")),
        (0.010 if prod else 0.001, ("omega_out", "gear_actual", "gear_target")),
        (0.020 if prod else 0.001, ("v_w_fl", "v_w_fr", "v_w_rl", "v_w_rr")),
        (0.020 if prod else 0.001, ("p_brake", "a_x")),
    ]
    rpm = 2 * math.pi / 60
    samples = []
    for fi, (period, names) in enumerate(frames):
        tf = 0.0003 * fi
        while tf <= T_end:
            ts = tf + (rng.uniform(-0.001, 0.001) if prod else 0.0)
            j = min(len(t) - 1, max(0, int(round(ts / dtp))))
            ts = t[j]
            for nm in names:
                if nm.startswith("v_w"):
                    val = sim["omega_w"][j] * cal.driveline.r_w * wheel_scale
                    if prod:
                        val = round((val * 3.6 + rng.gauss(0, 0.02)) / 0.03125) * 0.03125 / 3.6
                elif nm == "T_e_ecu":
                    jj = max(0, j - int(round(ecu_lag / dtp)))
                    val = sim["T_e"][jj] * ecu_bias
                    if prod:
                        val = round(val / 0.1) * 0.1
                elif nm == "pedal":
                    val = 0.5
                elif nm == "p_brake":
                    val = 0.0
                elif nm in ("gear_actual", "gear_target"):
                    val = float(sim[nm][j])
                else:
                    val = sim[nm][j]
                    if prod and nm.startswith("omega"):
                        val = round((val / rpm + rng.gauss(0, 0.1)) / 0.25) * 0.25 * rpm
                    elif prod and nm == "a_x":
                        val = round((val + rng.gauss(0, 0.02)) / 0.01) * 0.01
                samples.append((ts, nm, val))
            tf += period
    samples.sort(key=lambda s: s[0])
    return samples


def run_core(core, samples, chunk=None):
    """Feed samples in order, advancing to each sample time (or in ``chunk``-sized groups)."""
    ests = []
    if chunk is None:
        for ts, nm, val in samples:
            ests.extend(core.advance(ts - 1e-12))
            core.update(nm, ts, val)
        ests.extend(core.advance(samples[-1][0]))
    else:   # deliver ``chunk`` samples, then advance up to just before the next undelivered one
        for i in range(0, len(samples), chunk):
            for ts, nm, val in samples[i:i + chunk]:
                core.update(nm, ts, val)
            nxt = samples[i + chunk][0] - 1e-9 if i + chunk < len(samples) else samples[-1][0]
            ests.extend(core.advance(nxt))
    return ests


def truth_at(sim, ests, name):
    j = np.clip(np.round(np.array([e.t for e in ests]) / (sim["t"][1] - sim["t"][0])).astype(int),
                0, len(sim["t"]) - 1)
    return sim[name][j]


def nrmse(sim, ests, name, window=None, scale=None):
    est = np.array([getattr(e, name) for e in ests])
    tt = np.array([e.t for e in ests])
    ok = np.array([e.valid for e in ests])
    tr = truth_at(sim, ests, name)
    if window is not None:
        ok &= (tt >= window[0]) & (tt <= window[1])
    scale = scale or np.max(np.abs(sim[name]))
    return float(np.sqrt(np.mean((est[ok] - tr[ok]) ** 2)) / scale)


@pytest.fixture(scope="session")
def upshift():
    return simulate()


def test_model_torque_balance_and_shift(upshift):
    s = upshift
    cal = load_calibration()
    i1, i_f = cal.driveline.gear_ratios[0], cal.driveline.i_f
    # before the shift: clutch 1 carries all, T_o ~ i1 i_f T_c (minus J_o domega_o)
    j = int(1.4 / 1e-4)
    assert abs(s["T_c2"][j]) < 1e-9
    assert s["T_o"][j] == pytest.approx(i_f * i1 * s["T_c1"][j] - cal.J_o_gear(1) * s["domega_o"][j], rel=0.05)
    # the shift ends in 2nd: turbine at the 2nd-gear synchronous speed, clutch 1 released
    assert abs(s["omega_t"][-1] - s["omega_s2"][-1]) < 5.0
    assert abs(s["T_c1"][-1]) < 1e-9 and s["T_c2"][-1] > 20.0
    assert set(np.unique(s["phase"])) == {0.0, 1.0, 2.0}
