"""The speed tracks of the improved variant (improved.Track): slopes under receive-stamp jitter.

A fleet car's receiver stamps each frame late by |N(0, sigma)| (sigma up to 10 ms), each message's stamps
kept in order (vehicle_sim.bus_model: a running maximum, so bursts and gaps), while the sender samples every
10 ms. A difference quotient over the stamps then turns the scatter into slopes off by the jitter's share of
the interval; the stamp filter (``[improved] stamp_filter``) recovers the sender's clock.
"""
import math

import numpy as np
import pytest

from estimator.kernel.observers import improved

MODS = [("imported", improved)]     # (compiled when built; tests/test_kernel_replay.py holds compiled == plain)


def jittered_stamps(sigma: float, n: int = 600, period: float = 0.010, seed: int = 3):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * period + 0.0002 * rng.standard_normal(n)      # the sender's clock (+ send jitter)
    return t, np.maximum.accumulate(t + np.abs(rng.standard_normal(n)) * sigma)


def slope_errors(mod, g: float, sigma: float):
    """RMS error of the track's slope and of its value at the true sample time, on a speed ramp with a
    sinusoid (rad/s), after the first second."""
    t, st = jittered_stamps(sigma)
    y = 200.0 + 300.0 * t + 20.0 * np.sin(2 * math.pi * 1.5 * t)
    dy = 300.0 + 20.0 * 2 * math.pi * 1.5 * np.cos(2 * math.pi * 1.5 * t)
    tr = mod.Track(1.0, 0.0, 0.004, g)
    es, ev = [], []
    for k in range(t.size):
        tr.add(float(st[k]), float(y[k]))
        if t[k] > 1.0:
            es.append(tr.slope - dy[k])
            ev.append(tr.at(float(t[k])) - y[k])
    return math.sqrt(np.mean(np.square(es))), math.sqrt(np.mean(np.square(ev)))


@pytest.mark.parametrize("label,mod", MODS)
def test_stamp_filter_recovers_slopes_under_receive_jitter(label, mod):
    for sigma in (0.002, 0.005, 0.008, 0.010):
        raw_s, raw_v = slope_errors(mod, 0.0, sigma)
        fil_s, fil_v = slope_errors(mod, 0.05, sigma)
        assert raw_s > 60.0                 # measured 68, 127, 148, 174 rad/s^2 on the stamps themselves
        assert fil_s < 0.35 * raw_s         # measured 12, 21, 34, 57 rad/s^2
        assert fil_v < 0.6 * raw_v          # value at the true sample time: 0.17-1.0 vs 0.6-2.8 rad/s


@pytest.mark.parametrize("label,mod", MODS)
def test_stamp_filter_without_jitter_changes_nothing_much(label, mod):
    raw_s, _ = slope_errors(mod, 0.0, 0.0)
    fil_s, _ = slope_errors(mod, 0.05, 0.0)
    assert fil_s < raw_s + 6.0              # measured 6.3 -> 10.4 rad/s^2 (the sender's own 0.2 ms jitter)


@pytest.mark.parametrize("label,mod", MODS)
def test_stamp_filter_never_puts_a_sample_after_its_stamp_and_restarts_after_a_gap(label, mod):
    t, st = jittered_stamps(0.008, n=300)
    st = np.concatenate((st, st[-1] + 1.0 + 0.01 * np.arange(50)))        # a 1 s gap
    tr = mod.Track(1.0, 0.0, 0.004, 0.05)
    prev = -1.0
    for k in range(st.size):
        tr.add(float(st[k]), 100.0)
        assert tr.ts <= st[k] + 1e-12 and tr.ts >= prev
        prev = tr.ts
    assert tr.period == pytest.approx(0.010, rel=0.1)
    assert st[-1] - tr.ts < 0.01            # back on the stamps' clock after the gap
