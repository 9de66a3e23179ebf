"""Bus-layer speed, measured side by side in one run: our codec vs cantools, our candump reader vs
python-can's, bulk numpy encode vs one-by-one.

    .venv/bin/python benchmarks/bench_codec.py [--frames N]

Prints frames/s of each pair and the ratio. Frames: a production-rate mix of our five input messages
(EngineData, TransmissionSpeeds, TransmissionOutput 10 ms; WheelSpeeds, ChassisData 20 ms) with
realistic values.
"""
from __future__ import annotations

import argparse
import io
import math
import os
import sys
import tempfile
import time

import can
import numpy as np
from cantools.autosar.end_to_end import apply_profile2_crc

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from dbc.codec import Codec  # noqa: E402
from estimator.service.io import CandumpWriter, open_log  # noqa: E402
from estimator.kernel.inputs import InputStage  # noqa: E402
from estimator.service.signal_map import load_signal_map  # noqa: E402

INPUTS = ("EngineData", "TransmissionSpeeds", "TransmissionOutput", "WheelSpeeds", "ChassisData")


def signals(name, k):
    x = math.sin(k * 0.01)
    return {
        "EngineData": {"EngineSpeed": 2000 + 500 * x, "EngineTorqueActual": 150 * x, "AcceleratorPedal": 30 + 10 * x},
        "TransmissionSpeeds": {"TurbineSpeed": 1900 + 400 * x, "InputShaft1Speed": 1800 + 300 * x,
                               "InputShaft2Speed": 1200 + 200 * x},
        "TransmissionOutput": {"GearActual": 3, "OutputShaftSpeed": 900 + 100 * x, "GearTarget": 4},
        "WheelSpeeds": {f"WheelSpeed{w}": 60 + 5 * x for w in ("FL", "FR", "RL", "RR")},
        "ChassisData": {"BrakePressure": 0.0, "LongitudinalAccel": 1.2 * x},
    }[name]


def _once(fn):
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def row(what, n, ours, ref, ref_name, repeat=5):
    """Run ours and the reference alternately `repeat` times (the machine is shared: best of each)."""
    t_ours = t_ref = math.inf
    for _ in range(repeat):
        t_ours = min(t_ours, _once(ours))
        t_ref = min(t_ref, _once(ref))
    print(f"{what:<34} ours {n / t_ours:>12,.0f} /s   {ref_name:<22} {n / t_ref:>12,.0f} /s   x{t_ref / t_ours:6.1f}")
    return t_ours


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=20000)
    n = ap.parse_args(argv).frames
    codec = Codec()
    db = codec.db
    # production-rate mix: 10 ms messages twice as often as 20 ms ones
    sched = [m for k in range(n) for m in (INPUTS if k % 2 == 0 else INPUTS[:3])][:n]
    sigs = [signals(m, k) for k, m in enumerate(sched)]
    ids = [codec.message(m).frame_id for m in sched]
    frames = [codec.encode(m, s, k & 15) for k, (m, s) in enumerate(zip(sched, sigs))]
    cmsgs = {m: db.get_message_by_name(m) for m in INPUTS}
    dids = {m: codec.message(m).e2e.ids for m in INPUTS}
    print(f"bus-layer benchmark, {n} frames of the production input mix, Python {sys.version.split()[0]}, "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")

    def ours_dec():
        dec = codec.decode
        for i, d in zip(ids, frames):
            dec(i, d)

    def cantools_dec():
        dec = db.decode_message
        for i, d in zip(ids, frames):
            dec(i, d, decode_choices=False)

    row("decode (physical dict)", n, ours_dec, cantools_dec, "cantools decode")

    def ours_enc():
        enc = codec.encode
        for k, (m, s) in enumerate(zip(sched, sigs)):
            enc(m, s, k & 15)

    full = [dict(s, **{codec.message(m).crc_signal: 0, codec.message(m).counter_signal: k & 15})
            for k, (m, s) in enumerate(zip(sched, sigs))]

    def cantools_enc():
        for k, (m, s) in enumerate(zip(sched, full)):
            apply_profile2_crc(cmsgs[m].encode(s), dids[m][k & 15])

    row("encode + counter + CRC", n, ours_enc, cantools_enc, "cantools enc + e2e CRC")

    rx_frames = list(zip(ids, frames))

    smap = load_signal_map()

    def ours_rx():  # the kernel's input stage: DLC/CRC/counter/range checks + the signal map to SI
        on_frame = InputStage(codec, smap).on_frame
        for k, (i, d) in enumerate(rx_frames):
            on_frame(i, d, k * 0.002)

    def naive_rx():  # what a straightforward loop does: cantools decode + cantools CRC check
        from cantools.autosar.end_to_end import check_profile2_crc
        by_id = {cmsgs[m].frame_id: m for m in INPUTS}
        for i, d in rx_frames:
            m = by_id[i]
            check_profile2_crc(d, dids[m][d[1] & 15])
            db.decode_message(i, d, decode_choices=False)

    row("input stage (checks + map)", n, ours_rx, naive_rx, "cantools CRC + decode")

    # candump reading: write the frames as a log, read with ours and python-can's reader
    with tempfile.TemporaryDirectory() as td:
        path = os.path.join(td, "bench.log")
        with CandumpWriter(path) as w:
            for k, (i, d) in enumerate(rx_frames):
                w.write_frame(1797140510.0 + k * 0.002, i, d)

        def ours_read():
            for _ in open_log(path):
                pass

        def pycan_read():
            for _ in can.CanutilsLogReader(path):
                pass

        row("candump log -> can.Message", n, ours_read, pycan_read, "python-can reader")

        def ours_input():  # the whole bus-layer input path of a replay: read, check, map to SI
            on_frame = InputStage(codec, smap).on_frame
            for m in open_log(path):
                on_frame(m.arbitration_id, m.data, m.timestamp)

        def naive_input():  # python-can reader + cantools decode, no checks
            dec = db.decode_message
            for m in can.CanutilsLogReader(path):
                dec(m.arbitration_id, m.data)

        t_in = row("input path: read+checks+map", n, ours_input, naive_input, "python-can + cantools")
        print(f"{'':<34} bus layer alone: {n / 400 / t_in:,.0f}x real time at 400 frames/s "
              f"({t_in / n * 1e6:.1f} us per input frame)")

        def ours_write():
            with CandumpWriter(io.StringIO()) as w:
                for k, (i, d) in enumerate(rx_frames):
                    w.write_frame(k * 0.002, i, d)

        msgs = [can.Message(timestamp=k * 0.002, arbitration_id=i, data=d, is_extended_id=False)
                for k, (i, d) in enumerate(rx_frames)]

        def pycan_write():
            w = can.CanutilsLogWriter(io.StringIO())
            for m in msgs:
                w.on_message_received(m)

        row("candump log write", n, ours_write, pycan_write, "python-can writer")

    # bulk encode of one message (log generation in the sim)
    m = "EngineData"
    k = np.arange(n)
    cols = {"EngineSpeed": 2000 + 500 * np.sin(k * 0.01), "EngineTorqueActual": 150 * np.sin(k * 0.01),
            "AcceleratorPedal": 30 + 10 * np.sin(k * 0.01)}
    rows = [{s: float(v[j]) for s, v in cols.items()} for j in range(n)]

    def bulk():
        codec.encode_many(m, cols, k)

    def loop():
        enc = codec.encode
        for j, r in enumerate(rows):
            enc(m, r, j)

    row("encode_many (numpy) vs encode loop", n, bulk, loop, "Codec.encode loop")


if __name__ == "__main__":
    main()
