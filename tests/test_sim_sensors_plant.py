"""Sensor model and plots on a real plant run (vehicle_sim.simulate), not the synthetic stand-in."""
from __future__ import annotations

import math

import numpy as np
import pytest

from vehicle_sim import sensors as S
from vehicle_sim.bus_model import BusStream

RPM = 60 / (2 * math.pi)


@pytest.fixture(scope="module")
def run():
    from vehicle_sim import simulate

    return simulate("upshift-1-2")


@pytest.fixture(scope="module")
def bus(run):
    return S.bus_sample_arrays(run, "production", seed=0)


def test_plant_result_has_what_the_sensor_model_reads(run):
    for name in ("omega_e", "omega_t", "omega_s1", "omega_s2", "omega_out", "omega_w", "v", "T_e",
                 "pedal", "p_brake", "a_x", "grade", "gear_actual", "gear_target", "phase",
                 "T_c1", "T_c2", "T_o", "T_t", "T_L"):
        assert name in run, name
    assert S._param(run, "r_w") > 0


def test_plant_speeds_on_the_bus(run, bus):
    r_w = S._param(run, "r_w")
    ed = bus.messages["EngineData"]
    tr = np.interp(ed.t - 0.007, run.t, run["omega_e"]) * RPM  # 10 ms window + 2 ms latency
    sel = ed.t > 0.05
    assert np.median(np.abs(ed.signals["EngineSpeed"][sel] - tr[sel])) < 1.5  # achieved 0.65 rpm
    to = bus.messages["TransmissionOutput"]
    tr = np.interp(to.t - 0.007, run.t, run["omega_out"]) * RPM
    assert np.median(np.abs(to.signals["OutputShaftSpeed"] - tr)) < 1.5  # achieved 0.9 rpm
    ws = bus.messages["WheelSpeeds"]
    driven = BusStream.whole(run, S.PRODUCTION).driven_wheels()
    for i, w in enumerate(S.WHEELS):
        src = run["omega_w"] * r_w if w in driven else run["v"]
        tr = np.interp(ws.t - 0.015, run.t, src) * 3.6 * (1 + S.PRODUCTION.wheel_scale_error[i])
        assert np.median(np.abs(ws.signals[f"WheelSpeed{w}"] - tr)) < 0.12, w  # achieved 0.04-0.05 km/h


def test_plant_shift_visible_on_the_bus(run, bus):
    gears = bus.messages["TransmissionOutput"].signals["GearActual"]
    assert gears[0] == 1 and gears[-1] == 2 and np.all(np.diff(gears) >= 0)
    ph = bus.messages["SimTruthClutch"].signals["TrueShiftPhase"]
    assert {0, 1, 2} <= set(ph.tolist())
    tc = bus.messages["SimTruthClutch"]
    np.testing.assert_allclose(tc.signals["TrueClutch2Torque"],
                               np.round(np.interp(tc.t, run.t, run["T_c2"]) * 10) / 10, atol=1e-9)


def test_plant_plot(run, tmp_path):
    pytest.importorskip("matplotlib")
    from vehicle_sim import plots

    p = plots.plot_scenario(run, tmp_path / "upshift.png")
    assert p.stat().st_size > 50_000
    p2 = plots.plot_sensors(run, S.bus_sample_arrays(run, "production", seed=0), tmp_path / "sens.png")
    assert p2.stat().st_size > 50_000


def test_plots_cli_named_scenario_and_bad_name(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    from vehicle_sim import plots

    assert plots.main([str(tmp_path), "steady-2"]) == 0
    assert (tmp_path / "steady-2.png").stat().st_size > 20_000
    assert plots.main([str(tmp_path), "no-such-scenario"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1
