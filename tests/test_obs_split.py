"""Split of eqs. (15)-(17): exact inversion on synthetic data, N-speed pairs, conditioning."""
import random

import pytest

from estimator.calibration import load_calibration
from estimator.kernel.observers.split import active_pair, condition, output_torque, split_pair


def test_split_inverts_the_forward_map_exactly():
    cal = load_calibration()
    ratios, i_f = cal.driveline.gear_ratios, cal.driveline.i_f
    rng = random.Random(3)
    for _ in range(500):
        g = rng.randrange(1, len(ratios))
        i1, i2 = ratios[g - 1], ratios[g]
        Tc1, Tc2 = rng.uniform(-300, 400), rng.uniform(-300, 400)
        J_o, dw = rng.uniform(0, 0.6), rng.uniform(-200, 200)
        T_o = output_torque(Tc1, Tc2, i1, i2, i_f, J_o, dw)
        a, b = split_pair(Tc1 + Tc2, T_o, i1, i2, i_f, J_o, dw)
        assert a == pytest.approx(Tc1, abs=1e-9 * (1 + abs(T_o)))
        assert b == pytest.approx(Tc2, abs=1e-9 * (1 + abs(T_o)))


def test_papers_eq16_17_without_J_o():
    i1, i2, i_f = 3.78, 2.18, 3.7
    T_c, T_o = 200.0, 2200.0
    a, b = split_pair(T_c, T_o, i1, i2, i_f)
    assert a == pytest.approx((T_o / i_f - i2 * T_c) / (i1 - i2))      # eq. (16)
    assert b == pytest.approx((T_o / i_f - i1 * T_c) / (i2 - i1))      # eq. (17)


def test_conditioning_of_the_1_2_pair():
    amp_c, amp_o = condition(3.78, 2.18)
    assert amp_c == pytest.approx(2.3625)
    a0, b0 = split_pair(200.0, 2200.0, 3.78, 2.18, 3.7)
    a1, b1 = split_pair(201.0, 2200.0, 3.78, 2.18, 3.7)
    assert abs(b1 - b0) == pytest.approx(amp_c)


@pytest.mark.parametrize("ga,gt,want", [(1, 2, (1, 2)), (2, 1, (1, 2)), (2, 3, (3, 2)), (3, 3, (3, 4)),
                                        (6, 6, (5, 6)), (0, 2, (3, 2)), (0, 0, None), (14, 14, None),
                                        (4, 2, (5, 4))])
def test_active_pair(ga, gt, want):
    assert active_pair(ga, gt, 6) == want
