"""Nonlinear disturbance observer with anti-windup (Section 3.2, Eqs. 32-42), Chen's form.

The inner-loop model with a lumped disturbance torque d (Eq. 32, with Eq. 40's
saturation):

    I w_dot = F(x, u*) + G(x, u*) (sat(u) - u*) + d

With lambda(x) = L I w (Eq. 36) the observer is

    d_hat = z + L I w
    z_dot = -L (z + L I w + F + G (sat(u) - u*))          (Eq. 42)

so that d_hat_dot = L (d - d_hat): each axis converges at rate l (1/s). Feeding
the *saturated* increment is the anti-windup of Eqs. 41-42 (K_sat = L G). The
printed Eq. 33 lost its minus sign and writes G u for G (u - u*); the form
above is the one for which Eq. 35 (e_dot = -L e + d_dot) holds (docs/control-laws.md).
"""

from __future__ import annotations

import numba


@numba.njit(cache=True, error_model="numpy", inline="always")
def inertia_times(P_ixx, P_iyy, P_izz, P_ixz, p, q, r):
    """I w for an inertia with the x-z product (FRD)."""
    return P_ixx * p - P_ixz * r, P_iyy * q, P_izz * r - P_ixz * p


@numba.njit(cache=True, error_model="numpy", inline="always")
def inertia_solve(P_ixx, P_iyy, P_izz, P_ixz, mx, my, mz):
    """I^-1 m: the angular acceleration of a moment (the x-z block by its closed-form inverse)."""
    det = P_ixx * P_izz - P_ixz * P_ixz
    return (P_izz * mx + P_ixz * mz) / det, my / P_iyy, (P_ixz * mx + P_ixx * mz) / det


@numba.njit(cache=True, error_model="numpy")
def disturbance_estimate(z, gains, i_omega, out):
    """d_hat = z + L I w (N m), into out[3]."""
    for k in range(3):
        out[k] = z[k] + gains[k] * i_omega[k]


@numba.njit(cache=True, error_model="numpy")
def observer_update(z, gains, i_omega, f_term, g_matrix, u_applied, u_star, dt):
    """Advance z by one control period (forward Euler; dt l = 0.03 at 100 Hz, far inside stability)."""
    for k in range(3):
        gu = 0.0
        for j in range(g_matrix.shape[1]):
            gu += g_matrix[k, j] * (u_applied[j] - u_star[j])
        z[k] += dt * (-gains[k] * (z[k] + gains[k] * i_omega[k] + f_term[k] + gu))
