"""The improved variant's pump torque: the converter map (eq. 8) fused with the engine-side balance (eq. 1)
by their variances (ImprovedObserver._fused_pump; docs/observers.md "The improved variant" item 6).

A car whose converter K-curve is off the calibration (the fleet draws +-10 %: capacity +-20 %) and whose ECU
torque has the production bus's errors (gain 1.04, -4 N m, 20 ms lag): the map's error passes 1:1 into T_c
unless the ECU's engine balance corrects it where the engine is steady; the former slow capacity scale
(ecu_fusion = false) learns at 0.2 1/s, too slowly for a 3 s drive.
"""
from __future__ import annotations

import tomllib

import numpy as np
import pytest

from estimator.calibration import calibration_from_dict, default_calibration_path
from estimator.kernel.core import EstimatorCore


def cal_with(fusion: bool):
    d = tomllib.loads(default_calibration_path().read_text())
    d["improved"]["ecu_fusion"] = fusion
    return calibration_from_dict(d)


def drive(k_level: float, scenario: str, **kw):
    """(SimResult, canonical measurements) of a named scenario on a car with its K-curve x (1 + k_level)."""
    import vehicle_sim
    from benchmarks import harness
    from vehicle_sim import fleet, scenarios, sensors
    from vehicle_sim.params import default_params

    n = len(fleet.CONVERTER_NODES) - 1
    P = default_params().with_(conv_sr_nodes=fleet.CONVERTER_NODES,
                               conv_K_nodes=fleet.converter_nodes(k_level, np.zeros(n)))
    res = vehicle_sim.simulate(scenarios.get(scenario, **kw), params=P)
    return res, harness.to_measurements(sensors.bus_samples(res, profile=sensors.PRODUCTION, seed=1, truth=False))


def t_c_error(res, meas, cal, t0: float, t1: float) -> float:
    """RMS error of the valid T_c estimates in [t0, t1] over the drive's peak |T_c| (truth T_c1 + T_c2)."""
    from benchmarks import harness

    out = harness.advance_before_each(EstimatorCore(cal, "improved"), meas)
    tt = np.asarray(res.t)
    tc = np.asarray(res["T_c1"]) + np.asarray(res["T_c2"])
    e = [(x.t, x.T_c) for x in out if x.valid and t0 <= x.t <= t1]
    t = np.array([a for a, _ in e])
    err = np.array([b for _, b in e]) - np.interp(t, tt, tc)
    return float(np.sqrt(np.mean(err ** 2)) / np.max(np.abs(tc)))


@pytest.fixture(scope="module")
def tip_in():
    return {kl: drive(kl, "tip-in") for kl in (0.08, -0.08)}


@pytest.mark.parametrize("k_level", [0.08, -0.08])
def test_fusion_corrects_an_off_converter_map_in_a_tip_in(tip_in, k_level):
    """K-curve +-8 % (capacity x 0.86 / x 1.19): with the fusion T_c is far closer than with the map and
    the former slow scale alone."""
    res, meas = tip_in[k_level]
    on = t_c_error(res, meas, cal_with(True), 1.0, 6.0)
    off = t_c_error(res, meas, cal_with(False), 1.0, 6.0)
    assert on < 0.7 * off, (on, off)        # measured +8 %: 4.6 vs 10.8 %; -8 %: 3.7 vs 9.7 %
    assert on < 0.06


def test_fusion_on_the_nominal_converter_costs_little():
    """On a car whose map is right the ECU's own errors (+4 %, -4 N m) are what the fusion adds."""
    res, meas = drive(0.0, "tip-in")
    on = t_c_error(res, meas, cal_with(True), 1.0, 6.0)
    off = t_c_error(res, meas, cal_with(False), 1.0, 6.0)
    assert on < off + 0.02                  # measured 3.7 vs 2.7 %
