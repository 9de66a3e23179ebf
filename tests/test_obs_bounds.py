"""Confidence bounds (issue 13 item 2): the error budget of estimator/kernel/bounds.py, the kalman
covariance path, and the TorqueEstBounds frames of the pipeline against the plant's truth."""
from __future__ import annotations

import math

import numpy as np
import pytest

from dbc.codec import Codec
from estimator.calibration import load_calibration
from estimator.config import load_config
from estimator.kernel.outputs import extra_ids
from estimator.kernel.pipeline import Pipeline
from tests.kernel_util import both

CAL = load_calibration()
CODEC = Codec()
B = CAL.bounds


@pytest.mark.parametrize("label,mod", both("estimator.kernel.bounds"))
def test_error_budget_closed_form_rate_envelope_and_split_term(label, mod):
    b = mod.EstimateBounds(CAL, "improved")
    b.update(0.00, True, 100.0, 100.0, 0.0, 2000.0, 300.0, 1.0, 1.0, None)
    assert b.sigma_c == pytest.approx(math.hypot(B.floor_clutch, B.rel_clutch * 100.0))   # no rate yet
    assert b.sigma_c2 == pytest.approx(B.floor_clutch)
    b.update(0.01, True, 150.0, 50.0, 100.0, 2000.0, 300.0, 1.0, 2.0, None)     # 5000 N m/s, shifting
    rate = 5000.0
    assert b.sigma_c == pytest.approx(math.sqrt(B.floor_clutch ** 2 + (B.rel_clutch * 150.0) ** 2
                                                + (B.lag_clutch * rate) ** 2))
    assert b.sigma_c2 == pytest.approx(math.sqrt(B.floor_clutch ** 2 + (B.rel_clutches * 100.0) ** 2
                                                 + (B.lag_clutches * 10000.0) ** 2 + (B.rel_split * 150.0) ** 2))
    b.update(0.11, True, 150.0, 150.0, 0.0, 2000.0, 300.0, 2.0, 2.0, None)     # steady for 0.1 s: envelope decays
    env = rate * math.exp(-0.1 / B.rate_decay)
    assert b.sigma_c == pytest.approx(math.sqrt(B.floor_clutch ** 2 + (B.rel_clutch * 150.0) ** 2
                                                + (B.lag_clutch * env) ** 2))
    b.update(0.12, True, math.nan, 0.0, 0.0, 0.0, 0.0, 2.0, 2.0, None)         # nan: zeros (sent invalid)
    assert b.sigma_c == b.sigma_o == 0.0 and not b.has_last
    b.update(0.13, False, 150.0, 150.0, 0.0, 2000.0, 300.0, 2.0, 2.0, None)    # invalid: envelopes restart
    assert b.r_c == 0.0


def test_kalman_bounds_come_from_its_covariance():
    import numpy as np

    from estimator.kernel.bounds import EstimateBounds

    class Obs:
        P = np.diag([1.0, 1.0, 1e-4, 1e-4, 1e-6, 400.0, 100.0, 2500.0, 1.0, 1e-6, 1e-4])

    b = EstimateBounds(CAL, "kalman")
    b.update(0.0, True, 100.0, 100.0, 0.0, 2000.0, 300.0, 1.0, 1.0, Obs)
    assert b.sigma_c1 == pytest.approx(math.sqrt(B.floor_clutch ** 2 + 400.0))
    assert b.sigma_c == pytest.approx(math.sqrt(B.floor_clutch ** 2 + 500.0))
    d = CAL.driveline
    v = d.k_o ** 2 * 1e-6 + d.b_o ** 2 * 2e-4
    assert b.sigma_o == pytest.approx(math.sqrt(B.floor_output ** 2 + v))
    assert b.sigma_L == pytest.approx(math.sqrt(B.floor_load ** 2 + 2500.0))


def test_optional_messages_only_on_the_dbcs_id_plan_and_never_on_a_car_message_id():
    ours = (0x300, 0x301, 0x310)
    assert set(extra_ids(CODEC, CODEC, ours)) == {"TorqueEstBounds", "ClutchDiagnostics", "ParameterEst"}
    assert extra_ids(CODEC, CODEC, (0x400, 0x301, 0x310)) == {}

    class CarDbc:                         # an input DBC with a message of its own at 0x302
        def __contains__(self, x):
            return x == 0x302

        def message(self, x):
            class M:
                name = "SomeCarMessage"
            return M

    assert set(extra_ids(CarDbc(), CODEC, ours)) == {"ClutchDiagnostics", "ParameterEst"}


@pytest.fixture(scope="module")
def upshift():
    import vehicle_sim
    from vehicle_sim import scenarios

    return vehicle_sim.simulate(scenarios.get("upshift-1-2"))


def _replay(res, variant):
    from vehicle_sim.cli import iter_messages
    from vehicle_sim.sensors import bus_sample_arrays

    p = Pipeline(load_config(None, {"estimator": {"variant": variant}}), CAL, CODEC)
    est, bnd = {}, {}
    ids = {CODEC.message(n).frame_id: n for n in ("ClutchTorqueEst", "TorqueEstBounds")}
    for m in iter_messages(bus_sample_arrays(res, "production", seed=3, truth=False), CODEC):
        for f in p.on_frame(m):
            n = ids.get(f.arbitration_id)
            if n == "ClutchTorqueEst":
                est[round(f.timestamp, 6)] = CODEC.decode(f.arbitration_id, f.data)
            elif n == "TorqueEstBounds":
                bnd[round(f.timestamp, 6)] = CODEC.decode(f.arbitration_id, f.data)
    return est, bnd


@pytest.mark.parametrize("variant,min_cover", [("improved", 0.95), ("kalman", 0.6)])
def test_bounds_frames_pair_with_their_estimate_and_cover_the_plant_truth(upshift, variant, min_cover):
    est, bnd = _replay(upshift, variant)
    assert est and set(bnd) == set(est)
    assert all(bnd[t]["BoundsStep"] == est[t]["ClutchEstStep"] for t in est)
    t = np.array(sorted(est))
    ok = np.array([est[x]["EstimateValid"] for x in t], dtype=bool)
    Tc = np.array([est[x]["ClutchTorqueLumpedEst"] for x in t])
    sig = np.array([bnd[x]["ClutchTorqueLumpedSigma"] for x in t])
    truth = np.interp(t, upshift.t, np.asarray(upshift["T_c"]))
    assert ok.mean() > 0.6 and (sig[ok] > 0).all()      # valid after settling (3 s drive)
    cover = float(np.mean(np.abs(Tc - truth)[ok] <= 1.96 * sig[ok]))
    # measured on this drive: improved 1.00, kalman 0.78 (its covariance is too small; docs/accuracy.md)
    assert cover >= min_cover, cover
