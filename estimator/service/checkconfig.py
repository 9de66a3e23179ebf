"""`estimator check-config`'s trial run: a short synthetic drive through the loaded setup, so that a
setup check-config accepts is one that runs.

`trial_run(setup) -> list[str]` builds, for every variant, the pipeline the setup describes (config,
the car's DBC and signal map, calibration, our output DBC), feeds it TRIAL_S seconds of frames of a
steady drive encoded on the car's DBC through its signal map, and decodes the estimate and status
frames it sends. Any exception on the way is a setup that does not work: `TrialFailed` (one line; the
CLI exits 2). The lines returned say what each variant produced (estimates, valid share, final state);
if the configured variant's estimates never became valid in the trial, a warning line, not an error (a
map that lacks an input the variant needs is reported above by the signal-map check).

The drive is kinematically consistent for the calibration's car: engine 2000 rpm at converter speed
ratio 0.95, the clutch of gear 2 locked (turbine = input shaft 2), the other shaft in the pre-selected
neighbour gear, output shaft and wheels through i_n, i_f and r_w, ECU engine torque = the converter's
pump torque (steady). Runs on the reference pipeline (what the daemon runs; the compiled replay engine
is held equal to it by its tests). Pure apart from what the pipeline itself loads.
"""
from __future__ import annotations

import bisect
import math

import can

TRIAL_S = 1.5              # s of synthetic drive per variant
GEAR = 2
ENGINE_RPM = 2000.0
SPEED_RATIO = 0.95
VARIANTS = ("paper", "improved", "kalman")


class TrialFailed(ValueError):
    """The setup loads but cannot run: one line naming what failed."""


# ------------------------------------------------------------------------------------ the drive (SI)
def steady_drive(cal, gear: int = GEAR) -> dict[str, float]:
    """Canonical measurements (docs/architecture.md) of a steady drive in `gear` for this car."""
    d = cal.driveline
    w_e = ENGINE_RPM * math.pi / 30.0
    w_t = SPEED_RATIO * w_e
    w_out = w_t / cal.gear_ratio(gear)
    other = gear + 1 if gear + 1 <= cal.n_gears else gear - 1
    shafts = {cal.clutch_of(gear): w_t, cal.clutch_of(other): w_out * cal.gear_ratio(other)}
    v = w_out / d.i_f * d.r_w
    tc = cal.torque_converter
    i = min(max(bisect.bisect_right(tc.speed_ratio, SPEED_RATIO) - 1, 0), len(tc.speed_ratio) - 2)
    s0, s1 = tc.speed_ratio[i], tc.speed_ratio[i + 1]
    c = tc.capacity[i] + (tc.capacity[i + 1] - tc.capacity[i]) * (SPEED_RATIO - s0) / (s1 - s0)
    return {"omega_e": w_e, "omega_t": w_t, "omega_s1": shafts[1], "omega_s2": shafts[2], "omega_out": w_out,
            "v_w_fl": v, "v_w_fr": v, "v_w_rl": v, "v_w_rr": v, "T_e_ecu": c * ENGINE_RPM ** 2,
            "pedal": 0.25, "gear_actual": gear, "gear_target": gear, "p_brake": 0.0, "a_x": 0.0}


def _dbc_value(mapping, si: float) -> float:
    """The DBC value the signal map turns into `si` (inverse of SI = factor * value + offset, remaps)."""
    x = si
    if mapping.values:
        back = {canon: raw for raw, canon in mapping.values}
        x = back.get(int(si), si)
    return (x - mapping.offset) / mapping.factor


def _filler(spec_signal) -> float:
    """A valid value for a signal the map does not read: 0 clipped into the DBC range, not 'invalid'."""
    v = min(max(0.0, spec_signal.lo), spec_signal.hi)
    if v in spec_signal.invalid_values:
        v = spec_signal.lo if spec_signal.lo not in spec_signal.invalid_values else spec_signal.hi
    return v


def _counter_parts(spec, counter) -> list[tuple[str, int]]:
    """(signal, bits) of a production DBC's own alive counter, LSB part first."""
    names = (counter,) if isinstance(counter, str) else tuple(counter or ())
    return [(n, spec.by_name[n].length) for n in names if n in spec.by_name]


def synthetic_frames(setup, duration: float = TRIAL_S) -> tuple[list[can.Message], list[str]]:
    """Frames of the steady drive for every message the signal map reads, at its cycle time (DBC or map),
    with alive counters (our E2E or the map's own) counting. Returns (frames by time, notes)."""
    drive = steady_drive(setup.calibration)
    return encode_drive(setup, lambda t: drive, duration)


def encode_drive(setup, drive_at, duration: float, times=None) -> tuple[list[can.Message], list[str]]:
    """A drive encoded on the setup's DBC through its signal map: `drive_at(t)` gives the canonical
    measurements (SI, docs/architecture.md) at time t; every message the map reads is sent at its cycle
    time (DBC or map), or at the instants `times[message]` gives, with its alive counter (our E2E or the
    map's own) counting, carrying the values of `drive_at` at its send time (a measurement `drive_at`
    leaves out: a valid filler). Returns (frames by time, notes)."""
    codec, smap = setup.codec, setup.signal_map
    notes, streams = [], []
    for name in smap.messages:
        spec = codec.message(name)
        by_sig = {s.name: s for s in spec.signals}
        period = smap.cycle_times.get(name) or spec.cycle_time or 0.01
        values = {s.name: _filler(s) for s in spec.signals if s.name not in (spec.crc_signal, spec.counter_signal)}
        mine = [mp for mp in smap.mappings.values() if mp.message == name]
        parts = _counter_parts(spec, smap.counters.get(name))
        given = (times or {}).get(name)
        n = len(given) if given is not None else max(1, int(duration / period))
        first = None
        frames = []
        for k in range(n):
            # stagger messages by their index so that no two frames share a stamp
            t = given[k] if given is not None else round(k * period + 1e-4 * (len(streams) + 1), 6)
            drive = drive_at(t)
            for mp in mine:
                if mp.measurement in drive:       # clipped into the DBC's range (a sensor saturates)
                    sp = by_sig[mp.signal]
                    values[mp.signal] = min(max(_dbc_value(mp, drive[mp.measurement]), sp.lo), sp.hi)
            shift = 0
            for sig, bits in parts:
                values[sig] = float((k >> shift) & ((1 << bits) - 1))
                shift += bits
            try:
                data = codec.encode(name, values, counter=k % 16)
            except Exception as e:  # noqa: BLE001 - reported; the message then simply times out
                first = f"{type(e).__name__}: {e}"
                break
            frames.append(can.Message(timestamp=t, arbitration_id=spec.frame_id, data=data,
                                      is_extended_id=spec.is_extended, channel="trial"))
        if first is not None:
            notes.append(f"trial: cannot encode {name} on the DBC ({first}): left out of the drive")
        streams.append(frames)
    return sorted((m for s in streams for m in s), key=lambda m: m.timestamp), notes


# ------------------------------------------------------------------------------------ the trial
def _run_variant(setup, variant: str, frames: list[can.Message], duration: float) -> dict:
    from estimator.kernel.contract import CLUTCH_MSG, OUTPUT_MSG, STATE_NAMES, STATUS_MSG
    from estimator.kernel.pipeline import Pipeline

    pipe = Pipeline.from_setup(setup, variant)
    sent = []
    for msg in frames:
        sent += pipe.on_frame(msg)
    sent += pipe.on_tick(duration)
    oc = pipe.out_codec

    def frames_of(name):        # by our configured ID, decoded as our message (the ID may be re-assigned)
        spec, tid = oc.message(name), pipe.tx_ids[name]
        return [oc.decode_spec(spec, m.data) for m in sent if m.arbitration_id == tid]

    est, out, status = frames_of(CLUTCH_MSG), frames_of(OUTPUT_MSG), frames_of(STATUS_MSG)
    if not est or len(est) != len(out) or not status:
        raise TrialFailed(f"trial ({variant}): the pipeline sent {len(est)} ClutchTorqueEst, {len(out)} "
                          f"OutputTorqueEst and {len(status)} EstimatorStatus frames in {duration:g} s")
    caps = setup.signal_map.capabilities(setup.calibration.vehicle.driven_axle)
    # per output: frames with its valid bit set (an output the bus cannot give must never have it)
    per = {"T_c": sum(1 for e in est if e["EstimateValid"]),
           "T_c1/T_c2": sum(1 for e in est if e.get("SplitEstValid", e["EstimateValid"])),
           "T_o": sum(1 for o in out if o["OutputEstValid"])}
    valid = sum(1 for e, o in zip(est, out)
                if (e["EstimateValid"] or not caps["T_c"]) and (o["OutputEstValid"] or not caps["T_o"])
                and (e.get("SplitEstValid", e["EstimateValid"]) or not caps["T_c1/T_c2"])
                and any(caps.values()))
    code = int(status[-1]["EstimatorState"])
    state = STATE_NAMES[code] if 0 <= code < len(STATE_NAMES) else str(code)
    return {"estimates": len(est), "valid": valid, "state": state, "per_output": per, "caps": caps,
            "rejected": pipe.stats["frames_rejected"], "inputs": pipe.stats["frames_input"]}


def trial_run(setup, duration: float = TRIAL_S) -> list[str]:
    """Run every variant on the synthetic drive; the configured one first. Raises TrialFailed."""
    try:
        frames, notes = synthetic_frames(setup, duration)
    except Exception as e:  # noqa: BLE001 - anything that stops the trial is the setup's fault
        raise TrialFailed(f"trial: cannot build a drive for this setup: {type(e).__name__}: {e}") from None
    if not frames:
        raise TrialFailed("trial: no input message of the signal map can be encoded on the DBC")
    first = setup.config.estimator.variant
    lines = list(notes)
    for variant in (first, *(v for v in VARIANTS if v != first)):
        try:
            r = _run_variant(setup, variant, frames, duration)
        except TrialFailed:
            raise
        except Exception as e:  # noqa: BLE001
            raise TrialFailed(f"trial ({variant}): the setup does not run: {type(e).__name__}: "
                              f"{str(e).splitlines()[0] if str(e) else ''}") from None
        share = 100.0 * r["valid"] / r["estimates"]
        tag = " (configured)" if variant == first else ""
        each = ", ".join(f"{k} {100.0 * n / r['estimates']:.0f} %" if r["caps"][k] else f"{k} not available"
                         for k, n in r["per_output"].items())
        lines.append(f"trial {variant}{tag}: {duration:g} s synthetic drive, {r['inputs']} input frames "
                     f"({r['rejected']} rejected) -> {r['estimates']} estimates, {share:.0f} % valid "
                     f"({each}), state {r['state']}")
        wrong = [k for k, n in r["per_output"].items() if n and not r["caps"][k]]
        if wrong:       # the pipeline must agree with "can estimate" above
            raise TrialFailed(f"trial ({variant}): {', '.join(wrong)} sent valid although the map cannot "
                              "give it")
        if r["valid"] == 0 and variant == first:
            lines.append(f"warning: trial {variant}: no estimate became valid in {duration:g} s of a steady "
                         "drive (an input the variant needs is missing, or its settle time is longer)")
    return lines
