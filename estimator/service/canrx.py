"""Our SocketCAN bus for interface `socketcan`: a python-can bus (`can.BusABC`) on a raw CAN socket that
also counts the frames the kernel dropped because the socket's receive queue was full.

Why not python-can's SocketcanBus: its reader (4.6.1) accepts exactly one ancillary message, the receive
stamp, so SO_RXQ_OVFL cannot be enabled on its socket; and the interface's sysfs rx_dropped never sees a
per-socket drop. Other interfaces keep python-can's buses (estimator.service.daemon.open_bus).

The socket (AF_CAN, SOCK_RAW, CAN_RAW), per the kernel's SocketCAN documentation and socket(7):

- CAN_RAW_FILTER: the daemon's input IDs, filtered in the kernel (`struct can_filter {u32 can_id; u32
  can_mask}`; with an "extended" key CAN_EFF_FLAG joins the mask, as python-can does, so a 29-bit frame
  never matches an 11-bit ID of the same number). Remote frames on those IDs still pass (they are counted).
- CAN_RAW_ERR_FILTER: every error class (error frames are counted, as with python-can's bus).
- SO_TIMESTAMPNS: the kernel's receive stamp (CLOCK_REALTIME, the platform's `struct timespec`) with every
  frame: the pipeline's time base.
- SO_RXQ_OVFL: with every frame, the socket's drop counter as it was when that frame was queued (u32,
  cumulative since the socket was created, wrapping at 2^32; the kernel leaves the message out while it is
  0). A rise between two frames = that many frames lost just before the second one: `overflows`.
  Frames lost after the last one queued would only show with a later frame: when the queue runs empty
  `recv` also reads the counter itself (SO_MEMINFO), so nothing lost waits for traffic to be counted.
- SO_RCVBUF: at least `rcvbuf` bytes of queue (the kernel doubles the value asked for and caps it at
  net.core.rmem_max; never made smaller than the system default). `rx_buffer_bytes` sizes it from the
  configured input rates.
- CAN_RAW_FD_FRAMES with fd=True.

Frames: `struct can_frame` (16 bytes: u32 can_id with the EFF/RTR/ERR flags, u8 len, 3 bytes, 8 data) and
`struct canfd_frame` (72 bytes: u32 can_id, u8 len, u8 flags, 2 bytes, 64 data).

The socket is non-blocking: after a frame `recv` tries the next read at once (a backlog costs one syscall
per frame), on an empty queue it waits with poll(2) (an idle bus: one syscall per receive timeout); `send` waits for writability up to its timeout (ENOBUFS and other errors raise
`can.CanOperationError` with the errno, as python-can's bus does).
"""
from __future__ import annotations

import errno
import logging
import math
import select
import socket
import struct
import time

import can

log = logging.getLogger("estimator.canrx")

# Linux asm-generic values (x86, arm, arm64, riscv); the socket module lacks these names
SO_TIMESTAMPNS = 35           # SO_TIMESTAMPNS_OLD: struct timespec of the platform's `long`
SO_RXQ_OVFL = 40
SO_MEMINFO = 55               # u32 sk_meminfo[]: index 8 = the socket's drop counter (Linux >= 4.12)
SK_MEMINFO_DROPS = 8
CAN_RAW_ERR_FILTER = 2
CAN_EFF_FLAG, CAN_RTR_FLAG, CAN_ERR_FLAG = 0x80000000, 0x40000000, 0x20000000
CAN_SFF_MASK, CAN_EFF_MASK, CAN_ERR_MASK = 0x7FF, 0x1FFFFFFF, 0x1FFFFFFF
CANFD_BRS, CANFD_ESI, CANFD_FDF = 0x01, 0x02, 0x04
CAN_MTU, CANFD_MTU = 16, 72

CAN_FRAME = struct.Struct("=IB3x8s")
CANFD_FRAME = struct.Struct("=IBB2x64s")
TIMESPEC = struct.Struct("@ll")
DROPCOUNT = struct.Struct("=I")
ANC_SIZE = socket.CMSG_SPACE(TIMESPEC.size) + socket.CMSG_SPACE(DROPCOUNT.size)

FRAME_TRUESIZE = 1024         # bytes of receive-queue accounting per queued frame (skb truesize, measured
                              # ~850 on Linux 6.1 x86-64: docs/deploy.md), rounded up
RX_BUFFER_SECONDS = 2.0       # queue sized to hold this long of the input traffic


def rx_buffer_bytes(frames_per_s: float, seconds: float = RX_BUFFER_SECONDS) -> int:
    """Receive-queue bytes (sk_rcvbuf) that hold `seconds` of `frames_per_s` frames."""
    return int(frames_per_s * seconds * FRAME_TRUESIZE)


def pack_filters(filters) -> bytes:
    """python-can style filter dicts -> the `struct can_filter` array of CAN_RAW_FILTER (None: all frames)."""
    out = []
    for f in filters or [{"can_id": 0, "can_mask": 0}]:
        cid, mask = f["can_id"], f["can_mask"]
        if "extended" in f:
            mask |= CAN_EFF_FLAG
            if f["extended"]:
                cid |= CAN_EFF_FLAG
        out.append(struct.pack("=II", cid & 0xFFFFFFFF, mask & 0xFFFFFFFF))
    return b"".join(out)


def parse_ancillary(ancdata) -> tuple[float | None, int | None]:
    """(receive stamp in s, socket drop counter) from recvmsg's ancillary data; None = not present."""
    stamp = drops = None
    for level, kind, data in ancdata:
        if level != socket.SOL_SOCKET:
            continue
        if kind == SO_TIMESTAMPNS and len(data) >= TIMESPEC.size:
            sec, nsec = TIMESPEC.unpack_from(data)
            stamp = sec + nsec * 1e-9
        elif kind == SO_RXQ_OVFL and len(data) >= DROPCOUNT.size:
            drops = DROPCOUNT.unpack_from(data)[0]
    return stamp, drops


def parse_frame(raw: bytes, timestamp: float, channel=None) -> can.Message | None:
    """A can_frame / canfd_frame as python-can's Message (None: not a frame of either size)."""
    if len(raw) == CAN_MTU:
        can_id, length, data = CAN_FRAME.unpack(raw)
        flags, fd = 0, False
    elif len(raw) == CANFD_MTU:
        can_id, length, flags, data = CANFD_FRAME.unpack(raw)
        fd = True
    else:
        return None
    ext = bool(can_id & CAN_EFF_FLAG)
    return can.Message(timestamp=timestamp, arbitration_id=can_id & (CAN_EFF_MASK if ext else CAN_SFF_MASK),
                       is_extended_id=ext, is_remote_frame=bool(can_id & CAN_RTR_FLAG),
                       is_error_frame=bool(can_id & CAN_ERR_FLAG), is_fd=fd,
                       bitrate_switch=bool(flags & CANFD_BRS), error_state_indicator=bool(flags & CANFD_ESI),
                       dlc=length, data=data[:length], channel=channel, is_rx=True)


def pack_frame(msg: can.Message) -> bytes:
    can_id = msg.arbitration_id | (CAN_EFF_FLAG if msg.is_extended_id else 0)
    if msg.is_remote_frame:
        can_id |= CAN_RTR_FLAG
    if msg.is_error_frame:
        can_id |= CAN_ERR_FLAG
    data = bytes(msg.data)
    if msg.is_fd:
        flags = CANFD_FDF | (CANFD_BRS if msg.bitrate_switch else 0) | (CANFD_ESI if msg.error_state_indicator else 0)
        return CANFD_FRAME.pack(can_id, len(data), flags, data)
    return CAN_FRAME.pack(can_id, msg.dlc if msg.is_remote_frame else len(data), data)


class RawCanBus(can.BusABC):
    """python-can bus on a CAN_RAW socket with the kernel's receive stamp and overflow count.

    `overflows`: frames the kernel dropped at this socket (receive queue full) up to the last frame that
    `recv` returned (cumulative since open). `rcvbuf`: the receive queue's size in bytes as the kernel set it.
    `sock`: an already-opened socket to use instead (tests: one end of a socketpair); CAN options are then
    not set."""

    def __init__(self, channel: str, can_filters=None, *, fd: bool = False, rcvbuf: int = 0,
                 receive_own_messages: bool = False, sock: socket.socket | None = None, **kwargs):
        self.channel = channel
        self.channel_info = f"raw CAN socket on {channel}"
        self._can_protocol = can.CanProtocol.CAN_FD if fd else can.CanProtocol.CAN_20
        self._is_filtered = False
        self._can_options = sock is None
        self.overflows = 0
        self.stamp_clock = "realtime"     # SO_TIMESTAMPNS: the kernel's CLOCK_REALTIME receive time
        self._drops_raw = 0
        self._meminfo = True
        self._reading = True              # whether the last receive read a frame (try before polling)
        self.malformed = 0
        if sock is None:
            sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
            try:
                sock.setsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_RECV_OWN_MSGS, int(receive_own_messages))
                sock.setsockopt(socket.SOL_CAN_RAW, CAN_RAW_ERR_FILTER, struct.pack("=I", CAN_ERR_MASK))
                if fd:
                    sock.setsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_FD_FRAMES, 1)
                sock.setsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_FILTER, pack_filters(can_filters))
            except OSError:
                sock.close()
                raise
        self._sock = sock
        try:
            sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
            sock.setsockopt(socket.SOL_SOCKET, SO_RXQ_OVFL, 1)
            cur = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
            if rcvbuf > cur:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, (rcvbuf + 1) // 2)
            self.rcvbuf = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
            if self._can_options:
                sock.bind((channel,))
            sock.setblocking(False)
        except OSError:
            sock.close()
            raise
        self._poll = select.poll()
        self._poll.register(sock.fileno(), select.POLLIN)
        self._mtu = CANFD_MTU if fd else CAN_MTU
        if rcvbuf and self.rcvbuf < rcvbuf:
            log.warning("%s: receive queue %d bytes, wanted %d (raise net.core.rmem_max: docs/deploy.md)",
                        channel, self.rcvbuf, rcvbuf)
        super().__init__(channel=channel, can_filters=can_filters, **kwargs)

    def fileno(self) -> int:
        return self._sock.fileno()

    def _apply_filters(self, filters) -> None:
        if not self._can_options:
            self._is_filtered = False
            return
        try:
            self._sock.setsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_FILTER, pack_filters(filters))
            self._is_filtered = True
        except OSError as e:
            log.warning("kernel receive filter not set (%s): filtering in the process", e)
            self._is_filtered = False

    def _read(self):
        raw, anc, _flags, _addr = self._sock.recvmsg(CANFD_MTU, ANC_SIZE)
        stamp, drops = parse_ancillary(anc)
        if drops is not None:
            self._drops_at(drops)
        self._reading = True
        msg = parse_frame(raw, time.time() if stamp is None else stamp, self.channel)
        if msg is None:
            self.malformed += 1
        return msg

    def _drops_at(self, drops: int) -> None:
        """The socket's drop counter (u32, cumulative) was `drops`: add what is new (an older value, from a
        frame queued before drops we already counted, is ignored)."""
        d = (drops - self._drops_raw) & 0xFFFFFFFF
        if 0 < d < 0x80000000:
            self.overflows += d
            self._drops_raw = drops

    def _emptied(self) -> None:
        """The queue just ran empty: frames lost since the last one queued are counted now (SO_MEMINFO).
        Exact: the kernel drops only at a full queue, so new drops need new frames read before them."""
        self._reading = False
        if self._meminfo:
            try:
                info = self._sock.getsockopt(socket.SOL_SOCKET, SO_MEMINFO, 4 * (SK_MEMINFO_DROPS + 1))
                self._drops_at(struct.unpack_from(f"={SK_MEMINFO_DROPS + 1}I", info)[SK_MEMINFO_DROPS])
            except (OSError, struct.error):
                self._meminfo = False             # kernel < 4.12: counted with the next frame only

    def _recv_internal(self, timeout):
        try:
            now = timeout is not None and timeout <= 0
            if self._reading or now:              # the last call read a frame (more may be queued), or no wait
                try:
                    return self._read(), self._is_filtered
                except BlockingIOError:
                    if self._reading:
                        self._emptied()
                    if now:
                        return None, self._is_filtered
            if not self._poll.poll(None if timeout is None else math.ceil(timeout * 1000)):
                return None, self._is_filtered
            return self._read(), self._is_filtered
        except BlockingIOError:
            self._emptied()
            return None, self._is_filtered
        except OSError as e:          # interface down or gone: the daemon reopens
            raise can.CanOperationError(f"receive failed: {e.strerror or e}", e.errno) from None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        data = pack_frame(msg)
        deadline = time.monotonic() + (timeout or 0.0)
        while True:
            try:
                self._sock.send(data)
                return
            except BlockingIOError:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise can.CanOperationError("transmit queue full", errno.EAGAIN) from None
                select.select([], [self._sock], [], left)
            except OSError as e:
                raise can.CanOperationError(f"send failed: {e.strerror or e}", e.errno) from None

    def shutdown(self) -> None:
        super().shutdown()
        self._sock.close()
