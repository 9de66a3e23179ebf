"""The committed tuning (tools/tune_kalman.py, fitted on random_scenario 101-104) generalises: on a
held-out random drive it beats the built-in defaults it started from."""
import sys
from dataclasses import fields
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import harness  # noqa: E402
from estimator.calibration import kalman_tuning_path, load_calibration, load_kalman_tuning  # noqa: E402
from estimator.kernel.observers.kalman import KalmanTuning  # noqa: E402

pytest.importorskip("vehicle_sim.scenarios")


def test_tuning_file_is_complete_and_differs_from_defaults():
    text = kalman_tuning_path().read_text()
    assert "tools/tune_kalman.py" in text
    tu = load_kalman_tuning()
    assert all(f"{f.name} =" in text for f in fields(KalmanTuning))
    assert tu != KalmanTuning()


def test_tuned_beats_defaults_on_a_held_out_drive():
    from vehicle_sim import scenarios

    res, meas = harness.simulate_case(harness.Case(scenarios.random_scenario(201, duration=15.0)))
    truth = harness.truth_dict(res)
    cal = load_calibration()
    _, m_tuned = harness.evaluate_run(truth, meas, cal, "kalman", lags=False)
    cal_def = harness.with_kalman_tuning(cal, KalmanTuning().as_dict())
    _, m_def = harness.evaluate_run(truth, meas, cal_def, "kalman", lags=False)
    tuned, default = harness.mean_nrmse(m_tuned), harness.mean_nrmse(m_def)
    assert tuned < 0.85 * default, (tuned, default)      # measured 11.6 % vs 16.1 % (0.72x)
