"""benchmarks/fleet_adapt.py: the truth it scores the learnt parameters against, and its error rules."""
import math
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import fleet_adapt as fa  # noqa: E402


def test_converter_truth_is_the_capacity_deviation_of_the_cars_K_curve():
    from vehicle_sim import fleet

    sc = fleet.fleet_scenario("random", 0, random_duration=5.0)
    # a converter with K 10 % above the nominal everywhere has (1/1.1)^2 - 1 = -17.4 % capacity
    tight = fa.car_truth(fleet.corner_car(+1.0), sc)["conv_pct"]
    loose = fa.car_truth(fleet.corner_car(-1.0), sc)["conv_pct"]
    assert tight == pytest.approx(100 * (1 / 1.1 ** 2 - 1), abs=0.3)
    assert loose == pytest.approx(100 * (1 / 0.9 ** 2 - 1), abs=0.3)


def test_grade_and_mass_truth_come_from_the_drive_and_the_car():
    from vehicle_sim import fleet

    car = fleet.draw_car(3)
    sc = fleet.fleet_scenario("random", 3, grade=math.atan(0.05), random_duration=5.0)
    tr = fa.car_truth(car, sc)
    assert tr["grade_pct"] == pytest.approx(100 * math.sin(math.atan(0.05)))
    assert tr["mass_t"] == pytest.approx(car.params.m_v / 1000)
    assert tr["ecu_gain_pct"] == pytest.approx(100 * (car.draws["ecu_gain"] - 1))


def test_a_parameter_is_scored_only_where_its_valid_bit_is_set():
    truth = {"mass_t": 1.5, "grade_pct": 2.0, "conv_pct": -5.0, "ecu_gain_pct": 3.0, "ecu_bias_Nm": 1.0,
             "wheel_pct": 0.5}
    learnt = {"MassValid": 1, "GradeValid": 0, "ConverterScaleValid": 1, "EngineTorqueGainValid": 0,
              "EngineTorqueBiasValid": 0,
              "WheelScaleValid": 1, "VehicleMassEst": 1.65, "RoadGradeEst": 9.0, "ConverterCapacityDev": -2.0,
              "EngineTorqueGainDev": 0.0, "EngineTorqueBiasEst": 0.0, "WheelSpeedScaleEst": 0.2}
    e = fa.errors({"truth": truth, "learnt": learnt})
    assert e["mass_pct"] == pytest.approx(10.0)
    assert e["conv_pct"] == pytest.approx(3.0)
    assert e["wheel_pp"] == pytest.approx(-0.3)
    assert e["grade_pp"] is None and e["ecu_gain_pct"] is None and e["ecu_bias_Nm"] is None
    assert all(v is None for v in fa.errors({"truth": truth, "learnt": None}).values())
    # the ECU's gain and bias each on its own bit (ParameterEst since issue 13's clutch13)
    e = fa.errors({"truth": truth, "learnt": {**learnt, "EngineTorqueGainValid": 1, "EngineTorqueGainDev": 5.0}})
    assert e["ecu_gain_pct"] == pytest.approx(2.0) and e["ecu_bias_Nm"] is None
    e = fa.errors({"truth": truth, "learnt": {**learnt, "EngineTorqueBiasValid": 1, "EngineTorqueBiasEst": 4.0}})
    assert e["ecu_bias_Nm"] == pytest.approx(3.0) and e["ecu_gain_pct"] is None
