"""Wet clutches (eqs. 12–13) and the hybrid locked/slipping (stick/slip) solver.

Friction law (paper eq. 12, the rising law): while slipping

    T_ck = μ(ω_slip)·R_ck·N_k·F_nk·sgn(ω_slip),   μ(ω) = min(μ_k + μ_d·|ω|, μ_max)

The paper writes (μ_s + μ_d|ω_slip|) with its *static* μ_s as the zero-slip value; we keep the two
coefficients apart (μ_s = 0.31 breakaway, μ_k = 0.30 sliding at zero slip [MW-DCT]) and add a saturation
μ_max so the linear rise cannot grow without bound at launch slip speeds. The surface count N_k (faces)
multiplies R·F (the paper folds it into R_c). Open wet clutches add a small viscous drag b_drag·ω_slip.

Stick/slip is a *hybrid* model (docs/plant.md explains the choice over a Karnopp band): each clutch is
either locked — its two sides are one rigid body and it transmits exactly the torque that keeps them
together, computed from the equations of motion — or slipping with the friction torque above.
A locked clutch breaks away when that torque reaches its static capacity μ_s·R·N·F; a slipping clutch
re-locks when its slip crosses zero and the torque needed to stay locked is inside the capacity.
Because the locked torque is an algebraic result (not a stiff friction band), the model has no
chattering at the integration step and the lock state changes only at physical events.

The topology is a star around the turbine body (eq. 2): leaf 0 = engine via the lock-up clutch,
leaf 1 = input shaft 1 via clutch 1, leaf 2 = input shaft 2 via clutch 2. Leaf j receives σ_j·T_j and
the turbine −σ_j·T_j, σ = (−1, +1, +1) (the lock-up torque is positive engine → turbine, the clutch
torques positive turbine → shaft, docs/conventions.md); slip_j = σ_j·(ω_t − ω_leaf,j).
"""
from __future__ import annotations

import math

from ._jit import njit
from ._num import sgn


@njit
def mu_slip(mu_k, mu_d, mu_max, slip, mu_e=0.0, omega_mu=1.0):
    """Friction law μ(ω_slip) of eq. (12) (consistent form, see the module docstring): rising for
    μ_d > 0 (default, capped at μ_max); μ_d < 0 configures a falling (shudder-prone) law, floored at
    half of μ_k. ``mu_e`` > 0 adds a saturating low-slip rise μ_e·(1 − exp(−|ω|/ω_μ)) (another lining's
    curve shape, used by the fleet's cars; 0 = the linear law exactly)."""
    m = mu_k + mu_d * abs(slip)
    if mu_e != 0.0:
        m += mu_e * (1.0 - math.exp(-abs(slip) / omega_mu))
    if m > mu_max:
        m = mu_max
    if m < 0.5 * mu_k:
        m = 0.5 * mu_k
    return m


@njit
def slipping_torque(mu_k, mu_d, mu_max, RN, F_n, b_drag, slip, direction, mu_e=0.0, omega_mu=1.0):
    """Friction + drag torque of a slipping clutch; ``direction`` gives the sign when slip is exactly 0."""
    s = sgn(slip)
    if s == 0.0:
        s = direction
    return mu_slip(mu_k, mu_d, mu_max, slip, mu_e, omega_mu) * RN * F_n * s + b_drag * slip


@njit
def solve_group(J_t, F_t, J, F, sig, locked, T):
    """Acceleration of the turbine group and the constraint torque of every locked clutch.

    ``T[j]`` of a slipping clutch is its (given) friction torque; for a locked clutch it is overwritten
    with the torque that keeps leaf j on the turbine: J_j·a = F_j + σ_j·T_j.
    """
    num = F_t
    den = J_t
    for j in range(3):
        if locked[j] == 1:
            num += F[j]
            den += J[j]
        else:
            num -= sig[j] * T[j]
    a = num / den
    for j in range(3):
        if locked[j] == 1:
            T[j] = sig[j] * (J[j] * a - F[j])
    return a


@njit
def breakaway(J_t, F_t, J, F, sig, locked, T, cap_s, cap_k0, direction):
    """Solve the group, unlocking (one at a time, worst first) any clutch whose locked torque reaches
    its static capacity. Returns (a, number of clutches that broke away)."""
    n_broke = 0
    a = solve_group(J_t, F_t, J, F, sig, locked, T)
    for _ in range(3):
        worst = -1
        worst_r = 1.0
        for j in range(3):
            if locked[j] == 1:
                if cap_s[j] <= 0.0:
                    r = 2.0
                else:
                    r = abs(T[j]) / cap_s[j]
                if r >= worst_r:
                    worst_r = r
                    worst = j
        if worst < 0:
            break
        d = sgn(T[worst])
        if d == 0.0:
            d = 1.0
        locked[worst] = 0
        direction[worst] = d
        T[worst] = cap_k0[worst] * d
        n_broke += 1
        a = solve_group(J_t, F_t, J, F, sig, locked, T)
    return a, n_broke
