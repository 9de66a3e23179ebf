"""UIO of eq. (14): discrete pole placement and convergence within the designed settling time."""
import cmath

import numpy as np
import pytest

from estimator.kernel.observers.uio import (LumpedClutchUIO, continuous_gains, continuous_poles, discrete_gains,
                                     error_matrix)

J_T = 0.05


@pytest.mark.parametrize("omega_n,zeta,h", [(60.0, 0.9, 1e-3), (200.0, 0.7, 1e-3), (20.0, 1.2, 1e-3),
                                            (60.0, 0.9, 0.01), (150.0, 0.8, 0.02)])
def test_discrete_error_poles_are_where_placed(omega_n, zeta, h):
    k1, k2 = discrete_gains(J_T, omega_n, zeta, h)
    got = sorted(np.linalg.eigvals(np.array(error_matrix(J_T, k1, k2, h))), key=lambda z: (z.real, z.imag))
    want = sorted((cmath.exp(s * h) for s in continuous_poles(omega_n, zeta)), key=lambda z: (z.real, z.imag))
    assert np.allclose(got, want, atol=1e-12)


def test_small_step_gains_approach_eq14_gains():
    L1, L2 = continuous_gains(J_T, 60.0, 0.9)
    k1, k2 = discrete_gains(J_T, 60.0, 0.9, 1e-5)
    assert k1 / 1e-5 == pytest.approx(L1, rel=1e-3)
    assert k2 / 1e-5 == pytest.approx(L2, rel=2e-3)


def _run(T_c_true, omega_n, zeta, h, T_end, T_t=150.0, T_c0=0.0):
    """Exact plant J_t domega_t = T_t - T_c sampled every h; observer corrected on each sample."""
    uio = LumpedClutchUIO(J_T, omega_n, zeta)
    w = 300.0
    uio.init(w, T_c0)
    ts, errs = [], []
    t = 0.0
    while t < T_end:
        uio.correct(w, h)
        ts.append(t)
        errs.append(uio.T_c_hat - T_c_true)
        uio.predict(h, T_t)
        w += h * (T_t - T_c_true) / J_T
        t += h
    return np.array(ts), np.array(errs)


@pytest.mark.parametrize("h", [1e-3, 0.01])
def test_converges_on_constant_clutch_torque_within_settling_time(h):
    omega_n, zeta = 60.0, 0.9
    t_settle = 4.0 / (zeta * omega_n)           # 2 % settling time of the placed pair
    ts, err = _run(120.0, omega_n, zeta, h, 0.5)
    e0 = abs(err[0])
    after = np.abs(err[ts >= t_settle + h])
    assert after.max() < 0.02 * e0 * 1.6       # 2 % band, +60 % headroom for the zero of the error response
    assert abs(err[-1]) < 1e-6 * e0            # and it does converge, not just settle
    # it is not faster than designed either (poles not placed more aggressively by accident)
    assert np.abs(err[ts <= 0.25 * t_settle]).max() > 0.2 * e0


def test_unstable_if_gains_have_the_papers_wrong_sign():
    k1, k2 = discrete_gains(J_T, 60.0, 0.9, 1e-3)
    M = np.array(error_matrix(J_T, k1, -k2, 1e-3))       # +L2 instead of -L2 in eq. (14)
    assert max(abs(np.linalg.eigvals(M))) > 1.0
