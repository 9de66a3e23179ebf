"""Compiled replay, I/O stage: the vectorised per-frame input work (estimator/compiled/inputs_batch.py) and
the output side (estimator/compiled/outputs_batch.py) equal the reference per-frame code paths bit for bit.

Every expected value comes from the reference objects themselves: `Pipeline.on_frame` (own / ignored /
input), `RxChecker.check_raw` on a state reset before each frame (DLC, CRC, the counter it keeps),
`InputStage.on_frame` of a no-E2E stage (decode + range + map: what an accepted frame gives the core),
`Pipeline._frame` (output bytes), `EstimateCollector`, `TruthCollector`, `replay.write_csv`.
"""
from __future__ import annotations

import math
import random
import shutil
import subprocess
import sys
from collections import Counter
from pathlib import Path

import can
import numpy as np
import pytest
from test_bus_shared import shared_file

from dbc.codec import Codec
from dbc.e2e import profile2_crc
from estimator.calibration import load_calibration
from estimator.compiled import inputs_batch as ib
from estimator.compiled import outputs_batch as ob
from estimator.config import load_config
from estimator.observers.base import MEASUREMENT_NAMES
from estimator.service.inputs import InputStage
from estimator.service.pipeline import CLUTCH_MSG, OUTPUT_MSG, STATUS_MSG, Pipeline
from estimator.service.replay import EstimateCollector, TruthCollector, write_csv
from estimator.service.signal_map import load_signal_map

CAL = load_calibration()
MIDX = {n: i for i, n in enumerate(MEASUREMENT_NAMES)}


# ------------------------------------------------------------------------------------------ helpers
def frame_arrays(msgs):
    try:
        from estimator.service.io.frames import FrameArrays
    except ImportError:   # pragma: no cover - before io/frames.py existed
        FrameArrays = None
    if FrameArrays is not None:
        return FrameArrays.from_messages(msgs)
    from types import SimpleNamespace

    n = len(msgs)
    w = max([8] + [len(m.data) for m in msgs])
    data = np.zeros((n, w), np.uint8)
    for i, m in enumerate(msgs):
        data[i, :len(m.data)] = np.frombuffer(bytes(m.data), np.uint8)
    return SimpleNamespace(timestamp=np.array([m.timestamp for m in msgs], np.float64),
                           arbitration_id=np.array([m.arbitration_id for m in msgs], np.int64),
                           is_extended=np.array([m.is_extended_id for m in msgs], bool),
                           length=np.array([len(m.data) for m in msgs], np.int64), data=data)


def vehicle_sim_log(path: Path, scenario: str, duration: float, seed: int) -> list[can.Message]:
    exe = shutil.which("vehicle-sim", path=str(Path(sys.executable).parent)) or shutil.which("vehicle-sim")
    if exe is None:
        pytest.skip("vehicle-sim not installed")
    subprocess.run([exe, "--scenario", scenario, "--log", str(path), "--duration", str(duration),
                    "--seed", str(seed)], check=True, capture_output=True)
    from estimator.service.io import open_log

    return list(open_log(path))


def msg(t, aid, data, ext=False):
    return can.Message(timestamp=t, arbitration_id=aid, data=bytes(data), is_extended_id=ext)


def bits(x):
    return np.asarray(x, np.float64).view(np.uint64)


def reset(st):
    st.last_counter = None
    st.same_count = 0
    st.last_t = None
    st.timed_out = True


def reference_inputs(make_pipeline, make_stage, msgs):
    """Per-frame expectations from the reference code paths (see the module docstring)."""
    n = len(msgs)
    p = make_pipeline()
    chk = make_pipeline().inputs          # its rx states are reset before every frame
    noe2e = make_stage(True)              # every frame of the right length is accepted
    names = list(chk.rx._states)
    range_names = [[r[0] for r in st.range] for st in chk.rx._states.values()]
    exp = {k: np.zeros(n, dt) for k, dt in (("kind", np.int8), ("msg", np.int16), ("t_us", np.int64),
                                            ("dlc_ok", bool), ("crc_ok", bool), ("counter", np.int16),
                                            ("present", np.uint32), ("invalid_meas", np.uint32),
                                            ("n_range", np.int16), ("range_sig", np.int64))}
    exp["msg"][:] = -1
    exp["counter"][:] = -1
    exp["value"] = np.zeros((n, len(MEASUREMENT_NAMES)))
    check_counter = np.zeros(n, bool)
    orders = []
    for i, m in enumerate(msgs):
        exp["t_us"][i] = round(m.timestamp * 1e6)
        before = dict(p.stats)
        p.on_frame(m)
        if p.stats["frames_own"] > before["frames_own"]:
            exp["kind"][i] = 1
            continue
        if p.stats["frames_ignored"] > before["frames_ignored"]:
            continue
        exp["kind"][i] = 2
        aid, data = m.arbitration_id, bytes(m.data)
        exp["msg"][i] = names.index(aid)
        st = chk.rx._states[aid]
        reset(st)
        res = chk.rx.check_raw(m.timestamp, aid, data)
        if res.error_kind == "dlc":
            continue
        exp["dlc_ok"][i] = True
        exp["crc_ok"][i] = res.error_kind != "crc"
        if exp["crc_ok"][i]:
            check_counter[i] = True
            exp["counter"][i] = -1 if st.last_counter is None else st.last_counter
        rbs = Counter(noe2e.rx.range_by_signal)
        nr = noe2e.rx.counts["range"]
        out = noe2e.on_frame(aid, data, m.timestamp)
        assert out is not None
        exp["n_range"][i] = noe2e.rx.counts["range"] - nr
        for s in noe2e.rx.range_by_signal - rbs:
            exp["range_sig"][i] |= 1 << range_names[exp["msg"][i]].index(s)
        order = []
        for meas, v in out:
            if v is None:
                exp["invalid_meas"][i] |= 1 << MIDX[meas]
            else:
                exp["present"][i] |= 1 << MIDX[meas]
                exp["value"][i, MIDX[meas]] = float(v)
                order.append(MIDX[meas])
        orders.append((i, order))
    return exp, check_counter, orders


def compare_inputs(make_pipeline, make_stage, msgs, *, expect_fallback=None):
    pipe = make_pipeline()
    assert ib.supported(pipe) is None
    b = ib.prepare_inputs(pipe, frame_arrays(msgs))
    exp, check_counter, orders = reference_inputs(make_pipeline, make_stage, msgs)
    assert b.n == len(msgs)
    for k in ("kind", "msg", "t_us", "dlc_ok", "present", "invalid_meas", "n_range", "range_sig"):
        got = getattr(b, k)
        bad = np.flatnonzero(got != exp[k])
        assert bad.size == 0, (k, bad[:5], got[bad[:5]], exp[k][bad[:5]], [msgs[j] for j in bad[:3]])
        assert got.dtype == exp[k].dtype, k
    d = b.dlc_ok
    assert np.array_equal(b.crc_ok[d], exp["crc_ok"][d])
    assert np.array_equal(b.counter[check_counter], exp["counter"][check_counter])
    assert np.array_equal(bits(b.value), bits(exp["value"])), "values not bit-identical"
    for i, order in orders:    # the kernel's core.update order: order_of_msg filtered by present
        m = b.msg[i]
        emitted = [x for x in b.order_of_msg[m, :b.n_order_of_msg[m]] if b.present[i] >> x & 1]
        assert emitted == order
    # per-message static info against the reference stage
    st_in = pipe.inputs
    states = list(st_in.rx._states.values())
    assert b.msg_names == [st.name for st in states]
    assert b.frame_id.tolist() == list(st_in.rx._states)
    assert [None if math.isnan(x) else x for x in b.timeout_s] == [st.timeout for st in states]
    assert b.check_e2e.tolist() == [st.check_e2e for st in states]
    assert b.counter_mod.tolist() == [st.counter_mod for st in states]
    assert b.max_delta.tolist() == [st.max_delta for st in states]
    assert b.bit.tolist() == [st_in.bits[st.name] for st in states]
    assert b.required_mask == st_in.required_mask and b.stuck_after == st_in.rx.stuck_after
    # what InputStage.timeouts marks invalid when every message times out at once
    stage = make_pipeline().inputs
    stage._timed_out = set()              # as after every message was received once
    _, invalid = stage.timeouts(1e6)
    by_name = {nm: [MEASUREMENT_NAMES[x] for x in b.meas_of_msg[j, :b.n_meas_of_msg[j]]]
               for j, nm in enumerate(b.msg_names)}
    assert invalid == [x for nm in sorted(by_name) for x in by_name[nm]]
    return b, exp


# ------------------------------------------------------------------------------------------ fixtures
@pytest.fixture(scope="module")
def sim_msgs(tmp_path_factory):
    return vehicle_sim_log(tmp_path_factory.mktemp("sim") / "city.log", "city-cycle", 6.0, 5)


def ours_factories(over=None):
    cfg = load_config(None, over or {})
    codec = Codec()

    def make_pipeline():
        return Pipeline(cfg, CAL, codec)

    def make_stage(no_e2e):
        return InputStage(codec, load_signal_map(None), no_e2e=no_e2e, timeout_factor=cfg.timeouts.factor)
    return make_pipeline, make_stage


def _set_field(data: bytearray, start: int, length: int, raw: int) -> None:
    x = int.from_bytes(data, "little")
    mask = ((1 << length) - 1) << start
    x = (x & ~mask) | ((raw << start) & mask)
    data[:] = x.to_bytes(len(data), "little")


def corrupted(msgs, codec, seed=7):
    """Copies of `msgs` with CRC flips, wrong DLCs, out-of-range values (gear 14/15, random payloads with
    a correct CRC), rewritten counters, foreign IDs, 29-bit twins, our own IDs, odd timestamps."""
    rng = random.Random(seed)
    by_id = {s.frame_id: s for s in codec.messages}
    out = []
    for m in msgs:
        data = bytearray(m.data)
        spec = by_id.get(m.arbitration_id)
        t = m.timestamp
        r = rng.random()
        ext = False
        aid = m.arbitration_id
        if spec is not None and spec.e2e is not None and spec.name.startswith(("Engine", "Trans", "Wheel",
                                                                                  "Chassis")):
            if r < 0.05:
                data[0] ^= 0x5A                                        # bad CRC
            elif r < 0.08:
                data = data[:rng.choice((0, 5, 7))]                     # wrong DLC
            elif r < 0.20:
                if spec.name == "TransmissionOutput":                  # gear 14 (invalid) / 15, 13
                    _set_field(data, rng.choice((12, 32)), 4, rng.choice((13, 14, 15)))
                else:                                                   # random payload
                    for j in range(2, len(data)):
                        data[j] = rng.randrange(256)
                data[0] = profile2_crc(data, spec.e2e.ids[data[1] & 0x0F])
            elif r < 0.26:                                              # rewritten counter
                data[1] = (data[1] & 0xF0) | rng.randrange(16)
                data[0] = profile2_crc(data, spec.e2e.ids[data[1] & 0x0F])
            elif r < 0.29:
                ext = True                                              # 29-bit twin
            elif r < 0.31:
                aid = rng.choice((0x555, 0x7FF, 0x1ABCDE))              # foreign
                ext = aid > 0x7FF
            elif r < 0.33:
                aid = rng.choice((0x300, 0x301, 0x310))                 # our own output IDs
            elif r < 0.35:
                t = round(t * 1e6) / 1e6 + rng.choice((0.5e-6, -0.5e-6, 0.4999999e-6, 1.5e-6))
        out.append(msg(t, aid, data, ext))
    return out


# ------------------------------------------------------------------------------------------ inputs
def test_t_us_is_python_round():
    rng = np.random.default_rng(3)
    k = rng.integers(0, 10**10, 20000)
    ts = np.concatenate([(k + 0.5) / 1e6, (2 * k + 1) / 2e6, rng.random(20000) * 1e5, k / 1e6,
                         np.array([0.0, 2.5e-6, 3.5e-6, 1e-7, 1700000000.0000005, 1700000000.1234565])])
    got = np.rint(ts * 1e6).astype(np.int64)
    assert got.tolist() == [round(float(t) * 1e6) for t in ts]
    fa = frame_arrays([msg(float(t), 0x555, b"") for t in ts[:500]])
    assert ib.prepare_inputs(ours_factories()[0](), fa).t_us.tolist() == [round(float(t) * 1e6) for t in ts[:500]]


def test_sim_log_equals_reference(sim_msgs):
    mp, ms = ours_factories()
    b, exp = compare_inputs(mp, ms, sim_msgs)
    assert (b.kind == 2).sum() > 1000 and b.crc_ok[b.kind == 2].all() and b.present.any()


@pytest.mark.parametrize("scalar", [False, True])
def test_corrupted_log_equals_reference(sim_msgs, scalar, monkeypatch):
    if scalar:      # the row-by-row path (multiplexed/float messages) on the same frames
        monkeypatch.setattr(ib, "_vectorisable", lambda codec, spec: False)
        sim_msgs = sim_msgs[:4000]
    mp, ms = ours_factories()
    frames = corrupted(sim_msgs, Codec())
    b, exp = compare_inputs(mp, ms, frames)
    k2 = b.kind == 2
    # the corruptions are really there (the comparison above covered each kind of case)
    assert (b.kind == 1).any() and ((b.kind == 0) & (b.msg == -1)).sum() > (b.kind == 0).sum() * 0 + 10
    assert (k2 & ~b.dlc_ok).sum() > 10 and (k2 & b.dlc_ok & ~b.crc_ok).sum() > 10
    assert (b.n_range > 0).sum() > 10 and (b.invalid_meas != 0).sum() > 10
    assert (b.invalid_meas & (1 << MIDX["gear_actual"])).any()


def test_no_e2e_and_29bit_output_ids(sim_msgs):
    """e2e off (no counters, no CRC) and our status ID 29-bit: still equal to the reference."""
    over = {"estimator": {"e2e": False}, "tx": {"status_id": 0x18FF0010}}
    mp, ms = ours_factories(over)
    frames = corrupted(sim_msgs[:3000], Codec(), seed=11)
    frames += [msg(frames[-1].timestamp + 0.001, 0x18FF0010, bytes(8), True)]
    b, _ = compare_inputs(mp, ms, frames)
    assert not b.check_e2e.any() and (b.counter == -1).all() and b.kind[-1] == 1


def _prod_frames(codec, smap, rng, n, special=()):
    """Frames of the map's messages: random raw payloads (every field value, multiplexers, invalid
    choices), cantools-encoded random physical values, wrong lengths, and `special` (msg, signals)."""
    db = codec.db
    msgs = [db.get_message_by_name(m) for m in smap.messages]
    out = []
    t = 0.0
    for k in range(n):
        t += 0.0007 + rng.random() * 0.0006
        m = rng.choice(msgs)
        r = rng.random()
        if r < 0.5:
            data = bytes(rng.randrange(256) for _ in range(m.length))
        elif r < 0.9:
            vals = {}
            for s in m.signals:
                lo = s.minimum if s.minimum is not None else 0
                hi = s.maximum if s.maximum is not None else 2 ** min(s.length, 16) - 1
                vals[s.name] = lo + (hi - lo) * rng.random() if s.scale != 1 or s.offset else \
                    rng.randint(int(lo), int(hi))
            try:
                data = m.encode(vals, strict=False)
            except Exception:
                data = bytes(m.length)
        elif r < 0.95:
            data = bytes(rng.randrange(256) for _ in range(rng.choice((0, 4, m.length - 1, 12))))
        else:
            data = bytes(m.length)
        out.append(msg(t, m.frame_id, data))
    for name, sig in special:
        m = db.get_message_by_name(name)
        vals = {s.name: (s.minimum if s.minimum is not None and s.minimum > 0 else 0) for s in m.signals}
        vals.update(sig)
        t += 0.001
        out.append(msg(t, m.frame_id, m.encode(vals, strict=False)))
    out.append(msg(t + 0.001, 0x7FE, bytes(8)))
    out.append(msg(t + 0.002, msgs[0].frame_id, bytes(msgs[0].length), True))
    return out


def test_hyundai_map_equals_reference():
    dbc = shared_file("dbc", "hyundai_2015_ccan.dbc")
    from estimator.service.setup import load_setup

    setup = load_setup(None, {"files": {"dbc": str(dbc), "signal_map": "hyundai_2015_ccan"}})

    def make_pipeline():
        return Pipeline(setup.config, setup.calibration, setup.codec, out_codec=setup.out_codec)

    def make_stage(no_e2e):
        return InputStage(setup.codec, setup.signal_map, no_e2e=no_e2e,
                          timeout_factor=setup.config.timeouts.factor)

    frames = _prod_frames(setup.codec, setup.signal_map, random.Random(5), 4000,
                          special=[("TCU12", {"CUR_GR": g}) for g in range(16)]
                          + [("TCU13", {"CF_Tcu_TarGr": g}) for g in range(16)])
    b, exp = compare_inputs(make_pipeline, make_stage, frames)
    assert (b.counter >= 0).sum() > 1000 and b.has_counter.sum() == 5
    assert (b.n_range > 0).any() and (b.kind == 2).sum() > 3500
    m = b.msg_names.index("EMS12")               # multiplexed: the scalar path
    assert (b.present[b.msg == m] != 0).any()


def test_ford_map_equals_reference():
    """Big-endian signals, an invalid list on a float-scaled signal, a gear remap (14 -> 15)."""
    codec = Codec(shared_file("dbc", "ford_lincoln_base_pt.dbc"))
    smap = load_signal_map("ford_lincoln_base_pt")
    cfg = load_config(None, {})

    def make_stage(no_e2e):
        return InputStage(codec, smap, no_e2e=no_e2e, timeout_factor=cfg.timeouts.factor)

    def make_pipeline():
        return Pipeline(cfg, CAL, codec, inputs=make_stage(False))

    special = [("PowertrainData_10", {"GearPos_D_Actl": g}) for g in range(16)]
    special += [("TransData_3", {"TrnAout_W_ActlUnfilt": v}) for v in (3276.6, 3276.7, 3276.5, 0.1, 123.4)]
    frames = _prod_frames(codec, smap, random.Random(9), 3000, special)
    b, exp = compare_inputs(make_pipeline, make_stage, frames)
    g = MIDX["gear_actual"]
    gears = b.value[(b.present >> g & 1).astype(bool), g]
    assert 15.0 in gears and 14.0 not in gears and 12.0 not in gears
    w = MIDX["omega_out"]
    assert ((b.msg == b.msg_names.index("TransData_3")) & b.dlc_ok & ~(b.present >> w & 1).astype(bool)).any()


@pytest.mark.parametrize("dbc", [None, "hyundai_2015_ccan.dbc", "ford_lincoln_base_pt.dbc"])
def test_vector_decoder_equals_scalar(dbc):
    """Every message numpy decodes (multiplexed ones included) against the reference decoder
    (Codec.decode_spec: the generated one, or cantools), random payloads: values, int/float types,
    which signals a frame has, and the frames cantools refuses."""
    from dbc.codec import DecodeError

    codec = Codec(None if dbc is None else shared_file("dbc", dbc))
    rng = np.random.default_rng(1)
    n = n_mux = n_bad = 0
    for spec in codec.messages:
        if not ib._vectorisable(codec, spec):
            continue
        D = rng.integers(0, 256, (200, spec.length), dtype=np.uint8)
        got, pres, bad = ib._decode_vec(codec, spec, D)
        for r in range(D.shape[0]):
            if bad is not None and bad[r]:
                with pytest.raises(DecodeError):
                    codec.decode_spec(spec, bytes(D[r]))
                n_bad += 1
                continue
            ref = codec.decode_spec(spec, bytes(D[r]))
            have = {name for name, m in pres.items() if m is None or m[r]}
            assert have == set(ref), (spec.name, have ^ set(ref))
            for name, v in ref.items():
                g = got[name][r]
                assert type(v) is (int if got[name].dtype.kind == "i" else float), (spec.name, name)
                assert g == v and (isinstance(v, int) or bits(g) == bits(v)), (spec.name, name, g, v)
        n += 1
        n_mux += spec._dec is None
    assert n >= 3
    if dbc == "hyundai_2015_ccan.dbc":
        assert n_mux >= 2 and ib._vectorisable(codec, codec.message("EMS12"))


# ------------------------------------------------------------------------------------------ outputs
def _pipelines(over=None):
    cfg = load_config(None, over or {})
    return Pipeline(cfg, CAL, Codec()), Pipeline(cfg, CAL, Codec())


def random_events(rng, m):
    """An output event stream: mostly clutch+output pairs of one step, and lone/duplicated frames,
    mismatched steps, status frames in between; values beyond the DBC limits (saturation)."""
    kind, vals = [], []
    step = 0
    while len(kind) < m:
        r = rng.random()
        step = (step + 1) & 0xFF
        valid = rng.randrange(2)
        tq = [rng.gauss(0, 800) if rng.random() < 0.9 else rng.choice((-1, 1)) * rng.uniform(1900, 5000)
              for _ in range(3)]
        to = [rng.gauss(0, 5000) if rng.random() < 0.9 else rng.choice((-1, 1)) * rng.uniform(15000, 40000)
              for _ in range(2)]
        c = [valid, step] + tq + [0.0]
        o = [rng.randrange(2) if rng.random() < 0.1 else valid,
             step if rng.random() < 0.9 else rng.randrange(256)] + to + [0.0, 0.0]
        s = [rng.randrange(5), rng.randrange(3), rng.randrange(256), rng.randrange(65536), rng.randrange(256),
             rng.randrange(256)]
        if r < 0.6:
            seq = [(0, c), (1, o)]
        elif r < 0.7:
            seq = [(0, c), (2, s), (1, o)]
        elif r < 0.8:
            seq = [(0, c)]
        elif r < 0.9:
            seq = [(1, o)]
        else:
            seq = [(2, s)]
        for k, v in seq:
            kind.append(k)
            vals.append(v)
    return (np.array(kind[:m], np.int8), np.cumsum(np.full(m, 0.01)) + 1.0,
            np.array([rng.randrange(16) for _ in range(m)], np.int64), np.array(vals[:m], np.float64))


def reference_frames(p, ev_kind, ev_t, ev_counter, ev_vals):
    out = []
    for k, t, c, v in zip(ev_kind.tolist(), ev_t.tolist(), ev_counter.tolist(), ev_vals.tolist()):
        name = ob.EVENT_MESSAGES[k]
        sigs = {}
        for j, s in enumerate(ob.EVENT_SIGNALS[k]):
            # as the pipeline passes them: ints for flags/steps/status fields, floats for torques
            sigs[s] = v[j] if (k != 2 and j >= 2) else int(v[j])
        if k == 2:
            sigs["RxDropCount"] = 0          # set by the live shell only (daemon receive losses): 0 in replay
        p._counters[name] = c
        out.append(p._frame(name, sigs, t))
    return out


@pytest.mark.parametrize("over", [None, {"tx": {"clutch_id": 0x200, "output_id": 0x18FF0001,
                                                "status_id": 0x800}}])
def test_encode_events_equals_pipeline_frame(over):
    rng = random.Random(2)
    pref, pb = _pipelines(over)
    ev = random_events(rng, 4000)
    ref = reference_frames(pref, *ev)
    aid, ext, data, length = ob.encode_events(pb, *ev)
    assert aid.tolist() == [m.arbitration_id for m in ref]
    assert ext.tolist() == [m.is_extended_id for m in ref]
    assert length.tolist() == [len(m.data) for m in ref]
    assert [bytes(data[i, :length[i]]) for i in range(len(ref))] == [bytes(m.data) for m in ref]
    assert not data[:, 8:].any() and data.shape[1] >= 8
    assert pref.out_codec.saturations == pb.out_codec.saturations and sum(pb.out_codec.saturations.values()) > 50


def test_estimates_and_states_equal_collector(tmp_path):
    rng = random.Random(4)
    pref, pb = _pipelines()
    ev = random_events(rng, 3000)
    ref = reference_frames(pref, *ev)
    col = EstimateCollector(pref.out_codec, pref.tx_ids)
    for m in ref:
        col.feed(m)
    aid, _, data, _ = ob.encode_events(pb, *ev)
    got = ob.estimates_from_events(pb.out_codec, pb.tx_ids, ev[1], aid, data)
    want = col.arrays()
    assert set(got) == set(want) and len(want["t"]) > 1000
    for k in want:
        assert got[k].dtype == want[k].dtype and got[k].shape == want[k].shape, k
        assert np.array_equal(got[k], want[k]), k
    assert ob.states_from_events(pb.out_codec, pb.tx_ids, ev[1], aid, data) == col.states
    # empty streams
    e = ob.estimates_from_events(pb.out_codec, pb.tx_ids, ev[1][:0], aid[:0], data[:0])
    w = EstimateCollector(pref.out_codec, pref.tx_ids).arrays()
    assert all(e[k].shape == w[k].shape and e[k].dtype == w[k].dtype for k in w)
    # CSV: same bytes as replay.write_csv, also with awkward values
    for est in (want, _awkward(want), e):
        write_csv(tmp_path / "a.csv", est)
        ob.write_csv_arrays(tmp_path / "b.csv", est)
        assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()


def _awkward(est):
    e = {k: v.copy() for k, v in est.items()}
    n = len(e["t"])
    odd = np.array([-0.0, 1e-7, 1e20, -123456789.0, 0.5, 2.5, 1e-300, math.inf, -math.inf, math.nan, 99999.95])
    for k in ("T_c", "T_c1", "T_c2", "T_o", "T_L"):
        e[k][:len(odd)] = odd
        e[k][len(odd):] *= 1.000001
    e["t"][:4] = [0.0000005, 1e9 + 0.1234565, 12.3456785, -1.0]
    e["step"][:2] = [255.0, 0.0]
    assert n > len(odd)
    return e


def test_truth_equals_collector(sim_msgs):
    codec = Codec()

    def ref(frames):
        tc = TruthCollector(codec)
        for m in frames:
            tc.feed(m)
        return tc.arrays() if tc else None

    frames = list(sim_msgs)
    tid = codec.message("SimTruthClutch").frame_id
    i = next(j for j, m in enumerate(frames) if m.arbitration_id == tid)
    frames[i] = msg(frames[i].timestamp, tid, bytes(frames[i].data)[:5])        # too short: skipped
    frames.insert(i + 1, msg(frames[i].timestamp, tid, bytes(frames[i + 2].data), True))   # 29-bit: still fed
    want = ref(frames)
    got = ob.truth_from_frames(codec, frame_arrays(frames))
    assert want is not None and set(got) == set(want) and len(want["t"]) > 100
    for k in want:
        assert got[k].dtype == want[k].dtype and np.array_equal(bits(got[k]), bits(want[k])), k
    assert ob.truth_from_frames(codec, frame_arrays([m for m in frames if m.arbitration_id != tid][:50])) is None
    assert ref([m for m in frames if m.arbitration_id != tid][:50]) is None


def test_custom_map_float_invalid_and_own_id_collision(sim_msgs, tmp_path):
    """round(v, 6) exclusions on a scaled signal (0.1 bar/bit: 12.3, 100.1 bar are no value), and an
    output ID equal to an input ID (own frames are checked first: never inputs)."""
    import tomllib

    from estimator.service.signal_map import MAPS_DIR, parse_signal_map

    doc = tomllib.loads((MAPS_DIR / "ours.toml").read_text())
    doc["measurements"]["p_brake"]["invalid"] = [12.3, 100.1]
    smap = parse_signal_map(doc)
    cfg = load_config(None, {"tx": {"clutch_id": 0x120}})
    codec = Codec()

    def make_stage(no_e2e):
        return InputStage(codec, smap, no_e2e=no_e2e, timeout_factor=cfg.timeouts.factor)

    def make_pipeline():
        return Pipeline(cfg, CAL, codec, inputs=make_stage(False))

    rng = random.Random(3)
    spec = codec.message("ChassisData")
    frames = []
    for m in sim_msgs[:4000]:
        if m.arbitration_id == spec.frame_id and rng.random() < 0.5:
            data = bytearray(m.data)
            _set_field(data, 16, 12, rng.choice((123, 1001, 124, 1000)))
            data[0] = profile2_crc(data, spec.e2e.ids[data[1] & 0x0F])
            m = msg(m.timestamp, m.arbitration_id, data)
        frames.append(m)
    b, _ = compare_inputs(make_pipeline, make_stage, frames)
    pb = MIDX["p_brake"]
    rows = b.msg == b.msg_names.index("ChassisData")
    assert (rows & ~(b.present >> pb & 1).astype(bool)).sum() > 20 and (b.present >> pb & 1).sum() > 20
    assert (b.kind[np.array([m.arbitration_id == 0x120 for m in frames])] == 1).all()


def test_empty_inputs_and_events():
    from estimator.service.io.frames import FrameArrays

    p = ours_factories()[0]()
    b = ib.prepare_inputs(p, FrameArrays.empty())
    assert b.n == 0 and b.value.shape == (0, len(MEASUREMENT_NAMES)) and len(b.msg_names) == 5
    aid, ext, data, length = ob.encode_events(p, np.zeros(0, np.int8), np.zeros(0), np.zeros(0, np.int64),
                                              np.zeros((0, 6)))
    assert aid.shape == (0,) and data.shape == (0, 8)
    assert ob.truth_from_frames(p.out_codec, FrameArrays.empty()) is None
    assert ob.states_from_events(p.out_codec, p.tx_ids, np.zeros(0), aid, data) == []


_MUX_DBC = '''VERSION ""

NS_ :

BS_:

BU_: ECU

BO_ 1280 MuxMsg: 8 ECU
 SG_ MuxSel M : 0|2@1+ (1,0) [0|3] "" ECU
 SG_ SigA m0 : 8|16@1+ (0.25,0) [0|16000] "rpm" ECU
 SG_ SigB m1 : 8|16@1- (0.5,-10) [-1000|1000] "Nm" ECU
 SG_ Cnt m0 : 56|4@1+ (1,0) [0|15] "" ECU
 SG_ Root : 24|8@1+ (1,0) [0|200] "%" ECU
 SG_ Wide : 32|20@1+ (0.001,0) [0|1000] "" ECU

BA_DEF_ BO_ "GenMsgCycleTime" INT 0 10000;
BA_ "GenMsgCycleTime" BO_ 1280 10;
'''


def _mux_codec(tmp_path, complete: bool):
    text = _MUX_DBC + ('VAL_ 1280 MuxSel 0 "a" 1 "b" 2 "c" 3 "d" ;\n' if complete else "")
    p = tmp_path / f"mux{int(complete)}.dbc"
    p.write_text(text)
    return Codec(p)


def _mux_map():
    from estimator.service.signal_map import parse_signal_map

    return parse_signal_map({
        "messages": {"MuxMsg": {"counter": "Cnt"}},
        "measurements": {"omega_e": {"signal": "MuxMsg.SigA", "unit": "rpm"},
                         "T_e_ecu": {"signal": "MuxMsg.SigB", "unit": "Nm", "invalid": [-10.0, 0.5]},
                         "pedal": {"signal": "MuxMsg.Root", "unit": "%"},
                         "a_x": {"signal": "MuxMsg.Wide", "unit": "m/s2", "invalid": [0.123]}}})


def test_multiplexed_message_vectorised(tmp_path):
    """A multiplexed message (signals present for some multiplexer values only, its alive counter in one
    branch) through the vectorised path equals the reference; a DBC whose multiplexer values lack
    branches (cantools raises on them) is declined by supported() and its refused rows found."""
    from dbc.codec import DecodeError

    codec = _mux_codec(tmp_path, True)
    spec = codec.message("MuxMsg")
    assert spec._dec is None and ib._vectorisable(codec, spec)
    cfg = load_config(None, {})

    def make_stage(no_e2e):
        return InputStage(codec, _mux_map(), no_e2e=no_e2e, timeout_factor=cfg.timeouts.factor)

    def make_pipeline():
        return Pipeline(cfg, CAL, codec, inputs=make_stage(False))

    rng = random.Random(1)
    frames = []
    for k in range(3000):
        data = bytearray(rng.randrange(256) for _ in range(8))
        if rng.random() < 0.2:
            _set_field(data, 8, 16, rng.choice((0, 1, 21, 20)))          # SigB -10.0 / 0.5 (invalid) ...
        if rng.random() < 0.2:
            _set_field(data, 32, 20, rng.choice((123, 124, 1000001)))    # Wide 0.123 (invalid), out of range
        frames.append(msg(0.001 * k, 1280, data if rng.random() > 0.02 else data[:7]))
    b, _ = compare_inputs(make_pipeline, make_stage, frames)
    mux = b.msg == 0
    assert (b.counter[mux] == -1).sum() > 500 and (b.counter[mux] >= 0).sum() > 500
    for name in ("omega_e", "T_e_ecu", "pedal", "a_x"):
        has = (b.present >> MIDX[name] & 1).astype(bool)
        assert has.sum() > 50 and (mux & b.dlc_ok & ~has).sum() > 200, name
    # without branches for multiplexer values 2 and 3
    codec2 = _mux_codec(tmp_path, False)
    p2 = Pipeline(cfg, CAL, codec2, inputs=InputStage(codec2, _mux_map()))
    assert "multiplexer" in ib.supported(p2)
    D = np.frombuffer(b"".join(bytes(f.data) for f in frames if len(f.data) == 8), np.uint8).reshape(-1, 8)
    _, _, bad = ib._decode_vec(codec2, codec2.message("MuxMsg"), D)
    assert np.array_equal(bad, (D[:, 0] & 3) >= 2)
    with pytest.raises(DecodeError):
        codec2.decode_spec(codec2.message("MuxMsg"), bytes(D[np.flatnonzero(bad)[0]]))
