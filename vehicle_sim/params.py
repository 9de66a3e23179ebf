""""True" parameters of the simulated car: a mid-size front-wheel-drive car with a torque converter and
an N-speed dual-clutch transmission (issue 2 item 6). Every number carries its public source or is marked
as an engineering assumption.

Sources (abbreviations used in the comments):

* [MW-DCT]  MathWorks Simscape Driveline example "Dual-Clutch Transmission" / "Vehicle with Dual Clutch
  Transmission" (ratios 3.78/2.18/1.43/1.03/0.935/0.84, final drive 3.7, engine inertia 0.2 kg·m², input
  shafts 0.0023/0.0009 kg·m², output shaft 0.008 kg·m², 1600 kg, tyre 0.312 m, C_d 0.4, A 3 m², clutch
  radius 0.13 m, 4 faces, μ_k 0.30 / μ_s 0.31, lock pressure 20–50 bar on 0.001 m² (2–5 kN), max engine
  torque ≈ 370 N·m, idle 800 rpm).
* [Pet97]   M. Pettersson, "Driveline modeling and control", PhD thesis, Linköping 1997 (paper ref. [9]):
  drive-shaft stiffness ≈ 5000 N·m/rad, damping ≈ 65 N·m·s/rad (wheel side), rolling coefficient 0.01.
* [ADV]     NREL ADVISOR torque-converter data (TC_DEFAULT): torque ratio 2.00 at SR 0 falling to 1.00
  at SR ≥ 0.9; input speed at 100 N·m input torque 1444 rpm (SR 0) … 1973 (0.8), 2107 (0.85), 2272 (0.9),
  3044 (0.95); K = n_in/√T_in.
* [MW-AT]   MathWorks ``sldemo_autotrans`` engine table: full throttle 267…334…275 lb·ft over 800–4800 rpm,
  closed throttle −40…−82 lb·ft; shape used, scaled to this car's 370 N·m maximum.
* [ASSUMP]  engineering assumption (order of magnitude from textbooks: Kiencke & Nielsen "Automotive
  Control Systems", Naunheimer et al. "Automotive Transmissions", Pacejka "Tyre and Vehicle Dynamics").

`VehicleParams` is a frozen dataclass; `pack()` turns it into the flat float64 array + tables the
numba-compatible kernel uses (layout constants ``P_*`` below — the kernel never sees Python objects).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace

import numpy as np

RPM = 2.0 * math.pi / 60.0  # rad/s per rpm
LBFT = 1.3558179483314004  # N·m per lb·ft

# MathWorks DCT example gear ratios [MW-DCT]
MW_RATIOS = (3.78, 2.18, 1.43, 1.03, 0.935, 0.84)


@dataclass(frozen=True)
class VehicleParams:
    """Plant parameters (SI units). See the module docstring for the source keys."""

    # ---- gearbox -------------------------------------------------------------------------------
    ratios: tuple = MW_RATIOS            # i_n = ω_input_shaft/ω_out [MW-DCT]; odd on shaft 1, even on 2
    i_f: float = 3.7                     # final drive [MW-DCT]
    # ---- inertias (kg·m²) ----------------------------------------------------------------------
    J_engine: float = 0.20               # engine + flywheel [MW-DCT]
    J_pump: float = 0.04                 # converter pump + cover [ASSUMP]
    J_turbine: float = 0.04              # converter turbine [ASSUMP]
    J_drums: float = 0.02                # both clutch drums / carrier (turbine side) [ASSUMP]
    J_s1: float = 0.0023                 # input shaft 1 with its gears [MW-DCT]
    J_s2: float = 0.0009                 # input shaft 2 with its gears [MW-DCT]
    J_out: float = 0.008                 # transmission output shaft [MW-DCT]
    J_fd: float = 0.03                   # final-drive ring gear + differential (wheel side) [ASSUMP]
    J_wheel: float = 1.0                 # one wheel + tyre + brake disc + half shaft [ASSUMP]
    # ---- compliances ---------------------------------------------------------------------------
    k_in: float = 1.0e4                  # torsional stiffness of each gear path at its input shaft, N·m/rad
                                         # [ASSUMP: hollow/solid DCT input shafts ~1e4 N·m/rad]
    zeta_in: float = 0.15                # damping ratio of the free input shaft on its path [ASSUMP]
    k_o: float = 5000.0                  # drive shafts (wheel side), N·m/rad [Pet97]
    b_o: float = 65.0                    # drive-shaft damping, N·m·s/rad [Pet97]
    # ---- wet clutches (eqs. 12-13) -------------------------------------------------------------
    R_c: float = 0.13                    # effective radius, m [MW-DCT]
    n_faces: int = 4                     # friction faces [MW-DCT]
    mu_s: float = 0.31                   # static (breakaway) friction coefficient [MW-DCT]
    mu_k: float = 0.30                   # sliding coefficient at zero slip [MW-DCT]
    mu_d: float = 2.0e-4                 # slope dμ/d|ω_slip|, s/rad (paper eq. 12 rising law) [ASSUMP:
                                         # +0.02 at 100 rad/s, a positive slope against shudder;
                                         # negative = a falling, shudder-prone law, floored at μ_k/2]
    mu_max: float = 0.36                 # saturation of the rising law [ASSUMP]
    mu_e: float = 0.0                    # amplitude of a low-slip rise μ_e·(1 − exp(−|ω|/ω_μ)) on top of the
                                         # linear law (0 = off, the default car; the fleet's clutch shapes)
    omega_mu: float = 10.0               # slip scale ω_μ of that rise, rad/s
    F_max: float = 5000.0                # clamping force range 0…5 kN (20-50 bar on 0.001 m²) [MW-DCT]
    tau_act: float = 0.025               # clutch actuator (hydraulic) first-order lag, s [ASSUMP]
    b_drag: float = 0.01                 # open wet-clutch viscous drag, N·m·s/rad (1 N·m at 100 rad/s) [ASSUMP]
    mu_level_c1: float = 1.0             # clutch 1's real μ over the TCU's friction model's (which converts its
    mu_level_c2: float = 1.0             # torque command to a clamping force): the clutch slips with
                                         # mu_level × the commanded torque (1 = the TCU's model is right; issue 13)
    # ---- torque-converter lock-up clutch (optional; off by default = the paper's configuration) --
    lockup: bool = False
    R_lu: float = 0.12                   # [ASSUMP]
    n_faces_lu: int = 2                  # [ASSUMP]
    F_max_lu: float = 8000.0             # [ASSUMP] → ≈ 600 N·m capacity
    lu_gear: int = 3                     # lock-up from this gear on [ASSUMP]
    lu_speed: float = 40.0 / 3.6         # ... above this vehicle speed, m/s [ASSUMP]
    # ---- converter (tables in converter.py [ADV]) -------------------------------------------------
    conv_coast: float = 0.7              # coast capacity / drive capacity at the mirrored SR [ASSUMP]
    conv_capacity: float = 1.0           # scale of the capacity factor C = 1/K² (1 = ADVISOR; robustness studies)
    conv_sr_nodes: tuple = ()            # a car's own converter K-curve: speed ratios 0 … 1 (empty = the
    conv_K_nodes: tuple = ()             # ADVISOR tables) and K (rpm/√(N·m), inf at SR 1) there, interpolated
                                         # by a monotone cubic in C = 1/K² (converter.py, `car_tables`)
    # ---- engine ---------------------------------------------------------------------------------
    T_e_max: float = 370.0               # maximum engine torque, N·m [MW-DCT]; map shape [MW-AT]
    n_idle: float = 800.0                # idle speed, rpm [MW-DCT]
    n_max: float = 6500.0                # fuel cut-off (rev limiter), rpm [ASSUMP]
    tau_e: float = 0.08                  # torque build-up lag (manifold filling), s [ASSUMP, Kiencke]
    tau_int: float = 0.01                # spark-retard torque intervention lag, s [ASSUMP]
    gov_kp: float = 0.01                 # idle governor P gain, throttle per rad/s [ASSUMP]
    gov_ki: float = 0.05                 # idle governor I gain, throttle per rad [ASSUMP]
    gov_max: float = 0.35                # idle governor authority (throttle) [ASSUMP]
    tcs_slip: float = 0.12               # traction control: driven-wheel slip threshold [ASSUMP]
    tcs_kp: float = 2.0                  # torque reduction per unit slip excess, × T_e_max [ASSUMP]
    tcs_ki: float = 100.0                # ... integral, × T_e_max per s [ASSUMP]
    # ---- vehicle --------------------------------------------------------------------------------
    m_v: float = 1600.0                  # kg [MW-DCT]
    r_w: float = 0.312                   # tyre rolling radius, m [MW-DCT]
    C_d: float = 0.4                     # [MW-DCT]
    A_f: float = 3.0                     # m² [MW-DCT]
    rho: float = 1.2                     # air density, kg/m³ (ISA at ~20 °C)
    C_rr: float = 0.01                   # rolling coefficient [Pet97]
    g: float = 9.81
    awd: bool = True                     # all-wheel drive, both axles lumped into one driven "axle"
                                         # (like the 370 N·m Audi 2.0 TFSI quattro S tronic); False = FWD
    frac_front: float = 0.60             # static front-axle load share (FWD traction) [ASSUMP]
    C_kappa: float = 15.0                # longitudinal slip stiffness / F_z per unit slip [ASSUMP, Pacejka]
    v_floor: float = 1.0                 # below this speed the tyre gets its low-speed damping, m/s [ASSUMP]
    sigma_k: float = 0.2                 # longitudinal relaxation length, m [ASSUMP, Pacejka ch. 7: 0.1-0.5 m]
    d_tyre: float = 60000.0              # low-speed tread damping, N·s/m (≈0.7 of critical for the car on
                                         # its tyres: rubber hysteresis; a hard stop rocks back ≈ 1 cm) [ASSUMP]
    road_mu: float = 1.0                 # dry asphalt [ASSUMP]
    k_brake: float = 49.0                # total brake torque per bar: 100 bar ≈ 1 g at 1600 kg [ASSUMP]
    brake_front: float = 0.65            # front (driven) brake share [ASSUMP]
    abs_on: bool = True                  # anti-lock braking on the driven wheels [ASSUMP]
    abs_slip: float = 0.12               # ABS: release pressure below this (negative) wheel slip [ASSUMP]
    abs_dump: float = 40.0               # ABS pressure release rate, 1/s [ASSUMP]
    abs_rise: float = 10.0               # ABS pressure re-apply rate, 1/s [ASSUMP]
    # ---- synchroniser of the idle input shaft (pre-selection) -----------------------------------
    T_syn: float = 15.0                  # cone-synchroniser torque at the input shaft, N·m [ASSUMP]
    # ---- TCU --------------------------------------------------------------------------------------
    tcu_dt: float = 0.01                 # TCU task period, s (10 ms, like the bus) [ASSUMP]
    t_prep: float = 0.08                 # fill / pressure-prep before the torque phase, s [ASSUMP]
    t_tp: float = 0.20                   # torque-phase ramp, s [ASSUMP]
    t_ip: float = 0.30                   # inertia-phase target duration, s [ASSUMP]
    t_end: float = 0.10                  # post-lock ramp to full clamp, s [ASSUMP]
    t_timeout: float = 1.5               # any shift stage longer than this is forced to complete [ASSUMP]
    m_off: float = 1.25                  # off-going capacity / carried torque during the torque phase [ASSUMP]
    C_margin: float = 15.0               # extra off-going capacity, N·m [ASSUMP]
    F_kiss: float = 60.0                 # on-coming pre-fill (kiss point), N [ASSUMP]
    delta_B: float = 0.35                # off-going capacity deficit when the engine drives the sync [ASSUMP]
    T_small: float = 20.0                # |T_in| below this: the on-coming clutch always drives the sync [ASSUMP]
    dT_min: float = 25.0                 # minimum sync excess torque, N·m [ASSUMP]
    int_frac: float = 0.4                # engine torque intervention in a power-on upshift inertia phase [ASSUMP]
    blip: float = 0.15                   # throttle blip requested in a coast-downshift inertia phase [ASSUMP]
    n_up: tuple = (1600.0, 2200.0, 3200.0, 4400.0, 5800.0)   # upshift engine speed vs pedal, rpm [ASSUMP]
    n_dn: tuple = (900.0, 1100.0, 1500.0, 2200.0, 3000.0)    # downshift engine speed vs pedal, rpm [ASSUMP]
    pedal_grid: tuple = (0.0, 0.25, 0.5, 0.75, 1.0)
    max_gear: int = 0                    # 0 = all gears
    # ---- driver (speed-following scenarios) ------------------------------------------------------
    drv_kp: float = 0.5                  # pedal per m/s [ASSUMP]
    drv_ki: float = 0.15                 # pedal per m [ASSUMP]
    drv_kb: float = 40.0                 # bar per unit of negative command [ASSUMP]

    # ------------------------------------------------------------------------------------------------
    def __post_init__(self):
        """Reject physically meaningless parameter sets with one clear line (ValueError)."""
        r = tuple(float(v) for v in self.ratios)
        object.__setattr__(self, "ratios", r)
        if len(r) < 2 or any(v <= 0 for v in r) or any(b >= a for a, b in zip(r, r[1:])):
            raise ValueError(f"ratios must be >= 2 positive, strictly decreasing values, got {self.ratios}")
        positive = ("i_f", "J_engine", "J_pump", "J_turbine", "J_drums", "J_s1", "J_s2", "J_out", "J_fd",
                    "J_wheel", "k_in", "k_o", "R_c", "mu_s", "mu_k", "mu_max", "F_max", "tau_act",
                    "T_e_max", "n_idle", "n_max", "tau_e", "tau_int", "m_v", "r_w", "g", "C_kappa",
                    "v_floor", "sigma_k", "road_mu", "tcu_dt", "t_prep", "t_tp", "t_ip", "t_end",
                    "t_timeout", "conv_capacity", "mu_level_c1", "mu_level_c2")
        for name in positive:
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"parameter {name} must be a positive finite number, got {v!r}")
        non_negative = ("zeta_in", "b_o", "b_drag", "C_d", "A_f", "rho", "C_rr", "k_brake",
                        "T_syn", "d_tyre", "conv_coast", "int_frac", "blip", "delta_B")
        for name in non_negative:
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"parameter {name} must be a non-negative finite number, got {v!r}")
        if not (math.isfinite(self.mu_e) and self.mu_e >= 0.0 and math.isfinite(self.omega_mu)
                and self.omega_mu > 0.0):
            raise ValueError(f"mu_e must be >= 0 and omega_mu > 0 (finite), got {self.mu_e!r}, {self.omega_mu!r}")
        if self.conv_sr_nodes or self.conv_K_nodes:
            from .converter import check_nodes  # local: the converter owns its tables

            object.__setattr__(self, "conv_sr_nodes", tuple(float(v) for v in self.conv_sr_nodes))
            object.__setattr__(self, "conv_K_nodes", tuple(float(v) for v in self.conv_K_nodes))
            check_nodes(self.conv_sr_nodes, self.conv_K_nodes)
        if not math.isfinite(self.mu_d):
            raise ValueError(f"parameter mu_d must be finite, got {self.mu_d!r}")
        if not self.mu_k <= self.mu_s:
            raise ValueError(f"mu_k ({self.mu_k}) must not exceed the static mu_s ({self.mu_s})")
        if not self.n_idle < self.n_max:
            raise ValueError("n_idle must be below n_max")
        if not 0.0 < self.frac_front <= 1.0 or not 0.0 <= self.brake_front <= 1.0:
            raise ValueError("frac_front must be in (0, 1] and brake_front in [0, 1]")
        if not 0 <= int(self.max_gear) <= len(r):
            raise ValueError(f"max_gear must be 0 (all) or 1..{len(r)}, got {self.max_gear}")

    @property
    def n_gears(self) -> int:
        return len(self.ratios)

    @property
    def J_e(self) -> float:
        """Engine-side inertia of eq. (1): engine + flywheel + pump (conventions `J_e`)."""
        return self.J_engine + self.J_pump

    @property
    def J_t(self) -> float:
        """Turbine-side inertia of eq. (2): turbine + clutch drums (conventions `J_t`)."""
        return self.J_turbine + self.J_drums

    @property
    def J_o(self) -> float:
        """Plant body of eq. (5) without the input shafts: output shaft + final drive, wheel side."""
        return self.J_out * self.i_f ** 2 + self.J_fd

    @property
    def n_driven_wheels(self) -> int:
        return 4 if self.awd else 2

    @property
    def J_w(self) -> float:
        """The driven wheels (conventions `J_w`, without vehicle mass)."""
        return self.n_driven_wheels * self.J_wheel

    @property
    def J_nd(self) -> float:
        """Non-driven wheels (lumped into the vehicle mass as J_nd/r_w²)."""
        return (4 - self.n_driven_wheels) * self.J_wheel

    def J_o_gear(self, gear: int) -> float:
        """Estimator-style `J_o` (conventions): output side + the engaged input shaft reflected, wheel side."""
        i = self.ratios[gear - 1]
        J_s = self.J_s1 if gear % 2 == 1 else self.J_s2
        return self.J_o + J_s * (i * self.i_f) ** 2

    def J_v(self) -> float:
        """Paper eq. (6) vehicle inertia at the wheels: J_w + m_v·r_w² + J_nd (rigid-tyre limit)."""
        return self.J_w + self.m_v * self.r_w ** 2 + self.J_nd

    def with_(self, **kw) -> "VehicleParams":
        return replace(self, **kw)

    def to_dict(self) -> dict:
        return asdict(self)

    def calibration_values(self) -> dict:
        """The numbers an estimator calibration of this car would hold (conventions, `[driveline]`)."""
        return {
            "J_e": self.J_e, "J_t": self.J_t, "J_w": self.J_w, "J_v": self.J_v(),
            "J_o": {str(g): self.J_o_gear(g) for g in range(1, self.n_gears + 1)},
            "k_o": self.k_o, "b_o": self.b_o, "i_f": self.i_f, "ratios": list(self.ratios),
            "r_w": self.r_w, "m_v": self.m_v, "C_rr": self.C_rr, "C_d": self.C_d, "A_f": self.A_f,
            "rho": self.rho,
        }


def default_params(**overrides) -> VehicleParams:
    """The default 6-speed car."""
    return VehicleParams(**overrides)


def paper_2speed(**overrides) -> VehicleParams:
    """The paper's configuration: a 2-speed DCT (1st on clutch 1, 2nd on clutch 2), converter open.

    Aerodynamic drag stays on (real cars have it); ``paper_2speed(C_d=0.0)`` reproduces the paper's
    drag-free assumption, a scenario with zero grade its flat road."""
    kw = dict(ratios=MW_RATIOS[:2])
    kw.update(overrides)
    return VehicleParams(**kw)


# ------------------------------------------------------------------ packed layout for the kernel
P_J_E, P_J_T, P_J_S1, P_J_S2, P_J_O, P_J_W, P_M_EFF, P_R_W, P_I_F = range(0, 9)
P_K_IN, P_B_IN1, P_B_IN2, P_K_O, P_B_O = range(9, 14)
P_CAP1, P_CAP2, P_MU_S, P_MU_K, P_MU_D, P_MU_MAX, P_F_MAX, P_TAU_ACT, P_B_DRAG = range(14, 23)
P_LU_EN, P_CAP_LU, P_F_MAX_LU, P_LU_GEAR, P_LU_SPEED = range(23, 28)
P_W_IDLE, P_W_MAX, P_TAU_E, P_TAU_INT, P_GOV_KP, P_GOV_KI, P_GOV_MAX = range(28, 35)
P_G, P_RHO_CDA, P_C_RR, P_M_V, P_FZ_DRIVEN, P_C_KAPPA, P_V_FLOOR, P_ROAD_MU = range(35, 43)
P_K_BRAKE, P_BRAKE_FRONT, P_T_SYN, P_N_GEARS, P_MAX_GEAR = range(43, 48)
P_TCU_EVERY, P_T_PREP, P_T_TP, P_T_IP, P_T_END, P_T_TIMEOUT, P_M_OFF, P_C_MARGIN = range(48, 56)
P_F_KISS, P_DELTA_B, P_T_SMALL, P_DT_MIN, P_INT_FRAC = range(56, 61)
P_DRV_KP, P_DRV_KI, P_DRV_KB, P_DRV_MODE = range(61, 65)
P_TCS_SLIP, P_TCS_KP, P_TCS_KI, P_T_E_MAX, P_SIGMA_K, P_D_TYRE, P_C_COAST, P_BLIP = range(65, 73)
P_ABS_ON, P_ABS_SLIP, P_ABS_DUMP, P_ABS_RISE = range(73, 77)
P_MU_E, P_OMEGA_MU = range(77, 79)
P_MU_LVL1, P_MU_LVL2 = range(79, 81)
N_P = 81


@dataclass
class Packed:
    """Flat arrays handed to the kernel."""

    p: np.ndarray
    ratios: np.ndarray          # index 0 unused (neutral), 1..N
    eng_a: np.ndarray
    eng_w: np.ndarray
    eng_T: np.ndarray
    conv_sr: np.ndarray
    conv_C: np.ndarray
    conv_TR: np.ndarray
    sched_a: np.ndarray
    sched_up: np.ndarray        # [gear (1..N), pedal grid] vehicle speed (m/s) for gear → gear+1
    sched_dn: np.ndarray        # [gear (1..N), pedal grid] vehicle speed (m/s) for gear → gear−1
    extra: dict = field(default_factory=dict)


def shift_schedule(params: VehicleParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Shift map (pedal × vehicle speed, m/s) from the up/down engine-speed lines of the params.

    ``up[g, j]``: upshift g→g+1 above this speed at pedal ``pedal_grid[j]``; ``dn[g, j]``: downshift
    g→g−1 below it. Row 0 unused. The engine-speed lines must leave hysteresis: an upshift at n_up lands at
    n_up·i_{g+1}/i_g, which has to stay above n_dn (checked here).
    """
    a = np.asarray(params.pedal_grid, float)
    n_up = np.asarray(params.n_up, float) * RPM
    n_dn = np.asarray(params.n_dn, float) * RPM
    if not (a.size == n_up.size == n_dn.size) or np.any(np.diff(a) <= 0):
        raise ValueError("pedal_grid, n_up and n_dn must have the same length, pedal_grid increasing")
    N = params.n_gears
    up = np.full((N + 1, a.size), np.inf)
    dn = np.full((N + 1, a.size), -np.inf)
    for g in range(1, N + 1):
        k = params.ratios[g - 1] * params.i_f / params.r_w  # engine speed per vehicle speed (locked)
        if g < N:
            up[g] = n_up / k
            step = params.ratios[g] / params.ratios[g - 1]
            if np.any(n_up * step <= n_dn):
                raise ValueError(f"shift lines {g}->{g + 1}: upshift lands below the downshift line")
        if g > 1:
            dn[g] = n_dn / k
    return a, up, dn


def pack(params: VehicleParams, *, road_mu: float | None = None, mass: float | None = None,
         drv_mode: int = 0) -> Packed:
    """Flatten ``params`` (+ scenario overrides of road μ and mass) for the kernel."""
    from . import converter, engine  # local: tables live with their physics

    if params.n_gears < 2:
        raise ValueError("a DCT needs at least 2 gears")
    m_v = params.m_v if mass is None else float(mass)
    p = np.zeros(N_P)
    p[P_J_E] = params.J_e
    p[P_J_T] = params.J_t
    p[P_J_S1] = params.J_s1
    p[P_J_S2] = params.J_s2
    p[P_J_O] = params.J_o
    p[P_J_W] = params.J_w
    p[P_M_EFF] = m_v + params.J_nd / params.r_w ** 2   # non-driven wheels lumped in the mass
    p[P_M_V] = m_v
    p[P_R_W] = params.r_w
    p[P_I_F] = params.i_f
    p[P_K_IN] = params.k_in
    p[P_B_IN1] = 2.0 * params.zeta_in * math.sqrt(params.k_in * params.J_s1)
    p[P_B_IN2] = 2.0 * params.zeta_in * math.sqrt(params.k_in * params.J_s2)
    p[P_K_O] = params.k_o
    p[P_B_O] = params.b_o
    p[P_CAP1] = params.R_c * params.n_faces           # R·N: torque = μ·R·N·F
    p[P_CAP2] = params.R_c * params.n_faces
    p[P_MU_S] = params.mu_s
    p[P_MU_K] = params.mu_k
    p[P_MU_D] = params.mu_d
    p[P_MU_MAX] = params.mu_max
    p[P_MU_E] = params.mu_e
    p[P_OMEGA_MU] = params.omega_mu
    p[P_F_MAX] = params.F_max
    p[P_TAU_ACT] = params.tau_act
    p[P_MU_LVL1] = params.mu_level_c1
    p[P_MU_LVL2] = params.mu_level_c2
    p[P_B_DRAG] = params.b_drag
    p[P_LU_EN] = 1.0 if params.lockup else 0.0
    p[P_CAP_LU] = params.R_lu * params.n_faces_lu
    p[P_F_MAX_LU] = params.F_max_lu
    p[P_LU_GEAR] = params.lu_gear
    p[P_LU_SPEED] = params.lu_speed
    p[P_W_IDLE] = params.n_idle * RPM
    p[P_W_MAX] = params.n_max * RPM
    p[P_TAU_E] = params.tau_e
    p[P_TAU_INT] = params.tau_int
    p[P_GOV_KP] = params.gov_kp
    p[P_GOV_KI] = params.gov_ki
    p[P_GOV_MAX] = params.gov_max
    p[P_G] = params.g
    p[P_RHO_CDA] = 0.5 * params.rho * params.C_d * params.A_f
    p[P_C_RR] = params.C_rr
    p[P_FZ_DRIVEN] = 1.0 if params.awd else params.frac_front
    p[P_C_KAPPA] = params.C_kappa
    p[P_V_FLOOR] = params.v_floor
    p[P_ROAD_MU] = params.road_mu if road_mu is None else float(road_mu)
    p[P_K_BRAKE] = params.k_brake
    p[P_BRAKE_FRONT] = 1.0 if params.awd else params.brake_front   # share on driven wheels
    p[P_T_SYN] = params.T_syn
    p[P_N_GEARS] = params.n_gears
    p[P_MAX_GEAR] = params.max_gear if params.max_gear > 0 else params.n_gears
    p[P_TCU_EVERY] = params.tcu_dt
    p[P_T_PREP] = params.t_prep
    p[P_T_TP] = params.t_tp
    p[P_T_IP] = params.t_ip
    p[P_T_END] = params.t_end
    p[P_T_TIMEOUT] = params.t_timeout
    p[P_M_OFF] = params.m_off
    p[P_C_MARGIN] = params.C_margin
    p[P_F_KISS] = params.F_kiss
    p[P_DELTA_B] = params.delta_B
    p[P_T_SMALL] = params.T_small
    p[P_DT_MIN] = params.dT_min
    p[P_INT_FRAC] = params.int_frac
    p[P_DRV_KP] = params.drv_kp
    p[P_DRV_KI] = params.drv_ki
    p[P_DRV_KB] = params.drv_kb
    p[P_DRV_MODE] = drv_mode
    p[P_TCS_SLIP] = params.tcs_slip
    p[P_TCS_KP] = params.tcs_kp
    p[P_TCS_KI] = params.tcs_ki
    p[P_T_E_MAX] = params.T_e_max
    p[P_SIGMA_K] = params.sigma_k
    p[P_D_TYRE] = params.d_tyre
    p[P_C_COAST] = params.conv_coast
    p[P_BLIP] = params.blip
    p[P_ABS_ON] = 1.0 if params.abs_on else 0.0
    p[P_ABS_SLIP] = params.abs_slip
    p[P_ABS_DUMP] = params.abs_dump
    p[P_ABS_RISE] = params.abs_rise
    ratios = np.zeros(params.n_gears + 1)
    ratios[1:] = params.ratios
    eng_a, eng_w, eng_T = engine.engine_map(params)
    if params.conv_sr_nodes:
        conv_sr, conv_C, conv_TR = converter.car_tables(params.conv_sr_nodes, params.conv_K_nodes)
    else:
        conv_sr, conv_C, conv_TR = converter.converter_tables()
    conv_C = conv_C * params.conv_capacity
    sched_a, sched_up, sched_dn = shift_schedule(params)
    return Packed(p, ratios, eng_a, eng_w, eng_T, conv_sr, conv_C, conv_TR, sched_a, sched_up, sched_dn)
