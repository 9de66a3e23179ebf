"""A randomised test fleet: cars drawn by seed around the nominal car, and their drives (issue 11 item 1).

Pure and deterministic: ``draw_car(seed)`` and ``fleet_scenario(cls, seed)`` give the same car and the
same drive for the same seed on every machine. The estimator is never told what was drawn — it keeps
the nominal packaged calibration; the fleet measures how its estimates hold on cars it was not tuned on.

What a car draws (uniform within the ranges, every number independently unless said otherwise;
docs/accuracy.md "The fleet" has the table):

* plant (`VehicleParams`): every inertia ±15 %, mass ±25 %, tyre radius ±3 %, drive-shaft and gear-path
  stiffness and damping ±30 %, clutch μ(slip) level ±20 % and shape (slope ±20 %, a low-slip rise of up
  to +20 % of μ_k over 5–40 rad/s, saturation ±10 %), converter K-curve ±10 % (a level and a smooth
  per-node deviation) on its own node set, interpolated by a monotone cubic (converter.car_tables);
* bus (`SensorProfile`, the production profile otherwise): ECU engine torque gain ±8 %, bias ±5 N·m,
  lag 10–40 ms; wheel-speed scale ±2 % (an axle-common part + ±0.2 % per wheel, clipped); sensor latency
  1–15 ms per sending ECU (engine, TCU, ABS, chassis); receive time-stamp jitter σ 0–10 ms;
* per drive: grade ±6 % and, except the launch from standstill, drive shafts wound up ±300 N·m beyond
  their equilibrium at t = 0 (every drive but the launch starts in motion, in gear, under load).

Scenario classes (`CLASSES`): the named scenarios of scenarios.py with per-drive variations of their
throttle / speed / brake, plus the random generator ``random_scenario``.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from . import scenarios
from .converter import converter_tables
from .params import RPM, VehicleParams, default_params
from .scenarios import Scenario
from .sensors import PRODUCTION, WHEELS, SensorProfile

__all__ = ["Car", "CLASSES", "SHIFT_CLASSES", "RANGES", "draw_car", "fleet_scenario", "corner_car",
           "plant_problems", "TEST_SEEDS", "TUNING_SEEDS", "CONVERTER_NODES"]

#: the fleet's seeds: cars 0..49 are the test fleet, cars 1000.. the Kalman tuner's training cars —
#: disjoint by construction (draw streams are keyed on the seed)
TEST_SEEDS = tuple(range(50))
TUNING_SEEDS = tuple(range(1000, 1006))

#: the plant's own converter node set (not the calibration's 0, 0.2, 0.4, 0.6, 0.7, 0.8, 0.85, 0.9, 0.95)
CONVERTER_NODES = (0.0, 0.25, 0.5, 0.65, 0.75, 0.82, 0.87, 0.91, 0.94, 0.97, 1.0)

#: half-widths of the draws (relative unless the unit says otherwise)
RANGES = {
    "inertia": 0.15, "mass": 0.25, "r_w": 0.03, "stiffness": 0.30, "damping": 0.30,
    "mu_level": 0.20, "mu_slope": 0.20, "mu_rise_max": 0.20, "mu_sat": 0.10, "converter_K": 0.10,
    "ecu_gain": 0.08, "ecu_bias_Nm": 5.0, "ecu_tau_s": (0.010, 0.040), "wheel_scale": 0.02,
    "latency_s": (0.001, 0.015), "stamp_jitter_s": (0.0, 0.010), "grade": 0.06, "twist0_Nm": 300.0,
}
INERTIAS = ("J_engine", "J_pump", "J_turbine", "J_drums", "J_s1", "J_s2", "J_out", "J_fd", "J_wheel")
#: sending ECU -> its DBC signals (one latency per ECU)
SENDERS = {
    "engine": ("EngineSpeed", "EngineTorqueActual", "AcceleratorPedal"),
    "tcu": ("TurbineSpeed", "InputShaft1Speed", "InputShaft2Speed", "OutputShaftSpeed", "GearActual",
            "GearTarget"),
    "abs": tuple(f"WheelSpeed{w}" for w in WHEELS),
    "chassis": ("BrakePressure", "LongitudinalAccel"),
}

CLASSES = ("power-on upshift", "power-on downshift", "coast upshift", "coast downshift", "tip-in", "tip-out",
           "launch", "braking", "random")
#: classes whose drive commands a shift that must complete (checked by `plant_problems`)
SHIFT_CLASSES = ("power-on upshift", "power-on downshift", "coast upshift", "coast downshift")


@dataclass(frozen=True)
class Car:
    """One car of the fleet: its plant, its bus and what was drawn (for the report)."""

    seed: int
    params: VehicleParams
    profile: SensorProfile
    draws: dict = field(default_factory=dict)


def _rng(seed: int, what: str) -> np.random.Generator:
    import zlib

    return np.random.default_rng(np.random.SeedSequence([int(seed), zlib.crc32(what.encode())]))


def nominal_K(sr) -> np.ndarray:
    """K (rpm/√(N·m)) of the nominal plant converter at ``sr`` (inf at SR 1)."""
    sr_g, C, _ = converter_tables()
    c = np.interp(np.asarray(sr, float), sr_g, C)
    with np.errstate(divide="ignore"):
        return np.where(c > 0, 1.0 / (np.sqrt(np.maximum(c, 1e-300)) * RPM), np.inf)


def converter_nodes(level: float, shape: np.ndarray) -> tuple:
    """K at `CONVERTER_NODES`: nominal × (1 + level + shape_i), kept strictly rising (a converter loosens
    towards coupling); the last node (SR 1) stays inf."""
    K = nominal_K(CONVERTER_NODES)[:-1] * (1.0 + level + np.asarray(shape, float))
    for i in range(1, K.size):
        K[i] = max(K[i], K[i - 1] * 1.0005)
    return tuple(K.tolist()) + (math.inf,)


def _u(rng, half):
    return float(rng.uniform(-half, half))


def draw_car(seed: int) -> Car:
    """The car of ``seed`` (deterministic)."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"car seed must be a non-negative integer, got {seed!r}")
    P = default_params()
    rp, rb = _rng(seed, "plant"), _rng(seed, "bus")
    R = RANGES
    kw = {n: getattr(P, n) * (1.0 + _u(rp, R["inertia"])) for n in INERTIAS}
    kw["m_v"] = P.m_v * (1.0 + _u(rp, R["mass"]))
    kw["r_w"] = P.r_w * (1.0 + _u(rp, R["r_w"]))
    kw["k_o"] = P.k_o * (1.0 + _u(rp, R["stiffness"]))
    kw["b_o"] = P.b_o * (1.0 + _u(rp, R["damping"]))
    kw["k_in"] = P.k_in * (1.0 + _u(rp, R["stiffness"]))
    kw["zeta_in"] = P.zeta_in * (1.0 + _u(rp, R["damping"]))
    level = 1.0 + _u(rp, R["mu_level"])
    mu_k = P.mu_k * level
    kw["mu_k"] = mu_k
    kw["mu_s"] = P.mu_s * level
    kw["mu_d"] = P.mu_d * (1.0 + _u(rp, R["mu_slope"]))
    kw["mu_e"] = mu_k * float(rp.uniform(0.0, R["mu_rise_max"]))
    kw["omega_mu"] = float(rp.uniform(5.0, 40.0))
    kw["mu_max"] = max(P.mu_max * level * (1.0 + _u(rp, R["mu_sat"])), 1.05 * mu_k)
    k_level = _u(rp, 0.6 * R["converter_K"])
    k_shape = rp.uniform(-0.4 * R["converter_K"], 0.4 * R["converter_K"], len(CONVERTER_NODES) - 1)
    kw["conv_sr_nodes"] = CONVERTER_NODES
    kw["conv_K_nodes"] = converter_nodes(k_level, k_shape)
    params = P.with_(**kw)

    lat = {s: float(rb.uniform(*R["latency_s"])) for s in SENDERS}
    latency = dict(PRODUCTION.latency)
    for sender, sigs in SENDERS.items():
        for s in sigs:
            if s in ("GearActual", "GearTarget"):
                continue      # gears are the TCU's own state: no sensor latency (as in PRODUCTION)
            latency[s] = lat[sender]
    common = _u(rb, R["wheel_scale"])
    scale = tuple(float(np.clip(common + _u(rb, 0.002), -R["wheel_scale"], R["wheel_scale"])) for _ in WHEELS)
    ecu = {"gain": 1.0 + _u(rb, R["ecu_gain"]), "bias": _u(rb, R["ecu_bias_Nm"]),
           "tau": float(rb.uniform(*R["ecu_tau_s"]))}
    jitter = float(rb.uniform(*R["stamp_jitter_s"]))
    profile = PRODUCTION.replace(name=f"fleet-{seed}", latency=latency, wheel_scale_error=scale,
                                 ecu_torque_gain=ecu["gain"], ecu_torque_bias=ecu["bias"],
                                 ecu_torque_tau=ecu["tau"], stamp_jitter=jitter)
    draws = {"inertia_factors": {n: kw[n] / getattr(P, n) for n in INERTIAS},
             "m_v": kw["m_v"], "r_w": kw["r_w"], "k_o": kw["k_o"], "b_o": kw["b_o"], "k_in": kw["k_in"],
             "zeta_in": kw["zeta_in"], "mu_level": level, "mu_d": kw["mu_d"], "mu_e": kw["mu_e"],
             "omega_mu": kw["omega_mu"], "mu_max": kw["mu_max"], "converter_K_level": k_level,
             "converter_K_nodes": list(kw["conv_K_nodes"][:-1]), "latency_s": lat, "wheel_scale": list(scale),
             "ecu_gain": ecu["gain"], "ecu_bias": ecu["bias"], "ecu_tau": ecu["tau"], "stamp_jitter_s": jitter}
    return Car(int(seed), params, profile, draws)


def corner_car(sign: float, seed: int = 0) -> Car:
    """A car with every plant range at its end (``sign`` +1: heavy, stiff, grippy, tight converter …;
    −1: the other end) and the worst bus (15 ms latency, 10 ms stamp jitter): the plant must stay
    physical there too (tests)."""
    P = default_params()
    s = 1.0 if sign > 0 else -1.0
    R = RANGES
    kw = {n: getattr(P, n) * (1.0 + s * R["inertia"]) for n in INERTIAS}
    level = 1.0 + s * R["mu_level"]
    kw.update(m_v=P.m_v * (1.0 + s * R["mass"]), r_w=P.r_w * (1.0 + s * R["r_w"]),
              k_o=P.k_o * (1.0 - s * R["stiffness"]), b_o=P.b_o * (1.0 - s * R["damping"]),
              k_in=P.k_in * (1.0 - s * R["stiffness"]), zeta_in=P.zeta_in * (1.0 - s * R["damping"]),
              mu_k=P.mu_k * level, mu_s=P.mu_s * level, mu_d=P.mu_d * (1.0 + s * R["mu_slope"]),
              mu_e=P.mu_k * level * R["mu_rise_max"] if s > 0 else 0.0, omega_mu=5.0,
              mu_max=max(P.mu_max * level * (1.0 + s * R["mu_sat"]), 1.05 * P.mu_k * level),
              conv_sr_nodes=CONVERTER_NODES,
              conv_K_nodes=converter_nodes(s * R["converter_K"], np.zeros(len(CONVERTER_NODES) - 1)))
    latency = {k: (R["latency_s"][1] if k not in ("GearActual", "GearTarget") else v)
               for k, v in PRODUCTION.latency.items()}
    prof = PRODUCTION.replace(name=f"corner{'+' if s > 0 else '-'}", latency=latency,
                              wheel_scale_error=(s * R["wheel_scale"],) * 4,
                              ecu_torque_gain=1.0 + s * R["ecu_gain"], ecu_torque_bias=s * R["ecu_bias_Nm"],
                              ecu_torque_tau=R["ecu_tau_s"][1], stamp_jitter=R["stamp_jitter_s"][1])
    return Car(int(seed), P.with_(**kw), prof, {"corner": s})


def _v_at(rpm: float, gear: int) -> float:
    P = default_params()
    return rpm * RPM * P.r_w / (P.ratios[gear - 1] * P.i_f)


def fleet_scenario(cls: str, seed: int, *, grade: float | None = None, twist0: float | None = None,
                   random_duration: float = 20.0) -> Scenario:
    """The drive of class ``cls`` for car ``seed`` (deterministic): a named scenario with per-drive
    variations, or ``random_scenario`` (mass left to the car). ``grade``/``twist0`` override the draws."""
    if cls not in CLASSES:
        raise ValueError(f"unknown scenario class {cls!r} (have: {', '.join(CLASSES)})")
    r = _rng(seed, "scenario/" + cls)
    g = math.atan(_u(r, RANGES["grade"])) if grade is None else float(grade)
    tw = _u(r, RANGES["twist0_Nm"]) if twist0 is None else float(twist0)
    u = lambda lo, hi: float(r.uniform(lo, hi))  # noqa: E731
    if cls == "power-on upshift":
        sc = scenarios.get("upshift-1-2", throttle=u(0.3, 1.0), v0=u(3.0, 4.0))
    elif cls == "power-on downshift":
        sc = scenarios.get("downshift-2-1", throttle=u(0.35, 0.8), v0=u(4.5, 6.0))
    elif cls == "coast upshift":
        sc = replace(scenarios.get("upshift-1-2", throttle=0.0, v0=u(4.5, 6.5)), name="upshift-1-2-coast",
                     description="coast 1→2 upshift, closed throttle, requested at 1.0 s")
    elif cls == "coast downshift":
        sc = scenarios.get("downshift-2-1-coast", v0=u(4.5, 6.0))
    elif cls == "tip-in":
        a, b = u(0.05, 0.2), u(0.5, 1.0)
        sc = scenarios.get("tip-in", throttle=((0.0, a), (1.0, a), (1.1, b)), v0=u(8.0, 12.0))
    elif cls == "tip-out":
        a = u(0.4, 0.8)
        sc = scenarios.get("tip-out", throttle=((0.0, a), (1.0, a), (1.1, 0.0)), v0=u(10.0, 14.0))
    elif cls == "launch":
        a = u(0.3, 0.9)
        sc = scenarios.get("launch", throttle=((0.0, 0.0), (1.0, 0.0), (1.3, a)))
        tw = 0.0                      # held on the brake at standstill: nothing wound up beyond the creep
    elif cls == "braking":
        p = u(25.0, 60.0)
        sc = scenarios.get("braking", brake=((0.0, 0.0), (0.5, 0.0), (0.8, p)), v0=u(15.0, 22.0))
    else:  # random
        sc = replace(scenarios.random_scenario(int(seed), duration=random_duration), mass=None)
    return replace(sc, grade=g, twist0=tw, tags=tuple(sc.tags) + ("fleet", cls))


def plant_problems(result, scenario: Scenario, cls: str, params: VehicleParams) -> list[str]:
    """What is unphysical about one fleet drive (empty = fine): non-finite signals, an open power
    balance (residual > 0.1 % of the engine's energy throughput, as tests/test_sim_plant.py), engine
    outside 0.75·idle … 1.01·limiter, clutch torque above capacity, and for the shift classes a commanded
    shift that did not complete."""
    out = []
    for k in result.names:
        a = np.asarray(result[k])
        if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
            out.append(f"{k} not finite")
    if out:
        return out
    diss = ("D_conv", "D_lu", "D_c1", "D_c2", "D_damp", "D_load", "D_brake", "D_tyre", "D_syn")
    res = result["W_e"] - (result["E_stored"] - result["E_stored"][0]) - sum(result[k] for k in diss)
    thr = float(np.sum(np.abs(np.diff(result["W_e"]))))
    if np.abs(res).max() > 1e-3 * max(thr, 1.0):
        out.append(f"power balance residual {np.abs(res).max():.3g} J > 0.1 % of {thr:.3g} J")
    w_idle, w_max = params.n_idle * RPM, params.n_max * RPM
    if result["omega_e"].min() < 0.75 * w_idle or result["omega_e"].max() > 1.01 * w_max:
        out.append(f"engine speed {result['omega_e'].min() / RPM:.0f}…{result['omega_e'].max() / RPM:.0f} rpm")
    for k in ("1", "2"):
        if np.any(np.abs(result["T_c" + k]) > result["cap_c" + k] + params.b_drag * np.abs(result["slip_c" + k])
                  + 1e-9):
            out.append(f"clutch {k} torque above its capacity")
    if cls in SHIFT_CLASSES:
        want = scenario.gear_cmd[-1][1]
        if result["gear_actual"][-1] != want or result["phase"][-1] != 0 or result["n_shifts"][-1] < 1:
            out.append(f"commanded shift to {want} did not complete (gear {result['gear_actual'][-1]}, "
                       f"phase {result['phase'][-1]})")
        st = np.asarray(result["tcu_stage"])
        busy = np.flatnonzero(st != 0)
        if busy.size and (busy[-1] - busy[0]) * float(result.t[1] - result.t[0]) > params.t_timeout:
            out.append("shift took longer than the TCU timeout")
    return out


def describe(car: Car) -> dict:
    """JSON-ready summary of a car's draws."""
    return {"seed": car.seed, **car.draws}


def params_dict(car: Car) -> dict:
    return asdict(car.params)
