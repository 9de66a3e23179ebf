"""The compiled candump formatter writes the bytes of Python's string formatting (CandumpWriter's lines)."""
from __future__ import annotations

import random

import pytest

from dbc import _compiled
from estimator.service.io.candump_scan import format_frames, format_frames_text


def _frames(n: int, seed: int) -> list:
    r = random.Random(seed)
    out = []
    for _ in range(n):
        ext = r.random() < 0.3
        t = r.choice([0, 1, 999_999, 1_000_000, -1, -1_000_000, -1_500_001, 1_797_140_510_123_456,
                      r.randrange(-10**13, 10**13)])
        aid = r.randrange(1 << 29) if ext else r.randrange(1 << 12)     # > 0x7FF: masked to 11 bits
        out.append((t, aid, ext, bytes(r.randrange(256) for _ in range(r.randrange(9)))))
    return out


@pytest.mark.skipif(not _compiled.compiled(), reason=f"kernel not compiled: {_compiled.status()}")
@pytest.mark.parametrize("channel", ["can0", "vcan12", ""])
def test_compiled_formatter_equals_string_formatting(channel):
    frames = _frames(5000, seed=len(channel))
    assert format_frames(frames, channel) == format_frames_text(frames, channel)


def test_formatter_lines():
    frames = [(1_797_140_510_000_001, 0x3A0, False, bytes.fromhex("00ff10")),
              (5, 0x18FF00AB, True, b""), (-1_500_001, 0x7FF, False, b"\x01")]
    assert format_frames(frames, "can0").splitlines() == [
        "(1797140510.000001) can0 3A0#00FF10", "(0.000005) can0 18FF00AB#", "(-2.499999) can0 7FF#01"]
    assert format_frames([], "can0") == ""


def _emitted(out_frames, calls) -> None:
    for t, v in calls:
        out_frames.estimate(t, 1, 0, t & 0xFF, v, v / 2, -v, 2 * v, v, 1)
        if t % 3 == 0:
            out_frames.status_frame(t, 1, 2, 3, 4, 5, 6, 7)


@pytest.mark.skipif(not _compiled.compiled(), reason=f"kernel not compiled: {_compiled.status()}")
def test_kernel_records_are_the_frames():
    """The compiled kernel's output records (kernel/outputs.py take_records) format to the lines of its
    frames (take, read back from the records: stamps, IDs, 29-bit flag, bytes as encoded)."""
    from dbc.codec import Codec
    from estimator.kernel.outputs import OutputFrames
    from estimator.service.io.candump_scan import format_records

    codec = Codec()
    r = random.Random(5)
    calls = [(r.choice([0, 5, 999_999, -1_500_001, 1_797_140_510_123_456]) + i, r.uniform(-3000.0, 3000.0))
             for i in range(3000)]
    a, b = OutputFrames(codec, 0x300, 0x18FF0301, 0x302), OutputFrames(codec, 0x300, 0x18FF0301, 0x302)
    _emitted(a, calls)
    _emitted(b, calls)
    records, n = a.take_records()
    frames = b.take()
    want = []
    for t, _v in calls:
        want += [(t, 0x300, False), (t, 0x18FF0301, True)] + ([(t, 0x302, False)] if t % 3 == 0 else [])
    assert [f[:3] for f in frames] == want and n == len(want) > 6000
    assert [len(f[3]) for f in frames[:3]] == [codec.message(m).length for m in
                                               ("ClutchTorqueEst", "OutputTorqueEst", "EstimatorStatus")]
    assert codec.decode(0x300, frames[0][3])["ClutchEstStep"] == calls[0][0] & 0xFF
    assert format_records(records, n, "vcan0") == format_frames(frames, "vcan0")
    assert a.take_records()[1] == 0 and b.take() == []
