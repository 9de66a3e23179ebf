"""Live: sim node -> python-can virtual bus -> daemon -> virtual bus, each in its own thread.

One paced run checks (a) estimates decoded from the bus against the truth frames on the same bus,
(b) the identity: replaying the daemon's recording reproduces every broadcast frame bit for bit.
"""
from __future__ import annotations

import threading
import time

import can
import pytest

from dbc.codec import Codec
from estimator.service.daemon import Daemon
from estimator.kernel.pipeline import Pipeline
from estimator.service.replay import EstimateCollector, TruthCollector, run_replay
from estimator.service.setup import load_setup

CODEC = Codec()
OURS = (0x300, 0x301, 0x310, 0x302, 0x312, 0x314)     # + bounds, diagnostics, plausibility


def _arrays(duration):
    """The plant's 1->2 upshift (real physics), production sensors, truth frames on."""
    from vehicle_sim import scenarios, simulate
    from vehicle_sim.sensors import bus_sample_arrays

    return bus_sample_arrays(simulate(scenarios.get("upshift-1-2", duration=duration)), "production",
                             seed=3, truth=True)


class Node:
    """A thread receiving everything on a virtual channel."""

    def __init__(self, channel):
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.frames: list[can.Message] = []
        self.stop = threading.Event()
        self.th = threading.Thread(target=self._run, daemon=True)
        self.th.start()

    def _run(self):
        while not self.stop.is_set():
            m = self.bus.recv(0.02)
            if m is not None:
                self.frames.append(m)

    def close(self):
        self.stop.set()
        self.th.join(2)
        self.bus.shutdown()


def live_run(tmp_path, channel, duration=3.0, **cfg):
    from vehicle_sim.cli import send_on_bus

    over = {"bus": {"interface": "virtual", "channel": channel}, "estimator": {"variant": "improved"},
            "recording": {"enabled": True, "path": str(tmp_path / "rec.log"), "max_bytes": 0}}
    for k, v in cfg.items():
        over.setdefault(k, {}).update(v)
    s = load_setup(None, over)
    d = Daemon(s.config, s.calibration, s.codec, install_signals=False)
    th = threading.Thread(target=d.run, daemon=True)
    th.start()
    listener = Node(channel)
    sim = can.Bus(interface="virtual", channel=channel)
    time.sleep(0.1)
    send_on_bus(_arrays(duration), CODEC, sim, speed=1.0)
    time.sleep(0.3)
    d.request_stop()
    th.join(2)
    assert not th.is_alive()
    time.sleep(0.1)                   # the listener drains the last frames
    listener.close()
    sim.shutdown()
    return s, d, listener.frames


def _input_starved(rec_log) -> float:
    """The largest gap between two received frames of one input ID in the daemon's recording, in units of
    that ID's median period: > 3 (the default timeout factor) is an input timeout the daemon rightly
    reports as invalid estimates (the sender thread starved on a loaded machine)."""
    stamps: dict[int, list[float]] = {}
    for m in can.LogReader(str(rec_log)):
        if m.arbitration_id not in OURS and m.is_rx:
            stamps.setdefault(m.arbitration_id, []).append(m.timestamp)
    worst = 0.0
    for ts in stamps.values():
        gaps = sorted(b - a for a, b in zip(ts, ts[1:]))
        if len(gaps) > 10 and gaps[len(gaps) // 2] > 0:
            worst = max(worst, gaps[-1] / gaps[len(gaps) // 2])
    return worst


def test_live_estimates_match_truth_and_replay_of_recording_is_bit_identical(tmp_path):
    s, d, frames = live_run(tmp_path, "live-identity")
    ours = [m for m in frames if m.arbitration_id in OURS]
    assert len(ours) == d.frames_sent > 300
    # (a) identity: replay of the recording == what went out on the bus, bit for bit, in order
    #     (the live daemon ran the scalar front end, the replay runs the batch one over the recording)
    p = Pipeline(s.config, s.calibration, s.codec)
    out = tmp_path / "replayed.log"
    res = run_replay([tmp_path / "rec.log"], p, out_path=out)
    replayed = [(m.arbitration_id, bytes(m.data)) for m in can.LogReader(str(out))]
    sent = [(m.arbitration_id, bytes(m.data)) for m in ours]
    assert res.frames_out == len(replayed) == len(sent)
    assert replayed == sent
    # and the recording's own ` T` lines carry the same frames with the same stamps
    rec_tx = [(round(m.timestamp, 6), m.arbitration_id, bytes(m.data))
              for m in can.LogReader(str(tmp_path / "rec.log")) if m.arbitration_id in OURS]
    rep = [(round(m.timestamp, 6), m.arbitration_id, bytes(m.data)) for m in can.LogReader(str(out))]
    assert rec_tx == rep
    # (b) estimates decoded from the bus vs the truth frames the sim put on the same bus
    est, truth = EstimateCollector(CODEC, {"ClutchTorqueEst": 0x300, "OutputTorqueEst": 0x301,
                                           "EstimatorStatus": 0x310}), TruthCollector(CODEC)
    for m in frames:
        est.feed(m)
        truth.feed(m)
    e, t = est.arrays(), truth.arrays()
    # the observers settle in the first ~0.8 s of a 3 s run (73 % valid in replay). On a loaded 2-core
    # machine the sim's sender thread can starve for tens of ms: the daemon then sees an input timeout and
    # (rightly) reports invalid estimates — seen 0-67 % valid with 3 busy loops beside a load of 8, main and
    # branch alike. That is not the daemon's fault; (a) held, (b) needs a sender that kept pace.
    starved = _input_starved(tmp_path / "rec.log")
    if starved > 3.0:
        pytest.skip(f"(b) not checked: the sender starved (input gap {starved:.1f}x its period; the daemon "
                    f"rightly went invalid, {e['valid'].mean():.0%} valid); (a) identity held")
    assert e["valid"].mean() > 0.3
    from estimator.evaluate import evaluate

    # live stamps: the receive time of the estimate frames and of the truth frames (same clock)
    m = evaluate(t, e, signals=("T_c", "T_c1", "T_c2", "T_o"))
    nrmse = {k: m["signals"][k]["windows"]["all"]["nrmse"] for k in ("T_c", "T_c1", "T_c2", "T_o")}
    # Live, the virtual bus stamps each frame when the sim thread sends it: on a loaded 2-core machine
    # that thread wakes up late by up to several ms, which jitters the inputs' time base (and the truth's
    # stamps) beyond the sensor model's; seen here T_c 2.5-6.6 %, T_o 7-39 %. The deterministic accuracy
    # check (sim-time stamps) is test_svc_demo.py; this one only proves the live chain estimates.
    assert nrmse["T_c"] < 0.15, nrmse


def test_listen_only_sends_nothing_but_still_estimates(tmp_path):
    s, d, frames = live_run(tmp_path, "live-listen", duration=1.0, bus={"listen_only": True})
    assert d.frames_sent == 0
    assert not [m for m in frames if m.arbitration_id in OURS]
    assert d.pipeline.stats["estimates"] > 50 and d.pipeline.stats["frames_input"] > 300
    assert d.recorder is None and (tmp_path / "rec.log").stat().st_size > 0   # computed ones recorded


def test_bus_error_on_recv_reopens_and_resumes(tmp_path, monkeypatch):
    """recv raising OSError (interface down) is counted, the bus reopened, the loop keeps running."""
    s = load_setup(None, {"bus": {"interface": "virtual", "channel": "live-err"},
                          "estimator": {"variant": "paper"}})
    opened = []

    class Flaky:
        def __init__(self, ch, filters):
            self.bus = can.Bus(interface="virtual", channel=ch, can_filters=filters)
            self.n = 0
            opened.append(self)

        def recv(self, timeout=None):
            self.n += 1
            if len(opened) == 1 and self.n == 3:
                raise can.CanOperationError("Error receiving: Network is down", 100)
            return self.bus.recv(timeout)

        def send(self, msg, timeout=None):
            self.bus.send(msg, timeout)

        def shutdown(self):
            self.bus.shutdown()

    monkeypatch.setattr("estimator.service.daemon.BACKOFF", (0.05,))
    d = Daemon(s.config, s.calibration, s.codec, install_signals=False, bus_factory=Flaky)
    th = threading.Thread(target=d.run, daemon=True)
    th.start()
    deadline = time.monotonic() + 3
    while len(opened) < 2 and time.monotonic() < deadline:
        time.sleep(0.02)
    d.request_stop()
    th.join(2)
    assert not th.is_alive() and len(opened) == 2 and d.errors.get("bus_error") == 1


@pytest.mark.parametrize("interface", ["nosuchbus"])
def test_unknown_interface_is_a_setup_error(interface):
    from estimator.service.daemon import BusSetupError

    s = load_setup(None, {"bus": {"interface": interface, "channel": "x"}, "estimator": {"variant": "paper"}})
    d = Daemon(s.config, s.calibration, s.codec, install_signals=False)
    with pytest.raises(BusSetupError, match="unknown CAN interface"):
        d.run()


def test_separate_tx_channel(tmp_path):
    """Receive on one channel, transmit on another: estimates appear only on the TX channel."""
    from vehicle_sim.cli import send_on_bus

    s = load_setup(None, {"bus": {"interface": "virtual", "channel": "split-rx", "tx_channel": "split-tx"},
                          "estimator": {"variant": "improved"}})
    d = Daemon(s.config, s.calibration, s.codec, install_signals=False)
    th = threading.Thread(target=d.run, daemon=True)
    th.start()
    assert d.ready.wait(10)
    on_rx, on_tx = Node("split-rx"), Node("split-tx")
    sim = can.Bus(interface="virtual", channel="split-rx")
    send_on_bus(_arrays(1.0), CODEC, sim, speed=1.0)
    time.sleep(0.2)
    d.request_stop()
    th.join(2)
    time.sleep(0.1)
    on_rx.close(), on_tx.close(), sim.shutdown()
    assert not [m for m in on_rx.frames if m.arbitration_id in OURS]
    assert len([m for m in on_tx.frames if m.arbitration_id in OURS]) == d.frames_sent > 150
