"""Helpers of the SocketCAN suites: environment checks, raw-socket sender/receiver that survive link loss,
the daemon under test (with a fake sd_notify socket), candump-log parsing and cantools decoding.

Stdlib + cantools only (the suites run inside the VM harness where Python is ~15x slower: keep it lean).
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
DBC_FILE = REPO / "dbc" / "clutch_torque.dbc"
IFACE = os.environ.get("CTE_VCAN", "vcan0")
CAN_UTILS = ("candump", "canplayer", "cansend", "cangen")
PY = sys.executable

# our bus contract (dbc/clutch_torque.dbc, default tx ids of estimator/data/default_config.toml)
INPUT_IDS = (0x100, 0x110, 0x111, 0x120, 0x130)
CLUTCH_ID, OUTPUT_ID, STATUS_ID = 0x300, 0x301, 0x310
TX_IDS = (CLUTCH_ID, OUTPUT_ID, STATUS_ID)

CAN_EFF_FLAG, CAN_RTR_FLAG, CAN_ERR_FLAG = 0x80000000, 0x40000000, 0x20000000
SOL_CAN_RAW, CAN_RAW_FILTER, CAN_RAW_ERR_FILTER = 101, 1, 2
CAN_FRAME = struct.Struct("=IB3x8s")


# ------------------------------------------------------------------------------------------- environment
def vcan_skip_reason(iface: str = IFACE) -> str | None:
    """None when the SocketCAN suite can run here, else the one-line reason it cannot."""
    if not sys.platform.startswith("linux"):
        return f"SocketCAN needs Linux (this is {sys.platform}); use the VM harness: python -m tools.vm suites"
    if not hasattr(socket, "AF_CAN"):
        return "this Python has no socket.AF_CAN"
    if not os.path.exists(f"/sys/class/net/{iface}"):
        return (f"no {iface} on this host (ip link add dev {iface} type vcan needs the vcan module); "
                f"run the suites in the VM harness: python -m tools.vm suites")
    missing = [t for t in CAN_UTILS if shutil.which(t) is None]
    if missing:
        return f"can-utils missing ({' '.join(missing)}): apt-get install can-utils"
    return None


def link_admin_skip_reason(iface: str = IFACE) -> str | None:
    """Changing the link (down/up, delete/re-create) needs CAP_NET_ADMIN: root, in practice."""
    r = vcan_skip_reason(iface)
    if r:
        return r
    if os.geteuid() != 0:
        return f"ip link set {iface} down/up needs CAP_NET_ADMIN (run as root or in the VM harness)"
    if shutil.which("ip") is None:
        return "no `ip` (iproute2)"
    return None


def systemd_skip_reason() -> str | None:
    """The systemd suite installs a unit: only under systemd as PID 1, as root, and only where that is
    meant to happen (the VM harness sets CTE_VM_GUEST=1; elsewhere opt in with CTE_SYSTEMD_TESTS=1)."""
    r = vcan_skip_reason()
    if r:
        return r
    try:
        comm = Path("/proc/1/comm").read_text().strip()
    except OSError:
        comm = "?"
    if comm != "systemd" or not os.path.isdir("/run/systemd/system"):
        return f"PID 1 is {comm!r}, not systemd: run python -m tools.vm suites (boots systemd in the VM)"
    if os.geteuid() != 0:
        return "the systemd suite installs a unit: needs root"
    if os.environ.get("CTE_VM_GUEST") != "1" and os.environ.get("CTE_SYSTEMD_TESTS") != "1":
        return ("not in the VM harness: set CTE_SYSTEMD_TESTS=1 to let the suite install and start a "
                "runtime unit on this machine")
    return None


def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], check=check, capture_output=True, text=True)


def ensure_vcan(iface: str = IFACE) -> None:
    if not os.path.exists(f"/sys/class/net/{iface}"):
        ip("link", "add", "dev", iface, "type", "vcan")
    ip("link", "set", "up", iface)


def iface_stats(iface: str = IFACE) -> dict[str, int]:
    base = Path(f"/sys/class/net/{iface}/statistics")
    out = {}
    for n in ("rx_packets", "tx_packets", "rx_dropped", "tx_dropped", "rx_fifo_errors"):
        try:
            out[n] = int((base / n).read_text())
        except (OSError, ValueError):
            out[n] = -1
    return out


# ------------------------------------------------------------------------------------------- frames + logs
@dataclass(frozen=True)
class Frame:
    t: float
    can_id: int          # without flags
    data: bytes
    extended: bool = False
    error: bool = False
    direction: str = ""  # "R" / "T" from candump -L suffixes, "" if none


def parse_candump_line(line: str) -> Frame | None:
    """One `candump -L` line "(ts) iface ID#DATA [R|T]"; None for anything else."""
    parts = line.split()
    if len(parts) < 3 or not parts[0].startswith("(") or "#" not in parts[2]:
        return None
    try:
        t = float(parts[0].strip("()"))
        sid, _, payload = parts[2].partition("#")
        if payload.startswith("#"):  # CAN FD: not ours
            return None
        if payload.upper().startswith("R"):
            data = b""
        else:
            data = bytes.fromhex(payload.replace(".", ""))
        raw = int(sid, 16)
        err = bool(raw & CAN_ERR_FLAG) and len(sid) == 8
        ext = len(sid) == 8
        return Frame(t, raw & (0x1FFFFFFF if ext else 0x7FF), data, ext, err,
                     parts[3] if len(parts) > 3 and parts[3] in ("R", "T") else "")
    except ValueError:
        return None


def read_candump(path: str | Path) -> list[Frame]:
    out = []
    with open(path, errors="replace") as f:
        for line in f:
            fr = parse_candump_line(line)
            if fr is not None:
                out.append(fr)
    return out


def pack(can_id: int, data: bytes, extended: bool = False, error: bool = False) -> bytes:
    cid = can_id | (CAN_EFF_FLAG if extended else 0) | (CAN_ERR_FLAG if error else 0)
    return CAN_FRAME.pack(cid, len(data), data.ljust(8, b"\0"))


def unpack(raw: bytes) -> tuple[int, bytes, bool, bool]:
    cid, dlc, data = CAN_FRAME.unpack(raw[:16])
    ext = bool(cid & CAN_EFF_FLAG)
    return cid & (0x1FFFFFFF if ext else 0x7FF), data[:dlc], ext, bool(cid & CAN_ERR_FLAG)


def open_raw(iface: str = IFACE, ids: tuple[int, ...] | None = None, errors: bool = False) -> socket.socket:
    s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    if ids is not None:
        filt = b"".join(struct.pack("=II", i, 0x7FF | CAN_EFF_FLAG | CAN_RTR_FLAG) for i in ids)
        s.setsockopt(SOL_CAN_RAW, CAN_RAW_FILTER, filt)
    if errors:
        s.setsockopt(SOL_CAN_RAW, CAN_RAW_ERR_FILTER, struct.pack("=I", 0x1FFFFFFF))
    s.bind((iface,))
    return s


class Receiver(threading.Thread):
    """Collects frames of `ids` from the bus; re-opens its socket when the link goes away."""

    def __init__(self, ids=TX_IDS, iface: str = IFACE):
        super().__init__(daemon=True)
        self.ids, self.iface = ids, iface
        self.frames: list[Frame] = []
        self.reopens = 0
        self._halt = threading.Event()
        self.start()

    def run(self) -> None:
        s = None
        while not self._halt.is_set():
            try:
                if s is None:
                    s = open_raw(self.iface, self.ids)
                    s.settimeout(0.1)
                raw = s.recv(16)
            except socket.timeout:
                continue
            except OSError:
                if s is not None:
                    s.close()
                s = None
                self.reopens += 1
                self._halt.wait(0.05)
                continue
            cid, data, ext, err = unpack(raw)
            self.frames.append(Frame(time.monotonic(), cid, data, ext, err))
        if s is not None:
            s.close()

    def stop(self) -> list[Frame]:
        self._halt.set()
        self.join(5)
        return self.frames

    def since(self, t: float) -> list[Frame]:
        return [f for f in list(self.frames) if f.t >= t]


class Sender(threading.Thread):
    """Plays frames (from a candump log) onto the bus in real time, in a loop; survives send errors
    (link down, interface deleted: waits and re-opens), can pause, and has two fault modes for one message:
    `corrupt_id` (flip its CRC byte) and `freeze_id` (repeat its last frame: a stuck alive counter).

    Alive counters run on across laps and pauses (each message's counter = its first + number sent, CRC
    recomputed); `decimate=k` sends every k-th frame of each message (k x the period) to lighten the
    receiver under emulation (the timeouts must then allow k x the period)."""

    def __init__(self, frames: list[Frame], iface: str = IFACE, loop: bool = True, decimate: int = 1):
        super().__init__(daemon=True)
        kept, seen = [], {}
        for f in frames:
            if f.error:
                continue
            n = seen.get(f.can_id, 0)
            seen[f.can_id] = n + 1
            if n % decimate == 0:
                kept.append(f)
        self.frames = kept
        self.iface, self.loop = iface, loop
        self.sent = 0
        self.sent_by_id: dict[int, int] = {}
        self.send_errors = 0
        self.corrupt_id: int | None = None
        self.freeze_id: int | None = None
        self.sent_log: list[tuple[int, bytes]] | None = None   # set to [] to log what is sent
        self.paused = threading.Event()
        self._halt = threading.Event()
        self.start()

    def run(self) -> None:
        s = None
        if not self.frames:
            return
        first_counter = {}
        for f in self.frames:
            first_counter.setdefault(f.can_id, f.data[1] & 0x0F if len(f.data) >= 2 else 0)
        seq = {i: 0 for i in first_counter}
        span = self.frames[-1].t - self.frames[0].t + 0.01
        lap = 0
        start = time.monotonic()
        frozen: bytes | None = None
        while not self._halt.is_set():
            for fr in self.frames:
                if self._halt.is_set():
                    break
                if self.paused.is_set():
                    while self.paused.is_set() and not self._halt.is_set():
                        self._halt.wait(0.01)
                    start = time.monotonic() - (fr.t - self.frames[0].t) - lap * span
                due = start + lap * span + (fr.t - self.frames[0].t)
                d = due - time.monotonic()
                if d > 0:
                    self._halt.wait(d)
                cid = fr.can_id
                data = fr.data
                if cid == self.freeze_id and frozen is not None:
                    data = frozen
                else:
                    if len(data) >= 2:
                        c = (first_counter[cid] + seq[cid]) % 16
                        if c != data[1] & 0x0F:
                            data = e2e_set_counter(cid, data, c)
                    seq[cid] += 1
                    if cid == self.freeze_id:
                        frozen = data
                    if self.corrupt_id == cid and data:
                        data = bytes([data[0] ^ 0xFF]) + data[1:]
                if self.freeze_id is None:
                    frozen = None
                try:
                    if s is None:
                        s = open_raw(self.iface, ids=())
                    s.send(pack(cid, data, fr.extended))
                    self.sent += 1
                    self.sent_by_id[cid] = self.sent_by_id.get(cid, 0) + 1
                    log = self.sent_log
                    if log is not None:
                        log.append((cid, data))
                except OSError:
                    self.send_errors += 1
                    if s is not None:
                        s.close()
                    s = None
                    self._halt.wait(0.02)
            lap += 1
            if not self.loop:
                break
        if s is not None:
            s.close()

    def stop(self) -> None:
        self._halt.set()
        self.join(5)


# ------------------------------------------------------------------------------------------- decoding
_db = None
_did_lists: dict[int, tuple[int, ...]] = {}


def e2e_set_counter(can_id: int, data: bytes, counter: int) -> bytes:
    """The frame with alive counter `counter` and the profile-2 CRC recomputed (cantools'
    compute_profile2_crc with the data ID of that counter value, docs/dbc.md)."""
    from cantools.autosar.end_to_end import compute_profile2_crc

    from dbc.e2e import data_id_list

    if can_id not in _did_lists:
        m = database().get_message_by_frame_id(can_id)
        _did_lists[can_id] = data_id_list(int(m.dbc.attributes["E2EDataID"].value))
    c = counter % 16
    b = bytearray(data)
    b[1] = (b[1] & 0xF0) | c
    b[0] = compute_profile2_crc(bytes(b), _did_lists[can_id][c])
    return bytes(b)



def database():
    global _db
    if _db is None:
        import cantools

        _db = cantools.database.load_file(str(DBC_FILE))
    return _db


@dataclass
class Decoded:
    t: float
    name: str
    signals: dict


def decode(frames, ids=TX_IDS) -> list[Decoded]:
    db = database()
    out = []
    for f in frames:
        if f.can_id in ids and not f.extended and not f.error:
            m = db.get_message_by_frame_id(f.can_id)
            out.append(Decoded(f.t, m.name, m.decode(f.data, decode_choices=False, scaling=True)))
    return out


def fast_fields(can_id: int, data: bytes) -> dict | None:
    """The few fields the fault suite polls, by hand from the DBC layout (Intel): cheap enough to run on
    every frame under emulation; test_socketcan_faults holds it equal to cantools' decode."""
    if can_id == CLUTCH_ID and len(data) == 8:
        return {"EstimateValid": (data[1] >> 4) & 1}
    if can_id == STATUS_ID and len(data) == 8:
        return {"EstimatorState": (data[1] >> 4) & 7, "InputTimeoutMask": data[3],
                "E2EErrorCount": data[4] | (data[5] << 8)}
    return None


def statuses(frames) -> list[dict]:
    return [d.signals | {"t": d.t} for d in decode(frames, (STATUS_ID,))]


def estimates(frames) -> list[dict]:
    return [d.signals | {"t": d.t} for d in decode(frames, (CLUTCH_ID,))]


# ------------------------------------------------------------------------------------------- daemon
def proc_cpu_seconds(pid: int) -> float:
    """utime + stime of a process from /proc/PID/stat, in seconds."""
    raw = Path(f"/proc/{pid}/stat").read_text()
    fields = raw[raw.rindex(")") + 2:].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class NotifySocket:
    """A fake $NOTIFY_SOCKET (the sd_notify datagram protocol) so tests see READY=1 / STATUS= / WATCHDOG=1.

    Drained by a thread: an AF_UNIX datagram queue holds only net.unix.max_dgram_qlen (10) messages and
    a full queue blocks the sender."""

    def __init__(self, path: Path):
        self.path = str(path)
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(self.path)
        self.sock.settimeout(0.1)
        self.messages: list[dict] = []
        self._halt = threading.Event()
        self._thread = threading.Thread(target=self._drain, daemon=True)
        self._thread.start()

    def _drain(self) -> None:
        while not self._halt.is_set():
            try:
                data = self.sock.recv(4096)
            except socket.timeout:
                continue
            except OSError:
                return
            msg = {}
            for line in data.decode(errors="replace").splitlines():
                k, _, v = line.partition("=")
                msg[k] = v
            msg["_t"] = time.monotonic()
            self.messages.append(msg)

    def poll(self, timeout: float = 0.0) -> None:
        """Kept for callers that want to wait a little for messages."""
        if timeout > 0:
            time.sleep(timeout)

    def has(self, key: str) -> bool:
        return any(key in m for m in list(self.messages))

    def last(self, key: str) -> str | None:
        for m in reversed(list(self.messages)):
            if key in m:
                return m[key]
        return None

    def close(self) -> None:
        if self._halt.is_set():
            return
        self._halt.set()
        self._thread.join(2)
        self.sock.close()
        try:
            os.unlink(self.path)
        except OSError:
            pass


def parse_status_text(text: str | None) -> dict[str, str]:
    """'state=ok rx=12 tx=3 ...' -> dict."""
    out = {}
    for w in (text or "").split():
        k, sep, v = w.partition("=")
        if sep:
            out[k] = v
    return out


@dataclass
class DaemonRun:
    proc: subprocess.Popen
    notify: NotifySocket
    stderr_path: Path
    record: Path | None
    ready_s: float | None = None
    rc: int | None = None
    stderr: str = ""
    extra: dict = field(default_factory=dict)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def wait_ready(self, timeout: float) -> float:
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout:
            self.notify.poll(0.2)
            if self.notify.has("READY"):
                self.ready_s = time.monotonic() - t0
                return self.ready_s
            if self.proc.poll() is not None:
                break
        self.stop()
        raise AssertionError(f"daemon not ready within {timeout:.0f} s (rc={self.proc.returncode}); "
                             f"stderr:\n{self.stderr[-2000:]}")

    def wait_rx(self, n: int, timeout: float) -> float | None:
        """Wait until the daemon's sd_notify STATUS reports rx >= n (it lags under emulation); returns the
        seconds waited, None if it never got there."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout and self.alive():
            try:
                if int(self.status().get("rx", -1)) >= n:
                    return round(time.monotonic() - t0, 2)
            except ValueError:
                pass
            time.sleep(0.2)
        return None

    def status(self) -> dict[str, str]:
        self.notify.poll(0)
        return parse_status_text(self.notify.last("STATUS"))

    def stop(self, timeout: float = 10.0) -> int:
        """SIGTERM; SIGKILL after `timeout` s. Returns the exit code; always reaps."""
        if self.proc.poll() is None:
            t0 = time.monotonic()
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.extra["stuck"] = _task_states(self.proc.pid)
                self.proc.kill()
                self.proc.wait()
            self.extra["stop_s"] = round(time.monotonic() - t0, 2)
        if self.rc is None:
            self.rc = self.proc.returncode
        self.notify.poll(0)
        self.notify.close()
        try:
            self.stderr = self.stderr_path.read_text(errors="replace")
        except OSError:
            self.stderr = ""
        return self.rc


def _task_states(pid: int) -> str:
    out = []
    for t in Path(f"/proc/{pid}/task").glob("*"):
        try:
            st = (t / "stat").read_text()
            wchan = (t / "wchan").read_text() if (t / "wchan").exists() else "?"
            out.append(f"{t.name}:{st[st.rindex(')') + 2]}:{wchan}:cpu={proc_cpu_seconds(int(t.name)):.1f}")
        except (OSError, ValueError):
            pass
    return " ".join(out)


def start_daemon(tmp: Path, *args: str, record: bool = True, iface: str = IFACE, env: dict | None = None,
                 name: str = "daemon") -> DaemonRun:
    tmp.mkdir(parents=True, exist_ok=True)
    rec = tmp / f"{name}-record.log" if record else None
    cmd = [PY, "-m", "estimator", "run", "--interface", "socketcan", "--channel", iface, *args]
    if rec is not None:
        cmd += ["--record", str(rec)]
    ns = NotifySocket(tmp / f"{name}.notify")
    errp = tmp / f"{name}.stderr"
    e = dict(os.environ, NOTIFY_SOCKET=ns.path, PYTHONUNBUFFERED="1", **(env or {}))
    e.pop("WATCHDOG_USEC", None)
    e.pop("WATCHDOG_PID", None)
    with open(errp, "wb") as ef:
        p = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=ef, stderr=subprocess.STDOUT, env=e,
                             cwd=str(tmp))
    return DaemonRun(p, ns, errp, rec)


def run_tool(*argv: str, timeout: float = 120.0, cwd=None) -> subprocess.CompletedProcess:
    r = subprocess.run(list(argv), capture_output=True, text=True, timeout=timeout, cwd=cwd)
    if r.returncode != 0:
        raise AssertionError(f"{' '.join(argv)} -> rc {r.returncode}\n{r.stdout[-1500:]}\n{r.stderr[-1500:]}")
    return r


class Background:
    """A child process (candump, canplayer, cangen) that is always ended: SIGINT/TERM, then KILL."""

    def __init__(self, argv, stdout=None):
        self.argv = list(argv)
        self._out = open(stdout, "wb") if stdout else subprocess.DEVNULL
        self.proc = subprocess.Popen(self.argv, stdin=subprocess.DEVNULL, stdout=self._out,
                                     stderr=subprocess.PIPE)

    def wait(self, timeout: float) -> int:
        try:
            return self.proc.wait(timeout)
        finally:
            self.stop()

    def stop(self, sig=signal.SIGINT) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(3)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self._out is not subprocess.DEVNULL:
            self._out.close()
        return self.proc.returncode

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()
