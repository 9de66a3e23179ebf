"""The compiled replay engine gives the reference Pipeline's output bit for bit.

Logs: vehicle-sim drives, and copies with every fault the receive checks and the pipeline handle
(CRC, DLC, repeated / stuck / skipped / out-of-sequence counters, out-of-range values, a message timing
out, all inputs silent then back, late frames, own / foreign / 29-bit frames). Configs: period mode
(10 ms, 1 ms), every_input mode, --no-e2e, a short silence. Compared: the output log's bytes, the
pipeline's stats, every receive-check count (global, per message, per signal), the estimates and the
truth arrays.
"""
from __future__ import annotations

import random
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dbc.codec import Codec
from estimator.compiled._jit import HAVE_NUMBA
from estimator.service.pipeline import Pipeline
from estimator.service.replay import EngineError, compiled_unavailable, run_replay
from estimator.service.setup import load_setup

pytestmark = pytest.mark.skipif(not HAVE_NUMBA, reason="numba (extra `accel`) not installed")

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
            b[6] = 0xFF                                  # AcceleratorPedal 102 %: out of its DBC range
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


def pipeline(**over) -> Pipeline:
    o: dict = {"estimator": {"variant": "improved"}}
    for k, v in over.items():
        sec, key = k.split("__")
        o.setdefault(sec, {})[key] = v
    s = load_setup(None, o)
    return Pipeline(s.config, s.calibration, s.codec, out_codec=s.out_codec)


def both(logs, tmp: Path, channel=None, **over):
    res = {}
    for engine in ("python", "compiled"):
        p = pipeline(**over)
        out = tmp / f"out-{engine}.log"
        r = run_replay([str(x) for x in logs], p, out_path=out, engine=engine, channel=channel)
        res[engine] = (r, p, out.read_bytes())
    return res


def assert_same(res) -> None:
    (rp, pp, bp), (rc, pc, bc) = res["python"], res["compiled"]
    assert len(bp) > 0
    if bp != bc:
        lp, lc = bp.decode().splitlines(), bc.decode().splitlines()
        first = next((i for i, (a, b) in enumerate(zip(lp, lc)) if a != b), min(len(lp), len(lc)))
        pytest.fail(f"output logs differ from line {first}: python {lp[first:first + 2]} compiled "
                    f"{lc[first:first + 2]} ({len(lp)} vs {len(lc)} lines)")
    assert pp.stats == pc.stats
    assert pp.inputs.rx.counts == pc.inputs.rx.counts
    assert pp.inputs.rx.counts_by_message == pc.inputs.rx.counts_by_message
    assert pp.inputs.rx.range_by_signal == pc.inputs.rx.range_by_signal
    assert pp.inputs.e2e_errors == pc.inputs.e2e_errors
    assert (rp.frames_in, rp.frames_out, rp.inputs, rp.t_first, rp.t_last) == \
        (rc.frames_in, rc.frames_out, rc.inputs, rc.t_first, rc.t_last)
    assert rp.log_stats == rc.log_stats
    assert rp.estimates.keys() == rc.estimates.keys()
    for k in rp.estimates:
        assert np.array_equal(rp.estimates[k], rc.estimates[k]), k
    assert (rp.truth is None) == (rc.truth is None)
    if rp.truth is not None:
        for k in rp.truth:
            assert np.array_equal(rp.truth[k], rc.truth[k], equal_nan=True), k


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("compiled")
    base = {name: sim_log(tmp, name, dur) for name, dur in
            (("upshift-1-2", None), ("downshift-2-1-coast", None), ("tip-out", None), ("launch", 8.0))}
    base["faulty"] = faulty(sim_log(tmp, "city-cycle", 12.0, seed=3), seed=7)
    base["faulty2"] = faulty(sim_log(tmp, "braking", 9.0, seed=8), seed=11)
    return base


@pytest.mark.parametrize("name", ["upshift-1-2", "downshift-2-1-coast", "tip-out", "launch", "faulty", "faulty2"])
def test_compiled_equals_reference_default_config(logs, name, tmp_path):
    res = both([logs[name]], tmp_path)
    assert_same(res)
    p = res["python"][1]
    if name.startswith("faulty"):       # the faults really happened (else this test proves little)
        c = p.inputs.rx.counts
        for kind in ("crc", "dlc", "counter_repeated", "counter_skipped", "counter_sequence", "range",
                     "timeout"):
            assert c[kind] > 0, kind
        assert p.stats["late_frames"] > 0 and p.stats["frames_own"] > 0 and p.stats["resumes"] > 0
        assert p.stats["frames_ignored"] > 0


@pytest.mark.parametrize("over", [
    {"tx__mode": "every_input"},
    {"tx__period": 0.001},
    {"estimator__e2e": False},
    {"timeouts__silence": 0.05},
    {"tx__period": 0.02, "tx__status_period": 0.2},
], ids=["every_input", "period_1ms", "no_e2e", "silence_50ms", "period_20ms"])
def test_compiled_equals_reference_other_configs(logs, over, tmp_path):
    assert_same(both([logs["faulty"]], tmp_path, **over))


def test_chunked_feeding_changes_nothing(logs, tmp_path, monkeypatch):
    import estimator.service.replay as rp

    monkeypatch.setattr(rp, "FEED_CHUNK", 997)          # chunk seams everywhere, mid-period
    assert_same(both([logs["faulty"]], tmp_path))


def test_two_logs_back_to_back_and_channel_choice(logs, tmp_path):
    assert_same(both([logs["upshift-1-2"], logs["faulty2"]], tmp_path))
    assert_same(both([logs["upshift-1-2"]], tmp_path, channel="vcan0"))


def test_every_shared_candump_sample_replays_the_same(tmp_path):
    from tests.test_bus_shared import SHARED

    d = SHARED / "candump-samples"
    files = sorted(p for p in d.glob("*") if p.suffix in (".log", ".txt") and p.name != "candump-help.txt") \
        if d.is_dir() else []
    if not files:
        pytest.skip("shared candump samples not found")
    for f in files:
        res = {}
        for engine in ("python", "compiled"):
            p = pipeline(estimator__e2e=False)
            out = tmp_path / f"{f.stem}-{engine}.log"
            r = run_replay([str(f)], p, out_path=out, engine=engine)
            res[engine] = (r, p, out.read_bytes() if out.exists() else b"")
        (rp, pp, bp), (rc, pc, bc) = res["python"], res["compiled"]
        assert bp == bc, f.name
        assert pp.stats == pc.stats and rp.log_stats == rc.log_stats, f.name


def test_auto_picks_compiled_and_compiled_refuses_what_it_cannot_do(logs):
    assert compiled_unavailable(pipeline(), [logs["tip-out"]]) is None
    why = compiled_unavailable(pipeline(estimator__variant="paper"), [logs["tip-out"]])
    assert why and "paper" in why
    with pytest.raises(EngineError, match="paper"):
        run_replay([str(logs["tip-out"])], pipeline(estimator__variant="paper"), engine="compiled")
    with pytest.raises(EngineError, match="unknown replay engine"):
        run_replay([str(logs["tip-out"])], pipeline(), engine="fast")


def test_cli_engine_choice(logs, tmp_path, capsys):
    from estimator.cli import main

    code = main(["replay", str(logs["tip-out"]), "--variant", "paper", "--engine", "compiled"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "--engine compiled" in err[0] and "paper" in err[0]
    import can

    asc = tmp_path / "x.asc"
    with can.Logger(str(asc)) as w:
        for line in logs["tip-out"].read_text().splitlines()[:50]:
            ts, _ch, frame = line.split()[:3]
            ident, data = frame.split("#")
            w.on_message_received(can.Message(timestamp=float(ts[1:-1]), arbitration_id=int(ident, 16),
                                              data=bytes.fromhex(data), is_extended_id=False))
    code = main(["replay", str(asc), "--engine", "compiled"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "not a candump log" in err[0]
    assert main(["replay", str(asc)]) == 0                   # auto: the reference reads it
    capsys.readouterr()
    outs = {}
    for engine in ("python", "compiled", "auto"):
        out = tmp_path / f"{engine}.log"
        assert main(["replay", str(logs["tip-out"]), "--out", str(out), "--engine", engine]) == 0
        outs[engine] = out.read_bytes()
    assert outs["python"] == outs["compiled"] == outs["auto"] and outs["python"]


def test_auto_takes_compiled_only_once_it_is_compiled_for_this_cpu(logs, tmp_path, monkeypatch):
    import estimator.compiled._jit as jit
    import estimator.service.replay as rp

    ran = []
    real = rp._run_replay_compiled
    monkeypatch.setattr(rp, "_run_replay_compiled", lambda *a, **k: ran.append(1) or real(*a, **k))
    run_replay([str(logs["tip-out"])], pipeline(), engine="compiled")
    assert jit.cache_warm()                                   # a compiled run leaves the marker
    ran.clear()
    run_replay([str(logs["tip-out"])], pipeline(), engine="auto")
    assert ran == [1]
    monkeypatch.setattr(jit, "cache_warm", lambda: False)     # e.g. another CPU model: small log -> python
    ran.clear()
    run_replay([str(logs["tip-out"])], pipeline(), engine="auto")
    assert ran == []
    monkeypatch.setattr(rp, "AUTO_COMPILE_BYTES", 1)          # ... unless the logs are large
    run_replay([str(logs["tip-out"])], pipeline(), engine="auto")
    assert ran == [1]


def hyundai_log(tmp: Path, seed: int) -> Path:
    """A production DBC's bus (Hyundai C-CAN, frames encoded by cantools): its own alive counters
    (one split into LSB/MSB signals), a multiplexed message, faults (lost, repeated, a timeout, silence)."""
    import math

    import cantools

    from estimator.service.signal_map import load_signal_map
    from tests.test_bus_shared import SHARED

    path = SHARED / "dbc" / "hyundai_2015_ccan.dbc"
    if not path.exists():
        pytest.skip("shared Hyundai DBC absent")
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


def test_compiled_equals_reference_on_a_production_dbc(tmp_path):
    from tests.test_bus_shared import SHARED

    log = hyundai_log(tmp_path, 5)
    over = {"files__dbc": str(SHARED / "dbc" / "hyundai_2015_ccan.dbc"), "files__signal_map": "hyundai_2015_ccan"}
    res = both([log], tmp_path, **over)
    assert_same(res)
    c = res["python"][1].inputs.rx.counts
    assert c["counter_skipped"] > 0 and c["counter_repeated"] > 0 and c["timeout"] > 0, c
    assert res["python"][1].stats["frames_input"] > 1000 and res["python"][1].stats["resumes"] > 0
