"""`simulate(scenario, params=None, dt=1e-4, save_dt=1e-3) -> SimResult` — the plant's one entry point.

The imperative part is only here: build the initial state (a consistent operating point), sample the
scenario's inputs, run the kernel (kernel.py; numba-compiled when available) and name the columns.

`PlantRun(scenario, ...).chunks(seconds)` runs the same drive piece by piece — one SimResult per
piece, the kernel continuing from its state — so an hour's drive needs the memory of one piece; the
pieces put together are the same numbers as `simulate()` (which is the same machinery in one piece).
`progress(t_done, t_total)` is called between pieces (never from the kernel).
"""
from __future__ import annotations

import math
from dataclasses import asdict
from typing import Iterator

import numpy as np

from . import kernel
from ._jit import HAVE_NUMBA
from .converter import converter_torques
from .engine import map_torque
from .layout import (N_U, N_X, N_Z, U_CAP1, X_ABS, X_DIR0, X_DRV_I, X_F1, X_FZ, X_GOV, X_KAP, X_PHI1, X_PHIO, X_TF, X_V,
                     X_WE, X_WO, X_WS1, X_WT, X_WW, Z_GEAR, Z_GEAR_S1, Z_LOCK0, Z_TGT)
from .params import (P_C_COAST, P_C_KAPPA, P_C_RR, P_FZ_DRIVEN, P_G, P_GOV_MAX, P_I_F, P_J_O, P_J_S1, P_J_T, P_J_W, P_K_IN, P_K_O,
                     P_M_EFF, P_M_V, P_MU_K, P_CAP1, P_F_MAX, P_R_W, P_RHO_CDA, P_ROAD_MU, P_W_IDLE, P_W_MAX,
                     RPM, Packed, VehicleParams, default_params, pack)
from .results import SimResult
from .scenarios import Scenario

__all__ = ["simulate", "PlantRun", "SimError", "DT_MAX"]

DT_MAX = 2.5e-4     # s; measured: 0.25 ms runs (power residual 5e-6), 0.5 ms diverges


class SimError(ValueError):
    """Bad simulation request (step sizes, gear out of range)."""


def _bisect(f, lo, hi, n=80):
    flo = f(lo)
    for _ in range(n):
        mid = 0.5 * (lo + hi)
        fm = f(mid)
        if (fm > 0) == (flo > 0):
            lo, flo = mid, fm
        else:
            hi = mid
    return 0.5 * (lo + hi)


def _engine_point(pk: Packed, alpha: float, w_t: float) -> tuple[float, float]:
    """Engine speed where the map at throttle ``alpha`` balances the pump (steady converter), and the
    governor throttle that holds idle when the map alone would fall below it. Returns (ω_e, α_gov)."""
    p = pk.p

    def bal(we, a):
        T_p, _ = converter_torques(pk.conv_sr, pk.conv_C, pk.conv_TR, p[P_C_COAST], we, w_t)
        return map_torque(pk.eng_a, pk.eng_w, pk.eng_T, a, we) - T_p

    w_idle = p[P_W_IDLE]
    lo, hi = 0.3 * w_idle, p[P_W_MAX]
    if bal(lo, alpha) > 0 and bal(hi, alpha) < 0:
        we = _bisect(lambda w: bal(w, alpha), lo, hi)
        if we >= w_idle:
            return we, 0.0
    # idle governor holds ω_idle: find its throttle
    if bal(w_idle, p[P_GOV_MAX]) < 0:
        return w_idle, p[P_GOV_MAX]
    a_g = _bisect(lambda a: bal(w_idle, a), 0.0, p[P_GOV_MAX]) if bal(w_idle, 0.0) < 0 else 0.0
    return w_idle, max(a_g, alpha)


def _steady_alpha(pk: Packed, gear: int, v: float, grade: float) -> float:
    """Throttle that holds speed ``v`` in ``gear`` (converter open, no acceleration)."""
    p = pk.p
    i_tot = pk.ratios[gear] * p[P_I_F]
    w_t = v / p[P_R_W] * i_tot
    T_L = p[P_R_W] * (p[P_M_V] * p[P_G] * (math.sin(grade) + p[P_C_RR] * math.cos(grade))
                      + p[P_RHO_CDA] * v * v)

    def f(a):
        we, _ = _engine_point(pk, a, w_t)
        _, T_t = converter_torques(pk.conv_sr, pk.conv_C, pk.conv_TR, p[P_C_COAST], we, w_t)
        return T_t * i_tot - T_L

    if f(0.0) >= 0:
        return 0.0
    if f(1.0) <= 0:
        return 1.0
    return _bisect(f, 0.0, 1.0, 50)


def _preselect_gear(gear: int, n_gears: int, pedal: float) -> int:
    if gear == 1:
        return 2
    if gear >= n_gears:
        return gear - 1
    return gear + 1 if pedal > 0.02 else gear - 1


def initial_state(pk: Packed, scenario: Scenario, n_gears: int, inputs: dict):
    """(x, z, u): a consistent operating point at the scenario's initial speed and gear."""
    p = pk.p
    x = np.zeros(N_X)
    z = np.zeros(N_Z, dtype=np.int64)
    u = np.zeros(N_U)
    g = int(scenario.gear0)
    v0 = float(scenario.v0)
    grade0 = float(inputs["grade"][0])
    pedal0 = float(inputs["pedal"][0])
    if scenario.speed and not math.isnan(float(inputs["v_ref"][0])):   # the speed driver from t = 0
        pedal0 = _steady_alpha(pk, g, v0, grade0)
        x[X_DRV_I] = pedal0
    i_f = p[P_I_F]
    r_w = p[P_R_W]
    ww = v0 / r_w
    w_out = i_f * ww
    a = 1 if g % 2 == 1 else 2
    o = 3 - a
    g_o = _preselect_gear(g, n_gears, pedal0)
    w_t = pk.ratios[g] * w_out
    x[X_V] = v0
    x[X_WW] = ww
    x[X_WO] = ww
    x[X_WT] = w_t
    x[X_WS1 + a - 1] = w_t
    x[X_WS1 + o - 1] = pk.ratios[g_o] * w_out
    we, a_gov = _engine_point(pk, pedal0, w_t)
    x[X_WE] = we
    x[X_GOV] = a_gov
    x[X_TF] = map_torque(pk.eng_a, pk.eng_w, pk.eng_T, max(pedal0, a_gov), we)
    # drive-line preload: rigid-body acceleration under the turbine torque and the road load
    _, T_t = converter_torques(pk.conv_sr, pk.conv_C, pk.conv_TR, p[P_C_COAST], we, w_t)
    i_tot = pk.ratios[g] * i_f
    T_L = r_w * (p[P_M_V] * p[P_G] * (math.sin(grade0) + (p[P_C_RR] * math.cos(grade0) if v0 > 0 else 0))
                 + p[P_RHO_CDA] * v0 * v0)
    J_veh = p[P_J_W] + p[P_M_EFF] * r_w ** 2
    J_tot = J_veh + p[P_J_O] + (p[P_J_T] + p[P_J_S1 + a - 1]) * i_tot ** 2
    acc = (T_t * i_tot - T_L) / J_tot
    if v0 <= 0.0 and acc < 0.0:
        acc = 0.0
    if v0 > 0.0:
        T_o = T_L + J_veh * acc
    elif inputs["brake"][0] > 0.0:
        T_o = max(T_t * i_tot, 0.0)          # held on the brake: the drive shaft carries the creep torque
        acc = 0.0
    else:
        # rolling away: the share that accelerates the car, no more than the tyres can carry
        T_o = min(max(T_t * i_tot, 0.0) * J_veh / J_tot,
                  p[P_ROAD_MU] * p[P_FZ_DRIVEN] * p[P_M_V] * p[P_G] * math.cos(grade0) * r_w)
    x[X_PHIO] = (T_o + scenario.twist0) / p[P_K_O]      # twist0: wound up beyond the equilibrium
    # tyre slip that carries the drive-shaft torque (inverse of driveline.tyre_force); at standstill
    # the tread deflection that holds the car on the grade
    F_z = p[P_FZ_DRIVEN] * p[P_M_V] * p[P_G] * math.cos(grade0)
    mu = p[P_ROAD_MU]
    F_x = (T_o - p[P_J_W] * acc) / r_w if v0 > 0.0 else p[P_M_V] * p[P_G] * math.sin(grade0)
    ratio = max(min(F_x / (mu * F_z), 0.95), -0.95)
    kappa = math.atanh(ratio) * mu / p[P_C_KAPPA]
    x[X_KAP] = kappa
    x[X_FZ] = F_z
    x[X_WW] = (v0 + kappa * v0) / r_w
    T_s = (T_o + p[P_J_O] * acc) / i_f
    x[X_PHI1 + a - 1] = T_s / (p[P_K_IN] * pk.ratios[g] ** 2)
    x[X_F1 + a - 1] = p[P_F_MAX]
    u[U_CAP1 + a - 1] = p[P_MU_K] * p[P_CAP1] * p[P_F_MAX]
    x[X_DIR0:X_DIR0 + 3] = 1.0
    x[X_ABS] = 1.0
    z[Z_LOCK0 + a] = 1
    z[Z_GEAR_S1 + a - 1] = g
    z[Z_GEAR_S1 + o - 1] = g_o
    z[Z_GEAR] = g
    z[Z_TGT] = g
    return x, z, u


class PlantRun:
    """One drive on the plant, run in pieces: `chunks(seconds)` yields consecutive SimResults.

    Attributes known before the run: ``n_rows`` (samples of the whole drive), ``t_end`` (time of the
    last sample), ``save_dt``, ``scenario``, ``params``."""

    IN_DT = 1e-3        # s, grid of the sampled scenario inputs

    def __init__(self, scenario: Scenario | str, params: VehicleParams | None = None, dt: float = 1e-4,
                 save_dt: float = 1e-3):
        from . import scenarios as _sc

        if isinstance(scenario, str):
            scenario = _sc.get(scenario)
        params = default_params() if params is None else params
        if scenario.lockup is not None:
            params = params.with_(lockup=bool(scenario.lockup))
        if scenario.max_gear:
            params = params.with_(max_gear=min(int(scenario.max_gear), params.n_gears))
        if not (1e-6 <= dt <= DT_MAX):
            # explicit stepping of the stiffest mode (input shaft 2 on its path, ≈ 3300 rad/s) and the
            # low-speed tyre: stable to ≈ 0.3 ms, diverges at 0.5 ms
            raise SimError(f"dt must be within 1e-6…{DT_MAX:g} s (stability of the stiff input-shaft modes), "
                           f"got {dt}")
        save_every = int(round(save_dt / dt))
        if save_every < 1 or abs(save_every * dt - save_dt) > 1e-9 * max(1.0, save_dt):
            raise SimError(f"save_dt ({save_dt}) must be a whole multiple of dt ({dt})")
        if scenario.gear0 > params.n_gears:
            raise SimError(f"gear0 {scenario.gear0} > the car's {params.n_gears} gears")
        n0 = scenario.v0 / params.r_w * params.ratios[scenario.gear0 - 1] * params.i_f / RPM
        if n0 > params.n_max:
            raise SimError(f"gear0 {scenario.gear0} at v0 = {scenario.v0:g} m/s turns the engine at {n0:.0f} rpm, "
                           f"above the {params.n_max:.0f} rpm limiter")
        self.scenario, self.params, self.dt, self.save_dt = scenario, params, dt, save_dt
        self.save_every = save_every
        self.pk = pk = pack(params, road_mu=scenario.road_mu, mass=scenario.mass,
                            drv_mode=1 if scenario.speed else 0)
        self.n_steps = int(round(scenario.duration / dt))
        self.n_in = int(math.ceil(scenario.duration / self.IN_DT)) + 1
        self.n_rows = (self.n_steps + save_every - 1) // save_every
        self.t_end = (self.n_rows - 1) * save_dt
        x, z, u = initial_state(pk, scenario, params.n_gears, self._inputs(0, 1))
        self._state = [x, z, u, pk.p, pk.ratios, pk.eng_a, pk.eng_w, pk.eng_T, pk.conv_sr, pk.conv_C,
                       pk.conv_TR, pk.sched_a, pk.sched_up, pk.sched_dn]
        self._scratch = list(kernel.scratch())
        if not HAVE_NUMBA:  # same source as plain Python: lists of Python floats/ints are much faster
            self._state = [a.tolist() for a in self._state]
            self._scratch = [a.tolist() for a in self._scratch]
        self._step = 0

    def _inputs(self, k0: int, k1: int) -> dict[str, np.ndarray]:
        """The scenario's inputs at samples k0 … k1 − 1 of the input grid (the same values as sampled
        over the whole drive: every sample depends only on its own time)."""
        return self.scenario.sample(np.arange(k0, k1) * self.IN_DT)

    def _k(self, step: int) -> int:
        return int(step * self.dt / self.IN_DT + 1e-6)          # the kernel's input index of a step

    @property
    def meta(self) -> dict:
        params = self.params
        return {
            "scenario": self.scenario.name,
            "scenario_params": self.scenario.to_dict(),
            "params": asdict(params),
            "calibration": params.calibration_values(),
            "dt": self.dt,
            "save_dt": self.save_dt,
            "numba": HAVE_NUMBA,
            "units": {"p_brake": "Pa", "grade": "rad", "a_x": "m/s2", "v": "m/s", "x_pos": "m",
                      "F_n1": "N", "F_n2": "N", "energy": "J (W_e, D_*, E_stored)"},
        }

    def chunks(self, seconds: float | None = None, progress=None) -> Iterator[SimResult]:
        """The drive as consecutive SimResults of ``seconds`` each (None: one piece); each piece's meta
        carries the plant state at its end (``final_state``). ``progress(t_done, t_total)`` after each."""
        every = self.save_every
        per = self.n_steps if seconds is None else max(every, int(round(seconds / self.save_dt)) * every)
        meta = self.meta
        while self._step < self.n_steps:
            s0 = self._step
            n = min(per, self.n_steps - s0)
            res = self._run(s0, n, meta)
            self._step = s0 + n
            if progress is not None:
                progress(min(self._step * self.dt, self.scenario.duration), self.scenario.duration)
            yield res

    def _run(self, s0: int, n: int, meta: dict) -> SimResult:
        every = self.save_every
        k0 = self._k(s0)
        k1 = min(self._k(s0 + n - 1) + 1, self.n_in)
        inputs = self._inputs(k0, k1)
        cols = [inputs[k] for k in ("pedal", "brake", "grade", "gear_cmd", "v_ref")]
        if not HAVE_NUMBA:
            cols = [c.tolist() for c in cols]
        row0 = (s0 + every - 1) // every
        rows_n = (s0 + n + every - 1) // every - row0
        out = np.zeros((rows_n, kernel.N_OUT))
        st = self._state
        rows = kernel.run(*st, self.IN_DT, k0, *cols, self.dt, s0, n, every, out, *self._scratch)
        out = out[:rows]
        x, z = np.asarray(st[0], dtype=float), np.asarray(st[1], dtype=np.int64)
        return _result(out, np.arange(row0, row0 + rows) * self.save_dt, self.params,
                       {**meta, "final_state": {"x": x.tolist(), "z": z.tolist()}})


def _result(out: np.ndarray, t: np.ndarray, params: VehicleParams, meta: dict) -> SimResult:
    """Name the kernel's output columns and add the derived signals (each sample from its own row)."""
    sig = {name: out[:, k].copy() for k, name in enumerate(kernel.OUT_NAMES)}
    for name in ("lock_lu", "lock_c1", "lock_c2", "gear_s1", "gear_s2", "gear_actual", "gear_target",
                 "phase", "n_lock_transitions", "n_shifts", "syn_s1", "syn_s2", "tcu_stage"):
        sig[name] = sig[name].astype(np.int64)
    sig["p_brake"] = sig["p_brake"] * 1e5                       # scenario/kernel bar -> SI (Pa)
    sig["T_c"] = sig["T_c1"] + sig["T_c2"]                       # eq. (14) lumped clutch torque
    sig["omega_out"] = params.i_f * sig["omega_o"]               # transmission output, before i_f
    sig["slip_c1"] = sig["omega_t"] - sig["omega_s1"]
    sig["slip_c2"] = sig["omega_t"] - sig["omega_s2"]
    sig["slip_tyre"] = (params.r_w * sig["omega_w"] - sig["v"]) / np.maximum(np.abs(sig["v"]), params.v_floor)
    return SimResult(t, sig, meta)


def concat(pieces: list[SimResult]) -> SimResult:
    """Consecutive SimResults as one (the meta of the last: it holds the final state)."""
    if len(pieces) == 1:
        return pieces[0]
    names = pieces[0].names
    return SimResult(np.concatenate([r.t for r in pieces]),
                     {n: np.concatenate([r.signals[n] for r in pieces]) for n in names}, pieces[-1].meta)


def simulate(scenario: Scenario | str, params: VehicleParams | None = None, dt: float = 1e-4,
             save_dt: float = 1e-3, progress=None, chunk: float | None = None) -> SimResult:
    """Run ``scenario`` on the plant; results at ``save_dt`` as a SimResult (names: docs/conventions.md).

    ``progress(t_done, t_total)`` (s of drive) is called between pieces of ``chunk`` s (default 10 s
    when a progress callback is given, else one piece); the result is the same either way."""
    if progress is not None and chunk is None:
        chunk = 10.0
    return concat(list(PlantRun(scenario, params, dt, save_dt).chunks(chunk, progress)))
