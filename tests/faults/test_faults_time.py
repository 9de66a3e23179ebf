"""Fault campaign, time (issue 12 "Why" and failure 2): stamps that jump, lag, or are wrong on one line,
in a vehicle-sim drive replayed through `estimator replay` (docs/service.md, "Time discontinuities").

A single bad stamp is an outlier: dropped and counted, the output otherwise unchanged; a jump confirmed by
the frames after it restarts the time base (counted), and the estimates are valid again; nothing hangs.
The compiled engine has no horizon rule: `--engine auto` hands such logs to the reference engine, so the
cases run on `python` and `auto`.
"""
from __future__ import annotations

import time
from dataclasses import replace

import pytest

from faultlib import TRANS_SPEEDS, Frame, replay, write_lines

H_US = 3_600_000_000
ENGINES_T = ["kernel"]


def run_case(tmp_path, lines, engine, timeout=60.0):
    log = write_lines(tmp_path / "faulted.log", lines)
    t0 = time.monotonic()
    r = replay(log, tmp_path, engine=engine, timeout=timeout)
    r.assert_clean()
    assert r.code == 0, r.stderr
    return r, time.monotonic() - t0


def _middle(drive):
    return next(i for i, f in enumerate(drive) if f.t > 1.5)


def _epoch_line(drive):
    """A copy of one line of a sim log (stamps from 0) stamped at a Unix time, as a real candump log has."""
    i = _middle(drive)
    return drive[:i] + [replace(drive[i], us=1_797_140_510_945_989)] + drive[i:]


def _foreign_6h_ahead(drive):
    i = _middle(drive)
    return drive[:i] + [Frame(drive[i].us + 6 * H_US, 0x555, b"\x01\x02")] + drive[i:]


def _input_6h_ahead(drive):
    """One TransmissionSpeeds frame stamped 6 h ahead (its own counter and CRC good)."""
    i = next(i for i, f in enumerate(drive) if f.t > 1.5 and f.can_id == TRANS_SPEEDS)
    return drive[:i] + [replace(drive[i], us=drive[i].us + 6 * H_US)] + drive[i + 1:]


@pytest.mark.parametrize("engine", ENGINES_T)
@pytest.mark.parametrize("make", [_epoch_line, _foreign_6h_ahead],
                         ids=["unix-epoch-stamp-in-a-sim-log", "foreign-frame-6h-ahead"])
def test_one_outlier_stamp_is_dropped_and_changes_nothing(tmp_path, drive, clean, engine, make):
    """Issue 12.2: the epoch stamp made replay run for ever (both engines); the +6 h foreign frame made
    every later frame late and nothing valid again."""
    r, wall = run_case(tmp_path, make(drive), engine)
    s = r.summary()
    assert s["time_outliers"] == 1 and s["time_jumps"] == 0 and s["late"] == 0
    assert r.frames == clean[engine].frames and wall < 30


@pytest.mark.parametrize("engine", ENGINES_T)
def test_one_input_frame_6h_ahead_is_an_outlier_lost_like_a_dropped_frame(tmp_path, drive, clean, engine):
    r, _ = run_case(tmp_path, _input_6h_ahead(drive), engine)
    s = r.summary()
    assert s["time_outliers"] == 1 and s["late"] == 0
    assert r.input_counts() == {"counter_skipped": 1, "frames_lost": 1}      # the next one sees the gap
    assert r.valid_share() == pytest.approx(clean[engine].valid_share(), abs=0.01)


def _jump(drive, delta_us):
    """The second half of the drive `delta_us` later (or earlier; the log starts 2 h in, stamps stay > 0)."""
    base = 2 * H_US
    i = _middle(drive)
    return [replace(f, us=f.us + base + (delta_us if k >= i else 0)) for k, f in enumerate(drive)]


@pytest.mark.parametrize("engine", ENGINES_T)
@pytest.mark.parametrize("delta", [H_US, -H_US, 60_000_000], ids=["+1h", "-1h", "+60s"])
def test_a_time_jump_restarts_the_time_base_and_estimates_recover(tmp_path, drive, engine, delta):
    """Time jumps of +-1 h (a clock step, two logs back to back): one discontinuity, no late frame, the
    estimates after the jump valid again once the observer has settled (1.5 s of drive after it)."""
    r, wall = run_case(tmp_path, _jump(drive, delta), engine)
    s = r.summary()
    assert s["time_jumps"] == 1 and s["late"] == 0 and s["time_outliers"] == 0 and wall < 30
    end = drive[-1].t + (2 * H_US + delta) / 1e6
    tail = [e for e in r.estimates() if end - 0.4 < e["t"] <= end]
    assert len(tail) >= 35 and all(e["valid"] for e in tail)


@pytest.mark.parametrize("engine", ENGINES_T)
def test_a_log_stamped_in_unix_time_gives_the_same_estimates(tmp_path, drive, clean, engine):
    """The drive shifted to a Unix-time base (a real candump log): the same output frames bit for bit,
    stamped `shift` later (the kernel's clock runs from the first input frame: its float arithmetic does
    not depend on the epoch; before, improved's T_o turned valid one frame later at 1.8e9 s)."""
    shift = 1_797_140_000_000_000                       # a whole number of tx periods
    r, _ = run_case(tmp_path, [replace(f, us=f.us + shift) for f in drive], engine)
    ref = clean[engine].frames
    assert len(r.frames) == len(ref) and r.estimates()
    assert [(f.us - shift, f.can_id, f.data) for f in r.frames] == [(f.us, f.can_id, f.data) for f in ref]


@pytest.mark.parametrize("engine", ENGINES_T)
def test_late_frames_are_counted_and_taken_at_the_time_base(tmp_path, drive, clean, engine):
    """Ten frames 50 ms late each (out of order): counted late, nothing else changes much."""
    late = {f for f in drive if f.can_id == TRANS_SPEEDS and 1.0 < f.t < 2.0 and round(f.t * 100) % 10 == 3}
    lines = [replace(f, us=f.us - 50_000) if f in late else f for f in drive]
    r, _ = run_case(tmp_path, lines, engine)
    assert r.summary()["late"] == len(late) > 0
    assert r.valid_share() == pytest.approx(clean[engine].valid_share(), abs=0.02)
