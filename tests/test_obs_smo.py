"""SMO of eqs. (21)-(25): the super-twisting gain condition, pole placement, and convergence."""
import math

import numpy as np
import pytest

from estimator.calibration import load_calibration
from estimator.kernel.observers.smo import OutputShaftSMO, design, sto_condition, sto_lambda_min


def _gains(delta_T=1000.0, omega_n=20.0, zeta=0.9):
    cal = load_calibration()
    d = cal.driveline
    return cal, design(cal.J_v, d.k_o, d.b_o, omega_n, zeta, delta_T, 100.0)


@pytest.mark.parametrize("delta_T", [50.0, 1000.0, 20000.0])
def test_designed_gains_meet_the_super_twisting_condition(delta_T):
    cal, g = _gains(delta_T)
    assert g.L == pytest.approx(delta_T / cal.J_v)
    assert sto_condition(g.lam, g.alpha, g.L)
    # the condition is not vacuous: it fails just below the bound and for alpha <= L
    assert not sto_condition(0.99 * sto_lambda_min(g.alpha, g.L), g.alpha, g.L)
    assert not sto_condition(g.lam * 10, g.L, g.L)


def test_linear_error_poles_placed():
    cal, g = _gains(omega_n=25.0, zeta=0.8)
    d = cal.driveline
    J_v = cal.J_v
    # error pair (e_w, e_T) of the linear part: de_w = e_T/J_v - l2 e_w, de_T = -(k_o + l4) e_w - (b_o/J_v) e_T
    A = np.array([[-g.l2, 1.0 / J_v], [-(d.k_o + g.l4), -d.b_o / J_v]])
    ev = np.linalg.eigvals(A)
    want = np.roots([1.0, 2 * 0.8 * 25.0, 25.0 ** 2])
    assert np.allclose(sorted(ev, key=lambda z: z.imag), sorted(want, key=lambda z: z.imag), rtol=1e-9)


def test_converges_to_a_torque_step_with_bounded_model_error():
    """omega_o = omega_w (the twist-rate line of the model is then wrong by the whole dT_o/dt, which the
    switching terms must cover: |dT_o/dt| <= 942 N m/s < delta_T); the estimate starts 800 N m off."""
    cal, g = _gains(delta_T=1000.0)
    d = cal.driveline
    J_v = cal.J_v
    smo = OutputShaftSMO(g, J_v, d.k_o, d.b_o)
    dt = 1e-3
    w_w = 20.0
    T_o = 800.0
    smo.init(w_w, w_w, 0.0)
    err = []
    for k in range(3000):
        t = k * dt
        T_o = 800.0 + 300.0 * math.sin(2 * math.pi * 0.5 * t)   # rate <= 942 N m/s < delta_T
        T_L = 700.0
        smo.step(w_w, w_w, T_L, dt)
        w_w += dt * (T_o - T_L) / J_v
        err.append(smo.T_o_hat - T_o)
    err = np.abs(np.array(err))
    assert err[0] > 700
    print("max |error| last 1 s:", err[-1000:].max())
    assert err[-1000:].max() < 12.0     # achieved 7.6 N m
