"""Replay cases of tests/test_kernel_replay.py (no tests here): sim drives, fault-laden copies, a
production DBC's bus, the shared candump samples; `run_case` replays one and returns everything it
counted. `python -m kernel_cases CASES.json OUTDIR` replays them all (the plain-Python side runs so)."""
from __future__ import annotations

import json
import random
import subprocess
import sys
from pathlib import Path

import numpy as np

from dbc.codec import Codec

CODEC = Codec()
VSIM = str(Path(sys.executable).parent / "vehicle-sim")


def sim_log(tmp: Path, scenario: str, duration: float | None = None, seed: int = 0) -> Path:
    out = tmp / f"{scenario}-{seed}.log"
    cmd = [VSIM, "--scenario", scenario, "--log", str(out), "--seed", str(seed)]
    if duration:
        cmd += ["--duration", str(duration)]
    subprocess.run(cmd, check=True, capture_output=True)
    return out


def parse(path: Path):
    rows = []
    for line in path.read_text().splitlines():
        ts, ch, frame = line.split()[:3]
        ident, data = frame.split("#")
        rows.append([float(ts[1:-1]), ch, ident, bytearray(bytes.fromhex(data))])
    return rows


def fix_crc(ident: str, b: bytearray) -> None:
    aid = int(ident, 16)
    if aid in CODEC and CODEC.message(aid).e2e is not None and len(b) == CODEC.message(aid).length:
        b[0] = CODEC.message(aid).e2e.crc(b)


def faulty(path: Path, seed: int) -> Path:
    """A copy of a sim log with every kind of fault, seeded."""
    rng = random.Random(seed)
    rows = parse(path)
    t0 = rows[0][0]
    out = []
    for t, ch, ident, b in rows:
        rel = t - t0
        if 2.0 < rel < 2.2 and ident == "111":          # TransmissionOutput times out (inputs degraded)
            continue
        if 3.0 < rel < 5.5:                              # every input silent (> timeouts.silence) then back
            continue
        r = rng.random()
        if r < 0.004:
            continue                                     # lost frame: counter skipped
        if r < 0.006:
            b[0] ^= 0x5A                                 # CRC error
        elif r < 0.008:
            b = b[:-1]                                   # DLC error
        elif r < 0.010:
            out.append((t, ch, ident, bytearray(b)))     # repeated counter
        elif r < 0.0105:
            for _ in range(3):
                out.append((t, ch, ident, bytearray(b)))  # stuck sender
        elif r < 0.013 and ident == "100" and len(b) == 8:
            b[6] = 0xFD                                  # AcceleratorPedal 101.2 %: out of its DBC range
            fix_crc(ident, b)
        elif r < 0.013 and ident == "111" and len(b) == 8:
            if r < 0.012:
                b[1] = (b[1] & 0x0F) | 0xE0              # GearActual 14 = invalid (DBC choice)
            else:
                b[4] = (b[4] & 0xF0) | 0x0E              # GearTarget 14
            fix_crc(ident, b)
        elif r < 0.015 and len(b) >= 2:
            b[1] = (b[1] & 0xF0) | ((b[1] + 7) & 0x0F)   # out-of-sequence counter
            fix_crc(ident, b)
        elif r < 0.017:
            t -= 0.004                                   # late frame
        elif r < 0.018:
            out.append((t, ch, "300", bytearray(8)))     # our own estimate ID: never an input
        elif r < 0.019:
            out.append((t, ch, "00000" + ident, bytearray(b)))   # 29-bit frame with an input's number
        elif r < 0.020:
            out.append((t, ch, "7AB", bytearray(b"\x01\x02")))     # foreign traffic
        out.append((t, ch, ident, b))
    dst = path.with_name(path.stem + f"-faulty{seed}.log")
    dst.write_text("".join(f"({t:.6f}) {ch} {ident}#{bytes(b).hex().upper()}\n" for t, ch, ident, b in out))
    return dst


def hyundai_log(tmp: Path, seed: int) -> Path:
    """A production DBC's bus (Hyundai C-CAN, frames encoded by cantools): its own alive counters
    (one split into LSB/MSB signals), a multiplexed message, faults (lost, repeated, a timeout, silence)."""
    import math

    import cantools

    from estimator.service.signal_map import load_signal_map
    from test_bus_shared import shared_file

    path = shared_file("dbc", "hyundai_2015_ccan.dbc")   # the packaged copy
    db = cantools.database.load_file(str(path))
    smap = load_signal_map("hyundai_2015_ccan")
    from estimator.service.signal_map import load_signal_map
    from test_bus_shared import shared_file

    path = shared_file("dbc", "hyundai_2015_ccan.dbc")   # the packaged copy
    db = cantools.database.load_file(str(path))
    smap = load_signal_map("hyundai_2015_ccan")
    rng = random.Random(seed)
    mapped = {m.signal: m for m in smap.mappings.values()}
    rows = []
    for name in smap.messages:
        m = db.get_message_by_name(name)
        period = smap.cycle_times[name]
        ctr = smap.counters.get(name)
        parts = [ctr] if isinstance(ctr, str) else list(ctr or [])
        widths = [m.get_signal_by_name(p).length for p in parts]
        for k in range(int(7.0 / period)):
            t = 0.0123 + k * period + rng.uniform(-2e-4, 2e-4)
            vals = {s.name: (s.minimum if s.minimum is not None and s.minimum > 0 else 0) for s in m.signals}
            for s in m.signals:
                if s.name in mapped and not s.is_multiplexer:
                    hi = s.maximum if s.maximum is not None else 1000
                    vals[s.name] = min(hi, abs(hi) * (0.3 + 0.1 * math.sin(0.7 * t + len(s.name))))
            c = k
            for p, w in zip(parts, widths):
                vals[p] = c & ((1 << w) - 1)
                c >>= w
            try:
                data = m.encode(vals, strict=False)
            except Exception:               # a multiplexed message: encode one branch only
                mux = [s for s in m.signals if s.is_multiplexer]
                keep = {s.name: vals[s.name] for s in m.signals
                        if s.is_multiplexer or s.multiplexer_ids is None or 0 in s.multiplexer_ids}
                for s in mux:
                    keep[s.name] = 0
                data = m.encode(keep, strict=False)
            if 2.0 < t < 2.3 and name == "TCU11":
                continue                    # TCU11 times out
            if 3.0 < t < 5.5:
                continue                    # all silent
            r = rng.random()
            if r < 0.01:
                continue                    # lost: counter skipped
            rows.append((t, m.frame_id, data))
            if r < 0.015:
                rows.append((t + 1e-5, m.frame_id, data))     # repeated
    rows.sort(key=lambda x: x[0])
    out = tmp / f"hyundai-{seed}.log"
    out.write_text("".join(f"({t:.6f}) can0 {i:03X}#{bytes(d).hex().upper()}\n" for t, i, d in rows))
    return out


def make_cases(tmp: Path) -> list[dict]:
    """Every (logs, config overrides, channel) of the suite, as JSON-able dicts."""
    from test_bus_shared import SHARED, shared_file

    logs = {name: str(sim_log(tmp, name, dur)) for name, dur in
            (("upshift-1-2", None), ("downshift-2-1-coast", None), ("tip-out", None), ("launch", 8.0))}
    logs["faulty"] = str(faulty(sim_log(tmp, "city-cycle", 12.0, seed=3), seed=7))
    logs["faulty2"] = str(faulty(sim_log(tmp, "braking", 9.0, seed=8), seed=11))
    cases = [{"name": n, "logs": [p], "over": {}} for n, p in logs.items()]
    for v in ("paper", "kalman"):
        cases.append({"name": f"faulty-{v}", "logs": [logs["faulty"]], "over": {"estimator__variant": v}})
        cases.append({"name": f"upshift-{v}", "logs": [logs["upshift-1-2"]], "over": {"estimator__variant": v}})
    for over in ({"tx__mode": "every_input"}, {"tx__period": 0.001}, {"estimator__e2e": False},
                 {"timeouts__silence": 0.05}, {"tx__period": 0.02, "tx__status_period": 0.2}):
        cases.append({"name": "faulty " + " ".join(f"{k}={v}" for k, v in over.items()), "logs": [logs["faulty"]],
                      "over": over})
    cases.append({"name": "two logs", "logs": [logs["upshift-1-2"], logs["faulty2"]], "over": {}})
    cases.append({"name": "channel", "logs": [logs["upshift-1-2"]], "over": {}, "channel": "vcan0"})
    h = hyundai_log(tmp, 5)
    if h is not None:
        cases.append({"name": "hyundai", "logs": [str(h)], "over": {
            "files__dbc": str(shared_file("dbc", "hyundai_2015_ccan.dbc")), "files__signal_map": "hyundai_2015_ccan"}})
    d = SHARED / "candump-samples"
    if d.is_dir():
        for f in sorted(p for p in d.glob("*") if p.suffix in (".log", ".txt") and p.name != "candump-help.txt"):
            cases.append({"name": f.name, "logs": [str(f)], "over": {"estimator__e2e": False}})
    return cases


def run_case(case: dict, out: Path) -> dict:
    """Replay one case through the service's replay; the output log goes to `out`; returns every count."""
    from estimator.kernel.pipeline import Pipeline
    from estimator.service.replay import run_replay
    from estimator.service.setup import load_setup

    o: dict = {"estimator": {"variant": "improved"}}
    for k, v in case["over"].items():
        sec, key = k.split("__")
        o.setdefault(sec, {})[key] = v
    s = load_setup(None, o)
    p = Pipeline.from_setup(s)
    r = run_replay(case["logs"], p, out_path=out, channel=case.get("channel"), collect=True)
    if not out.exists():
        out.write_bytes(b"")

    def arrays(d):
        return None if d is None else {k: np.asarray(v, dtype=float).tolist() for k, v in d.items()}

    return {"stats": p.stats, "counts": p.inputs.counts(), "by_message": p.inputs.counts_by_message(),
            "range_by_signal": p.inputs.range_by_signal(), "e2e": p.inputs.e2e_errors,
            "log_stats": dict(r.log_stats), "frames": [r.frames_in, r.frames_out, r.inputs],
            "covered": p.covered, "estimates": arrays(r.estimates), "truth": arrays(r.truth)}


def main(argv=None) -> int:
    from dbc import _compiled

    spec, out = (argv or sys.argv[1:])[:2]
    cases = json.loads(Path(spec).read_text())
    for i, case in enumerate(cases):
        res = run_case(case, Path(out) / f"{i}.log")
        Path(out, f"{i}.json").write_text(json.dumps(res))
    print(_compiled.status())
    return 0


if __name__ == "__main__":
    sys.exit(main())
