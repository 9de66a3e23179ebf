"""`estimator demo`: the only package that wires the plant and the estimator together.

Three threads on one in-process python-can `virtual` bus:
  sim node  -- vehicle_sim scenario -> sensor model -> Codec -> frames (input + SimTruth) on the bus,
               stamped with simulation time (preserve_timestamps), as fast as the daemon keeps up or
               paced at --speed x real time;
  daemon    -- the real `estimator run` loop (estimator.service.daemon.Daemon, clock="frames" because
               the bus carries simulation time), broadcasting ClutchTorqueEst/OutputTorqueEst/Status;
  listener  -- receives the estimate frames from the bus and decodes them.
The decoded estimates are compared with the plant's truth (evaluate/report): accuracy table on
stdout, metrics.json + figures in --out-dir (default out/demo): the same figures as `estimator plot`
(estimator/plot.py), one file each plus overview.png with all of them, the speeds the bus carried
beside the plant's.
"""
from __future__ import annotations

import sys
import threading
import time
from pathlib import Path

import can
import numpy as np

DEFAULT_SCENARIO = "city-cycle"
DEFAULT_DURATION = 30.0     # s of it: launch, 1->2->...->5 upshifts, downshifts; keeps the demo short
CHANNEL = "clutch-demo"
MAX_AHEAD = 500            # input frames in flight at most (sender waits for the daemon beyond)
STALL_S = 5.0              # the daemon read nothing for this long while frames wait for it: give up


def truth_arrays(result, step: int = 1) -> dict[str, np.ndarray]:
    """The plant's truth in the names of docs/conventions.md (what evaluate() wants), every `step`-th
    sample of the plant's save grid."""
    names = ("T_c", "T_c1", "T_c2", "T_o", "T_L", "omega_t", "omega_o", "omega_w")
    out = {"t": np.asarray(result.t, dtype=float)[::step], "phase": np.asarray(result["phase"])[::step]}
    for n in names:
        if n in result:
            out[n] = np.asarray(result[n], dtype=float)[::step]
    return out


class DemoStalled(RuntimeError):
    """The in-process daemon stopped taking frames: the demo ends with a one-line error, never waits."""


def _wait_for(daemon, th, behind, what: str) -> None:
    """Wait while `behind()` (frames the daemon has not taken yet), as long as the daemon thread lives
    and makes progress; no progress for STALL_S -> DemoStalled naming the counts."""
    pipe = daemon.pipeline
    last, t_last = pipe.n_frames_rx, time.monotonic()
    while behind() and th.is_alive():
        n = pipe.n_frames_rx
        if n != last:
            last, t_last = n, time.monotonic()
        elif time.monotonic() - t_last > STALL_S:
            raise DemoStalled(f"demo: the daemon took no frame for {STALL_S:g} s {what} (received "
                              f"{n}; {daemon.status_text()})")
        time.sleep(0.001)


class _Listener:
    def __init__(self, channel, collector):
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.collector = collector
        self.count = 0
        self.stop = threading.Event()
        self.th = threading.Thread(target=self._run, name="demo-listener", daemon=True)
        self.th.start()

    def _run(self):
        feed = self.collector.feed
        while not self.stop.is_set():
            m = self.bus.recv(0.05)
            if m is not None:
                self.count += 1
                feed(m)

    def close(self):
        self.stop.set()
        self.th.join(2)
        self.bus.shutdown()


def _figures(truth, est, frames, setup, out: Path, title: str) -> list[Path]:
    """The figures of estimator/plot.py: one file each + overview.png; the bus's speeds decoded from
    the frames the sim node sent (through the signal map, as the daemon read them)."""
    from estimator import plot

    rows = [(m.timestamp, m.arbitration_id, bytes(m.data)) for m in frames]
    measured = plot.measured_from_frames(plot.FrameArrays(rows), setup.codec, setup.signal_map,
                                         setup.calibration)
    data = plot.PlotData(est, truth, measured, title)
    paths = plot.write_figures(data, out)
    fig = plot.overview(data)
    fig.savefig(out / "overview.png", dpi=80)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return paths + [out / "overview.png"]


def run_demo(scenario: str | None = None, duration: float | None = None, profile: str = "production",
             seed: int = 0, variant: str = "improved", out_dir: str | Path = "out/demo",
             plots: bool = True, speed: float = 0.0, quiet: bool = False) -> dict:
    """Run the demo; returns {"metrics", "estimates", "truth", "daemon", "wall_s"} (CLI: exit code 0)."""
    from dbc.codec import Codec
    from estimator.service.daemon import Daemon
    from estimator.service.replay import EstimateCollector
    from estimator.service.setup import load_setup
    from vehicle_sim import scenarios, sensors, simulate
    from vehicle_sim.cli import iter_messages

    t_start = time.perf_counter()
    name = scenario or DEFAULT_SCENARIO
    if name not in scenarios.names():
        raise ValueError(f"unknown scenario {name!r} (vehicle-sim --list-scenarios)")
    if duration is None and scenario is None:
        duration = DEFAULT_DURATION
    if duration is not None and not 0 < duration <= 3600:
        raise ValueError(f"--duration must be in (0, 3600] s, got {duration:g}")
    sc = scenarios.get(name, **({"duration": duration} if duration else {}))
    result = simulate(sc)
    arrays = sensors.bus_sample_arrays(result, profile, seed, truth=True)
    codec = Codec()
    frames = list(iter_messages(arrays, codec, CHANNEL))
    t_sim = time.perf_counter() - t_start

    s = load_setup(None, {"bus": {"interface": "virtual", "channel": CHANNEL},
                          "estimator": {"variant": variant}})
    input_ids = set()

    def bus_factory(channel, filters):
        # preserve_timestamps: our estimate frames keep their input-time stamps on the virtual bus
        return can.Bus(interface="virtual", channel=channel, can_filters=filters, preserve_timestamps=True)

    daemon = Daemon(s.config, s.calibration, s.codec, install_signals=False, bus_factory=bus_factory,
                    clock="frames")
    input_ids.update(daemon.pipeline.inputs.input_ids)
    collector = EstimateCollector(codec, daemon.pipeline.tx_ids)
    listener = _Listener(CHANNEL, collector)
    failed: list[BaseException] = []

    def run_daemon():
        try:
            daemon.run()
        except BaseException as e:  # noqa: BLE001 - reported below as the demo's one-line error
            failed.append(e)

    th = threading.Thread(target=run_daemon, name="demo-daemon", daemon=True)
    th.start()
    if not daemon.ready.wait(10):
        raise RuntimeError("demo: the daemon did not open the virtual bus")
    sim_bus = can.Bus(interface="virtual", channel=CHANNEL, preserve_timestamps=True)
    n_inputs = sum(m.arbitration_id in input_ids for m in frames)
    t0 = time.perf_counter()
    sent_inputs = 0
    pipe = daemon.pipeline
    try:
        for m in frames:
            if speed > 0:
                delay = t0 + m.timestamp / speed - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
            elif sent_inputs - pipe.n_frames_rx > MAX_AHEAD:   # as fast as the daemon keeps up
                _wait_for(daemon, th, lambda: sent_inputs - pipe.n_frames_rx > MAX_AHEAD,
                          f"with {sent_inputs} of {n_inputs} input frames sent")
            sim_bus.send(m)
            sent_inputs += m.arbitration_id in input_ids
        _wait_for(daemon, th, lambda: pipe.n_frames_rx < n_inputs, f"after all {n_inputs} input frames were sent")
        time.sleep(0.1)        # the last estimate frames reach the listener
    finally:
        daemon.request_stop()
        th.join(2)
        listener.close()
        sim_bus.shutdown()
    wall = time.perf_counter() - t0
    if failed:
        raise DemoStalled(f"demo: the daemon failed: {type(failed[0]).__name__}: {failed[0]}")
    est = collector.arrays()
    # truth at 2 ms (the plant saves 1 ms): 5 truth instants per 10 ms estimate, half the scoring time
    truth = truth_arrays(result, step=max(1, round(0.002 / result.save_dt)))
    from estimator import report as rep
    from estimator.evaluate import evaluate

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    metrics = evaluate(truth, est)
    rep.write_json(metrics, out / "metrics.json")
    figs = []
    if plots:
        try:
            figs = _figures(truth, est, frames, s, out, f"demo: {name}, {profile} sensors, {variant}")
        except ImportError:
            print("note: matplotlib not installed (extra `plot`): no figures", file=sys.stderr)
    st = daemon.pipeline.stats
    if not quiet:
        print(rep.format_table(metrics, title=f"demo: {name} ({result.duration:.1f} s, {profile} sensors, "
                                              f"{variant}) — estimates decoded from the bus vs plant truth"))
        print(f"\nbus: {len(frames)} sim frames sent, daemon received {st['frames_rx']} (inputs "
              f"{st['frames_input']}, rejected {st['frames_rejected']}), sent {daemon.frames_sent}; "
              f"listener decoded {len(est['t'])} estimate pairs ({est['valid'].mean() * 100:.1f} % valid)")
        print(f"time: plant + sensors {t_sim:.1f} s, bus run {wall:.1f} s "
              f"({result.duration / wall:.1f}x real time), total {time.perf_counter() - t_start:.1f} s")
        print(f"wrote {out / 'metrics.json'}" + (f" and {len(figs)} figures in {out}/" if figs else ""))
    return {"metrics": metrics, "estimates": est, "truth": truth, "daemon": daemon, "wall_s": wall,
            "frames": len(frames)}
