"""Clutch diagnostics (issue 13 item 4): slip energy per clutch per shift and the thermal load index,
against closed forms and against the plant's truth through the real bus path."""
from __future__ import annotations

import math

import numpy as np
import pytest

from dbc.codec import Codec
from estimator.calibration import calibration_from_dict, load_calibration
from estimator.config import load_config
from estimator.kernel.pipeline import Pipeline
from tests.kernel_util import both

CAL = load_calibration()
CODEC = Codec()
DIAG_ID = CODEC.message("ClutchDiagnostics").frame_id


def make(mod, **over):
    d = CAL.diagnostics
    kw = dict(n_gears=7, slip_min=d.slip_min, max_gap=d.max_gap, p_end=d.shift_end_power,
              end_hold=d.shift_end_hold, max_event=d.shift_max_duration, C_th=d.heat_capacity,
              tau_th=d.thermal_time_constant, theta_ref=d.thermal_reference, thermal_settle=d.thermal_settle)
    kw.update(over)
    return mod.ClutchDiagnostics(**kw)


@pytest.mark.parametrize("label,mod", both("estimator.kernel.diagnostics"))
def test_constant_slip_power_integrates_exactly_and_heats_as_the_first_order_closed_form(label, mod):
    d = make(mod, tau_th=10.0, C_th=500.0, theta_ref=100.0, thermal_settle=0.5)
    T, slip, dt = 200.0, 50.0, 1e-3          # 10 kW into clutch 1, clutch 2 locked
    n = 3000
    for k in range(n + 1):
        d.update(k * dt, True, T, 0.0, slip, 0.5, 1.0, 2.0)     # shifting 1 -> 2 the whole time
    t = n * dt
    assert d.E1_total == pytest.approx(T * slip * t, rel=1e-9)
    assert d.E2_total == 0.0
    theta = T * slip * 10.0 / 500.0 * (1.0 - math.exp(-t / 10.0))
    assert d.theta1 == pytest.approx(theta, rel=1e-9)
    assert d.load1() == pytest.approx(theta, rel=1e-9)       # theta_ref 100 K: % == K
    assert d.thermal_valid()
    assert d.in_shift and d.E1 == pytest.approx(T * slip * t, rel=1e-9)


@pytest.mark.parametrize("label,mod", both("estimator.kernel.diagnostics"))
def test_shift_event_latches_on_end_and_invalid_or_gapped_intervals_are_not_observed(label, mod):
    d = make(mod, p_end=100.0, end_hold=0.1, max_gap=0.1)
    t = 0.0
    for _ in range(100):          # 0.1 s in 1st gear, locked: no slip power
        t += 1e-3
        d.update(t, True, 150.0, 0.0, 0.3, 80.0, 1.0, 1.0)
    assert not d.in_shift and d.shift_count == 0
    for _ in range(200):          # 0.2 s shift: clutch 2 slips at 40 rad/s with 100 N m -> 4 kW
        t += 1e-3
        d.update(t, True, 0.0, 100.0, 0.0, 40.0, 1.0, 2.0)
    for _ in range(100):          # gear reported, clutch 2 still slips 0.1 s (event stays open)
        t += 1e-3
        d.update(t, True, 0.0, 100.0, 0.0, 40.0, 2.0, 2.0)
    assert d.in_shift
    for _ in range(200):          # locked
        t += 1e-3
        d.update(t, True, 0.0, 100.0, 0.0, 0.0, 2.0, 2.0)
    assert not d.in_shift and d.shift_count == 1 and d.last_shift_ok
    # 300 updates at 4 kW: 299 whole intervals + the trapezoid half-steps where the slip starts and stops
    assert d.last_E2 == pytest.approx(4000.0 * 0.3, rel=1e-6)
    assert d.last_E1 == 0.0
    # a shift with an invalid stretch: energy of the valid part only, flagged not ok
    for j in range(300):
        t += 1e-3
        d.update(t, j < 100 or j > 150, 80.0, 0.0, 30.0, 0.0, 2.0, 3.0)
    for _ in range(300):
        t += 1e-3
        d.update(t, True, 80.0, 0.0, 0.0, 0.0, 3.0, 3.0)
    assert d.shift_count == 2 and not d.last_shift_ok
    assert d.last_E1 < 80.0 * 30.0 * 0.3 * 0.9
    gaps = d.gaps
    d.update(t + 0.5, True, 80.0, 0.0, 30.0, 0.0, 3.0, 3.0)   # a 0.5 s gap (> max_gap): cooling only
    assert d.gaps == gaps + 1 and not d.thermal_valid()


def _truth_energies(res, cal) -> list[tuple[float, float]]:
    """The same event rule applied to the plant's truth (torques, true slips, its gears) at 1 ms."""
    from estimator.kernel.diagnostics import ClutchDiagnostics

    d = ClutchDiagnostics.from_calibration(cal)
    out = []
    wt = np.asarray(res["omega_t"])
    s1, s2 = wt - np.asarray(res["omega_s1"]), wt - np.asarray(res["omega_s2"])
    T1, T2 = np.asarray(res["T_c1"]), np.asarray(res["T_c2"])
    ga, gt = np.asarray(res["gear_actual"], dtype=float), np.asarray(res["gear_target"], dtype=float)
    for k, t in enumerate(np.asarray(res.t)):
        n = d.shift_count
        d.update(float(t), True, float(T1[k]), float(T2[k]), float(s1[k]), float(s2[k]), float(ga[k]),
                 float(gt[k]))
        if d.shift_count != n:
            out.append((d.last_E1, d.last_E2))
    return out


def _estimated_energies(res, variant: str) -> list[tuple[float, float, int]]:
    from vehicle_sim.cli import iter_messages
    from vehicle_sim.sensors import bus_sample_arrays

    p = Pipeline(load_config(None, {"estimator": {"variant": variant}}), CAL, CODEC)
    out, last = [], 0
    for m in iter_messages(bus_sample_arrays(res, "production", seed=3, truth=False), CODEC):
        for f in p.on_frame(m):
            if f.arbitration_id == DIAG_ID:
                d = CODEC.decode(f.arbitration_id, f.data)
                if d["ShiftCount"] != last:
                    last = d["ShiftCount"]
                    out.append((1e3 * d["Clutch1ShiftSlipEnergy"], 1e3 * d["Clutch2ShiftSlipEnergy"],
                                d["ShiftEnergyValid"]))
    for f in p.finish():
        pass
    return out


@pytest.fixture(scope="module")
def upshift():
    import vehicle_sim
    from vehicle_sim import scenarios

    return vehicle_sim.simulate(scenarios.get("upshift-1-2"))


@pytest.mark.parametrize("variant", ["improved"])
def test_slip_energy_of_an_upshift_matches_the_plant_truth(upshift, variant):
    truth = _truth_energies(upshift, CAL)
    est = _estimated_energies(upshift, variant)
    assert len(truth) == 1 and len(est) == 1, (truth, est)
    (E1, E2), (e1, e2, ok) = truth[0], est[0]
    assert ok == 1
    assert E2 > 1000.0               # the on-coming clutch of a power-on 1-2 upshift does the slipping
    assert abs(e2 - E2) <= 0.12 * E2, (e2, E2)       # measured -10.1 % (docs/observers.md)
    assert abs(e1 - E1) <= 0.10 * E2 + 50.0, (e1, E1)


def test_calibration_keys_have_ranges_and_defaults():
    cal = calibration_from_dict({**{s: CAL.__dict__[s].as_dict() for s in ("driveline", "vehicle",
                                                                          "torque_converter")},
                                 "diagnostics": {"thermal_time_constant": 5.0}})
    assert cal.diagnostics.thermal_time_constant == 5.0
    assert cal.diagnostics.heat_capacity == CAL.diagnostics.heat_capacity
    from estimator.errors import CalibrationError

    with pytest.raises(CalibrationError, match="heat_capacity"):
        calibration_from_dict({**{s: CAL.__dict__[s].as_dict() for s in ("driveline", "vehicle",
                                                                       "torque_converter")},
                               "diagnostics": {"heat_capacity": -1.0}})
