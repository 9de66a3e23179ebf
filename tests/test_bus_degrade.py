"""Graceful degradation by signal availability (issue 11 item 4, cause 6).

For every shipped signal map: a drive of the plant (vehicle_sim, production sensor model) is encoded on
that car's DBC through the map (the sim's bus samples -> canonical values -> the map's signals, at the
map's cycle times, with the car's own alive counters: estimator.service.checkconfig.encode_drive), run
through the service's pipeline for every variant, and its output frames decoded. Exactly the outputs
check-config says the map can estimate are produced and become valid; the others are sent 0 and never
valid. On the Hyundai C-CAN (no output-shaft or input-shaft speeds, no ECU torque) T_c is valid and its
error is checked against the truth of the drive.
"""
from __future__ import annotations

import bisect
import functools
import types

import numpy as np
import pytest

from dbc.codec import Codec
from estimator.calibration import load_calibration
from estimator.config import load_config
from estimator.evaluate import evaluate
from estimator.kernel.contract import CLUTCH_MSG, OUTPUT_MSG
from estimator.kernel.core import EstimatorCore
from estimator.kernel.pipeline import Pipeline
from estimator.service.checkconfig import encode_drive
from estimator.service.signal_map import load_signal_map, packaged_maps

VARIANTS = ("paper", "improved", "kalman")
SCENARIO = "upshift-1-2"
SETTLE = 1.0            # s after the start: every variant's settling is shorter
#: issue 11 item 5: the fleet's p90 goal on T_c (NRMSE over the shift window)
TC_GOAL = 0.04


@functools.lru_cache(maxsize=1)
def sim_drive():
    """(drive_at(t) -> canonical values held from the sim's bus samples, truth dict, t_end)."""
    from benchmarks.harness import to_measurements, truth_dict
    from vehicle_sim import scenarios
    from vehicle_sim.sensors import bus_samples
    from vehicle_sim.sim import simulate

    res = simulate(scenarios.get(SCENARIO))
    meas = to_measurements(bus_samples(res, "production", seed=3, truth=False))
    by: dict[str, tuple[list, list]] = {}
    for t, name, v in meas:
        ts, vs = by.setdefault(name, ([], []))
        ts.append(t)
        vs.append(v)

    def drive_at(t: float) -> dict:
        out = {}
        for name, (ts, vs) in by.items():
            i = bisect.bisect_right(ts, t) - 1
            if i >= 0:
                out[name] = vs[i]
        return out

    return drive_at, truth_dict(res), float(res.t[-1]), {n: ts for n, (ts, _) in by.items()}


def send_times(smap, stamps: dict) -> dict:
    """Each message of the map at the sim's sample instants of its first mapped measurement the sim has
    (so re-encoding adds no delay); the others at their cycle time."""
    out = {}
    for name in smap.messages:
        for mp in smap.mappings.values():
            if mp.message == name and mp.measurement in stamps:
                out[name] = sorted(set(stamps[mp.measurement]))
                break
    return out


def setup_of(map_name: str):
    """The pieces of a setup for a shipped map (load_setup refuses a map without T_c, so built here)."""
    smap = load_signal_map(map_name)
    config = load_config(None, {"files": {"signal_map": map_name}})
    return types.SimpleNamespace(config=config, calibration=load_calibration(), codec=Codec(smap.dbc or None),
                                 signal_map=smap, out_codec=Codec())


def replay(setup, variant: str, frames, t_end: float) -> dict[str, np.ndarray]:
    pipe = Pipeline(setup.config, setup.calibration, setup.codec, variant, out_codec=setup.out_codec,
                    signal_map=setup.signal_map)
    sent = []
    for m in frames:
        sent += pipe.on_frame(m)
    sent += pipe.on_tick(t_end)
    oc = pipe.out_codec
    c_spec, o_spec = oc.message(CLUTCH_MSG), oc.message(OUTPUT_MSG)
    c = [(m.timestamp, oc.decode_spec(c_spec, m.data)) for m in sent if m.arbitration_id == pipe.tx_ids[CLUTCH_MSG]]
    o = [oc.decode_spec(o_spec, m.data) for m in sent if m.arbitration_id == pipe.tx_ids[OUTPUT_MSG]]
    assert len(c) == len(o) > 0
    return {"t": np.array([t for t, _ in c]),
            "valid_T_c": np.array([d["EstimateValid"] for _, d in c], dtype=bool),
            "valid_T_c1/T_c2": np.array([d["SplitEstValid"] for _, d in c], dtype=bool),
            "valid_T_o": np.array([d["OutputEstValid"] for d in o], dtype=bool),
            "T_c": np.array([d["ClutchTorqueLumpedEst"] for _, d in c]),
            "T_c1": np.array([d["Clutch1TorqueEst"] for _, d in c]),
            "T_c2": np.array([d["Clutch2TorqueEst"] for _, d in c]),
            "T_o": np.array([d["OutputShaftTorqueEst"] for d in o]),
            "T_L": np.array([d["LoadTorqueEst"] for d in o])}


@functools.lru_cache(maxsize=None)
def runs(map_name: str) -> dict:
    drive_at, truth, t_end, stamps = sim_drive()
    s = setup_of(map_name)
    frames, notes = encode_drive(s, drive_at, t_end, send_times(s.signal_map, stamps))
    assert not notes, notes            # every message of the map encodes on its DBC
    return {v: replay(s, v, frames, t_end) for v in VARIANTS}


EXPECTED = {      # what each shipped map can estimate (the maps' own comments say why)
    "ours": {"T_c": True, "T_c1/T_c2": True, "T_o": True, "T_L": True},
    "ours_cmd": {"T_c": True, "T_c1/T_c2": True, "T_o": True, "T_L": True},   # ours + the TCU's clutch commands
    "hyundai_2015_ccan": {"T_c": True, "T_c1/T_c2": False, "T_o": False, "T_L": False},
    "ford_lincoln_base_pt": {"T_c": False, "T_c1/T_c2": False, "T_o": False, "T_L": False},
}


def test_every_shipped_map_is_covered():
    assert set(packaged_maps()) == set(EXPECTED)


@pytest.mark.parametrize("map_name", sorted(EXPECTED))
def test_check_config_says_what_each_map_can_estimate(map_name):
    s = setup_of(map_name)
    assert s.signal_map.capabilities(s.calibration.vehicle.driven_axle) == EXPECTED[map_name]


@pytest.mark.parametrize("map_name", sorted(EXPECTED))
@pytest.mark.parametrize("variant", VARIANTS)
def test_exactly_the_outputs_check_config_promises_are_produced_and_valid(map_name, variant):
    """check-config's "can estimate" == what the pipeline then sends valid (and the rest 0, never valid)."""
    caps = setup_of(map_name).signal_map.capabilities(load_calibration().vehicle.driven_axle)
    r = runs(map_name)[variant]
    late = r["t"] >= SETTLE
    values = {"T_c": ("T_c",), "T_c1/T_c2": ("T_c1", "T_c2"), "T_o": ("T_o", "T_L")}
    for out, names in values.items():
        v = r[f"valid_{out}"]
        if caps[out]:
            assert v[late].mean() > 0.9, (out, v[late].mean())
        else:
            assert not v.any(), out
            for n in names:
                assert not np.any(r[n]), n          # not available: 0, never a made-up value


@pytest.mark.parametrize("variant", VARIANTS)
def test_hyundai_t_c_is_valid_and_accurate(variant):
    """Hyundai C-CAN: T_c from engine + turbine speed alone, against the plant's truth. Achieved
    (production sensor model, upshift 1-2, NRMSE shift window / whole drive): see the thresholds."""
    _, truth, _, _ = sim_drive()
    r = runs("hyundai_2015_ccan")[variant]
    m = evaluate(truth, {"t": r["t"], "valid": r["valid_T_c"], "T_c": r["T_c"]}, ["T_c"], lags=False)
    w = m["signals"]["T_c"]["windows"]
    assert w["shift"]["valid_fraction"] > 0.95
    assert w["shift"]["nrmse"] <= TC_LIMIT[variant], w["shift"]["nrmse"]
    if variant != "paper":
        assert w["shift"]["nrmse"] <= TC_GOAL
    assert w["all"]["nrmse"] <= TC_LIMIT[variant], w["all"]["nrmse"]


#: what was achieved, with ~10 % margin. Measured (upshift-1-2, production sensors, seed 3; shift window /
#: whole drive): paper 4.21 / 3.25 %, improved 2.73 / 2.13 %, kalman 2.80 / 2.23 % -- on our own full bus
#: the same drive gives 4.21 / 2.72 / 3.73 % (shift). improved and kalman meet the fleet's T_c goal
#: (TC_GOAL, 4 %); paper (as printed, held samples) misses it by 0.2 points here as on the full bus.
TC_LIMIT = {"paper": 0.046, "improved": 0.03, "kalman": 0.031}


@pytest.mark.parametrize("bus", ["hyundai_2015_ccan", "ours"])
@pytest.mark.parametrize("variant", VARIANTS)
def test_t_c_valid_means_its_error_is_small_on_either_bus(variant, bus):
    """Validity is a claim about the error, on the reduced bus as on the full one: the drive, and the drive
    with the turbine-speed message silent 1.40-1.55 s (in the upshift's inertia phase). Flagged valid
    (after SETTLE), T_c is within VALID_ERR of the drive's peak |T_c| of the truth; while the input is stale
    it is never valid.
    kalman on the Hyundai C-CAN before the fix: invalid 1.38-1.96 s of the clean shift with the error
    <= 21 N m (its engine-speed innovations, 15-45 sigma without ECU torque, counted as T_c's evidence),
    and valid 350 N m off at the first turbine sample after the gap (hysteresis on from before it).
    Measured max |error| while valid, clean / gap, N m of a 288 N m peak (the same on both buses unless
    given as Hyundai, ours): paper 35.7 / 45.0, improved 20.2, 21.2 / 20.2, 21.2, kalman 22.2, 15.4 /
    22.2, 19.3; while invalid in the gap drive up to 797 / 40 / 351, 236."""
    drive_at, truth, t_end, stamps = sim_drive()
    s = setup_of(bus)
    frames, _ = encode_drive(s, drive_at, t_end, send_times(s.signal_map, stamps))
    tid = s.codec.message(s.signal_map.mappings["omega_t"].message).frame_id
    gap = [m for m in frames if not (m.arbitration_id == tid and 1.40 <= m.timestamp < 1.55)]
    tt, tc = np.asarray(truth["t"]), np.asarray(truth["T_c"])
    peak = np.max(np.abs(tc))
    for name, fr in (("clean", None), ("gap", gap)):
        r = runs(bus)[variant] if fr is None else replay(s, variant, fr, t_end)
        i = np.clip(np.searchsorted(tt, r["t"], side="right") - 1, 0, len(tt) - 1)
        err = np.abs(r["T_c"] - tc[i])
        v = r["valid_T_c"] & (r["t"] >= SETTLE)
        assert v.any() and err[v].max() <= VALID_ERR[variant] * peak, (name, err[v].max())
        if name == "gap":
            assert not r["valid_T_c"][(r["t"] > 1.45) & (r["t"] < 1.55)].any()     # stale: never valid


#: |T_c error| while valid, fraction of the drive's peak: achieved (see above) with margin; paper as printed
#: (held samples) lags more in the shift
VALID_ERR = {"paper": 0.17, "improved": 0.1, "kalman": 0.1}


def test_a_core_on_a_bus_without_the_output_side_never_claims_it():
    """The core by itself (no pipeline): T_o, T_L, the split are 0 and never valid, T_c becomes valid."""
    from estimator.kernel.busprofile import BusProfile, indices

    smap = load_signal_map("hyundai_2015_ccan")
    cal = load_calibration()
    drive_at, _, _, _ = sim_drive()
    for variant in VARIANTS:
        core = EstimatorCore(cal, variant, bus=BusProfile.from_signal_map(smap, cal))
        assert set(core.required) <= indices(smap.mappings)
        ests = []
        for k in range(1, 301):            # 3 s of the drive's values every 10 ms
            t = 0.01 * k
            for name, v in drive_at(t).items():
                if name in smap.mappings:
                    core.update(name, t, v)
            ests += core.advance(t)
        assert any(e.valid_T_c for e in ests) and all(e.valid == e.valid_T_c for e in ests)
        assert not any(e.valid_T_o or e.valid_T_c12 or e.T_o or e.T_L or e.T_c1 or e.T_c2 for e in ests)


# ------------------------------------------------------------------ sensor delays: a property of the bus
def test_sensor_delays_come_from_the_signal_map():
    from estimator.kernel.busprofile import BusProfile

    cal = load_calibration()
    ours = BusProfile.from_signal_map(load_signal_map("ours"), cal)
    assert (ours.delay_powertrain, ours.delay_wheels) == (0.007, 0.015)
    core = EstimatorCore(cal, "improved")            # default: our DBC's bus
    assert (core.observer.d_pt, core.observer.d_w) == (0.007, 0.015)
    h = EstimatorCore(cal, "improved", bus=BusProfile.from_signal_map(load_signal_map("hyundai_2015_ccan"), cal))
    assert (h.observer.d_pt, h.observer.d_w) == (0.0, 0.0)     # not known for that bus: not compensated
    assert "delay_powertrain" not in cal.improved.as_dict()


def test_an_old_calibration_with_delays_warns_and_is_used_only_where_the_map_sets_none(tmp_path):
    from estimator.calibration import default_calibration_path
    from estimator.kernel.busprofile import BusProfile

    p = tmp_path / "old.toml"
    p.write_text(default_calibration_path().read_text().replace(
        "\n[validity]\n", "\ndelay_powertrain = 0.004\ndelay_wheels = 0.012\n[validity]\n"))
    cal = load_calibration(p)
    assert any("delay_powertrain: deprecated" in w and "[delays] powertrain in the signal map" in w
               for w in cal.warnings)
    assert cal.legacy == {"delay_powertrain": 0.004, "delay_wheels": 0.012}
    assert cal.improved.as_dict() == load_calibration().improved.as_dict()
    h = BusProfile.from_signal_map(load_signal_map("hyundai_2015_ccan"), cal)
    assert (h.delay_powertrain, h.delay_wheels) == (0.004, 0.012)      # the map gives none
    o = BusProfile.from_signal_map(load_signal_map("ours"), cal)
    assert (o.delay_powertrain, o.delay_wheels) == (0.007, 0.015)      # the map's own win
    bad = tmp_path / "bad.toml"
    bad.write_text(p.read_text().replace("delay_wheels = 0.012", "delay_wheels = 0.5"))
    from estimator.errors import CalibrationError

    with pytest.raises(CalibrationError, match=r"delay_wheels = 0.5: outside its range \[0, 0.2\] s"):
        load_calibration(bad)


def test_signal_map_delays_are_checked(tmp_path):
    from estimator.service.signal_map import SignalMapError

    src = load_signal_map("ours").path
    text = open(src, encoding="utf-8").read()
    for bad in ("powertrain = -0.1", "powertrain = 1.0", "engine = 0.01", 'wheels = "x"'):
        p = tmp_path / "m.toml"
        p.write_text(text.replace("powertrain = 0.007", bad, 1) if "powertrain" in bad or "engine" in bad
                     else text.replace("wheels = 0.015", bad, 1))
        with pytest.raises(SignalMapError, match=r"delays"):
            load_signal_map(p)


@pytest.mark.parametrize("map_name", sorted(EXPECTED))
def test_estimator_replay_of_the_car_log_agrees_with_check_config(tmp_path, map_name):
    """As a user meets it: the drive as a candump log on the car's DBC, `estimator replay`'s engine
    (run_replay) with the map: its `valid` column is that of the outputs check-config promises; a map
    that promises nothing is refused by load_setup (check-config fails it) before anything runs."""
    from estimator.service.replay import run_replay
    from estimator.service.setup import SetupError, load_setup

    drive_at, _, t_end, stamps = sim_drive()
    s = setup_of(map_name)
    caps = s.signal_map.capabilities(s.calibration.vehicle.driven_axle)
    over = {"files": {"signal_map": map_name}, "estimator": {"variant": "improved"}}
    if not any(caps.values()):
        with pytest.raises(SetupError, match="omega_t: not mapped"):
            load_setup(None, over)
        return
    frames, _ = encode_drive(s, drive_at, t_end, send_times(s.signal_map, stamps))
    log = tmp_path / "car.log"
    log.write_text("".join(f"({m.timestamp:.6f}) can0 {m.arbitration_id:03X}#{bytes(m.data).hex().upper()}\n"
                           for m in frames))
    setup = load_setup(None, over)
    res = run_replay([log], Pipeline.from_setup(setup))
    est = res.estimates
    late = est["t"] >= SETTLE
    assert est["valid"][late].mean() > 0.9
    for out, names in {"T_c1/T_c2": ("T_c1", "T_c2"), "T_o": ("T_o", "T_L")}.items():
        if not caps[out]:
            assert all(not np.any(est[n]) for n in names)
