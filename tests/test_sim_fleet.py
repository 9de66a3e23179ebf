"""The randomised fleet's plant side (vehicle_sim/fleet.py and the opt-in knobs it uses): draws are
deterministic and inside their ranges, the converter curve is a monotone cubic on the car's own nodes
(not the calibration's linear table), the clutch shape, the wound-up start and the receive-stamp jitter
do what they say, and the plant stays physical for every car of the fleet in every scenario class."""
from __future__ import annotations

import math

import numpy as np
import pytest

import vehicle_sim as vs
from vehicle_sim import fleet, sensors
from vehicle_sim.clutch import mu_slip
from vehicle_sim.converter import CAR_TABLE_POINTS, car_tables, check_nodes, pchip
from vehicle_sim.params import RPM, default_params
from vehicle_sim.scenarios import ScenarioError

P = default_params()


def test_draws_are_deterministic_and_seed_dependent():
    a, b, c = fleet.draw_car(7), fleet.draw_car(7), fleet.draw_car(8)
    assert a.params == b.params and a.profile == b.profile and a.draws == b.draws
    assert a.params != c.params and a.profile != c.profile
    s1, s2 = fleet.fleet_scenario("tip-in", 7), fleet.fleet_scenario("tip-in", 7)
    assert s1 == s2 and s1 != fleet.fleet_scenario("tip-in", 8)
    assert set(fleet.TEST_SEEDS).isdisjoint(fleet.TUNING_SEEDS)
    with pytest.raises(ValueError, match="seed"):
        fleet.draw_car(-1)
    with pytest.raises(ValueError, match="unknown scenario class"):
        fleet.fleet_scenario("wheelie", 1)


@pytest.mark.parametrize("seed", fleet.TEST_SEEDS + fleet.TUNING_SEEDS)
def test_every_draw_is_inside_its_range(seed):
    car = fleet.draw_car(seed)
    p, pr, R = car.params, car.profile, fleet.RANGES
    eps = 1e-12
    for n in fleet.INERTIAS:
        assert abs(getattr(p, n) / getattr(P, n) - 1.0) <= R["inertia"] + eps, n
    assert abs(p.m_v / P.m_v - 1) <= R["mass"] + eps and abs(p.r_w / P.r_w - 1) <= R["r_w"] + eps
    for n in ("k_o", "k_in"):
        assert abs(getattr(p, n) / getattr(P, n) - 1) <= R["stiffness"] + eps
    for n in ("b_o", "zeta_in"):
        assert abs(getattr(p, n) / getattr(P, n) - 1) <= R["damping"] + eps
    level = p.mu_k / P.mu_k
    assert abs(level - 1) <= R["mu_level"] + eps and p.mu_s / P.mu_s == pytest.approx(level)
    assert 0 <= p.mu_e <= R["mu_rise_max"] * p.mu_k + eps and abs(p.mu_d / P.mu_d - 1) <= R["mu_slope"] + eps
    K = np.array(p.conv_K_nodes[:-1])
    assert np.all(np.abs(K / fleet.nominal_K(fleet.CONVERTER_NODES)[:-1] - 1) <= R["converter_K"] + 1e-3)
    assert abs(pr.ecu_torque_gain - 1) <= R["ecu_gain"] and abs(pr.ecu_torque_bias) <= R["ecu_bias_Nm"]
    assert R["ecu_tau_s"][0] <= pr.ecu_torque_tau <= R["ecu_tau_s"][1]
    assert all(abs(e) <= R["wheel_scale"] for e in pr.wheel_scale_error)
    lat = [v for k, v in pr.latency.items() if not k.startswith("Gear")]
    assert all(R["latency_s"][0] <= v <= R["latency_s"][1] for v in lat)
    assert 0 <= pr.stamp_jitter <= R["stamp_jitter_s"][1]
    for cls in fleet.CLASSES:
        sc = fleet.fleet_scenario(cls, seed)
        assert abs(math.tan(sc.grade[0][1])) <= R["grade"] + eps
        assert abs(sc.twist0) <= R["twist0_Nm"] and (sc.v0 > 0 or cls == "launch")


def test_converter_is_a_monotone_cubic_on_its_own_nodes():
    car = fleet.draw_car(3)
    sr_n, K_n = car.params.conv_sr_nodes, car.params.conv_K_nodes
    sr, C, TR = car_tables(sr_n, K_n)
    assert sr.size == CAR_TABLE_POINTS and np.all(np.diff(C) <= 0) and C[-1] == 0.0 and np.all(C >= 0)
    C_nodes = np.where(np.isinf(K_n), 0.0, 1.0 / (np.array(K_n) * RPM) ** 2)
    assert np.allclose(pchip(sr_n, C_nodes, sr_n), C_nodes, rtol=1e-12, atol=0)     # through every node
    # the dense table the kernel looks up linearly is the cubic to < 0.2 % of C below SR 0.97
    x = np.linspace(0.0, 0.97, 3001)
    assert np.max(np.abs(np.interp(x, sr, C) / pchip(sr_n, C_nodes, x) - 1)) < 2e-3
    # and it is not the estimator's curve: the packaged calibration's K table, linear in C on its own nodes,
    # is off the fleet's converters near coupling (SR 0.93-0.97) by 2-22 % of C (median 8 %), measured
    import tomllib
    from pathlib import Path

    cal = tomllib.loads((Path(__file__).resolve().parents[1] / "estimator" / "data" /
                         "default_calibration.toml").read_text())["torque_converter"]
    sr_c, K_c = np.array(cal["speed_ratio"]), np.array(cal["K_factor"])
    m = sr_c <= 1.0
    C_cal = np.where(np.isinf(K_c[m]), 0.0, 1.0 / (K_c[m] * RPM) ** 2)
    x = np.linspace(0.93, 0.97, 41)
    off = []
    for seed in fleet.TEST_SEEDS:
        p = fleet.draw_car(seed).params
        g, Cg, _ = car_tables(p.conv_sr_nodes, p.conv_K_nodes)
        off.append(np.max(np.abs(np.interp(x, g, Cg) / np.interp(x, sr_c[m], C_cal) - 1)))
    assert np.median(off) > 0.05 and max(off) < 0.25
    with pytest.raises(ValueError, match="rise"):
        check_nodes((0.0, 0.5, 1.0), (150.0, 140.0, math.inf))
    with pytest.raises(ValueError, match="0.0 to 1.0"):
        check_nodes((0.1, 0.5, 1.0), (150.0, 160.0, math.inf))
    with pytest.raises(ValueError):
        P.with_(conv_sr_nodes=(0.0, 1.0), conv_K_nodes=(150.0,))


def test_clutch_shape_rises_at_low_slip_and_zero_amplitude_is_the_linear_law():
    for s in (0.0, 3.0, 50.0, -400.0):
        assert mu_slip(P.mu_k, P.mu_d, P.mu_max, s, 0.0, 10.0) == mu_slip(P.mu_k, P.mu_d, P.mu_max, s)
    mu = [mu_slip(0.3, 2e-4, 0.40, s, 0.05, 10.0) for s in (0.0, 10.0, 40.0, 1e4)]
    assert mu[0] == 0.3 and mu[1] == pytest.approx(0.3 + 2e-3 + 0.05 * (1 - math.exp(-1)))
    assert mu[0] < mu[1] < mu[2] <= mu[3] == 0.40
    with pytest.raises(ValueError, match="mu_e"):
        P.with_(mu_e=-0.1)


def test_wound_up_start_adds_its_twist_and_keeps_the_balance():
    sc0 = vs.scenarios.get("tip-in", duration=1.0)
    sc1 = vs.scenarios.get("tip-in", duration=1.0, twist0=250.0)
    r0, r1 = vs.simulate(sc0), vs.simulate(sc1)
    assert r1["T_o"][0] - r0["T_o"][0] == pytest.approx(250.0, rel=0.02)
    assert np.ptp(r1["T_o"][:300]) > np.ptp(r0["T_o"][:300]) + 200.0      # it rings
    assert fleet.plant_problems(r1, sc1, "tip-in", P) == []
    with pytest.raises(ScenarioError, match="twist0"):
        vs.scenarios.get("tip-in", twist0=1e5)


def test_receive_stamp_jitter_delays_in_order_and_keeps_values():
    r = vs.simulate(vs.scenarios.get("upshift-1-2", duration=1.5))
    base = sensors.PRODUCTION
    a = sensors.bus_sample_arrays(r, base, 5)
    b = sensors.bus_sample_arrays(r, base.replace(stamp_jitter=0.010), 5)
    late = []
    for name, ma in a.messages.items():
        mb = b.messages[name]
        n = len(mb)
        if name in sensors.TRUTH_MESSAGES:
            assert np.array_equal(ma.t, mb.t)
            continue
        assert 0 < n <= len(ma) and np.all(np.diff(mb.t) >= 0) and np.all(mb.t >= ma.t[:n])
        for k in ma.signals:
            assert np.array_equal(np.asarray(ma.signals[k])[:n], np.asarray(mb.signals[k]))
        late.append(np.max(np.diff(mb.t)))
    assert max(late) > 0.025                 # gaps of several periods: input timeouts become possible
    with pytest.raises(sensors.SensorModelError, match="stamp_jitter"):
        base.replace(stamp_jitter=-1.0)


def _check(car, cls, **kw):
    sc = fleet.fleet_scenario(cls, car.seed, **kw)
    r = vs.simulate(sc, params=car.params)
    return fleet.plant_problems(r, sc, cls, car.params)


@pytest.mark.slow
@pytest.mark.parametrize("cls", fleet.CLASSES)
def test_plant_stays_physical_for_every_car_of_the_fleet(cls):
    """Every test and tuning car in this class: finite, power balance closed to 0.1 %, engine inside
    idle…limiter, clutch torque within capacity, a commanded shift completes within the TCU timeout."""
    bad = {}
    for seed in fleet.TEST_SEEDS + fleet.TUNING_SEEDS:
        pr = _check(fleet.draw_car(seed), cls)
        if pr:
            bad[seed] = pr
    assert not bad, bad


@pytest.mark.slow
@pytest.mark.parametrize("sign", (+1, -1))
def test_plant_stays_physical_at_the_corners_of_the_ranges(sign):
    car = fleet.corner_car(sign)
    bad = {}
    for cls in fleet.CLASSES:
        for g in (-fleet.RANGES["grade"], fleet.RANGES["grade"]):
            for tw in (-fleet.RANGES["twist0_Nm"], fleet.RANGES["twist0_Nm"]):
                pr = _check(car, cls, grade=math.atan(g), twist0=tw)
                if pr:
                    bad[(cls, g, tw)] = pr
    assert not bad, bad
