"""Linear ADRC on the rate loop: an extended state observer per body axis (Gao 2003; Han 2009).

Each axis k is written as a first-order plant whose every unknown is one "total disturbance" f_k:

    w_dot_k = f_k + b_k,     b = I^-1 G u     (rad/s^2)

b0 is the design model's: its inertia and control effectiveness G at the current state, times the
absolute deflections u. f lumps everything else (the airframe's own aerodynamic moment, the gyroscopic
term, the linearisation error of G u, the plant's perturbations): the observer knows none of it.

ESO in the discrete current-estimator form (Miklosovic, Radke and Gao 2006), z1 -> w_k, z2 -> f_k:

    correct:  e = w - z1,  z1 += l1 e,  z2 += l2 e
    predict:  z1 += dt (z2 + b(u_applied))

With l1 = 1 - beta^2, l2 = (1 - beta)^2 / dt and beta = exp(-omega_o dt), both estimation-error poles sit
at beta: the exact discrete image of Gao's continuous double pole at -omega_o (l1 -> 2 omega_o dt and
l2 -> omega_o^2 dt as dt -> 0: beta_1 = 2 omega_o, beta_2 = omega_o^2). The control law is Gao's
proportional one on the estimated rate, with the estimated disturbance cancelled:

    b = kp (w_c - z1) - z2,   kp = omega_c
"""

from __future__ import annotations

import math

import numba


@numba.njit(cache=True, error_model="numpy")
def observer_gains(omega_o, dt):
    """(l1, l2) placing both discrete error poles at exp(-omega_o dt)."""
    beta = math.exp(-omega_o * dt)
    return 1.0 - beta * beta, (1.0 - beta) ** 2 / dt


@numba.njit(cache=True, error_model="numpy")
def observer_correct(z1, z2, omega, l1, l2):
    """The measurement update of z1 (rad/s) and z2 (rad/s^2) with the sampled rates."""
    for k in range(3):
        e = omega[k] - z1[k]
        z1[k] += l1 * e
        z2[k] += l2 * e


@numba.njit(cache=True, error_model="numpy")
def observer_predict(z1, z2, b_applied, dt):
    """The time update over one period, with the input acceleration b = I^-1 G u actually commanded."""
    for k in range(3):
        z1[k] += dt * (z2[k] + b_applied[k])


@numba.njit(cache=True, error_model="numpy")
def control_acceleration(omega_c, z1, z2, kp, out):
    """b = kp (w_c - z1) - z2 (rad/s^2), into out[3]."""
    for k in range(3):
        out[k] = kp * (omega_c[k] - z1[k]) - z2[k]
