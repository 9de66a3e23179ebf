"""Black-box helpers of the fault campaign: read a vehicle-sim candump log as frames, change frames on the
bus contract (signals re-encoded with a valid CRC and counter, raw bit patterns), run the `estimator` CLI
on the result (in-process with a watchdog, as a process, or the daemon on a virtual bus) and read back
what a user sees (exit code, stderr summary, the output log's estimate and status frames decoded).

Nothing here touches the estimator's internals: the only estimator imports are `estimator.cli.main`
(the command line, in-process) and the bus contract `dbc.codec.Codec`, so the suite survives a rewrite
of the pipeline behind the CLI.
"""
from __future__ import annotations

import ast
import contextlib
import faulthandler
import io
import logging
import os
import re
import signal
import subprocess
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path

from dbc.codec import Codec

ROOT = Path(__file__).resolve().parents[2]
CODEC = Codec()

# bus contract (dbc/clutch_torque.dbc): input messages and our own frames
ENGINE, TRANS_SPEEDS, TRANS_OUT, WHEELS, CHASSIS = 0x100, 0x110, 0x111, 0x120, 0x130
INPUT_IDS = (ENGINE, TRANS_SPEEDS, TRANS_OUT, WHEELS, CHASSIS)
MASK_BIT = {ENGINE: 1, TRANS_SPEEDS: 2, TRANS_OUT: 4, WHEELS: 8, CHASSIS: 16}   # InputTimeoutMask
CLUTCH_EST, OUTPUT_EST, STATUS = 0x300, 0x301, 0x310
STATES = {0: "init", 1: "ok", 2: "degraded", 3: "fault", 4: "silent"}

EXIT_OK, EXIT_INTERNAL, EXIT_CONFIG, EXIT_LOG, EXIT_BUS = 0, 1, 2, 3, 4
_LINE = re.compile(r"^\((\d+)\.(\d+)\) (\S+) ([0-9A-Fa-f]+)#([0-9A-Fa-f]*)$")


# ------------------------------------------------------------------------------------------ log lines
@dataclass(frozen=True)
class Frame:
    """One candump `-L` line of a vehicle-sim log: stamp in integer microseconds (exact)."""
    us: int
    can_id: int
    data: bytes
    chan: str = "vcan0"
    extended: bool = False

    @property
    def t(self) -> float:
        return self.us / 1e6

    def line(self) -> str:
        cid = f"{self.can_id:08X}" if self.extended else f"{self.can_id:03X}"
        return f"({self.us // 1_000_000}.{self.us % 1_000_000:06d}) {self.chan} {cid}#{self.data.hex().upper()}"


def read_frames(path) -> list[Frame]:
    """Frames of a log written by vehicle-sim or `estimator replay` (plain `(t) chan id#data` lines)."""
    return [read_frames_text(ln) for ln in Path(path).read_text().splitlines()]


def write_lines(path, lines, eol: str = "\n") -> Path:
    """Write frames (or raw str/bytes lines) as a log; bytes lines are written as they are."""
    p = Path(path)
    with open(p, "wb") as f:
        for ln in lines:
            b = ln.line() if isinstance(ln, Frame) else ln
            f.write((b.encode("utf-8", "surrogateescape") if isinstance(b, str) else b) + eol.encode())
    return p


def signals_of(fr: Frame) -> dict:
    return CODEC.decode(fr.can_id, fr.data)


def reencode(fr: Frame, **signals) -> Frame:
    """The frame with some signals changed (physical DBC units), same alive counter, valid CRC."""
    spec = CODEC.message(fr.can_id)
    sig = signals_of(fr)
    counter = int(sig[spec.counter_signal]) if spec.counter_signal else 0
    sig.update(signals)
    sig = {k: v for k, v in sig.items() if k not in (spec.crc_signal, spec.counter_signal)}
    return replace(fr, data=CODEC.encode(spec.name, sig, counter=counter))


def raw_signal(fr: Frame, start: int, length: int, raw: int) -> Frame:
    """Set the raw bits of one Intel signal (e.g. a not-available 0xFFFF) and fix the CRC."""
    x = int.from_bytes(fr.data, "little")
    mask = ((1 << length) - 1) << start
    x = (x & ~mask) | ((raw << start) & mask)
    b = bytearray(x.to_bytes(len(fr.data), "little"))
    return fix_crc(replace(fr, data=bytes(b)))


def fix_crc(fr: Frame) -> Frame:
    """Byte 0 (E2E CRC) recomputed for the frame's own bytes: a frame whose only fault is its content."""
    spec = CODEC.message(fr.can_id)
    b = bytearray(fr.data)
    b[0] = spec.e2e.crc(b)
    return replace(fr, data=bytes(b))


def with_counter(fr: Frame, counter: int) -> Frame:
    b = bytearray(fr.data)
    b[1] = (b[1] & 0xF0) | (counter & 0x0F)
    return fix_crc(replace(fr, data=bytes(b)))


# -------------------------------------------------------------------------------------------- the CLI
@dataclass
class Run:
    code: int
    stderr: str
    stdout: str = ""
    out: Path | None = None
    timed_out: bool = False
    _frames: list | None = field(default=None, repr=False)

    # --- the output log, decoded on the bus contract
    @property
    def frames(self) -> list[Frame]:
        if self._frames is None:
            self._frames = read_frames(self.out) if self.out and self.out.exists() else []
        return self._frames

    def status(self) -> list[dict]:
        """Every EstimatorStatus frame: t, state name, InputTimeoutMask, E2EErrorCount."""
        rows = []
        for f in self.frames:
            if f.can_id == STATUS:
                d = CODEC.decode(f.can_id, f.data)
                rows.append({"t": f.t, "state": STATES.get(int(d["EstimatorState"]), "?"),
                             "mask": int(d["InputTimeoutMask"]), "e2e": int(d["E2EErrorCount"])})
        return rows

    def estimates(self) -> list[dict]:
        """ClutchTorqueEst + OutputTorqueEst pairs: t, valid, T_c, T_o."""
        rows, pend = [], None
        for f in self.frames:
            if f.can_id == CLUTCH_EST:
                pend = (f.t, CODEC.decode(f.can_id, f.data))
            elif f.can_id == OUTPUT_EST and pend is not None:
                o = CODEC.decode(f.can_id, f.data)
                t, c = pend
                pend = None
                rows.append({"t": t, "valid": bool(c["EstimateValid"] and o["OutputEstValid"]),
                             "T_c": c["ClutchTorqueLumpedEst"], "T_o": o["OutputShaftTorqueEst"]})
        return rows

    def valid_share(self, t_from: float = 0.0) -> float:
        e = [r for r in self.estimates() if r["t"] >= t_from]
        return sum(r["valid"] for r in e) / len(e) if e else 0.0

    def first_invalid_after(self, t0: float) -> float | None:
        for r in self.estimates():
            if r["t"] > t0 and not r["valid"]:
                return r["t"]
        return None

    # --- the stderr summary (tolerant: a count the summary does not print is 0)
    def summary(self) -> dict:
        """frames, inputs, rejected, late, time_outliers, time_jumps of the replay's summary line."""
        m = re.search(r"(\d+) frames \((\d+) inputs, (\d+) rejected, (\d+) late([^)]*)\)", self.stderr)
        if not m:
            return {}
        out = dict(zip(("frames", "inputs", "rejected", "late"), map(int, m.groups()[:4])))
        for key, label in (("time_outliers", "time outliers"), ("time_jumps", "time discontinuities")):
            n = re.search(rf"(\d+) {label}", m.group(5))
            out[key] = int(n.group(1)) if n else 0
        return out

    def _dict_after(self, label: str) -> dict:
        m = re.search(re.escape(label) + r"\s*(\{[^\n]*\})", self.stderr)
        return ast.literal_eval(m.group(1)) if m else {}

    def input_counts(self) -> dict:
        return self._dict_after("input check counts:")

    def reader_counts(self) -> dict:
        return self._dict_after("log reader counts:")

    # --- the contract every run meets
    def assert_clean(self) -> None:
        """No internal error, no traceback, no hang; an error is one line `estimator: error: ...`."""
        assert not self.timed_out, "hang: the command did not finish"
        assert "Traceback" not in self.stderr, self.stderr[-3000:]
        assert self.code != EXIT_INTERNAL, self.stderr[-3000:]
        if self.code != 0:
            last = [ln for ln in self.stderr.splitlines() if ln.strip()][-1]
            assert last.startswith("estimator: error: "), self.stderr[-3000:]


class Hang(BaseException):
    """Raised by the in-process watchdog (a BaseException: the CLI's `except Exception` lets it through)."""


@contextlib.contextmanager
def watchdog(seconds: float):
    """Hang after `seconds` (SIGALRM: Python code); as a backstop for code that never returns to the
    interpreter (a compiled kernel), the whole process dumps its stacks and exits 30 s later."""
    def fire(signum, frame):
        raise Hang(f"no result after {seconds} s")

    old = signal.signal(signal.SIGALRM, fire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    faulthandler.dump_traceback_later(seconds + 30.0, exit=True, file=sys.__stderr__)
    try:
        yield
    finally:
        faulthandler.cancel_dump_traceback_later()
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def estimator(*argv, out: Path | None = None, timeout: float = 60.0, process: bool = False,
              stdin: bytes | None = None) -> Run:
    """`estimator ARGV...` in-process (`estimator.cli.main`, with a watchdog) or as a process."""
    argv = [str(a) for a in argv]
    if process:
        try:
            p = subprocess.run([sys.executable, "-m", "estimator", *argv], capture_output=True, timeout=timeout,
                               cwd=ROOT, input=stdin, env={**os.environ, "PYTHONPATH": str(ROOT)})
        except subprocess.TimeoutExpired as e:
            return Run(-1, (e.stderr or b"").decode(errors="replace"), out=out, timed_out=True)
        return Run(p.returncode, p.stderr.decode(errors="replace"), p.stdout.decode(errors="replace"), out=out)
    from estimator.cli import main

    err, so = io.StringIO(), io.StringIO()
    root = logging.getLogger()
    saved, level = root.handlers[:], root.level
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(so):
            root.handlers = []          # the CLI's logging.basicConfig binds to this run's stderr
            try:
                with watchdog(timeout):
                    code = main(argv)
            except Hang:
                return Run(-1, err.getvalue(), so.getvalue(), out=out, timed_out=True)
            except SystemExit as e:     # argparse usage errors
                code = e.code if isinstance(e.code, int) else 2
    finally:
        root.handlers = saved
        root.setLevel(level)
    return Run(code, err.getvalue(), so.getvalue(), out=out)


def replay(log, tmp: Path, *extra, name: str = "est", timeout: float = 60.0, process: bool = False,
           engine: str = "kernel") -> Run:
    """`estimator replay LOG --out tmp/NAME.log EXTRA...` (one engine: the kernel; `engine` only names the
    run)."""
    out = Path(tmp) / f"{name}.log"
    logs = log if isinstance(log, (list, tuple)) else [log]
    return estimator("replay", *logs, "--out", out, *extra, out=out, timeout=timeout, process=process)


# ------------------------------------------------------------------------------------- the daemon
_DAEMON = r'''
import os, signal, socket, sys, threading, time
import can
from estimator.cli import main

log, channel, notify, tail = sys.argv[1], sys.argv[2], sys.argv[3], float(sys.argv[4])
argv = sys.argv[5:]
frames = []
for ln in open(log):
    stamp, _, rest = ln.strip().split(" ", 2)
    cid, data = rest.split("#")
    frames.append((float(stamp.strip("()")), int(cid, 16), bytes.fromhex(data), len(cid) == 8))
sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
sock.bind(notify)
sock.settimeout(120)
os.environ["NOTIFY_SOCKET"] = notify


def player():
    while b"READY=1" not in sock.recv(4096):       # the daemon has opened its bus (sd_notify)
        pass
    bus = can.Bus(interface="virtual", channel=channel)
    t0 = time.monotonic() - frames[0][0] + 0.05
    for t, cid, data, ext in frames:              # paced in real time
        d = t0 + t - time.monotonic()
        if d > 0:
            time.sleep(d)
        bus.send(can.Message(arbitration_id=cid, data=data, is_extended_id=ext))
    time.sleep(tail)
    print(f"sent {len(frames)}", flush=True)
    global killed
    killed = time.monotonic()
    os.kill(os.getpid(), signal.SIGTERM)


killed = None
threading.Thread(target=player, daemon=True).start()
rc = main(["run", "--interface", "virtual", "--channel", channel, *argv])
print(f"stopped {time.monotonic() - killed if killed else -1:.4f}", flush=True)
sys.exit(rc)
'''


def run_daemon(frames, tmp: Path, *argv, tail: float = 0.3, timeout: float = 120.0) -> Run:
    """`estimator run --interface virtual` (a process) receiving `frames` paced in real time from a
    python-can virtual bus in the same process, then SIGTERM. `--record` its recording into Run.out
    (candump: ` R` received, ` T` sent). Run.stdout has `sent N` and `stopped SECONDS` (kill to exit)."""
    tmp = Path(tmp)
    log = write_lines(tmp / "bus.log", frames)
    rec = tmp / "rec.log"
    script = tmp / "daemon_on_bus.py"
    script.write_text(_DAEMON)
    cmd = [sys.executable, str(script), str(log), "faults", str(tmp / "notify.sock"), str(tail),
           "--record", str(rec), *map(str, argv)]
    try:
        p = subprocess.run(cmd, capture_output=True, timeout=timeout, cwd=ROOT,
                           env={**os.environ, "PYTHONPATH": str(ROOT)})
    except subprocess.TimeoutExpired as e:
        return Run(-1, (e.stderr or b"").decode(errors="replace"), out=rec, timed_out=True)
    return Run(p.returncode, p.stderr.decode(errors="replace"), p.stdout.decode(errors="replace"), out=rec)


def recording(run: Run) -> tuple[list[Frame], list[Frame]]:
    """(received, sent) frames of a daemon recording (` R` / ` T` lines)."""
    rx, tx = [], []
    for ln in Path(run.out).read_text().splitlines():
        body, _, d = ln.rpartition(" ")
        fr = read_frames_text(body)
        (rx if d == "R" else tx).append(fr)
    return rx, tx


def read_frames_text(line: str) -> Frame:
    m = _LINE.match(line)
    assert m, line
    sec, frac, chan, cid, data = m.groups()
    return Frame(int(sec) * 1_000_000 + int(frac.ljust(6, "0")[:6]), int(cid, 16), bytes.fromhex(data), chan,
                 len(cid) == 8)
