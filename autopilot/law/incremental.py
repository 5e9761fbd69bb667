"""The synchronised incremental laws' measurements: indi-sync (Sieberling, Chu and Mulder 2010; Smeur, Chu and
de Croon 2016) and the incremental step of ibks (Acquatella, Falkena, van Kampen and Chu 2012; Acquatella,
van Kampen and Chu 2013).

INDI replaces the model's moment by the measured one, through the increment from the current state:

    I w_dot = I w_dot_0 + G (u - u_0)   ->   u = u_0 + G^+ I (w_dot_c - w_dot_0)

which is right only if w_dot_0 and u_0 belong to the same instant. The angular acceleration is the gyro
through the second-order filter H(s) = wn^2 / (s^2 + 2 zeta wn s + wn^2) (its derivative state), and u_0 is
the *same* filter applied to the actuator position, so that both carry the same delay (Smeur et al. 2016,
Section III.B). No actuator position is measured on this vehicle: u_0's input is the onboard servo model,
the design model's first-order, rate-limited lag driven by the commands (docs/model.md); on the truth plant
the servo is second-order with a deadband and a transport delay, which the estimate does not know.

H is discretised exactly for a zero-order-held input (one matrix exponential of its companion form, closed
form below for zeta < 1), so the filter is the same at any wn up to the Nyquist limit.
"""

from __future__ import annotations

import math

import numba

# Filter coefficients: the 2x2 transition matrix, row-major (the input matrix follows: unit DC gain).
F_11, F_12, F_21, F_22 = range(4)
N_FILTER_COEFFS = 4


@numba.njit(cache=True, error_model="numpy")
def filter_coefficients(omega_n, zeta, dt, out):
    """Phi = exp(A dt) of A = [[0, 1], [-wn^2, -2 zeta wn]], into out[4] (zeta < 1)."""
    omega_d = omega_n * math.sqrt(1.0 - zeta * zeta)
    decay = math.exp(-zeta * omega_n * dt)
    c, s = math.cos(omega_d * dt), math.sin(omega_d * dt)
    ratio = zeta * omega_n / omega_d
    out[F_11] = decay * (c + ratio * s)
    out[F_12] = decay * s / omega_d
    out[F_21] = -omega_n * omega_n * decay * s / omega_d
    out[F_22] = decay * (c - ratio * s)


@numba.njit(cache=True, error_model="numpy")
def filter_update(value, rate, signal, phi):
    """Advance H's state (value, rate) by one period with `signal` held: x+ = Phi x + (I - Phi) [signal, 0].

    The input term is (I - Phi) e1 because H has unit DC gain (x = [signal, 0] is its fixed point)."""
    for k in range(value.shape[0]):
        x1, x2, u = value[k], rate[k], signal[k]
        value[k] = phi[F_11] * x1 + phi[F_12] * x2 + (1.0 - phi[F_11]) * u
        rate[k] = phi[F_21] * x1 + phi[F_22] * x2 - phi[F_21] * u


@numba.njit(cache=True, error_model="numpy")
def servo_estimate(position, command, limits, taus, max_rates, dt):
    """The design model's servo over one period of a held command: first-order lag toward the
    position-limited command, its step limited to what the rate limit allows (equations_of_motion)."""
    for j in range(position.shape[0]):
        target = min(max(command[j], -limits[j]), limits[j])
        step = (1.0 - math.exp(-dt / taus[j])) * (target - position[j])
        reach = max_rates[j] * dt
        position[j] += min(max(step, -reach), reach)
