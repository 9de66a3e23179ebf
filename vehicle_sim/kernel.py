"""The plant's hot loop: one fixed step of the whole driveline (numba-compatible, see _jit.py).

Step order (semi-implicit / symplectic Euler at dt = 0.1 ms, the paper's plant rate):
 1. torques from the state: engine (eq. 1), converter (eq. 8), gear paths (eqs. 9–10), synchronisers,
    drive shaft (eq. 11), tyre, road load (eq. 7);
 2. clutches: pending re-locks are accepted when the locked torque is inside the static capacity,
    locked clutches whose torque reaches capacity break away (clutch.py), friction torques (eqs. 12–13);
 3. velocities (eqs. 1–6), brakes/rolling resistance as a friction projection, then angles with the new
    velocities; first-order lags (engine torque, intervention, clutch actuators);
 4. zero crossings: clutch slips (→ pending lock), synchroniser slips (→ gear engaged);
 5. energy bookkeeping with mid-step speeds (each torque's work T·(ω_old+ω_new)/2·dt), so the kinetic
    energy balance of every body is exact and the power-balance residual measures the rest.
"""
from __future__ import annotations

import math

import numpy as np

from ._jit import njit
from ._num import clip, sgn
from .clutch import breakaway, mu_slip, slipping_torque, solve_group
from .converter import converter_torques
from .driveline import (friction_projection, path_torque, tyre_damping, tyre_energy, tyre_force,
                        tyre_slip_update)
from .engine import closed_torque, effective_throttle, map_torque, tcs_update
from .layout import (A_ALPHA, A_AX, A_CAP1, A_CAP2, A_CAPLU, A_FX, A_GRADE, A_PBRAKE, A_PEDAL, A_TB,
                     A_TC1, A_TC2, A_TE, A_TL, A_TLU, A_TO, A_TOUT, A_TP, A_TS1, A_TS2, A_TSYN1,
                     A_TSYN2, A_TT, N_A, U_AREQ, U_CAP1, U_CAP_LU, U_TREDC, X_D_BRAKE, X_D_C1, X_D_CONV,
                     X_D_C2, X_D_DAMP, X_D_LOAD, X_D_LU, X_D_SYN, X_D_TYRE, X_DIR0, X_DRV_I, X_F1, X_F2, X_FLU,
                     X_ABS, X_GOV, X_KAP, X_FZ, X_TCS, X_PHI1, X_PHI2, X_PHIO, X_POS, X_TF, X_TRED, X_V, X_W_E, X_WE, X_WO,
                     X_WS1, X_WS2, X_WT, X_WW, Z_GEAR, Z_GEAR_S1, Z_GEAR_S2, Z_LOCK0, Z_NSHIFT,
                     Z_NTRANS, Z_PEND0, Z_PHASE, Z_STAGE, Z_SYN_S1, Z_SYN_S2, Z_TGT)
from .params import (P_ABS_DUMP, P_ABS_ON, P_ABS_RISE, P_ABS_SLIP, P_B_DRAG, P_B_IN1, P_B_IN2, P_B_O, P_BRAKE_FRONT, P_C_KAPPA, P_C_RR, P_CAP1,
                     P_C_COAST, P_CAP2, P_CAP_LU, P_D_TYRE, P_SIGMA_K, P_DRV_KB, P_DRV_KI, P_DRV_KP, P_DRV_MODE, P_F_MAX, P_F_MAX_LU,
                     P_FZ_DRIVEN, P_G, P_GOV_KI, P_GOV_KP, P_GOV_MAX, P_I_F, P_J_E, P_J_O, P_J_S1,
                     P_J_S2, P_J_T, P_J_W, P_K_BRAKE, P_K_IN, P_K_O, P_LU_EN, P_M_EFF, P_M_V, P_MU_D, P_MU_K,
                     P_MU_E, P_MU_LVL1, P_MU_LVL2, P_MU_MAX, P_MU_S, P_OMEGA_MU, P_R_W, P_RHO_CDA, P_ROAD_MU,
                     P_T_SYN, P_TAU_ACT, P_TAU_E,
                     P_TAU_INT, P_TCS_KI, P_TCS_KP, P_TCS_SLIP, P_T_E_MAX, P_TCU_EVERY, P_V_FLOOR, P_W_IDLE, P_W_MAX)
from .tcu import tcu_step

# columns of the output table (order matters: sim.py names them)
OUT_NAMES = (
    "T_e", "T_p", "T_t", "T_lu", "T_c1", "T_c2", "T_s1", "T_s2", "T_out", "T_o", "T_L", "T_b", "F_x",
    "a_x", "pedal", "p_brake", "grade", "cap_c1", "cap_c2", "cap_lu", "T_syn1", "T_syn2", "alpha",
    "omega_e", "omega_t", "omega_s1", "omega_s2", "omega_o", "omega_w", "v",
    "phi_s1", "phi_s2", "phi_o", "F_n_lu", "F_n1", "F_n2", "x_pos",
    "W_e", "D_conv", "D_lu", "D_c1", "D_c2", "D_damp", "D_load", "D_brake", "D_tyre", "D_syn", "E_stored",
    "lock_lu", "lock_c1", "lock_c2", "gear_s1", "gear_s2", "gear_actual", "gear_target", "phase",
    "n_lock_transitions", "n_shifts", "syn_s1", "syn_s2", "kappa_t", "T_tcs", "tcu_stage",
    "cmd_c1", "cmd_c2",
)
N_OUT = len(OUT_NAMES)


@njit
def stored_energy(x, z, p, ratios, dt):
    """Kinetic + elastic energy of the plant (J).

    Each spring's energy carries the symplectic-Euler correction −½·dt·k·φ·Δω (the energy that the
    kick-drift scheme conserves, its "shadow" energy): without it the discrete spring work and ½kφ²
    differ by k·dt·φ·(Δω_new − Δω_mid) per step, which is large when a wheel spins up under a
    pre-loaded drive shaft."""
    i_f = p[P_I_F]
    w_out = i_f * x[X_WO]
    dwo = x[X_WO] - x[X_WW]
    e = 0.5 * (p[P_J_E] * x[X_WE] ** 2 + p[P_J_T] * x[X_WT] ** 2 + p[P_J_S1] * x[X_WS1] ** 2
               + p[P_J_S2] * x[X_WS2] ** 2 + p[P_J_O] * x[X_WO] ** 2 + p[P_J_W] * x[X_WW] ** 2
               + p[P_M_EFF] * x[X_V] ** 2 + p[P_K_O] * x[X_PHIO] ** 2)
    e -= 0.5 * dt * p[P_K_O] * x[X_PHIO] * dwo
    g1 = z[Z_GEAR_S1]
    if g1 > 0:
        k1 = p[P_K_IN] * ratios[g1] ** 2
        e += 0.5 * k1 * x[X_PHI1] ** 2 - 0.5 * dt * k1 * x[X_PHI1] * (x[X_WS1] / ratios[g1] - w_out)
    g2 = z[Z_GEAR_S2]
    if g2 > 0:
        k2 = p[P_K_IN] * ratios[g2] ** 2
        e += 0.5 * k2 * x[X_PHI2] ** 2 - 0.5 * dt * k2 * x[X_PHI2] * (x[X_WS2] / ratios[g2] - w_out)
    e += tyre_energy(x[X_KAP], x[X_FZ], p[P_ROAD_MU], p[P_C_KAPPA], p[P_SIGMA_K])
    e -= 0.5 * dt * tyre_force(x[X_KAP], x[X_FZ], p[P_ROAD_MU], p[P_C_KAPPA]) * (p[P_R_W] * x[X_WW] - x[X_V])
    return e


@njit
def plant_step(dt, x, z, u, p, ratios, eng_a, eng_w, eng_T, conv_sr, conv_C, conv_TR,
               pedal, p_brake, grade, aux, J, F, sig, T, cap_s, cap_k0, slip, lk, dirn):
    """Advance the plant one step; fill ``aux`` with the torques of this step (at the old state)."""
    we = x[X_WE]
    wt = x[X_WT]
    w1 = x[X_WS1]
    w2 = x[X_WS2]
    wo = x[X_WO]
    ww = x[X_WW]
    v = x[X_V]
    i_f = p[P_I_F]
    w_out = i_f * wo
    r_w = p[P_R_W]

    # ---- 1. engine (eq. 1): map, governor, lag, intervention
    a_drv = pedal if pedal > u[U_AREQ] else u[U_AREQ]          # driver or TCU blip request
    alpha = effective_throttle(a_drv, we, x[X_GOV], p[P_W_IDLE], p[P_W_MAX], p[P_GOV_KP], p[P_GOV_MAX])
    T_map = map_torque(eng_a, eng_w, eng_T, alpha, we)
    T_cl = closed_torque(eng_a, eng_w, eng_T, we)
    T_f = x[X_TF]
    T_e = T_f - x[X_TRED]
    floor = T_cl if T_cl < T_f else T_f
    if T_e < floor:
        T_e = floor
    # ---- converter (eq. 8)
    T_p, T_t = converter_torques(conv_sr, conv_C, conv_TR, p[P_C_COAST], we, wt)
    # ---- gear paths (eqs. 9-10) and synchronisers
    g1 = z[Z_GEAR_S1]
    g2 = z[Z_GEAR_S2]
    T_s1 = 0.0
    T_s2 = 0.0
    i1 = 1.0
    i2 = 1.0
    if g1 > 0:
        i1 = ratios[g1]
        T_s1 = path_torque(p[P_K_IN], p[P_B_IN1], i1, x[X_PHI1], w1, w_out)
    if g2 > 0:
        i2 = ratios[g2]
        T_s2 = path_torque(p[P_K_IN], p[P_B_IN2], i2, x[X_PHI2], w2, w_out)
    T_syn1 = 0.0
    T_syn2 = 0.0
    is1 = 0.0
    is2 = 0.0
    if z[Z_SYN_S1] > 0:
        is1 = ratios[z[Z_SYN_S1]]
        T_syn1 = p[P_T_SYN] * sgn(w1 - is1 * w_out)
    if z[Z_SYN_S2] > 0:
        is2 = ratios[z[Z_SYN_S2]]
        T_syn2 = p[P_T_SYN] * sgn(w2 - is2 * w_out)
    # ---- drive shaft (eq. 11)
    T_o = p[P_K_O] * x[X_PHIO] + p[P_B_O] * (wo - ww)

    # ---- 2. clutches: star around the turbine (clutch.py)
    J[0] = p[P_J_E]
    J[1] = p[P_J_S1]
    J[2] = p[P_J_S2]
    F[0] = T_e - T_p
    F[1] = -T_syn1
    F[2] = -T_syn2
    if g1 > 0:
        F[1] -= T_s1 / i1
    if g2 > 0:
        F[2] -= T_s2 / i2
    RN0 = p[P_CAP_LU]
    RN1 = p[P_CAP1]
    RN2 = p[P_CAP2]
    cap_s[0] = p[P_MU_S] * RN0 * x[X_FLU]
    cap_s[1] = p[P_MU_S] * RN1 * x[X_F1]
    cap_s[2] = p[P_MU_S] * RN2 * x[X_F2]
    cap_k0[0] = p[P_MU_K] * RN0 * x[X_FLU]
    cap_k0[1] = p[P_MU_K] * RN1 * x[X_F1]
    cap_k0[2] = p[P_MU_K] * RN2 * x[X_F2]
    wl0 = we
    wl1 = w1
    wl2 = w2
    for j in range(3):
        lk[j] = z[Z_LOCK0 + j]
        dirn[j] = x[X_DIR0 + j]
    slip[0] = sig[0] * (wt - wl0)
    slip[1] = sig[1] * (wt - wl1)
    slip[2] = sig[2] * (wt - wl2)
    RN = (RN0, RN1, RN2)
    Fn = (x[X_FLU], x[X_F1], x[X_F2])
    drag_lu = p[P_B_DRAG] if p[P_LU_EN] > 0.5 else 0.0     # no lock-up clutch fitted: no drag either
    drag = (drag_lu, p[P_B_DRAG], p[P_B_DRAG])
    for j in range(3):
        if lk[j] == 0:
            T[j] = slipping_torque(p[P_MU_K], p[P_MU_D], p[P_MU_MAX], RN[j], Fn[j], drag[j], slip[j],
                                   dirn[j], p[P_MU_E], p[P_OMEGA_MU])
    d_merge0 = 0.0
    d_merge1 = 0.0
    d_merge2 = 0.0
    # pending re-locks (slip crossed zero last step): accept if the locked torque is inside capacity
    for j in range(3):
        if lk[j] == 0 and z[Z_PEND0 + j] == 1 and cap_s[j] > 0.0:
            lk[j] = 1
            solve_group(p[P_J_T], T_t, J, F, sig, lk, T)
            if abs(T[j]) < cap_s[j]:
                # merge the leaf into the group conserving momentum; the (tiny) energy loss is clutch heat
                Jg = p[P_J_T]
                for m in range(3):
                    if lk[m] == 1 and m != j:
                        Jg += J[m]
                wl = wl0
                if j == 1:
                    wl = wl1
                elif j == 2:
                    wl = wl2
                wn = (Jg * wt + J[j] * wl) / (Jg + J[j])
                dloss = 0.5 * Jg * J[j] / (Jg + J[j]) * (wt - wl) ** 2
                if j == 0:
                    d_merge0 += dloss
                elif j == 1:
                    d_merge1 += dloss
                else:
                    d_merge2 += dloss
                wt = wn
                if lk[0] == 1:
                    wl0 = wn
                if lk[1] == 1:
                    wl1 = wn
                if lk[2] == 1:
                    wl2 = wn
                if j > 0:
                    z[Z_NTRANS] += 1
            else:
                lk[j] = 0
                T[j] = slipping_torque(p[P_MU_K], p[P_MU_D], p[P_MU_MAX], RN[j], Fn[j], drag[j],
                                       slip[j], dirn[j], p[P_MU_E], p[P_OMEGA_MU])
    # locked clutches reaching capacity break away; group acceleration
    n_before = lk[1] + lk[2]
    a_grp, nb = breakaway(p[P_J_T], T_t, J, F, sig, lk, T, cap_s, cap_k0, dirn)
    z[Z_NTRANS] += n_before - (lk[1] + lk[2])
    T_lu = T[0]
    T_c1 = T[1]
    T_c2 = T[2]

    # ---- tyre and road load (eq. 7)
    m_v = p[P_M_V]
    m_eff = p[P_M_EFF]
    gg = p[P_G]
    F_z = p[P_FZ_DRIVEN] * m_v * gg * math.cos(grade)
    x[X_FZ] = F_z
    F_xe = tyre_force(x[X_KAP], F_z, p[P_ROAD_MU], p[P_C_KAPPA])
    F_xd = tyre_damping(p[P_D_TYRE], r_w * ww - v, v, p[P_V_FLOOR])
    F_lim = p[P_ROAD_MU] * F_z                    # the tread damping cannot exceed the friction either
    F_x = clip(F_xe + F_xd, -F_lim, F_lim)
    F_xd = F_x - F_xe
    F_aero = p[P_RHO_CDA] * v * abs(v)
    F_grade = m_v * gg * math.sin(grade)
    F_rr_cap = p[P_C_RR] * m_v * gg * math.cos(grade)
    T_b = p[P_K_BRAKE] * p_brake
    T_bd_cap = p[P_BRAKE_FRONT] * T_b * x[X_ABS]           # ABS modulates the driven-wheel pressure
    F_bnd_cap = (1.0 - p[P_BRAKE_FRONT]) * T_b / r_w

    # ---- 3. velocities
    wt_n = wt + dt * a_grp
    if lk[0] == 1:
        we_n = wt_n
    else:
        we_n = wl0 + dt * (F[0] + sig[0] * T_lu) / J[0]
    if lk[1] == 1:
        w1_n = wt_n
    else:
        w1_n = wl1 + dt * (F[1] + T_c1) / J[1]
    if lk[2] == 1:
        w2_n = wt_n
    else:
        w2_n = wl2 + dt * (F[2] + T_c2) / J[2]
    T_out = T_s1 + T_s2 + is1 * T_syn1 + is2 * T_syn2
    wo_n = wo + dt * (i_f * T_out - T_o) / p[P_J_O]
    J_w = p[P_J_W]
    ww_n, dww_b = friction_projection(ww, dt * (T_o - r_w * F_x) / J_w, dt * T_bd_cap / J_w)
    T_bd = J_w * dww_b / dt
    v_n, dv_f = friction_projection(v, dt * (F_x - F_aero - F_grade) / m_eff,
                                    dt * (F_bnd_cap + F_rr_cap) / m_eff)
    F_fric = m_eff * dv_f / dt            # brake (non-driven) + rolling resistance actually applied
    cap_f = F_bnd_cap + F_rr_cap
    F_rr = 0.0
    F_bnd = 0.0
    if cap_f > 0.0:
        F_rr = F_fric * F_rr_cap / cap_f
        F_bnd = F_fric - F_rr
    T_L = r_w * (F_grade + F_rr + F_aero) + T_bd + r_w * F_bnd

    # ---- record the step's torques
    aux[A_TE] = T_e
    aux[A_TP] = T_p
    aux[A_TT] = T_t
    aux[A_TLU] = T_lu
    aux[A_TC1] = T_c1
    aux[A_TC2] = T_c2
    aux[A_TS1] = T_s1
    aux[A_TS2] = T_s2
    aux[A_TOUT] = T_out
    aux[A_TO] = T_o
    aux[A_TL] = T_L
    aux[A_TB] = T_bd + r_w * F_bnd
    aux[A_FX] = F_x
    aux[A_AX] = (v_n - v) / dt
    aux[A_PEDAL] = pedal
    aux[A_PBRAKE] = p_brake
    aux[A_GRADE] = grade
    aux[A_CAP1] = mu_slip(p[P_MU_K], p[P_MU_D], p[P_MU_MAX], slip[1], p[P_MU_E], p[P_OMEGA_MU]) * RN1 * x[X_F1]
    aux[A_CAP2] = mu_slip(p[P_MU_K], p[P_MU_D], p[P_MU_MAX], slip[2], p[P_MU_E], p[P_OMEGA_MU]) * RN2 * x[X_F2]
    if lk[1] == 1:
        aux[A_CAP1] = cap_s[1]
    if lk[2] == 1:
        aux[A_CAP2] = cap_s[2]
    aux[A_CAPLU] = cap_s[0]
    aux[A_TSYN1] = T_syn1
    aux[A_TSYN2] = T_syn2
    aux[A_ALPHA] = alpha

    # ---- 5. energy bookkeeping (mid-step speeds)
    we_m = 0.5 * (x[X_WE] + we_n)
    wt_m = 0.5 * (x[X_WT] + wt_n)
    w1_m = 0.5 * (x[X_WS1] + w1_n)
    w2_m = 0.5 * (x[X_WS2] + w2_n)
    wo_m = 0.5 * (wo + wo_n)
    ww_m = 0.5 * (ww + ww_n)
    v_m = 0.5 * (v + v_n)
    wout_m = i_f * wo_m
    x[X_W_E] += dt * T_e * we_m
    x[X_D_CONV] += dt * (T_p * we_m - T_t * wt_m)
    x[X_D_LU] += dt * T_lu * (we_m - wt_m) + d_merge0
    x[X_D_C1] += dt * T_c1 * (wt_m - w1_m) + d_merge1
    x[X_D_C2] += dt * T_c2 * (wt_m - w2_m) + d_merge2
    dd = p[P_B_O] * (wo - ww) * (wo_m - ww_m)
    if g1 > 0:
        dd += p[P_B_IN1] * i1 * i1 * (w1 / i1 - w_out) * (w1_m / i1 - wout_m)
    if g2 > 0:
        dd += p[P_B_IN2] * i2 * i2 * (w2 / i2 - w_out) * (w2_m / i2 - wout_m)
    x[X_D_DAMP] += dt * dd
    x[X_D_LOAD] += dt * (F_grade + F_rr + F_aero) * v_m
    x[X_D_BRAKE] += dt * (T_bd * ww_m + F_bnd * v_m)
    # tyre: the elastic force's power goes into tread deflection (stored) minus relaxation losses
    x[X_D_TYRE] += dt * (F_xe * abs(v) * x[X_KAP] + F_xd * (r_w * ww_m - v_m))
    x[X_D_SYN] += dt * (T_syn1 * (w1_m - is1 * wout_m) + T_syn2 * (w2_m - is2 * wout_m))

    # ---- 4. zero crossings of the clutch slips (→ try to lock next step)
    slip_n0 = sig[0] * (wt_n - we_n)
    slip_n1 = sig[1] * (wt_n - w1_n)
    slip_n2 = sig[2] * (wt_n - w2_n)
    sn = (slip_n0, slip_n1, slip_n2)
    for j in range(3):
        z[Z_PEND0 + j] = 0
        if lk[j] == 0 and cap_s[j] > 0.0:
            if slip[j] * sn[j] < 0.0 or sn[j] == 0.0:
                z[Z_PEND0 + j] = 1
        z[Z_LOCK0 + j] = lk[j]
        x[X_DIR0 + j] = dirn[j]
    # synchroniser: slip zero crossing engages the dog clutch (the gear is selected)
    if z[Z_SYN_S1] > 0:
        if sgn(w1_n - is1 * i_f * wo_n) != sgn(w1 - is1 * w_out):
            z[Z_GEAR_S1] = z[Z_SYN_S1]
            z[Z_SYN_S1] = 0
            x[X_PHI1] = 0.0
    if z[Z_SYN_S2] > 0:
        if sgn(w2_n - is2 * i_f * wo_n) != sgn(w2 - is2 * w_out):
            z[Z_GEAR_S2] = z[Z_SYN_S2]
            z[Z_SYN_S2] = 0
            x[X_PHI2] = 0.0

    # ---- angles with the new velocities (symplectic Euler)
    if g1 > 0 and z[Z_GEAR_S1] == g1:
        x[X_PHI1] += dt * (w1_n / i1 - i_f * wo_n)
    if g2 > 0 and z[Z_GEAR_S2] == g2:
        x[X_PHI2] += dt * (w2_n / i2 - i_f * wo_n)
    x[X_PHIO] += dt * (wo_n - ww_n)
    k_new, k_free = tyre_slip_update(x[X_KAP], r_w * ww_n - v_n, v, p[P_SIGMA_K], dt, p[P_ROAD_MU],
                                     p[P_C_KAPPA])
    if k_new != k_free:   # sliding tread: the deflection beyond saturation is heat
        x[X_D_TYRE] += (tyre_energy(k_free, F_z, p[P_ROAD_MU], p[P_C_KAPPA], p[P_SIGMA_K])
                        - tyre_energy(k_new, F_z, p[P_ROAD_MU], p[P_C_KAPPA], p[P_SIGMA_K]))
    x[X_KAP] = k_new
    x[X_POS] += dt * v_n
    x[X_WE] = we_n
    x[X_WT] = wt_n
    x[X_WS1] = w1_n
    x[X_WS2] = w2_n
    x[X_WO] = wo_n
    x[X_WW] = ww_n
    x[X_V] = v_n

    # ---- first-order lags: engine torque, intervention, idle governor, clutch actuators
    x[X_TF] += dt * (T_map - T_f) / p[P_TAU_E]
    kappa = (r_w * ww_n - v_n) / (abs(v_n) if abs(v_n) > p[P_V_FLOOR] else p[P_V_FLOOR])
    # ABS (ESC → brake modulator): release while the braked wheel locks up, re-apply otherwise
    if p[P_ABS_ON] > 0.5 and p_brake > 0.0 and kappa < -p[P_ABS_SLIP]:
        x[X_ABS] = clip(x[X_ABS] - dt * p[P_ABS_DUMP], 0.0, 1.0)
    else:
        x[X_ABS] = clip(x[X_ABS] + dt * p[P_ABS_RISE], 0.0, 1.0)
    # traction control acts on a driven wheel spinning ahead of a forward-moving car, never under braking
    # (a stopped car rocking back on its tyres is not wheel spin)
    v_fwd = v_n if v_n > 0.0 else 0.0
    kappa_tcs = (r_w * ww_n - v_fwd) / (v_fwd if v_fwd > p[P_V_FLOOR] else p[P_V_FLOOR])
    if p_brake > 0.0:
        kappa_tcs = 0.0
    x[X_TCS], T_tcs = tcs_update(x[X_TCS], kappa_tcs, p[P_TCS_SLIP], p[P_TCS_KP], p[P_TCS_KI], p[P_T_E_MAX],
                                 dt)
    # the ECU never lets a torque reduction stall the engine: faded out within 100 rpm of idle
    T_tcs *= clip((we_n - p[P_W_IDLE]) / (100.0 * 2.0 * math.pi / 60.0), 0.0, 1.0)
    T_red_cmd = u[U_TREDC] if u[U_TREDC] > T_tcs else T_tcs
    x[X_TRED] += dt * (T_red_cmd - x[X_TRED]) / p[P_TAU_INT]
    gi = x[X_GOV] + dt * p[P_GOV_KI] * (p[P_W_IDLE] - we)
    x[X_GOV] = clip(gi, 0.0, p[P_GOV_MAX])
    # TCU torque-capacity commands → clamping forces with the clutch characteristic μ(ω_slip) at the
    # measured slip (a TCU's clutch model; μ_k at zero slip); the real lining's μ is mu_level × the model's
    # (the clutch then transmits mu_level × the command: issue 13's friction law; 1.0 exactly by default)
    mu0 = mu_slip(p[P_MU_K], p[P_MU_D], p[P_MU_MAX], slip[0], p[P_MU_E], p[P_OMEGA_MU])
    mu1 = mu_slip(p[P_MU_K], p[P_MU_D], p[P_MU_MAX], slip[1], p[P_MU_E], p[P_OMEGA_MU])
    mu2 = mu_slip(p[P_MU_K], p[P_MU_D], p[P_MU_MAX], slip[2], p[P_MU_E], p[P_OMEGA_MU])
    Fc_lu = clip(u[U_CAP_LU] / (mu0 * RN0), 0.0, p[P_F_MAX_LU]) if RN0 > 0.0 else 0.0
    Fc1 = clip(u[U_CAP1] * p[P_MU_LVL1] / (mu1 * RN1), 0.0, p[P_F_MAX])
    Fc2 = clip(u[U_CAP1 + 1] * p[P_MU_LVL2] / (mu2 * RN2), 0.0, p[P_F_MAX])
    ka = dt / p[P_TAU_ACT]
    x[X_FLU] += ka * (Fc_lu - x[X_FLU])
    x[X_F1] += ka * (Fc1 - x[X_F1])
    x[X_F2] += ka * (Fc2 - x[X_F2])
    return nb


def scratch():
    """Scratch arrays of `run`: aux, J, F, sig, T, cap_s, cap_k0, slip, lk, dirn."""
    return (np.zeros(N_A), np.zeros(3), np.zeros(3), np.array([-1.0, 1.0, 1.0]), np.zeros(3), np.zeros(3),
            np.zeros(3), np.zeros(3), np.zeros(3, dtype=np.int64), np.zeros(3))


@njit
def run(x, z, u, p, ratios, eng_a, eng_w, eng_T, conv_sr, conv_C, conv_TR, sched_a, sched_up, sched_dn,
        in_dt, k0, in_pedal, in_brake, in_grade, in_gear, in_vref, dt, step0, n_steps, save_every, out,
        aux, J, F, sig, T, cap_s, cap_k0, slip, lk, dirn):
    """Integrate steps ``step0`` … ``step0 + n_steps − 1`` (t = step·dt); every ``save_every``-th step
    writes one row of ``out`` (N_OUT columns). The input arrays hold samples ``k0, k0 + 1, …`` of the
    scenario's inputs on the ``in_dt`` grid, so a run continued from the state (x, z, u, scratch) of
    the previous call is the same, step for step, as one call over the whole drive.

    ``aux`` … ``dirn`` are scratch arrays (see `scratch`); all arguments may be numpy arrays (numba) or
    Python lists (the pure-Python path: list indexing and float arithmetic are several times faster
    than numpy scalars). Speed-following driver (``p[P_DRV_MODE]`` = 1): where ``in_vref`` is NaN the
    scenario's pedal and brake apply, and the driver's integrator follows them so that it takes over
    without a jump in pedal or brake when a reference speed begins."""
    n_in = len(in_pedal)
    tcu_every = int(round(p[P_TCU_EVERY] / dt))
    if tcu_every < 1:
        tcu_every = 1
    drv_mode = int(p[P_DRV_MODE])
    row = 0
    for step in range(step0, step0 + n_steps):
        t = step * dt
        k = int(t / in_dt + 1e-6) - k0
        if k >= n_in:
            k = n_in - 1
        grade = in_grade[k]
        if drv_mode == 1 and math.isnan(in_vref[k]):
            # open-loop stretch of a speed-driven drive; bumpless: cmd = pedal (or −brake/k_b) at e = 0
            pedal = in_pedal[k]
            p_brake = in_brake[k]
            x[X_DRV_I] = pedal - p_brake / p[P_DRV_KB]
        elif drv_mode == 1:
            # speed-following driver: PI on the speed error → pedal (≥ 0) or brake (< 0)
            e = in_vref[k] - x[X_V]
            cmd = p[P_DRV_KP] * e + x[X_DRV_I]
            pedal = clip(cmd, 0.0, 1.0)
            p_brake = clip(-cmd * p[P_DRV_KB], 0.0, 150.0)
            if in_vref[k] <= 0.0 and x[X_V] < 0.3:
                p_brake = 30.0
                pedal = 0.0
            if -1.0 < cmd < 1.0 or cmd * e < 0.0:
                x[X_DRV_I] += dt * p[P_DRV_KI] * e
        else:
            pedal = in_pedal[k]
            p_brake = in_brake[k]
        if step % tcu_every == 0:
            # the TCU's input-torque estimate (quasi-static, from the ECU torque and its converter
            # model): turbine torque, plus the engine torque net of the pump when the lock-up is
            # closed — not the lock-up torque itself, which carries the engine's inertia torque
            # during a speed change and would feed back into the clutch command
            T_in_tcu = aux[A_TT]
            if z[Z_LOCK0] == 1:
                T_in_tcu += aux[A_TE] - aux[A_TP]
            tcu_step(t, pedal, p_brake, in_gear[k], x, z, u, p, ratios, sched_a, sched_up, sched_dn,
                     T_in_tcu, aux[A_TE])
        rec = step % save_every == 0
        if rec:
            # state columns at t (before the step); torque columns filled after plant_step (same t)
            c = 23
            out[row, c + 0] = x[X_WE]
            out[row, c + 1] = x[X_WT]
            out[row, c + 2] = x[X_WS1]
            out[row, c + 3] = x[X_WS2]
            out[row, c + 4] = x[X_WO]
            out[row, c + 5] = x[X_WW]
            out[row, c + 6] = x[X_V]
            out[row, c + 7] = x[X_PHI1]
            out[row, c + 8] = x[X_PHI2]
            out[row, c + 9] = x[X_PHIO]
            out[row, c + 10] = x[X_FLU]
            out[row, c + 11] = x[X_F1]
            out[row, c + 12] = x[X_F2]
            out[row, c + 13] = x[X_POS]
            for q in range(10):
                out[row, c + 14 + q] = x[X_W_E + q]
            out[row, c + 24] = stored_energy(x, z, p, ratios, dt)
            out[row, c + 25] = z[Z_LOCK0]
            out[row, c + 26] = z[Z_LOCK0 + 1]
            out[row, c + 27] = z[Z_LOCK0 + 2]
            out[row, c + 28] = z[Z_GEAR_S1]
            out[row, c + 29] = z[Z_GEAR_S2]
            out[row, c + 30] = z[Z_GEAR]
            out[row, c + 31] = z[Z_TGT]
            out[row, c + 32] = z[Z_PHASE]
            out[row, c + 33] = z[Z_NTRANS]
            out[row, c + 34] = z[Z_NSHIFT]
            out[row, c + 35] = z[Z_SYN_S1]
            out[row, c + 36] = z[Z_SYN_S2]
            out[row, c + 37] = x[X_KAP]
            out[row, c + 38] = x[X_TCS]
            out[row, c + 39] = z[Z_STAGE]
            out[row, c + 40] = u[U_CAP1]          # the TCU's commanded capacity of each clutch (N·m) at t
            out[row, c + 41] = u[U_CAP1 + 1]
        plant_step(dt, x, z, u, p, ratios, eng_a, eng_w, eng_T, conv_sr, conv_C, conv_TR,
                   pedal, p_brake, grade, aux, J, F, sig, T, cap_s, cap_k0, slip, lk, dirn)
        if rec:
            for q in range(N_A):
                out[row, q] = aux[q]
            row += 1
    return row
