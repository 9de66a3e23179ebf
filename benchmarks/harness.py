"""The one "run a scenario through a variant" path shared by benchmarks/accuracy.py, tools/tune_kalman.py
and the tests: plant (vehicle_sim.simulate) -> sensors (vehicle_sim.sensors.bus_samples, DBC physical
units) -> canonical measurements (the service's signal map when present, else the DBC's own units
converted here) -> estimator.kernel.core.EstimatorCore -> estimator.evaluate.evaluate.

This module imports both sides (plant and estimator) and so lives outside both packages.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from estimator.evaluate import evaluate

TRUTH_SIGNALS = ("T_c", "T_c1", "T_c2", "T_o", "T_L", "omega_t", "omega_o", "omega_w")
EST_FIELDS = ("T_c", "T_c1", "T_c2", "T_o", "T_L")
TRUTH_MESSAGES = ("SimTruthClutch", "SimTruthDriveline")

_RPM = 2.0 * math.pi / 60.0
_KMH = 1.0 / 3.6
# DBC signal -> (canonical measurement, factor to SI). Fallback only: the service's signal map
# (estimator.service.signal_map) is the one conversion of the project and is used when present.
LOCAL_SIGNAL_MAP: dict[str, tuple[str, float]] = {
    "EngineSpeed": ("omega_e", _RPM),
    "TurbineSpeed": ("omega_t", _RPM),
    "InputShaft1Speed": ("omega_s1", _RPM),
    "InputShaft2Speed": ("omega_s2", _RPM),
    "OutputShaftSpeed": ("omega_out", _RPM),
    "WheelSpeedFL": ("v_w_fl", _KMH),
    "WheelSpeedFR": ("v_w_fr", _KMH),
    "WheelSpeedRL": ("v_w_rl", _KMH),
    "WheelSpeedRR": ("v_w_rr", _KMH),
    "EngineTorqueActual": ("T_e_ecu", 1.0),
    "AcceleratorPedal": ("pedal", 0.01),
    "GearActual": ("gear_actual", 1.0),
    "GearTarget": ("gear_target", 1.0),
    "BrakePressure": ("p_brake", 1e5),
    "LongitudinalAccel": ("a_x", 1.0),
}


def _service_converter():
    """``apply(message, signals) -> [(name, SI)]`` of the service's packaged signal map, or None."""
    try:
        from estimator.service.signal_map import load_signal_map
        return load_signal_map().apply
    except Exception:  # the service map not there (yet): the local table below
        return None


def to_measurements(samples: Iterable[Any], use_service_map: bool = True, drop_truth: bool = True
                    ) -> list[tuple[float, str, float]]:
    """BusSample list -> time-ordered canonical measurements ``(t, name, value)``. Signals without a
    canonical name (CRC, counters, truth) are dropped by the map; ``drop_truth`` also drops the truth
    messages up front (the no-truth-leak test turns it off to check the map alone)."""
    conv = _service_converter() if use_service_map else None
    out: list[tuple[float, str, float]] = []
    for s in samples:
        if drop_truth and s.message in TRUTH_MESSAGES:
            continue
        if conv is not None:
            for name, value in conv(s.message, s.signals):
                out.append((float(s.t), name, float(value)))
            continue
        for sig, val in s.signals.items():
            m = LOCAL_SIGNAL_MAP.get(sig)
            if m is not None:
                out.append((float(s.t), m[0], float(val) * m[1]))
    out.sort(key=lambda r: r[0])     # stable: same-time samples keep the bus order
    return out


def truth_dict(result) -> dict[str, np.ndarray]:
    """SimResult -> the truth dict of estimator.evaluate (``t``, ``phase`` and the truth signals)."""
    d = {"t": np.asarray(result.t, dtype=float), "phase": np.asarray(result["phase"])}
    for n in TRUTH_SIGNALS:
        if n in result.signals:
            d[n] = np.asarray(result[n], dtype=float)
    return d


def estimates_dict(ests: Sequence[Any]) -> dict[str, np.ndarray]:
    """list[Estimate] -> the est dict of estimator.evaluate."""
    d = {"t": np.array([e.t for e in ests], dtype=float),
         "valid": np.array([bool(e.valid) for e in ests], dtype=bool)}
    for n in EST_FIELDS:
        d[n] = np.array([getattr(e, n) for e in ests], dtype=float)
    for n in ("omega_t", "omega_o", "omega_w"):
        d[n] = np.array([getattr(e, n + "_hat") for e in ests], dtype=float)
    return d


def advance_before_each(core, meas: Sequence[tuple[float, str, float]]) -> list:
    """Feed ``meas`` (time order) to ``core``, advancing it up to each new sample time's predecessor before
    that time's samples go in, and to the last one at the end; returns every step's Estimate."""
    out, t_prev = [], meas[0][0]
    for t, name, value in meas:
        if t > t_prev:
            out += core.advance(t_prev)
            t_prev = t
        core.update(name, t, value)
    return out + core.advance(t_prev)


def run_estimator(meas: Sequence[tuple[float, str, float]], cal, variant: str, dt: float = 1e-3,
                  t_end: float | None = None) -> dict[str, np.ndarray]:
    """Feed canonical measurements to a fresh EstimatorCore in time order; advance after each
    timestamp's samples (as the service does after each frame). Returns the est dict."""
    from estimator.kernel.core import EstimatorCore

    core = EstimatorCore(cal, variant=variant, dt=dt)
    ests: list = []
    i, n = 0, len(meas)
    while i < n:
        t = meas[i][0]
        while i < n and meas[i][0] == t:
            core.update(meas[i][1], t, meas[i][2])
            i += 1
        ests.extend(core.advance(t))
    if t_end is not None:
        ests.extend(core.advance(t_end))
    return estimates_dict(ests)


@dataclass(frozen=True)
class Case:
    """One evaluation case: a scenario (name or Scenario), the plant params, the sensor profile."""

    scenario: Any
    profile: str = "production"
    seed: int = 0
    params: Any = None          # vehicle_sim params (None = the plant's defaults)
    label: str = ""
    mass_factor: float = 1.0    # applied to a scenario's own mass (the mass rows)

    @property
    def name(self) -> str:
        if self.label:
            return self.label
        return self.scenario if isinstance(self.scenario, str) else getattr(self.scenario, "name", "?")


def simulate_case(case: Case):
    """(SimResult, canonical measurements) of a case."""
    import vehicle_sim
    from vehicle_sim import scenarios, sensors

    sc = scenarios.get(case.scenario) if isinstance(case.scenario, str) else case.scenario
    if case.params is not None and sc.mass is not None and case.mass_factor != 1.0:
        sc = replace(sc, mass=sc.mass * case.mass_factor)   # a scenario's own mass overrides params.m_v
    res = vehicle_sim.simulate(sc, params=case.params) if case.params is not None else vehicle_sim.simulate(sc)
    samples = sensors.bus_samples(res, profile=case.profile, seed=case.seed, truth=False)
    return res, to_measurements(samples)


def evaluate_run(truth: Mapping, meas, cal, variant: str, dt: float = 1e-3, lags: bool = True
                 ) -> tuple[dict, dict]:
    est = run_estimator(meas, cal, variant, dt=dt, t_end=float(truth["t"][-1]))
    return est, evaluate(truth, est, lags=lags)


def run_case(case: Case, variant: str, cal=None, dt: float = 1e-3) -> dict:
    """Simulate + estimate + evaluate; returns {"truth", "est", "metrics"}."""
    from estimator.calibration import load_calibration

    cal = load_calibration() if cal is None else cal
    res, meas = simulate_case(case)
    truth = truth_dict(res)
    est, metrics = evaluate_run(truth, meas, cal, variant, dt)
    return {"truth": truth, "est": est, "metrics": metrics}


def with_kalman_tuning(cal, tuning: Mapping[str, float]):
    """A copy of ``cal`` whose ``[kalman]`` table (read by the kalman variant) is ``tuning``."""
    extra = dict(cal.extra)
    extra["kalman"] = dict(tuning)
    return replace(cal, extra=extra)


def with_adaptation(cal, enabled: bool = True):
    """A copy of ``cal`` with ``[adaptation] enabled`` set (issue 13: the fleet with and without it)."""
    from estimator.calibration import Section

    return replace(cal, adaptation=Section("adaptation", {**cal.adaptation.as_dict(), "enabled": enabled}))


def mean_nrmse(metrics: Mapping, signals: Sequence[str] = ("T_c", "T_c1", "T_c2", "T_o"),
               windows: Sequence[str] = ("shift", "steady")) -> float:
    """Mean of the NRMSEs of ``signals`` over ``windows`` (missing/empty windows skipped)."""
    vals = []
    for s in signals:
        for w in windows:
            v = metrics["signals"].get(s, {}).get("windows", {}).get(w, {}).get("nrmse")
            if v is not None and math.isfinite(v):
                vals.append(v)
    return float(np.mean(vals)) if vals else float("nan")


# --------------------------------------------------------------------------------------------------
# suites, perturbations, baseline
#: the short standard suite re-run by tests/test_eval_baseline.py (production profile, every variant)
SHORT_SCENARIOS: tuple[str, ...] = ("upshift-1-2", "downshift-2-1", "tip-in")
SHORT_PROFILE = "production"


def _short_names() -> list[str]:
    from vehicle_sim import scenarios

    names = list(scenarios.names())
    pick = [s for s in SHORT_SCENARIOS if s in names]
    return pick or names[:2]


def short_suite_jobs(variants: Sequence[str], seed: int = 0) -> list[dict]:
    return [{"scenario": s, "profile": SHORT_PROFILE, "seed": seed, "variants": list(variants)}
            for s in _short_names()]


def map_jobs(fn, jobs: Sequence, workers: int = 2) -> list:
    """``[fn(j) for j in jobs]``, on up to 2 forked worker processes (the machine's cores) when asked."""
    if workers <= 1 or len(jobs) <= 1:
        return [fn(j) for j in jobs]
    import multiprocessing as mp

    with mp.get_context("fork").Pool(min(workers, 2)) as pool:
        return pool.map(fn, jobs, chunksize=1)


def _scale_fields(obj, names: Sequence[str], factor: float) -> dict:
    return {n: getattr(obj, n) * factor for n in names if hasattr(obj, n)}


#: plant inertia fields (vehicle_sim.params.VehicleParams) scaled together by the inertia rows
PLANT_INERTIAS = ("J_engine", "J_pump", "J_turbine", "J_drums", "J_s1", "J_s2", "J_out", "J_fd", "J_wheel")
PLANT_MU = ("mu_s", "mu_k", "mu_max")
#: label -> (kind, amount): "plant" rows change vehicle_sim params away from the (nominal) calibration;
#: the converter row changes the *calibration's* capacity instead where the plant has no capacity knob
#: (calibration capacity x 1/(1+d) is the same calibration-vs-plant mismatch as plant capacity x (1+d)).
ROBUSTNESS: dict[str, tuple[str, float]] = {
    "mass +20%": ("m_v", 0.20), "mass -20%": ("m_v", -0.20),
    "inertia +10%": ("inertia", 0.10), "inertia -10%": ("inertia", -0.10),
    "r_w +2%": ("r_w", 0.02), "r_w -2%": ("r_w", -0.02),
    "converter +10%": ("converter", 0.10), "converter -10%": ("converter", -0.10),
    "clutch mu +20%": ("mu", 0.20), "clutch mu -20%": ("mu", -0.20),
}


def perturbed_params(kind: str | None, amount: float):
    """vehicle_sim params with one group scaled by (1 + amount); None for the nominal plant."""
    from vehicle_sim.params import default_params

    if kind is None or kind == "converter":
        return None
    p = default_params()
    f = 1.0 + amount
    if kind == "m_v":
        kw = {"m_v": p.m_v * f}
    elif kind == "inertia":
        kw = _scale_fields(p, PLANT_INERTIAS, f)
    elif kind == "r_w":
        kw = {"r_w": p.r_w * f}
    elif kind == "mu":
        kw = _scale_fields(p, PLANT_MU, f)
    else:
        raise ValueError(f"unknown perturbation {kind!r}")
    return p.with_(**kw)


def perturbed_calibration(cal, pert: tuple[str, float] | None):
    """The calibration for a robustness row (only the converter row changes it)."""
    if not pert or pert[0] != "converter":
        return cal
    f = 1.0 / (1.0 + pert[1])
    tc = cal.torque_converter
    vals = tc.as_dict()
    vals["capacity"] = [c * f for c in tc.capacity]
    from estimator.calibration import Section

    return replace(cal, torque_converter=Section("torque_converter", vals))


def robustness_jobs(scen: Sequence[str], variants: Sequence[str], seed: int = 0) -> list[dict]:
    jobs = []
    for label, (kind, amount) in ROBUSTNESS.items():
        for s in scen:
            jobs.append({"scenario": s, "profile": "production", "seed": seed, "variants": list(variants),
                         "label": label, "plant_perturbation": (kind, amount),
                         "cal_perturbation": (kind, amount) if kind == "converter" else None})
    return jobs


def case_from_job(job: Mapping) -> Case:
    pert = job.get("plant_perturbation")
    params = perturbed_params(*pert) if pert else None
    mf = 1.0 + pert[1] if pert and pert[0] == "m_v" else 1.0
    return Case(job["scenario"], profile=job.get("profile", "production"), seed=job.get("seed", 0),
                params=params, label=job.get("label", ""), mass_factor=mf)


def baseline_from_rows(rows: Sequence[Mapping]) -> dict:
    """{variant/profile/scenario: {signal: {window: nrmse}}} of the nominal rows (the committed baseline)."""
    out: dict[str, Any] = {}
    for r in rows:
        if r.get("perturbation", "nominal") != "nominal" or not r.get("metrics"):
            continue
        key = f"{r['variant']}/{r['profile']}/{r['scenario']}"
        sig = {}
        for s, d in r["metrics"]["signals"].items():
            if s not in ("T_c", "T_c1", "T_c2", "T_o"):
                continue
            sig[s] = {w: d["windows"][w]["nrmse"] for w in ("all", "steady", "shift")}
        out[key] = sig
    return {"note": "NRMSE of the short suite; regenerate: .venv/bin/python benchmarks/accuracy.py --short "
                    "--write-baseline", "runs": out}


# --------------------------------------------------------------------------------------------------
# the bus path of the fleet (benchmarks/fleet.py, tools/tune_kalman.py --fleet, tests/test_fleet*.py):
# sensor model -> frames encoded with the one codec -> a candump log -> the service's replay in-process
def write_bus_log(result, profile, seed: int, path) -> int:
    """The drive's frames (inputs + SimTruth*) as a candump log at ``path``, encoded by the one codec
    (vehicle_sim.cli.write_log → encoded_frames). Returns the frame count."""
    from dbc.codec import Codec
    from vehicle_sim import sensors
    from vehicle_sim.cli import write_log

    arrays = sensors.bus_sample_arrays(result, profile, seed, truth=True)
    return write_log(arrays, Codec(), path)


def replay_service(log_path, variant: str, kalman_tuning: Mapping[str, float] | None = None
                   ) -> tuple[dict, dict]:
    """THE one call into the service (public API only): replay ``log_path`` through a Pipeline of
    ``variant`` set up exactly as `estimator replay` does (packaged config + nominal calibration; the
    ``kalman_tuning`` table replaces the calibration's ``[kalman]`` when given, for the tuner).
    Returns (estimates, truth), both decoded from the bus frames (replay.EstimateCollector /
    TruthCollector): estimates t, step, valid, T_c, T_c1, T_c2, T_o, T_L; truth t, phase, T_c, T_c1,
    T_c2, T_o, T_L."""
    from estimator.kernel.pipeline import Pipeline
    from estimator.service.replay import run_replay
    from estimator.service.setup import load_setup

    s = load_setup(None, {"estimator": {"variant": variant}})
    cal = s.calibration if kalman_tuning is None else with_kalman_tuning(s.calibration, kalman_tuning)
    p = Pipeline(s.config, cal, s.codec, out_codec=s.out_codec)
    res = run_replay([str(log_path)], p, collect=True)
    if res.truth is None:
        raise ValueError(f"{log_path}: no SimTruth frames to score against")
    return res.estimates, res.truth


#: "confidently wrong": flagged valid while |error| > CW_FRACTION x the signal's peak |truth| (the
#: NRMSE scale), and > CW_FLOOR, for longer than CW_MIN_DURATION (docs/accuracy.md, "The fleet")
CW_FRACTION = 0.25
CW_MIN_DURATION = 0.050
#: N·m: 10 steps of the estimate frames' 0.5 N·m resolution — an idle clutch whose peak is its 1 N·m
#: drag would otherwise be "confidently wrong" by its quantisation
CW_FLOOR = 5.0


def frame_flag(signal: str) -> str:
    """The validity flag of ``signal`` in its frame: ClutchTorqueEst's EstimateValid (T_c) and SplitEstValid
    (T_c1, T_c2), OutputTorqueEst's OutputEstValid (T_o) and LoadEstValid (T_L)."""
    return {"T_o": "valid_o", "T_L": "valid_l", "T_c1": "valid_s", "T_c2": "valid_s"}.get(signal, "valid_c")


def held_estimates(truth: Mapping, est: Mapping, signal: str) -> tuple[np.ndarray, np.ndarray]:
    """(estimate, valid) of ``signal`` held onto the truth instants, as estimator.evaluate resamples
    (causal zero-order hold; no estimate yet = not valid)."""
    from estimator.evaluate import resample_zoh

    t = np.asarray(truth["t"], dtype=float)
    x, has = resample_zoh(est["t"], np.asarray(est[signal], dtype=float), t)
    flag = frame_flag(signal)
    if flag not in est:         # estimates decoded before SplitEstValid / LoadEstValid were collected: the frame's
        fallback = {"valid_s": "valid_c", "valid_l": "valid_o"}.get(flag)
        flag = fallback if fallback in est else "valid"
    v, _ = resample_zoh(est["t"], np.asarray(est[flag], dtype=float), t)
    return x, has & (np.nan_to_num(v) > 0.5) & np.isfinite(x)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) index ranges of the True runs of ``mask``."""
    m = np.concatenate(([False], np.asarray(mask, dtype=bool), [False]))
    d = np.flatnonzero(np.diff(m.astype(np.int8)))
    return list(zip(d[0::2].tolist(), d[1::2].tolist()))


def confidently_wrong(truth: Mapping, est: Mapping, signal: str, fraction: float = CW_FRACTION,
                      min_duration: float = CW_MIN_DURATION, floor: float = CW_FLOOR) -> list[dict]:
    """Intervals in which ``signal`` is flagged valid while |estimate − truth| > max(``fraction`` × peak
    |truth| over the whole drive, ``floor``): maximal runs of consecutive truth instants (10 ms SimTruth grid)
    where that holds, counted when the run lasts longer than ``min_duration`` (duration = instants ×
    the grid step, so > 50 ms = at least 6 instants at 10 ms). Each: t0, t1, duration, the largest
    error and the truth and estimate there (N·m), the shift phase at t0."""
    t = np.asarray(truth["t"], dtype=float)
    x = np.asarray(truth[signal], dtype=float)
    dt = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    scale = max(float(np.max(np.abs(x[np.isfinite(x)]))) if np.isfinite(x).any() else 0.0, 1e-9)
    xe, valid = held_estimates(truth, est, signal)
    err = np.abs(xe - x)
    bad = valid & (err > max(fraction * scale, floor))
    out = []
    for a, b in _runs(bad):
        dur = (b - a) * dt
        if dur <= min_duration + 1e-9:
            continue
        k = a + int(np.argmax(err[a:b]))
        out.append({"signal": signal, "t0": float(t[a]), "t1": float(t[b - 1]), "duration": dur,
                    "max_err": float(err[k]), "scale": scale, "truth": float(x[k]), "estimate": float(xe[k]),
                    "phase": int(truth["phase"][a]) if "phase" in truth else None})
    return out


def shift_window_valid_shares(truth: Mapping, est: Mapping, skip: float = 1.0, margin: float = 0.5,
                              signal: str = "T_c") -> list[dict]:
    """Per shift window (torque + inertia phase ± ``margin``, estimator.evaluate.windows; one entry per
    contiguous window) the share of its instants after the first ``skip`` seconds of the drive in
    which ``signal`` is flagged valid (its own frame flag). Windows wholly inside the first ``skip`` s are left out."""
    from estimator.evaluate import windows

    t = np.asarray(truth["t"], dtype=float)
    w = windows(t, np.asarray(truth["phase"]), margin)["shift"]
    _, valid = held_estimates(truth, est, signal)
    late = t >= t[0] + skip
    out = []
    for a, b in _runs(w):
        sel = np.zeros(t.size, dtype=bool)
        sel[a:b] = True
        sel &= late
        n = int(sel.sum())
        if n:
            out.append({"t0": float(t[a]), "t1": float(t[b - 1]), "share": float(valid[sel].mean()), "n": n})
    return out
