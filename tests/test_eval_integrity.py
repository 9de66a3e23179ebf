"""Determinism and no truth leaks, for every variant, through the harness path of the benchmark
(bus samples -> service signal map -> EstimatorCore)."""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import harness  # noqa: E402
from estimator.calibration import load_calibration  # noqa: E402
from estimator.kernel.observers.base import VARIANTS, UnknownVariant, observer_class  # noqa: E402

vehicle_sim = pytest.importorskip("vehicle_sim.sensors")


@pytest.fixture(scope="module")
def bus():
    from vehicle_sim import sensors
    from vehicle_sim.results import synthetic_result

    res = synthetic_result(4.0, shift_at=2.0)
    with_truth = sensors.bus_samples(res, profile="production", seed=7, truth=True)
    without = sensors.bus_samples(res, profile="production", seed=7, truth=False)
    return res, with_truth, without


def _available(variant):
    try:
        observer_class(variant)
    except UnknownVariant as exc:
        pytest.skip(str(exc))


def _same(a, b):
    assert a.keys() == b.keys()
    for k in a:
        assert np.array_equal(a[k], b[k], equal_nan=True), k


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_no_truth_leaks(bus, variant):
    _available(variant)
    res, with_truth, without = bus
    assert any(s.message in harness.TRUTH_MESSAGES for s in with_truth)
    assert not any(s.message in harness.TRUTH_MESSAGES for s in without)
    cal = load_calibration()
    # truth messages go to the signal map too: only the map may drop them
    m_truth = harness.to_measurements(with_truth, drop_truth=False)
    m_plain = harness.to_measurements(without, drop_truth=False)
    assert m_truth == m_plain
    a = harness.run_estimator(m_truth, cal, variant, t_end=4.0)
    b = harness.run_estimator(m_plain, cal, variant, t_end=4.0)
    _same(a, b)
    assert a["valid"].any()


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_deterministic(bus, variant):
    _available(variant)
    res, _, without = bus
    cal = load_calibration()
    meas = harness.to_measurements(without)
    a = harness.run_estimator(meas, cal, variant, t_end=4.0)
    b = harness.run_estimator(meas, cal, variant, t_end=4.0)
    _same(a, b)
    truth = harness.truth_dict(res)
    from estimator.evaluate import evaluate

    assert evaluate(truth, a) == evaluate(truth, b)
