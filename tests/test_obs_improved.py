"""The improved variant's structural pieces on the synthetic model (test_obs_model.py)."""
import pytest

from estimator.calibration import load_calibration
from estimator.kernel.core import EstimatorCore
from estimator.kernel.observers.improved import ImprovedObserver
from test_obs_model import bus, nrmse, run_core, simulate


@pytest.fixture(scope="module")
def cal():
    return load_calibration()


@pytest.fixture(scope="module")
def steady():
    return simulate(T_end=4.0, shift=False)


def test_learns_the_wheel_speed_scale_bias(cal, steady):
    """ABS tyre radius 1.5 % off: the bias is learnt and T_o stays as good as without it."""
    res = {}
    for ws in (1.0, 1.015):
        core = EstimatorCore(cal, "improved")
        e = run_core(core, bus(steady, profile="production", wheel_scale=ws))
        res[ws] = (core.observer.beta, nrmse(steady, e, "T_o", (1.5, 4.0)))
    assert res[1.015][0] == pytest.approx(0.015, abs=0.002)       # measured 0.0164 (a start in motion:
    assert abs(res[1.0][0]) < 0.002                                 # measured 0.0015  the shaft oscillates)
    assert res[1.015][1] < 0.006 and res[1.0][1] < 0.006            # measured 0.37 % / 0.33 %


def test_released_clutch_carries_nothing_outside_a_shift(cal, steady):
    e = run_core(EstimatorCore(cal, "improved"), bus(steady, profile="production"))
    valid = [x for x in e if x.valid]
    assert len(valid) > 2000
    assert all(x.T_c2 == 0.0 and x.T_c1 == x.T_c for x in valid)


def test_torque_phase_split_is_constrained_to_T_c(cal):
    s = simulate(T_end=2.2, t_shift=1.2)
    e = run_core(EstimatorCore(cal, "improved"), bus(s, profile="production"))
    tp = [x for x in e if x.valid and 1.2 <= x.t <= 1.4]
    assert tp
    for x in tp:
        lo, hi = min(0.0, x.T_c), max(0.0, x.T_c)
        assert lo <= x.T_c1 <= hi and lo <= x.T_c2 <= hi
        assert x.T_c1 + x.T_c2 == pytest.approx(x.T_c, abs=1e-9)
    # and the split does move torque from clutch 1 to clutch 2 during the torque phase
    assert tp[-1].T_c2 > tp[0].T_c2 + 20.0


def test_ecu_fusion_weight_and_settling(cal):
    obs = ImprovedObserver(cal, 1e-3)
    s_m, s_e = cal.improved.map_uncertainty, cal.improved.ecu_uncertainty
    assert obs.w_ecu == pytest.approx(s_m ** 2 / (s_m ** 2 + s_e ** 2))
    im = cal.improved
    # the UIO's designed settling; the twist loop's is its own residual (ok_o), not a timer
    assert obs.settle_time == max(cal.validity.settle_time, 4.0 / (im.zeta_c * im.omega_n_c))
