"""Sliding-mode rate control with a continuous switching term (Slotine and Li 1991, Ch. 7; Levant 1993).

The sliding variable is the rate error, s = w_c - w (rad/s). In the aero-angles and trajectory modes w_c is
the middle loop's, g^-1 (Omega_x (x_c - x) + ...), so s is a surface over both the rate and the attitude
error. The control is the NDI law (the equivalent control, Eq. 20) plus a switching acceleration nu:

    I w_dot_c = I (Omega s + nu) - F,     F = M_a(x, u*) - w x I w

so that s_dot = -Omega s - nu + delta with delta the model error's acceleration. The stated bound on it is a
fraction of the modelled aerodynamic moment (Slotine and Li's F, Eq. 7.24: the bound of |f - f_hat|),

    |delta_k| <= D_k = SMC_D_FRAC |M_a,k| / I_kk,      K_k = D_k + eta

* boundary layer: nu = K sat(s / phi), continuous; inside the layer a high-gain linear law (K / phi);
* super-twisting (Levant 1993; Shtessel, Edwards, Fridman and Levant 2014, Section 4.3):
  nu = k1 |s|^1/2 sign(s) + v,  v_dot = k2 sign(s),  with k1 = 1.5 sqrt(L), k2 = 1.1 L, where L bounds
  |delta_dot|: we take the bound K to change at most at the loop's own bandwidth, L = Omega K. The
  integral v is held while a surface saturates (the compensator's conditional integration).
"""

from __future__ import annotations

import math

import numba

REACHING_FACTOR = 1.5  # k1 = 1.5 sqrt(L): the sufficient choice of Shtessel et al. 2014, Section 4.3
INTEGRAL_FACTOR = 1.1  # k2 = 1.1 L


@numba.njit(cache=True, error_model="numpy")
def switching_gain(fraction, moment_aero, ixx, iyy, izz, eta, out):
    """K_k = fraction |M_a,k| / I_kk + eta (rad/s^2), into out[3]."""
    out[0] = fraction * abs(moment_aero[0]) / ixx + eta
    out[1] = fraction * abs(moment_aero[1]) / iyy + eta
    out[2] = fraction * abs(moment_aero[2]) / izz + eta


@numba.njit(cache=True, error_model="numpy")
def boundary_layer_term(s, gain, phi, out):
    """nu = K sat(s / phi) (rad/s^2), into out[3]."""
    for k in range(3):
        out[k] = gain[k] * max(-1.0, min(1.0, s[k] / phi))


@numba.njit(cache=True, error_model="numpy")
def super_twisting_term(s, gain, bandwidths, integral, integrate, dt, out):
    """nu = k1 |s|^1/2 sign(s) + v, v += dt k2 sign(s) unless held (rad/s^2), into out[3]."""
    for k in range(3):
        lipschitz = bandwidths[k] * gain[k]  # L = Omega K (rad/s^3)
        sign = 1.0 if s[k] > 0.0 else (-1.0 if s[k] < 0.0 else 0.0)
        out[k] = REACHING_FACTOR * math.sqrt(lipschitz * abs(s[k])) * sign + integral[k]
        if integrate:
            integral[k] += dt * INTEGRAL_FACTOR * lipschitz * sign
