"""Fault campaign, frames (issue 12 "Why" and failures 1, 5, 7): a vehicle-sim drive with one kind of bad
frame, replayed through `estimator replay`; expected counts, status frames and estimates.

Every case: exit 0, no traceback; the fault counted by kind exactly as injected; estimates invalid exactly
while an input they depend on is missing or implausible, and unchanged where the fault is harmless.
Cases whose fix is not in main yet are strict xfails naming the issue item: they fail loudly (XPASS) the
day the fix lands, so the mark is removed with the fix.
"""
from __future__ import annotations

from dataclasses import replace

import pytest

from conftest import ENGINES
from faultlib import (CHASSIS, ENGINE, INPUT_IDS, MASK_BIT, TRANS_OUT, TRANS_SPEEDS, WHEELS, Frame, raw_signal,
                      reencode, replay, signals_of, with_counter, write_lines)

CYCLE = {ENGINE: 0.010, TRANS_SPEEDS: 0.010, TRANS_OUT: 0.010, WHEELS: 0.020, CHASSIS: 0.020}
REQUIRED = (ENGINE, TRANS_SPEEDS, TRANS_OUT, WHEELS)       # the improved variant needs all four
PERIOD = 0.010                                             # tx.period: estimates and the timeout grid
T0, T1 = 1.0, 1.2                                          # the fault window of the counting cases


def run_case(tmp_path, lines, engine, *extra, eol="\n"):
    log = write_lines(tmp_path / "faulted.log", lines, eol=eol)
    r = replay(log, tmp_path, *extra, engine=engine)
    r.assert_clean()
    assert r.code == 0, r.stderr
    return r


def estimate_frames(run):
    return [f for f in run.frames if f.can_id in (0x300, 0x301)]


def in_window(f: Frame, can_id: int) -> bool:
    return f.can_id == can_id and T0 < f.t < T1


# ------------------------------------------------------------------ harmless: the output does not change
def _foreign_after_each(drive):
    return [x for f in drive for x in (f, replace(f, can_id=0x555, us=f.us + 1))]


def _extended_twins(drive):
    return [x for f in drive for x in ((f, replace(f, extended=True, us=f.us + 1)) if f.can_id in INPUT_IDS else (f,))]


def _special_frames(drive):
    """An error frame, a CAN FD frame and a remote frame on a foreign ID after every 10th frame."""
    out = []
    for i, f in enumerate(drive):
        out.append(f)
        if i % 10 == 0:
            s = f"({(f.us + 1) // 1_000_000}.{(f.us + 1) % 1_000_000:06d}) vcan0 "
            out += [s + "20000080#0000000000000000", s + "123##1" + "11" * 12, s + "555#R"]
    return out


def _flood(drive):
    """10,000 frames/s of foreign traffic (7 IDs, 0x400-0x406) over the whole drive."""
    flood = [Frame(us, 0x400 + (us // 100) % 7, bytes([us & 0xFF] * 8)) for us in range(50, drive[-1].us, 100)]
    return sorted(drive + flood, key=lambda f: f.us)


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("make,reader", [
    (_foreign_after_each, {}),
    (_extended_twins, {}),
    (_special_frames, {"error_frames": 180, "fd_frames": 180, "remote_frames": 180}),
    (_flood, {}),
], ids=["unknown-ids", "29-bit-twins", "error-fd-remote-frames", "foreign-flood-10kHz"])
def test_harmless_frames_change_nothing(tmp_path, drive, clean, engine, make, reader):
    lines = make(drive)
    r = run_case(tmp_path, lines, engine)
    assert estimate_frames(r) == estimate_frames(clean[engine])
    assert r.status() == clean[engine].status()
    assert r.summary()["inputs"] == clean[engine].summary()["inputs"] and r.input_counts() == {}
    assert r.reader_counts() == reader


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("eol", ["\r\n", "\n"], ids=["CRLF", "LF"])
def test_line_endings_change_nothing(tmp_path, drive, clean, engine, eol):
    r = run_case(tmp_path, drive, engine, eol=eol)
    assert r.frames == clean[engine].frames and r.reader_counts() == {}


# ----------------------------------------------------------- counted faults with a good line syntax
def _dups(drive):          # 20 TransmissionSpeeds frames sent twice
    return [x for f in drive for x in ((f, f) if in_window(f, TRANS_SPEEDS) else (f,))]


def _dlc(drive):           # 20 EngineData frames one byte short
    return [replace(f, data=f.data[:7]) if in_window(f, ENGINE) else f for f in drive]


def _crc(drive):           # 20 EngineData frames with a bit flipped in the payload
    return [replace(f, data=f.data[:3] + bytes([f.data[3] ^ 0x10]) + f.data[4:]) if in_window(f, ENGINE) else f
            for f in drive]


def _stuck(drive):         # 20 TransmissionOutput frames repeating the counter of the frame before them
    last = [f for f in drive if f.can_id == TRANS_OUT and f.t <= T0][-1]
    return [with_counter(f, last.data[1] & 0x0F) if in_window(f, TRANS_OUT) else f for f in drive]


def _skipped(drive):       # the 1st, 6th, 11th and 16th TransmissionOutput frame of the window lost
    window = [f for f in drive if in_window(f, TRANS_OUT)]
    lost = set(window[0:20:5])
    return [f for f in drive if f not in lost]


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("make,counts,e2e,timeout_of", [
    (_dups, {"counter_repeated": 20}, 20, None),
    (_dlc, {"dlc": 20, "timeout": 1}, 20, ENGINE),
    (_crc, {"crc": 20, "timeout": 1}, 20, ENGINE),
    (_stuck, {"counter_repeated": 1, "counter_stuck": 19, "timeout": 1}, 20, TRANS_OUT),
    (_skipped, {"counter_skipped": 4, "frames_lost": 4}, 4, None),
], ids=["duplicates", "wrong-dlc", "bad-crc", "stuck-counter", "skipped-counter"])
def test_counted_faults(tmp_path, drive, clean, engine, make, counts, e2e, timeout_of):
    """Each fault counted by kind; E2EErrorCount = DLC + CRC + counter errors; a fault lasting longer than
    the input timeout (3 cycles) turns the estimates invalid, and they are valid again after it."""
    r = run_case(tmp_path, make(drive), engine)
    assert r.input_counts() == counts
    st = r.status()
    assert st[-1]["e2e"] == e2e and st[-1]["mask"] == 0 and st[-1]["state"] == "ok"
    assert {s["state"] for s in st if T0 < s["t"] <= T1 + 1e-6} <= {"degraded", "fault"}   # errors since the last one
    ref = {e["t"]: e["valid"] for e in clean[engine].estimates()}
    est = r.estimates()
    if timeout_of is None:          # no data lost for longer than a timeout: the same validity
        assert [e["valid"] for e in est] == [ref[e["t"]] for e in est]
    else:                           # invalid from one timeout + one period after the last good frame
        last_good = max(f.t for f in drive if f.can_id == timeout_of and f.t <= T0)
        limit = last_good + 3 * CYCLE[timeout_of] + PERIOD
        assert not any(e["valid"] for e in est if limit < e["t"] < T1)
        assert any(e["valid"] for e in est if e["t"] > T1 + 0.5)      # and valid again after it


# ------------------------------------------------------------------------- an input disappears
@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("can_id", INPUT_IDS, ids=lambda i: f"0x{i:X}")
def test_deleted_input_turns_estimates_invalid_with_the_timeout_mask_set(tmp_path, drive, clean, engine, can_id):
    """A message that stops at 1.5 s: every estimate invalid from its timeout (3 cycles) + one period on
    when the variant needs it (30-70 ms after its last frame), the status frame's InputTimeoutMask bit set
    from the next status frame on, state fault; an optional input (ChassisData): valid, state degraded."""
    lines = [f for f in drive if not (f.can_id == can_id and f.t > 1.5)]
    r = run_case(tmp_path, lines, engine)
    last = max(f.t for f in lines if f.can_id == can_id)
    limit = last + 3 * CYCLE[can_id] + PERIOD
    after = [e for e in r.estimates() if e["t"] > limit]
    st = [s for s in r.status() if s["t"] >= limit + 0.1 - 1e-9]
    assert after and st and r.input_counts() == {"timeout": 1}
    assert all(s["mask"] == MASK_BIT[can_id] for s in st)
    if can_id in REQUIRED:
        first_invalid = next(e["t"] for e in r.estimates() if e["t"] > last and not e["valid"])
        assert 0.0 < first_invalid - last <= limit - last + 1e-9
        assert not any(e["valid"] for e in after) and all(s["state"] == "fault" for s in st)
    else:
        ref = {e["t"]: e["valid"] for e in clean[engine].estimates()}
        assert [e["valid"] for e in after] == [ref[e["t"]] for e in after]
        assert all(s["state"] == "degraded" for s in st)


# ------------------------------------------------------------------------------ issue 12 failures
def _remote_on_inputs(drive):
    """A remote request (`#R8`) on an input ID after 20 EngineData frames."""
    out = []
    for f in drive:
        out.append(f)
        if in_window(f, ENGINE):
            out.append(f"({(f.us + 1) // 1_000_000}.{(f.us + 1) % 1_000_000:06d}) vcan0 {f.can_id:03X}#R8")
    return out


@pytest.mark.parametrize("engine", ENGINES)
def test_remote_frames_on_input_ids_are_counted_as_remote(tmp_path, drive, clean, engine):
    r = run_case(tmp_path, _remote_on_inputs(drive), engine)
    assert r.input_counts() == {"remote": 20}
    assert estimate_frames(r) == estimate_frames(clean[engine])
    assert all(s["e2e"] == 0 and s["state"] in ("init", "ok") for s in r.status())


def _output_minus_2000_then_0(drive):
    """OutputShaftSpeed -2000 rpm then 0 rpm (valid CRC and counter) while the observer re-initialises:
    the turbine speed drops out for 200 ms (timeout: the observer resets), and when it is back the two
    TransmissionOutput frames before the first wheel-speed frame carry the bad speeds, so the observer
    initialises on a last output sample of 0 that extrapolates far above 0."""
    t_back = next(f.t for f in drive if f.can_id == TRANS_SPEEDS and f.t >= 1.2)
    outs = [f for f in drive if f.can_id == TRANS_OUT and f.t > t_back]
    t_wheel = next(f.t for f in drive if f.can_id == WHEELS and f.t > outs[1].t)
    bad = [f for f in outs if f.t < t_wheel][-2:]
    new = {bad[0]: reencode(bad[0], OutputShaftSpeed=-2000.0), bad[1]: reencode(bad[1], OutputShaftSpeed=0.0)}
    gone = {f for f in drive if (f.can_id == TRANS_SPEEDS and 1.0 < f.t < 1.2)
            or (f.can_id == WHEELS and t_back <= f.t < t_wheel)}
    return [new.get(f, f) for f in drive if f not in gone]


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("e2e", [True, False], ids=["e2e", "no-e2e"])
def test_output_speed_minus_2000_then_0_during_initialisation(tmp_path, drive, clean, engine, e2e):
    """Issue 12.1 (a ZeroDivisionError: replay and the daemon exited 1): runs, and is valid by the end."""
    lines = _output_minus_2000_then_0(drive)
    r = run_case(tmp_path, lines, engine, *([] if e2e else ["--no-e2e"]))
    lost = sum(f.can_id == WHEELS for f in drive) - sum(f.can_id == WHEELS for f in lines)
    # the turbine gap, the wheels' gap; both bad output speeds jump faster than an output shaft can (rate)
    assert lost >= 1 and r.input_counts() == ({"timeout": 1, "counter_skipped": 1, "frames_lost": lost, "rate": 2}
                                              if e2e else {"timeout": 1, "rate": 2})
    assert r.valid_share(2.6) == 1.0


def _turbine_0xffff(drive):
    """TurbineSpeed = 0xFFFF (a not-available pattern on real buses, inside our DBC's range) from 1.5 s."""
    return [raw_signal(f, 16, 16, 0xFFFF) if f.can_id == TRANS_SPEEDS and f.t > 1.5 else f for f in drive]


def _turbine_frozen(drive):
    """TurbineSpeed frozen from 1.5 s (counter advancing, CRC valid) while the car keeps shifting."""
    val = next(signals_of(f)["TurbineSpeed"] for f in drive if f.can_id == TRANS_SPEEDS and f.t > 1.5)
    return [reencode(f, TurbineSpeed=val) if f.can_id == TRANS_SPEEDS and f.t > 1.5 else f for f in drive]


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("make,within", [(_turbine_0xffff, 0.05), (_turbine_frozen, 0.5)],
                         ids=["turbine-0xFFFF", "turbine-frozen"])
def test_implausible_turbine_speed_turns_estimates_invalid(tmp_path, drive, engine, make, within):
    r = run_case(tmp_path, make(drive), engine)
    assert not any(e["valid"] for e in r.estimates() if e["t"] > 1.5 + within)
    assert r.input_counts()           # counted, by some kind


@pytest.mark.parametrize("variant", ["improved", "paper", "kalman"])
def test_estimates_valid_again_within_100_ms_after_a_short_input_gap(tmp_path, drive, variant):
    """TransmissionSpeeds silent for 100 ms at 1.5 s: invalid meanwhile, and from 100 ms after its first
    frame back valid exactly when the clean drive's estimates are. The observer is held, not reset
    (issue 11.2): measured valid again 30 ms (improved), 80 ms (paper), 20 ms (kalman) after the return;
    before: 810 / 260 / 510 ms (kalman 300 ms with the hold, before it coasted on its own turbine speed)."""
    lines = [f for f in drive if not (f.can_id == TRANS_SPEEDS and 1.5 < f.t < 1.6)]
    back = next(f.t for f in lines if f.can_id == TRANS_SPEEDS and f.t > 1.5)
    ref = {e["t"]: e["valid"] for e in run_case(tmp_path, drive, "python", "--variant", variant).estimates()}
    r = run_case(tmp_path, lines, "python", "--variant", variant)
    after = [e for e in r.estimates() if e["t"] > back + 0.1]
    assert sum(ref[e["t"]] for e in after) > 50          # the clean drive is valid there
    assert [e["valid"] for e in after] == [ref[e["t"]] for e in after]
