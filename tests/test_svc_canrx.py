"""The raw CAN socket reader's parsing on real kernel sockets of this host (no SocketCAN here: an AF_UNIX
socketpair carries can_frame bytes with the kernel's SO_TIMESTAMPNS stamp; a loopback UDP socket with a
tiny receive buffer makes the kernel drop and report SO_RXQ_OVFL), the shedding rule and the backlog
meter. The CAN socket
itself (filters, error frames, vcan0) runs in the VM: tests/socketcan/test_socketcan_shedding.py."""
from __future__ import annotations

import socket
import struct
import time
from collections import Counter

import can
import pytest

from estimator.service import canrx
from estimator.service.canrx import RawCanBus, pack_filters, pack_frame, parse_ancillary, parse_frame
from estimator.service.shedding import BacklogMeter, shed


def frame(can_id: int, data: bytes, flags: int = 0) -> bytes:
    return struct.pack("=IB3x8s", can_id | flags, len(data), data)


@pytest.fixture
def pair():
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    bus = RawCanBus("pair0", sock=b)
    yield a, bus
    bus.shutdown()
    a.close()


def test_frames_and_kernel_receive_stamps_through_a_socketpair(pair):
    a, bus = pair
    t0 = time.time()
    a.send(frame(0x123, b"\x01\x02\x03"))
    a.send(frame(0x1234567, bytes(range(8)), canrx.CAN_EFF_FLAG))
    a.send(frame(0x100, b"", canrx.CAN_RTR_FLAG))
    a.send(frame(0x4, bytes(8), canrx.CAN_ERR_FLAG | canrx.CAN_EFF_FLAG))
    a.send(struct.pack("=IBB2x64s", 0x321, 12, canrx.CANFD_BRS, bytes(range(12))))
    a.send(b"\x00" * 5)                                  # neither a can_frame nor a canfd_frame
    got = [bus.recv(0.5) for _ in range(5)]
    t1 = time.time()
    assert all(t0 <= m.timestamp <= t1 for m in got)     # the kernel's CLOCK_REALTIME stamp
    assert [m.timestamp for m in got] == sorted(m.timestamp for m in got)
    std, ext, rtr, err, fd = got
    assert (std.arbitration_id, std.is_extended_id, bytes(std.data), std.dlc, std.channel) == \
        (0x123, False, b"\x01\x02\x03", 3, "pair0")
    assert (ext.arbitration_id, ext.is_extended_id, bytes(ext.data)) == (0x1234567, True, bytes(range(8)))
    assert rtr.is_remote_frame and not rtr.is_error_frame and rtr.arbitration_id == 0x100
    assert err.is_error_frame and err.arbitration_id == 0x4
    assert fd.is_fd and fd.bitrate_switch and bytes(fd.data) == bytes(range(12)) and fd.dlc == 12
    assert bus.recv(0) is None and bus.malformed == 1
    assert bus.overflows == 0


def test_recv_times_out_and_never_blocks_at_zero(pair):
    _a, bus = pair
    t = time.monotonic()
    assert bus.recv(0) is None
    assert bus.recv(0.05) is None
    assert 0.04 <= time.monotonic() - t < 1.0


def test_send_packs_can_frames(pair):
    a, bus = pair
    bus.send(can.Message(arbitration_id=0x310, data=b"\xAA\xBB", is_extended_id=False))
    bus.send(can.Message(arbitration_id=0x18FF0001, data=bytes(8), is_extended_id=True))
    raw = a.recv(100), a.recv(100)
    assert raw[0] == frame(0x310, b"\xAA\xBB")
    assert struct.unpack_from("=I", raw[1])[0] == 0x18FF0001 | canrx.CAN_EFF_FLAG
    m = parse_frame(pack_frame(can.Message(arbitration_id=0x7FF, data=b"\x01", is_extended_id=False)), 1.0)
    assert (m.arbitration_id, bytes(m.data), m.timestamp) == (0x7FF, b"\x01", 1.0)


def test_kernel_overflow_count_from_a_full_receive_queue():
    """A real kernel drop count (a loopback UDP socket drops at a full queue like a CAN_RAW one): it comes
    with the next datagram queued after the drops (SO_RXQ_OVFL), or is read from the socket when the
    queue is found empty (SO_MEMINFO); counted once either way."""
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    bus = RawCanBus("udp", sock=rx)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def burst(n, tag=0):
        for i in range(n):
            tx.sendto(frame(0x100, bytes([tag, i & 0xFF])), rx.getsockname())
    try:
        burst(300)
        queued = []
        while len(queued) < 5:                   # read part of the queue: nothing is known yet
            queued.append(bus.recv(0))
        assert bus.overflows == 0
        rest = []
        while (m := bus.recv(0)) is not None:    # ... the queue ran empty: counted from the socket
            rest.append(m)
        read = len(queued) + len(rest)
        assert 0 < read < 100 and bus.overflows == 300 - read
        burst(300, tag=1)
        while len(queued) < read + 5:
            queued.append(bus.recv(0))
        burst(1, tag=2)                          # queued after the second burst's drops: carries them
        while (m := bus.recv(0)) is not None:
            queued.append(m)
            if bytes(m.data[:1]) == b"\x02":
                carried = bus.overflows
        assert carried == bus.overflows == 601 - len(queued) - len(rest) > 400    # once, exactly
    finally:
        bus.shutdown()
        tx.close()


def test_ancillary_parsing_and_counter_wrap():
    ts = canrx.TIMESPEC.pack(1_800_000_000, 250_000_000)
    assert parse_ancillary([(socket.SOL_SOCKET, canrx.SO_TIMESTAMPNS, ts)]) == (1_800_000_000.25, None)
    assert parse_ancillary([(socket.SOL_SOCKET, canrx.SO_RXQ_OVFL, struct.pack("=I", 7)),
                            (socket.SOL_SOCKET, canrx.SO_TIMESTAMPNS, ts)]) == (1_800_000_000.25, 7)
    assert parse_ancillary([(socket.SOL_SOCKET + 1, canrx.SO_RXQ_OVFL, struct.pack("=I", 7))]) == (None, None)

    class Sock:      # recvmsg replaying drop counters across the u32 wrap; a real fd for poll()
        def __init__(self):
            self.real = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.counts = [0x7FFFFFF0, 0xFFFFFF00, 0xFFFFFFFF, 2, 1]    # 1: from a frame queued earlier

        def recvmsg(self, *_):
            return frame(0x100, b"\x01"), [(socket.SOL_SOCKET, canrx.SO_RXQ_OVFL,
                                            struct.pack("=I", self.counts.pop(0)))], 0, None

        def __getattr__(self, name):
            return getattr(self.real, name)

    bus = RawCanBus("fake", sock=Sock())
    seen = [(bus.recv(0), bus.overflows)[1] for _ in range(5)]
    assert seen == [0x7FFFFFF0, 0xFFFFFF00, 0xFFFFFFFF, 0xFFFFFFFF + 3, 0xFFFFFFFF + 3]
    bus.shutdown()


def test_filter_packing_as_the_kernel_reads_it():
    assert pack_filters(None) == struct.pack("=II", 0, 0)
    got = struct.unpack("=4I", pack_filters([{"can_id": 0x100, "can_mask": 0x7FF, "extended": False},
                                             {"can_id": 0x18FF0001, "can_mask": 0x1FFFFFFF, "extended": True}]))
    assert got == (0x100, 0x7FF | canrx.CAN_EFF_FLAG, 0x18FF0001 | canrx.CAN_EFF_FLAG,
                   0x1FFFFFFF | canrx.CAN_EFF_FLAG)


def test_rx_buffer_holds_the_configured_seconds_of_traffic():
    assert canrx.rx_buffer_bytes(400.0) == 400 * canrx.RX_BUFFER_SECONDS * canrx.FRAME_TRUESIZE
    assert canrx.rx_buffer_bytes(400.0, seconds=0.5) == 200 * canrx.FRAME_TRUESIZE


# ------------------------------------------------------------------------------------------- shedding
def msg(aid, t, ext=False, err=False, rtr=False):
    return can.Message(timestamp=t, arbitration_id=aid, is_extended_id=ext, is_error_frame=err,
                       is_remote_frame=rtr, data=b"" if rtr else bytes([int(t * 100) & 0xFF]))


def test_shed_keeps_the_newest_frame_of_each_input_in_order():
    inputs = {(0x100, False), (0x110, False), (0x120, False)}
    frames = [msg(0x100, 0.00), msg(0x110, 0.001), msg(0x100, 0.01), msg(0x7A0, 0.011),
              msg(0x5, 0.012, ext=True, err=True), msg(0x110, 0.013), msg(0x100, 0.02, rtr=True),
              msg(0x100, 0.021, ext=True), msg(0x100, 0.03)]
    res = shed(frames, inputs)
    assert [(m.arbitration_id, m.timestamp) for m in res.kept] == [(0x5, 0.012), (0x110, 0.013), (0x100, 0.03)]
    assert res.lost == Counter({(0x100, False): 2, (0x110, False): 1})
    assert res.other == 3                       # 0x7A0, the remote frame, the 29-bit 0x100
    assert len(res.kept) + sum(res.lost.values()) + res.other == len(frames)
    only = [msg(0x120, 0.5)]
    assert shed(only, inputs) == (only, Counter(), 0)


def test_backlog_meter_reads_queue_delay_on_any_clock_base():
    m = BacklogMeter(creep=1e-3)
    base = 5000.0                                # stamps on another clock: only differences count
    assert m.lag(base + 0.0, 10.0) == 0.0
    assert m.lag(base + 0.01, 10.012) == pytest.approx(0.002, abs=2e-5)    # floor creeps 1e-3 s/s
    assert m.lag(base + 0.02, 10.5) == pytest.approx(0.48, abs=1e-3)      # waited in the queue
    assert m.lag(base + 0.51, 10.51) == 0.0                                # fresh again
    # a stamp clock 500 ppm slower than monotonic: never reads as lag (the floor creeps 1 ms/s)
    lags = [m.lag(base + 0.51 + k * (1 - 5e-4), 10.51 + k) for k in range(1, 600)]
    assert max(lags) < 1e-3
    assert m.ahead(base + 600 + 3600.0, 10.51 + 600) > 3599                # a forward clock jump
    m.reset()
    assert m.ahead(base, 0.0) == 0.0


def test_backlog_meter_with_a_known_clock_offset_measures_an_early_backlog():
    m = BacklogMeter()
    m.reset(floor=10.0 - 5000.0, mono=10.0)      # stamps on a clock 4990 s ahead of monotonic
    assert m.lag(5000.0 + 0.5, 11.7) == pytest.approx(1.2, abs=2e-3)   # the very first frame, 1.2 s late
    assert m.lag(5000.0 + 1.69, 11.7) == pytest.approx(0.01, abs=2e-3)


# ------------------------------------------------------------ gaps we caused ourselves (Pipeline.note_lost)
@pytest.fixture
def stage():
    from dbc.codec import Codec
    from estimator.kernel.inputs import InputStage
    from estimator.service.signal_map import load_signal_map

    return InputStage(Codec(), load_signal_map(), timeout_factor=100.0, max_delta=3)


def _payload(codec, aid, counter):
    spec = codec.message(aid)
    mid = {s.name: round((s.lo + s.hi) / 2 / s.scale) * s.scale for s in spec.signals
           if s.name in spec.payload_signals}
    return codec.encode(aid, mid, counter)


def _feed(stage, counters, t0=0.0, aid=0x100):
    from dbc.codec import Codec

    codec = Codec()
    out = []
    for i, c in enumerate(counters):
        stage.on_frame(aid, _payload(codec, aid, c % 16), t0 + i * 0.01)
        out.append(stage.last_verdict)
    return out


def test_a_gap_we_announced_is_no_sender_error_a_larger_one_is(stage):
    _feed(stage, [0, 1, 2])
    stage.note_lost(3, 0x100)                   # we dropped counters 3, 4, 5
    assert _feed(stage, [6, 7], t0=0.03) == ["ok", "ok"]
    stage.note_lost(2, 0x100)                   # we dropped 8, 9; the sender also skipped 10
    assert _feed(stage, [11], t0=0.05) == ["counter_skipped"]
    assert stage.e2e_errors == 1 and stage.counts()["frames_lost"] == 1
    stage.note_lost(1, 0x100)                   # we dropped 12, and the sender repeats it: still caught
    assert _feed(stage, [12, 13], t0=0.06) == ["counter_repeated", "ok"]


def test_unknown_or_wrapping_losses_resynchronise(stage):
    assert _feed(stage, [0, 1, 2]) == ["ok"] * 3 and _feed(stage, [5, 6], aid=0x110) == ["ok"] * 2
    stage.note_lost(40)                         # kernel overflow: which messages is unknown
    assert _feed(stage, [9], t0=0.03) == ["ok"] and _feed(stage, [13], t0=0.03, aid=0x110) == ["ok"]
    stage.note_lost(15, 0x100)                  # 15 of a mod-16 counter: cannot tell from a repeat
    assert _feed(stage, [(9 + 15 + 1) % 16], t0=0.2) == ["ok"]
    assert stage.e2e_errors == 0
    assert _feed(stage, [11], t0=0.21) == ["counter_skipped"]   # checking goes on afterwards
    assert _feed(stage, [1], t0=0.04, aid=0x110) == ["counter_sequence"]      # and on the other message
