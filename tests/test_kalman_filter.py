"""Kalman baseline: discretisation, filter consistency on a linear model, the observer on its own model."""
import math

import numpy as np
import pytest

from estimator.calibration import CalibrationError, load_calibration, load_kalman_tuning
from estimator.kernel.observers.base import Measurements, observer_class
from estimator.kernel.observers.kalman import (IC1, IC2, IE, IL, IO, IP, IT, ITH, IW, NX, KalmanObserver,
                                        KalmanTuning, discretize, expm, kf_update, tuning_from_dict)

DT = 1e-3


def test_expm_matches_closed_forms():
    w, z = 90.0, 0.3
    A = np.array([[0.0, 1.0], [-w * w, -2 * z * w]])
    for tau in (1e-3, 0.05, 1.0):
        wd = w * math.sqrt(1 - z * z)
        e = math.exp(-z * w * tau)
        c, s = math.cos(wd * tau), math.sin(wd * tau)
        ref = e * np.array([[c + z * w / wd * s, s / wd], [-w * w / wd * s, c - z * w / wd * s]])
        assert np.allclose(expm(A * tau), ref, rtol=1e-10, atol=1e-13)


def test_van_loan_double_integrator():
    # x = [omega, T], J domega = -T dt, dT = white noise q: closed-form Phi, Gamma and Q_d
    J, q, dt = 0.05, 1e4, 1e-3
    A = np.array([[0.0, -1.0 / J], [0.0, 0.0]])
    B = np.array([[1.0 / J], [0.0]])
    Qc = np.diag([0.0, q])
    Phi, Gam, Qd = discretize(A, B, Qc, dt)
    assert np.allclose(Phi, [[1.0, -dt / J], [0.0, 1.0]])
    assert np.allclose(Gam, [[dt / J], [0.0]])
    ref = q * np.array([[dt ** 3 / (3 * J * J), -dt ** 2 / (2 * J)], [-dt ** 2 / (2 * J), dt]])
    assert np.allclose(Qd, ref, rtol=1e-9)


def _linear_run(q, r, T0=120.0, n=6000, seed=1, q_filter=None, r_filter=None):
    """Turbine-like plant J dω/dt = u - T_c, T_c random walk (spectral density q), ω measured (var r)."""
    rng = np.random.default_rng(seed)
    J = 0.05
    A = np.array([[0.0, -1.0 / J], [0.0, 0.0]])
    B = np.array([[1.0 / J], [0.0]])
    Phi, Gam, Qd = discretize(A, B, np.diag([0.0, q]), DT)
    _, _, Qf = discretize(A, B, np.diag([0.0, q if q_filter is None else q_filter]), DT)
    rf = r if r_filter is None else r_filter
    L = np.linalg.cholesky(Qd + 1e-30 * np.eye(2))
    x = np.array([100.0, T0])
    xh = np.array([100.0, 0.0])
    P = np.diag([1.0, 300.0 ** 2])
    nis, err = [], []
    for k in range(n):
        u = 150.0 + 50.0 * math.sin(2 * math.pi * 1.5 * k * DT)
        x = Phi @ x + Gam[:, 0] * u + L @ rng.standard_normal(2)
        xh = Phi @ xh + Gam[:, 0] * u
        P = Phi @ P @ Phi.T + Qf
        z = x[0] + math.sqrt(r) * rng.standard_normal()
        nu, s = kf_update(xh, P, z, 0, rf)
        nis.append(nu * nu / s)
        err.append((xh - x) @ np.linalg.solve(P, xh - x))
    return np.array(nis), np.array(err), x, xh, P


def test_filter_consistency_on_its_own_linear_model():
    nis, nees, x, xh, P = _linear_run(q=1e5, r=1e-4)
    # matched noise: normalised innovation squared ~ chi2(1), NEES ~ chi2(2) after the transient
    assert np.mean(nis[1000:]) == pytest.approx(1.0, abs=0.1)
    assert np.mean(nees[1000:]) == pytest.approx(2.0, abs=0.3)
    assert abs(xh[1] - x[1]) < 4 * math.sqrt(P[1, 1])


def test_converges_to_a_constant_torque_and_detects_mistuning():
    nis, _, x, xh, P = _linear_run(q=0.0, r=1e-4, q_filter=1e2)
    assert xh[1] == pytest.approx(x[1], abs=1.0)      # 120 N m learnt from a 0 N m start
    # a filter told the measurement is 100x noisier than it is shows innovations far below 1
    nis_bad, *_ = _linear_run(q=1e5, r=1e-4, r_filter=1e-2)
    assert np.mean(nis_bad[1000:]) < 0.7          # measured 0.50; matched: 1.0 +- 0.1


def test_tuning_file_loads_and_bad_tables_give_one_line_errors(tmp_path):
    tu = load_kalman_tuning()
    assert isinstance(tu, KalmanTuning)
    assert tuning_from_dict({"log_q_Tc": 3.0}).log_q_Tc == 3.0
    with pytest.raises(ValueError, match="unknown key 'q_Tc'"):
        tuning_from_dict({"q_Tc": 3.0})
    with pytest.raises(ValueError, match="finite number"):
        tuning_from_dict({"log_q_Tc": "big"})
    bad = tmp_path / "t.toml"
    bad.write_text("[kalman\n")
    with pytest.raises(ValueError, match="cannot read"):
        load_kalman_tuning(bad)


def test_registry_and_calibration_override():
    cal = load_calibration()
    assert observer_class("kalman") is KalmanObserver
    from dataclasses import replace
    cal2 = replace(cal, extra={**cal.extra, "kalman": {"log_q_Tc": 1.5}})
    kf = KalmanObserver.from_calibration(cal2, DT)
    assert kf.tuning.log_q_Tc == 1.5
    assert kf.tuning.log_r_t == load_kalman_tuning().log_r_t
    bad = replace(cal, extra={**cal.extra, "kalman": {"q_Tc": 1.5}})
    with pytest.raises(CalibrationError, match=r"^calibration \[kalman\]: unknown key 'q_Tc'$"):
        KalmanObserver.from_calibration(bad, DT)


def test_the_observer_takes_plain_numbers_and_reads_no_file(monkeypatch):
    """The packaged tuning file is read with the calibration (Calibration.kalman_tuning); the observer (pure
    core) only gets the numbers: with every file read failing, it is built from what the calibration holds."""
    from dataclasses import replace
    import builtins
    import pathlib

    cal = load_calibration()
    assert cal.kalman_tuning == load_kalman_tuning().as_dict()
    cal3 = replace(cal, kalman_tuning={**cal.kalman_tuning, "log_r_t": -1.0},
                   extra={**cal.extra, "kalman": {"log_q_Tc": 1.5}})

    def no_io(*a, **k):
        raise AssertionError("file I/O in the observer")

    monkeypatch.setattr(builtins, "open", no_io)
    monkeypatch.setattr(pathlib.Path, "read_text", no_io)
    monkeypatch.setattr(pathlib.Path, "read_bytes", no_io)
    kf = KalmanObserver.from_calibration(cal3, DT)
    assert kf.tuning.log_r_t == -1.0 and kf.tuning.log_q_Tc == 1.5


# ---- the observer on data generated by its own model --------------------------------------------
def _own_model_run(T_c1=None, seconds=3.0, seed=3, gear=1):
    cal = load_calibration()
    kf = KalmanObserver.from_calibration(cal, DT)
    plant = KalmanObserver.from_calibration(cal, DT)
    rng = np.random.default_rng(seed)
    i_f = cal.driveline.i_f
    ratio = cal.driveline.gear_ratios[gear - 1]
    we, wt = 260.0, 250.0
    T_p, tr, _ = plant.converter(we, wt)
    x = np.zeros(NX)
    x[IE], x[IT] = we, wt
    x[IO] = x[IW] = wt / (ratio * i_f)
    x[IC1 if gear % 2 else IC2] = tr * T_p if T_c1 is None else T_c1
    T_o = x[IC1 if gear % 2 else IC2] * ratio * i_f
    x[ITH] = T_o / cal.driveline.k_o
    x[IL] = T_o - plant.c_roll - plant.c_aero * x[IW] ** 2 + 40.0      # a small unmodelled grade
    m = Measurements()
    for n, val in (("gear_actual", gear), ("gear_target", gear), ("p_brake", 0.0)):
        m.set(n, float(val), 0.0)
    out = []
    truth = []
    sig = {"omega_e": 0.05, "omega_t": 0.02, "omega_out": 0.02, "v_w_fl": 0.005, "v_w_fr": 0.005}
    for k in range(int(seconds / DT)):
        t = (k + 1) * DT
        # plant: the filter's own discretised model, noise-free process, ECU torque = map pump torque
        T_p, tr, _ = plant.converter(x[IE], x[IT])
        i1, i2 = (ratio, 0.0) if gear % 2 else (0.0, ratio)
        Phi, Gam, _ = plant._system(i1, i2, tr, False, False, round(2 * plant.c_aero * x[IW], 1))
        u = np.array([T_p - T_p, tr * T_p, plant.c_roll - plant.c_aero * x[IW] ** 2])
        x = Phi @ x + Gam @ u
        m.t = t
        m.clear_new()
        if k % 10 == 0:
            vals = {"omega_e": x[IE], "omega_t": x[IT], "omega_out": x[IO] * i_f,
                    "v_w_fl": x[IW] * cal.driveline.r_w, "v_w_fr": x[IW] * cal.driveline.r_w}
            for n, val in vals.items():
                m.set(n, float(val + sig[n] * rng.standard_normal()), t, new=True)
            m.set("T_e_ecu", float(T_p), t)
        kf.step(m, DT)
        out.append(kf.output())
        truth.append((x[IC1], x[IC2], cal.driveline.k_o * x[ITH] + cal.driveline.b_o * (x[IO] - x[IW])))
    return out, np.array(truth), kf


def test_observer_tracks_its_own_model_and_holds_the_open_clutch_at_zero():
    out, truth, kf = _own_model_run()
    last = out[-1]
    assert last.ok
    assert last.T_c1 == pytest.approx(truth[-1, 0], rel=0.02)
    assert abs(last.T_c2) < 1.0
    assert last.T_o == pytest.approx(truth[-1, 2], rel=0.02)
    assert all(math.isfinite(v) for v in last[:8])


def test_observer_deterministic_and_reset():
    a, _, kf = _own_model_run(seconds=0.5)
    b, _, _ = _own_model_run(seconds=0.5)
    assert a == b
    kf.reset()
    assert not kf.initialised


def test_observer_waits_for_measurements():
    cal = load_calibration()
    kf = KalmanObserver.from_calibration(cal, DT)
    kf.step(Measurements(), DT)
    out = kf.output()
    assert not out.ok and math.isnan(out.T_c)
