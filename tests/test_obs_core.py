"""EstimatorCore: grid, determinism, split-independence, validity, bad input."""
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from estimator.calibration import load_calibration
from estimator.kernel.contract import MEASUREMENT_NAMES
from estimator.kernel.core import EstimatorCore
from test_obs_model import bus, run_core

VARIANTS = ("paper", "improved")


@pytest.fixture(scope="module")
def cal():
    return load_calibration()


@pytest.fixture(scope="module")
def short_sim():
    from test_obs_model import simulate
    return simulate(T_end=2.2, t_shift=1.2)


@pytest.fixture(scope="module")
def prod_samples(short_sim):
    return bus(short_sim, profile="production", seed=1)


def _key(ests):
    return [tuple(e) for e in ests]


@pytest.mark.parametrize("variant", VARIANTS)
def test_bit_identical_and_independent_of_advance_splitting(cal, prod_samples, variant):
    a = run_core(EstimatorCore(cal, variant), prod_samples)
    b = run_core(EstimatorCore(cal, variant), prod_samples)
    core_c = EstimatorCore(cal, variant)
    c = run_core(core_c, prod_samples, chunk=37)
    assert core_c.counters["late"] == 0
    assert len(a) > 2000
    assert _key(a) == _key(b)
    assert _key(a) == _key(c)
    # one advance over everything at the end
    core = EstimatorCore(cal, variant)
    for ts, nm, v in prod_samples:
        core.update(nm, ts, v)
    d = core.advance(prod_samples[-1][0])
    assert _key(a) == _key(d)
    assert core.counters["late"] == 0


def test_grid_anchored_on_first_sample_and_uses_only_past_samples(cal):
    core = EstimatorCore(cal, "paper", dt=1e-3)
    core.update("omega_e", 10.0003, 100.0)
    ests = core.advance(10.0053)
    assert [e.step for e in ests] == [0, 1, 2, 3, 4, 5]
    assert all(e.t == 10.0003 + e.step * 1e-3 for e in ests)
    assert core.advance(10.0053) == []           # nothing twice
    # a sample stamped after step 5 is not seen by step 5, and a late one is counted
    core.update("omega_t", 10.00531, 90.0)
    assert core.meas.get("omega_t") != 90.0
    core.update("omega_t", 10.001, 91.0)
    assert core.counters["late"] == 1


@pytest.mark.parametrize("variant", VARIANTS)
def test_validity_needs_fresh_inputs_and_settling(cal, prod_samples, variant):
    """Never valid before the settling time; T_c valid right after it (measured 0.252 s), T_o once its
    observer has converged (improved: its twist loop's residual, not before its designed settling 0.8 s;
    paper 0.252 s). A 0.3 s
    turbine gap: invalid from the last sample + timeout at the latest, the observer held (not reset), T_c
    valid again as soon as it has re-converged (tests/test_obs_validity.py has the timings)."""
    core = EstimatorCore(cal, variant)
    ests = run_core(core, prod_samples)
    t = np.array([e.t for e in ests])
    valid = np.array([e.valid for e in ests])
    valid_c = np.array([e.valid_c for e in ests])
    t0 = t[0]
    assert not valid[t < t0 + core.settle_time].any()
    after = t > t0 + core.settle_time + 0.01
    # improved claims T_c against the converter map's uncertainty ([validity] claim_sigmas): not at the lock-up
    # that ends the inertia phase, where the speed ratio sweeps through coupling (the map's slope times the
    # speeds' timing error; the estimate lags the lock-up there by 43-121 N m, measured) — 8 ms, nowhere else
    lock = (t > 1.40) & (t < 1.43) if variant == "improved" else np.zeros(t.size, dtype=bool)
    assert valid_c[after & ~lock].all() and (~valid_c[lock]).sum() <= 10
    assert valid[(t > t0 + 0.9) & (t < 2.0) & ~lock].all()
    cut = [s for s in prod_samples if not (s[1] == "omega_t" and 1.0 <= s[0] < 1.3)]
    ests = run_core(EstimatorCore(cal, variant), cut)
    t = np.array([e.t for e in ests])
    valid = np.array([e.valid for e in ests])
    last = max(s[0] for s in cut if s[1] == "omega_t" and s[0] < 1.0)
    assert valid[(t > 0.9) & (t < last)].all()
    assert not valid[(t > last + core.timeout + 1e-9) & (t < 1.3)].any()
    assert valid[(t > 1.9) & (t < 2.0)].all()


@pytest.mark.parametrize("variant", VARIANTS)
def test_mark_invalid_invalidates_until_next_sample(cal, prod_samples, variant):
    core = EstimatorCore(cal, variant)
    half = [s for s in prod_samples if s[0] < 1.0]
    run_core(core, half)
    core.mark_invalid("omega_out")
    nxt = next(s for s in prod_samples if s[0] >= 1.0 and s[1] == "omega_out")[0]
    ests = core.advance(nxt - 1e-6)
    assert ests and not any(e.valid for e in ests)


def test_reset_restarts_grid_and_state(cal, prod_samples):
    core = EstimatorCore(cal, "paper")
    a = run_core(core, prod_samples[:3000])
    core.reset()
    b = run_core(core, prod_samples[:3000])
    assert _key(a) == _key(b)


def test_bad_input(cal):
    core = EstimatorCore(cal, "paper")
    with pytest.raises(ValueError, match="unknown measurement 'omega_x'"):
        core.update("omega_x", 0.0, 1.0)
    core.update("omega_e", 0.0, math.nan)
    core.update("omega_e", math.inf, 1.0)
    assert core.counters["nonfinite"] == 2
    assert core.advance(1.0) == []               # nothing anchored yet
    core.update("omega_e", 2.0, 100.0)
    assert core.advance(1.0) == []               # before the anchor
    with pytest.raises(ValueError, match="nan"):
        core.advance(math.nan)
    assert len(core.advance(2.0005)) == 1
    with pytest.raises(ValueError, match="unknown estimator variant 'foo'"):
        EstimatorCore(cal, "foo")
    with pytest.raises(ValueError, match="dt"):
        EstimatorCore(cal, "paper", dt=0.0)


def test_no_truth_leak_extra_samples_do_not_change_estimates(cal, prod_samples):
    """Truth never reaches the core (no canonical name); interleaving it changes nothing."""
    a = run_core(EstimatorCore(cal, "improved"), prod_samples)
    core = EstimatorCore(cal, "improved")
    with pytest.raises(ValueError):
        core.update("T_c", 0.0, 1.0)
    b = run_core(core, prod_samples)
    assert _key(a) == _key(b)


@pytest.mark.parametrize("variant", VARIANTS)
def test_coast_equals_repeated_steps(cal, prod_samples, variant):
    """The closed-form ``coast`` of n steps leaves exactly what n plain steps leave (two cores fed the
    same samples into the shift, one coasted, one stepped)."""
    cores = [EstimatorCore(cal, variant) for _ in range(2)]
    for core in cores:
        run_core(core, [s for s in prod_samples if s[0] < 1.25])
    (a, b) = cores
    a.meas.clear_new()
    b.meas.clear_new()
    a.observer.coast(a.meas, a.dt, 9)
    for _ in range(9):
        b.meas.k += 1
        b.meas.t = b.meas.t0 + b.meas.k * b.meas.dt
        b.observer.step(b.meas, b.dt)
    assert tuple(a.observer.output()) == tuple(b.observer.output())
    assert a.meas.k == b.meas.k and a.meas.t == b.meas.t


@pytest.mark.parametrize("variant", VARIANTS)
def test_garbage_inputs_never_raise_and_estimates_stay_finite(cal, variant):
    """Random (but finite) values, gears 0/14/15, zero and negative speeds, duplicate stamps."""
    import random

    rng = random.Random(7)
    core = EstimatorCore(cal, variant)
    names = [MEASUREMENT_NAMES[i] for i in core.required] + ["T_e_ecu", "a_x", "p_brake", "pedal"]
    t = 0.0
    ests = []
    for _ in range(6000):
        t += rng.choice([0.0, 0.0005, 0.001, 0.003])
        name = rng.choice(names)
        if name.startswith("gear"):
            val = rng.choice([0, 1, 2, 3, 6, 7, 14, 15])
        else:
            val = rng.choice([0.0, -5.0, 1e-9, rng.uniform(-1e4, 1e4), rng.uniform(0, 800)])
        core.update(name, t, val)
        ests.extend(core.advance(t))
    assert ests
    for e in ests:
        assert all(math.isfinite(x) for x in (e.T_c, e.T_c1, e.T_c2, e.T_o, e.T_L))


def flood(core, n: int) -> tuple[int, int, float]:
    """`n` samples of one input at one instant into `core` (after one step): (dropped, held, CPU s)."""
    core.update("omega_e", 1.0, 100.0)
    core.advance(1.0)
    t0 = time.process_time()
    for j in range(n):
        core.update("omega_t", 1.0005, 90.0 + j % 7)
    return core.counters["dropped"], core.q_len - core.q_pos, time.process_time() - t0


@pytest.mark.parametrize("kernel", ["installed", "plain"])
def test_a_flood_of_samples_without_time_moving_on_never_fails(cal, kernel):
    """Many more samples than the queue holds, all at one instant (a log of one repeated stamp): the oldest
    are dropped in blocks and counted, nothing raises, a lasting flood costs O(1) per sample (one at a time it
    shifted the whole queue per sample: a fuzzed 20k-line log took > 5 min in plain Python), and the core
    goes on when time moves again. `plain`: the plain-Python kernel in a child process (CTE_PURE_PYTHON=1)."""
    from estimator.kernel.contract import QUEUE_CAPACITY, QUEUE_DROP

    n = 8 * QUEUE_CAPACITY
    if kernel == "plain":
        code = ("import sys; sys.path.insert(0, 'tests'); from test_obs_core import flood; "
                "from estimator.calibration import load_calibration; from estimator.kernel.core import EstimatorCore; "
                f"print(*flood(EstimatorCore(load_calibration(), 'improved'), {n}))")
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                           cwd=Path(__file__).resolve().parents[1], env={**os.environ, "CTE_PURE_PYTHON": "1"})
        assert r.returncode == 0, r.stderr[-2000:]
        dropped, held, spent = int(r.stdout.split()[0]), int(r.stdout.split()[1]), float(r.stdout.split()[2])
    else:
        core = EstimatorCore(cal, "improved")
        dropped, held, spent = flood(core, n)
    assert dropped % QUEUE_DROP == 0 and dropped + held == n
    assert spent < 5.0, f"{kernel}: {n} flooded samples took {spent:.1f} s CPU"
    if kernel == "plain":
        return
    assert len(core.advance(1.01)) == 10
