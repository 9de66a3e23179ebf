"""Batch log I/O (estimator.service.io.candump_batch, frames): arrays equal to the per-message reader and
writer, frame by frame, attribute by attribute, with the reader's stats, channels and warnings."""
import io
import os
import random
import subprocess
import sys
from pathlib import Path

import can
import numpy as np
import pytest
from test_bus_shared import SHARED

from estimator.compiled._jit import HAVE_NUMBA
from estimator.service.io import CandumpReader, CandumpWriter, LogMessage, open_log, open_log_arrays, open_writer
from estimator.service.io.candump_batch import format_candump_arrays, read_candump_arrays
from estimator.service.io.frames import FrameArrays

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = SHARED / "candump-samples"
ATTRS = ("timestamp", "timestamp_ns", "arbitration_id", "is_extended_id", "is_rx", "is_error_frame",
         "is_remote_frame", "is_fd", "bitrate_switch", "error_state_indicator", "dlc", "channel")
COLS = (("timestamp", "timestamp"), ("ts_ns", "timestamp_ns"), ("arbitration_id", "arbitration_id"),
        ("is_extended", "is_extended_id"), ("is_rx", "is_rx"), ("is_error", "is_error_frame"),
        ("is_remote", "is_remote_frame"), ("is_fd", "is_fd"), ("brs", "bitrate_switch"),
        ("esi", "error_state_indicator"), ("dlc", "dlc"))


def _get(m, attr):
    if attr == "timestamp_ns" and getattr(m, "timestamp_ns", None) is None:
        return round(m.timestamp * 1e9)
    return getattr(m, attr)


def assert_frames_equal(fa: FrameArrays, msgs: list, full_messages: bool = True) -> None:
    """Columns against the messages (exact, incl. float timestamps), then message(i) attribute by attribute."""
    assert len(fa) == len(msgs)
    n = len(msgs)
    for col, attr in COLS:
        want = np.array([_get(m, attr) for m in msgs])
        got = getattr(fa, col)
        assert got.shape == (n,)
        if n:
            bad = np.flatnonzero(got != want)
            assert not len(bad), f"{col} differs at frame {bad[0]}: {got[bad[0]]!r} != {want[bad[0]]!r}"
    assert fa.ts_ns.dtype == np.int64 and fa.timestamp.dtype == np.float64 and fa.data.dtype == np.uint8
    assert fa.channel.dtype == np.int16 and fa.dlc.dtype == np.int64 and fa.length.dtype == np.int64
    assert fa.data.shape == (n, max([8] + [len(m.data) for m in msgs]))
    names = [fa.channels[k] for k in fa.channel]
    assert names == [("" if m.channel is None else str(m.channel)) for m in msgs]
    assert fa.channels == list(dict.fromkeys(names))                 # in order of first appearance
    for i, m in enumerate(msgs):
        d = bytes(m.data)
        assert fa.length[i] == len(d) and fa.data[i, :len(d)].tobytes() == d, i
        assert not fa.data[i, len(d):].any(), i
    if full_messages:
        for i, m in enumerate(msgs):
            g = fa.message(i)
            assert isinstance(g, LogMessage)
            for a in ATTRS:
                x, y = getattr(g, a), getattr(m, a)
                assert x == y and type(x) is type(y), (i, a, x, y)
            assert type(g.data) is bytearray and g.data == m.data


def check_path(path, channel=None, time_mode="auto", caplog=None) -> tuple:
    """read_candump_arrays == list(CandumpReader(...)), stats, channels (key order too) and warnings."""
    path = str(path)
    if caplog is not None:
        caplog.clear()
    r = CandumpReader(path, channel=channel, time_mode=time_mode)
    msgs = list(r)
    want_log = [rec.getMessage() for rec in caplog.records] if caplog is not None else None
    if caplog is not None:
        caplog.clear()
    fa, stats, chans = read_candump_arrays(path, channel=channel, time_mode=time_mode)
    assert_frames_equal(fa, msgs)
    assert list(stats.items()) == list(r.stats.items())
    assert list(chans.items()) == list(r.channels.items())
    if caplog is not None:
        assert [rec.getMessage() for rec in caplog.records] == want_log
    return fa, msgs, r


SAMPLE_FILES = sorted(p.name for p in SAMPLES.iterdir()) if SAMPLES.is_dir() else []


@pytest.mark.skipif(not SAMPLE_FILES, reason=f"shared data {SAMPLES} absent")
@pytest.mark.parametrize("name", SAMPLE_FILES)
def test_shared_samples_equal_reader(name, caplog):
    path = SAMPLES / name
    _, _, r = check_path(path, caplog=caplog)
    for present in r.channels:                        # every channel in the file (dash-l-any: two)
        fa, _, r2 = check_path(path, channel=present, caplog=caplog)
        assert len(fa) == r2.stats["frames"] == r.channels[present]
    check_path(path, channel="nosuch9", caplog=caplog)
    for mode in ("zero", "delta"):
        check_path(path, time_mode=mode, caplog=caplog)


def test_vehicle_sim_log(tmp_path, caplog):
    log = tmp_path / "sim.log"
    exe = ROOT / ".venv" / "bin" / "vehicle-sim"
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "vehicle_sim"]
    subprocess.run(cmd + ["--scenario", "upshift-1-2", "--duration", "1.5", "--log", str(log)], check=True,
                   capture_output=True, timeout=120)
    fa, _, r = check_path(log, caplog=caplog)
    assert len(fa) > 500 and r.stats["garbage"] == 0
    check_path(log, channel="vcan0")
    check_path(log, channel="can7")


# ---- fuzzed logs ------------------------------------------------------------------------------------

def _hex(rng, n, lower=False):
    s = "".join(rng.choice("0123456789ABCDEF") for _ in range(n))
    return s.lower() if lower else s


def _ts(rng):
    k = rng.random()
    if k < 0.5:
        sec = str(rng.randrange(1_600_000_000, 2_000_000_000))
    elif k < 0.7:
        sec = str(rng.randrange(0, 10_000))
    elif k < 0.8:
        sec = f"{rng.randrange(0, 1000):03d}"
    elif k < 0.9:
        sec = str(rng.choice([9_007_199, 9_007_200, 8_388_608, 16_777_215, 16_777_216, 2**31 - 1, 2**31,
                              4_294_967_295, 9_223_372_035]))
    else:
        sec = "0" * rng.randrange(1, 12) + str(rng.randrange(0, 2_000_000_000))
    frac = "".join(rng.choice("0123456789") for _ in range(rng.choice([1, 3, 6, 6, 6, 9, 12])))
    if rng.random() < 0.05:
        frac = rng.choice(["5", "500000", "499999999", "500000000", "999999999", "000000001"])
    return f"{sec}.{frac}"


def _valid_classic(rng):
    ch = rng.choice(["vcan0", "vcan0", "vcan0", "can1", "x", "any-7"])
    ident = _hex(rng, 3) if rng.random() < 0.7 else "%08X" % (rng.randrange(0, 1 << 29) | rng.choice([0, 0x80000000]))
    if rng.random() < 0.1:
        ident = ident.lower()
    data = _hex(rng, 2 * rng.randrange(0, 9), lower=rng.random() < 0.1)
    sfx = rng.choice(["", "", "", " R", " T"])
    return f"({_ts(rng)}) {ch} {ident}#{data}{sfx}"


def _other(rng):
    k = rng.randrange(24)
    ts = _ts(rng)
    if k == 0:
        return f"({ts}) vcan0 {'%08X' % (0x20000000 | rng.randrange(1 << 29))}#{_hex(rng, 16)}"   # error frame
    if k == 1:
        return f"({ts}) vcan0 {_hex(rng, 3)}##{rng.choice('01234567')}{_hex(rng, 2 * rng.choice([0, 3, 8, 12, 64]))}"
    if k == 2:
        return f"({ts}) vcan1 {_hex(rng, rng.choice([3, 8]))}#R{rng.choice(['', '3', '8', '_5'])}"
    if k == 3:
        return f"({ts}) vcan0 {_hex(rng, 3)}#{_hex(rng, 16)}_{rng.choice('9ABCDEF')}"
    if k == 4:
        return f"DROPCOUNT: dropped {rng.randrange(1, 999)} CAN frame{rng.choice(['', 's'])} on 'vcan0' socket (total drops {rng.randrange(9999)})"
    if k == 5:
        return ""
    if k == 6:
        return rng.choice(["   ", "\t", " \x0c ", "\x1c"])
    if k == 7:      # truncated valid line
        s = _valid_classic(rng)
        return s[:rng.randrange(0, len(s))]
    if k == 8:      # random printable garbage
        return "".join(rng.choice("()#.0123456789ABCDEF vcan RT\t_[]-x") for _ in range(rng.randrange(1, 60)))
    if k == 9:      # random byte noise (decoded as the reader decodes: U+FFFD)
        return bytes(rng.randrange(256) for _ in range(rng.randrange(1, 40))).replace(b"\n", b"").replace(b"\r", b"")
    if k == 10:     # screen formats (relative stamps, absolute, none)
        n = rng.randrange(0, 9)
        return f"({rng.randrange(0, 3):03d}.{rng.randrange(10**6):06d})  vcan0  {_hex(rng, 3)}   [{n}]  " + \
            " ".join(_hex(rng, 2) for _ in range(n))
    if k == 11:
        n = rng.randrange(0, 9)
        return f"  vcan0  {_hex(rng, 8)}   [{n}]  " + " ".join(_hex(rng, 2) for _ in range(n))
    if k == 12:
        return f"({ts}) vcan0 {_hex(rng, 3)}#{_hex(rng, 18)}"            # 9 data bytes
    if k == 13:
        return f"({ts}) vcan0 {_hex(rng, 3)}#{_hex(rng, 5)}"             # odd hex
    if k == 14:
        return f"({ts}) vcan0 {_hex(rng, rng.choice([1, 2, 4, 5, 7, 9]))}#{_hex(rng, 4)}"   # ID width
    if k == 15:
        return f"({ts})\tvcan0 {_hex(rng, 3)}#{_hex(rng, 4)}" if rng.random() < 0.5 else \
            f"({ts}) vcan0  {_hex(rng, 3)}#{_hex(rng, 4)}"
    if k == 16:
        return f"({ts}) vcän{rng.randrange(3)} {_hex(rng, 3)}#{_hex(rng, 4)}"   # non-ASCII channel
    if k == 17:
        return f"(\u0661\u0662.\u0663) vcan0 {_hex(rng, 3)}#{_hex(rng, 4)}"     # Unicode digits
    if k == 18:
        return f"({ts}) vcan0 {_hex(rng, 3)}#{_hex(rng, 4)} X"
    if k == 19:
        return f"  {_valid_classic(rng)}"                               # leading blank
    if k == 20:
        return f"{_valid_classic(rng)}  "                               # trailing blanks
    if k == 21:
        return f"({ts}) vc\x1fan0 {_hex(rng, 3)}#{_hex(rng, 4)}"         # \x1f is whitespace to \s
    if k == 22:
        return f"({ts}) v[an0 {_hex(rng, 3)}#{_hex(rng, 4)}"              # '[' in the channel
    return f"({ts}) vcan0 {_hex(rng, 3)}#{_hex(rng, 4)} R R"


def fuzz_log(seed: int, n: int = 1500, p_other: float = 0.3) -> bytes:
    rng = random.Random(seed)
    out = []
    for _ in range(n):
        line = _other(rng) if rng.random() < p_other else _valid_classic(rng)
        if isinstance(line, str):
            line = line.encode("utf-8")
        out.append(line + rng.choice([b"\n"] * 8 + [b"\r\n", b"\r"]))
    raw = b"".join(out)
    if seed % 2:
        raw = raw.rstrip(b"\r\n")          # no final newline
    if seed % 3 == 0:
        raw = b"\xef\xbb\xbf" + raw         # BOM
    return raw


@pytest.mark.parametrize("seed", range(8))
def test_fuzzed_logs(tmp_path, seed, caplog):
    p = tmp_path / f"fuzz{seed}.log"
    p.write_bytes(fuzz_log(seed, p_other=[0.3, 0.05, 0.9, 0.5][seed % 4]))
    fa, _, r = check_path(p, caplog=caplog)
    assert r.stats["garbage"] > 0 and len(fa) > 100
    check_path(p, channel="can1", caplog=caplog)
    check_path(p, channel="nosuch", caplog=caplog)
    check_path(p, time_mode="delta")


@pytest.mark.parametrize("text", [
    b"", b"\n", b"\r\n\r\n", b"\r", b"(1.5) vcan0 123#11", b"(1.5) vcan0 123#11\r", b"(1.5) vcan0 123#11\r\n",
    b"(1797140510.945989) vcan0 0A0#0000000000000000\n" * 3 + b"(1797140510.945989) vcan0 0A0#00",
    b"(0.1) a 000#\n(0.2) a 1FFFFFFF#\n(0.3) a 9FFFFFFF#0102 T\n(0.4) a 20000001#\n",
    b"(000.100000) vcan0 123 [1] 01\n(000.050000) vcan0 123 [1] 02\n(1.0) vcan0 124#03\n",
    b"\xff\xfe(1.0) vcan0 123#01\n(1.0) vcan0 123#01\n\xe2\x82\n(2.0) vcan0 123#02\n",
])
def test_edge_files(tmp_path, text, caplog):
    p = tmp_path / "edge.log"
    p.write_bytes(text)
    check_path(p, caplog=caplog)
    check_path(p, channel="vcan0", caplog=caplog)


def test_control_characters_where_the_regex_has_none(tmp_path, caplog):
    """Every ASCII control character (and a few others) at each place of a log line: taken, or left to
    the reader's own code, exactly as the reader's regex does (\\s also matches \\x1c-\\x1f there)."""
    chars = [bytes([c]) for c in range(32) if c not in (10, 13)] + [b" ", b"\x7f", b"\xc2\x85", b"\xc2\xa0", b"#", b"("]
    forms = [b"(1.0) vcan0 123#01%s\n", b"(1.0) vc%san0 123#01\n", b"(1.0)%svcan0 123#01\n", b"(1.0) vcan0 123#01 R%s\n",
             b"(1.0) vcan0%s123#01\n", b"(1.%s0) vcan0 123#01\n", b"(1.0) vcan0 12%s3#01\n", b"(1.0) vcan0 123#0%s1\n",
             b"%s(1.0) vcan0 123#01\n", b"(1.0) vcan0 123#01 %s\n"]
    p = tmp_path / "ctl.log"
    p.write_bytes(b"".join(f % c for c in chars for f in forms) + b"(2.0) vcan0 123#02\n")
    fa, _, r = check_path(p, caplog=caplog)
    assert 0 < len(fa) < len(chars) * len(forms) and r.stats["garbage"] > 0


def test_timestamps_exact_division(tmp_path):
    """float timestamps == Python's int / int (correctly rounded), also beyond 2**53 ns and at ties."""
    rng = random.Random(5)
    ns = [rng.randrange(0, 2**63 - 10**10) for _ in range(3000)] + [rng.randrange(0, 2**54) for _ in range(1000)]
    ns += [2**53 - 1, 2**53, 2**53 + 1, 9_223_372_035_999_999_999]
    # quotients at/near the midpoint between two doubles: (k + 1/2) * ulp * 1e9 when that is an integer
    for sec in (2**23, 2**30 + 7, 1_797_140_510, 2**33 - 1):
        s = 53 - len(bin(sec)) + 2
        for j in range(1, 50):
            num = (sec << s) + j * 1024 + 512           # tie at 2**-s-grid: fns = (num - sec*2**s) * 1e9 / 2**s
            fns = ((num - (sec << s)) * 10**9) >> s
            ns += [sec * 10**9 + fns + d for d in (-1, 0, 1)]
    lines = "".join(f"({n // 10**9}.{n % 10**9:09d}) vcan0 123#\n" for n in ns)
    p = tmp_path / "ts.log"
    p.write_text(lines)
    fa, _, _ = read_candump_arrays(p)
    assert fa.ts_ns.tolist() == ns
    want = np.array([n / 10**9 for n in ns])
    assert np.array_equal(fa.timestamp, want)


def test_seconds_beyond_int64_ns(tmp_path):
    p = tmp_path / "big.log"
    p.write_text("(1.0) vcan0 123#01\n(99999999999999.0) vcan0 123#01\n")
    assert len(list(CandumpReader(str(p)))) == 2
    with pytest.raises(ValueError, match="int64"):
        read_candump_arrays(p)


def test_sources_path_binary_text(tmp_path):
    raw = fuzz_log(11, n=400)
    p = tmp_path / "f.log"
    p.write_bytes(raw)
    ref = list(CandumpReader(str(p)))
    for src in (p, str(p)):
        assert_frames_equal(read_candump_arrays(src)[0], ref)
    with open(p, "rb") as f:
        fa, stats, _ = read_candump_arrays(f)
    assert_frames_equal(fa, ref)
    with open(p, "r", encoding="utf-8", errors="replace") as f:
        fa2, stats2, _ = read_candump_arrays(f)
    assert_frames_equal(fa2, ref)
    assert stats == stats2
    with pytest.raises(ValueError):
        read_candump_arrays(p, time_mode="bogus")
    from estimator.service.io import LogError
    with pytest.raises(LogError, match="cannot open log"):
        read_candump_arrays(tmp_path / "missing.log")


def test_open_log_arrays_candump_and_gzip(tmp_path):
    import gzip
    raw = fuzz_log(6, n=600)
    for name, write in (("f.log", lambda p: p.write_bytes(raw)),
                        ("f.log.gz", lambda p: p.write_bytes(gzip.compress(raw)))):
        p = tmp_path / name
        write(p)
        for ch in (None, "can1"):
            src = open_log(p, channel=ch)
            ref = list(src)
            fa, stats, chans = open_log_arrays(p, channel=ch)
            assert_frames_equal(fa, ref)
            assert list(stats.items()) == list(src.stats.items())
            assert list(chans.items()) == list(src.channels.items())


def test_concat_and_messages(tmp_path):
    a = tmp_path / "a.log"
    b = tmp_path / "b.log"
    a.write_bytes(fuzz_log(2, n=300))
    b.write_text("(5.0) zz9 123#0102\n(6.0) vcan0 7FF##1" + "00" * 64 + "\n")
    fa, fb = read_candump_arrays(a)[0], read_candump_arrays(b)[0]
    both = FrameArrays.concat([fa, fb])
    ref = list(CandumpReader(str(a))) + list(CandumpReader(str(b)))
    assert_frames_equal(both, ref)
    assert both.data.shape[1] == 64
    assert_frames_equal(FrameArrays.from_messages(ref), ref)
    assert_frames_equal(FrameArrays.concat([]), [])
    assert len(FrameArrays.from_messages([])) == 0


# ---- writer -----------------------------------------------------------------------------------------

def _writer_bytes(ts, arb, ext, data, length, channel):
    buf = io.StringIO()
    w = CandumpWriter(buf, channel="vcan0")
    for t, a, e, d, n in zip(ts, arb, ext, data, length):
        w.write(can.Message(timestamp=float(t), arbitration_id=int(a), data=bytes(d[:n]), is_extended_id=bool(e),
                            channel=channel))
    return buf.getvalue().encode("ascii")


@pytest.mark.parametrize("seed", range(3))
def test_format_equals_writer(seed):
    rng = np.random.default_rng(seed)
    n = 3000
    small = rng.uniform(0, 1000, n)
    epoch = 1_797_140_510 + rng.uniform(0, 86400, n)
    near = np.round(rng.uniform(0, 2e9, n) * 1e6) / 1e6 + rng.choice([-5e-7, 5e-7, 4.999e-7, 5.001e-7, 0.0], n)
    ns_edge = (rng.integers(0, 2**62, n) // 1000 * 1000 + 500) / 1e9          # ns exactly at .5 µs
    tiny = rng.choice([0.0, 5e-7, 4.99e-7, 1e-9, 1.5e-9, 2.5e-9, 0.5e-9], n)
    neg = -rng.uniform(0, 3, n)
    ts = np.concatenate([small, epoch, near, ns_edge, tiny, neg])
    m = len(ts)
    ext = rng.random(m) < 0.4
    arb = np.where(ext, rng.integers(0, 1 << 29, m), rng.integers(0, 1 << 11, m))
    arb[::17] = rng.integers(0, 1 << 31, len(arb[::17]))               # bits beyond the ID are masked
    length = rng.integers(0, 9, m)
    data = rng.integers(0, 256, (m, 8)).astype(np.uint8)
    for ch in ("vcan0", "can1", ""):
        got = format_candump_arrays(ts, arb, ext, data, length, ch)
        assert got == _writer_bytes(ts, arb, ext, data, length, ch)
    assert format_candump_arrays(ts[:0], arb[:0], ext[:0], data[:0], length[:0], "x") == b""


def test_format_round_trips_reader(tmp_path):
    src = tmp_path / "in.log"
    src.write_bytes(b"".join(ln for ln in fuzz_log(4, 600, 0.0).splitlines(keepends=True)
                             if b" T" not in ln and b" R" not in ln and b"\r" not in ln and ln.endswith(b"\n")))
    fa, _, _ = read_candump_arrays(src, channel="vcan0")
    out = format_candump_arrays(fa.timestamp, fa.arbitration_id, fa.is_extended, fa.data, fa.length, "vcan0")
    msgs = list(CandumpReader(str(src), channel="vcan0"))
    buf = io.StringIO()
    w = CandumpWriter(buf)
    for m in msgs:
        w.write(can.Message(timestamp=m.timestamp, arbitration_id=m.arbitration_id, data=m.data,
                            is_extended_id=m.is_extended_id, channel="vcan0"))
    assert out.decode() == buf.getvalue()


# ---- python-can formats -----------------------------------------------------------------------------

@pytest.mark.parametrize("ext", ["asc", "blf", "trc", "csv"])
def test_from_messages_python_can_formats(tmp_path, ext):
    msgs = [can.Message(timestamp=1797140510.0 + k * 0.0013, arbitration_id=(0x100 + k) if k % 3 else 0x1ABCDE0 + k,
                        is_extended_id=not k % 3, data=bytes(range(k % 9)), channel=k % 2, is_rx=bool(k % 5))
            for k in range(200)]
    msgs.append(can.Message(timestamp=1797140511.0, arbitration_id=0x123, is_fd=True, bitrate_switch=True,
                            data=bytes(range(12)), channel=0))
    if ext in ("csv", "trc"):
        msgs = [m for m in msgs if not m.is_fd]
    out = tmp_path / f"x.{ext}"
    with open_writer(out) as w:
        for m in msgs:
            w.write(m)
    want = "1" if ext != "csv" else "nosuch"          # python-can's csv keeps no channel
    src = open_log(out, channel=want)
    ref = list(src)
    assert len(ref) == (0 if ext == "csv" else len([m for m in msgs if m.channel == 1]))
    fa, stats, chans = open_log_arrays(out, channel=want)
    assert stats == src.stats and chans == src.channels
    assert_frames_equal(fa, ref, full_messages=False)
    ref = list(open_log(out))
    assert len(ref) == len(msgs)
    fa = FrameArrays.from_messages(open_log(out))
    assert_frames_equal(fa, ref, full_messages=False)
    for i, m in enumerate(ref):
        g = fa.message(i)
        for a in ATTRS:
            if a == "timestamp_ns":
                assert g.timestamp_ns == round(m.timestamp * 1e9)
            elif a == "channel":
                assert g.channel == ("" if m.channel is None else str(m.channel))
            else:
                assert getattr(g, a) == getattr(m, a), (i, a)
        assert bytes(g.data) == bytes(m.data)


# ---- without numba ----------------------------------------------------------------------------------

_NO_NUMBA_CHECK = r"""
import sys
sys.path.insert(0, sys.argv[1])
import test_io_batch as t
from estimator.compiled._jit import HAVE_NUMBA
assert not HAVE_NUMBA
for p in sys.argv[2:]:
    t.check_path(p)
    t.check_path(p, channel="can1")
t.test_format_equals_writer(1)
print("OK")
"""


def test_without_numba(tmp_path):
    paths = []
    for seed in (0, 3):
        p = tmp_path / f"f{seed}.log"
        p.write_bytes(fuzz_log(seed, n=500))
        paths.append(str(p))
    env = dict(os.environ, CTE_NO_NUMBA="1")
    r = subprocess.run([sys.executable, "-c", _NO_NUMBA_CHECK, str(Path(__file__).parent)] + paths,
                       check=False, env=env, capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert r.returncode == 0 and r.stdout.strip().endswith("OK"), r.stderr[-3000:]


def test_numba_path_used():
    if not HAVE_NUMBA:
        pytest.skip("numba not installed (extra accel)")
    from estimator.service.io import candump_batch
    assert hasattr(candump_batch._scan, "signatures")
