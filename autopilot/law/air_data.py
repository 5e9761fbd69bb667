"""Air-data estimate: alpha and beta from a complementary filter, the vanes at low frequency and the inertial
kinematics at high frequency (docs/control-laws.md, "Air-data estimate").

NDI cancels the model's moment at the *measured* alpha and beta, so the vanes' white noise enters F = M_a(alpha,
beta, ...) and G at full bandwidth and reaches the surfaces with the gain Cm_alpha / Cm_delta. The filter

    x_hat' = x_dot_kin + ADC_OMEGA_C (x_vane - x_hat),    x = alpha, beta

passes the vane through wc / (s + wc) and the inertial rate through 1 / (s + wc): the two paths sum to one at every
frequency (complementary), so the estimate follows the true angle without lag, and the vane's white noise is cut to
sqrt(K / (2 - K)) ~ sqrt(wc dt / 2) of itself, K = 1 - exp(-wc dt) the discrete gain (Tian, Chao et al., "Design and
evaluation of UAV flow angle estimation filters", IEEE Trans. AES 55(1), 2019; Zhai et al., "Angle-of-attack and
angle-of-sideslip estimation and complementary filter design for civil aircraft", 2024).

The inertial rates are the wind-axis kinematics in still air (Stevens, Lewis & Johnson, "Aircraft Control and
Simulation", 3rd ed., Sec. 2.5, the force equations in wind axes; derived from u, v, w = V (ca cb, sb, sa cb) and
v_dot_b = A - w x v_b, A = f + g_b the inertial acceleration: specific force f from the accelerometer, gravity g_b
rotated into body axes by the AHRS):

    alpha_dot = q - tan(b) (p ca + r sa) + (ca A_z - sa A_x) / (V cb)
    beta_dot  = p sa - r ca + (-ca sb A_x + cb A_y - sa sb A_z) / V

At beta = 0, ca A_z - sa A_x = -(n_w - cos(gamma) cos(mu)) g, envelope_protection's alpha_dot. On the tunnel rig the
CG is fixed and the wind does not turn (A = 0): alpha_dot = q - tan(b) (p ca + r sa), beta_dot = p sa - r ca.

The integration is the trapezoidal rule over the rates at the previous and the present sample (the predicted
angles' rate), so that on perfect sensors the estimate stays within O(dt^3 x''' / K) of the vane (tests).
"""

from __future__ import annotations

import math

import numba

from flight_model import measurements as ms
from flight_model.kinematics import body_to_ned

# The estimate's state, 4 wide: [alpha_hat, beta_hat] (rad) then the kinematic rates they were last advanced with
# (rad/s).
N_AIR_STATE = 4
MIN_COS_BETA = 0.1  # tan(b), 1 / cos(b) near beta = +-90 deg: held finite; the vane's correction keeps x_hat bounded


@numba.njit(cache=True, error_model="numpy")
def wrap_angle(angle):
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


@numba.njit(cache=True, error_model="numpy")
def kinematic_rates(alpha, beta, sensors, rig, g):
    """(alpha_dot, beta_dot) (rad/s) of the wind-axis kinematics at (alpha, beta) from the gyro, the accelerometer,
    the AHRS attitude and the airspeed in `sensors` (module docstring); the rig's A = 0."""
    p, q, r = sensors[ms.S_GYRO], sensors[ms.S_GYRO + 1], sensors[ms.S_GYRO + 2]
    sa, ca, sb = math.sin(alpha), math.cos(alpha), math.sin(beta)
    cb = max(math.cos(beta), MIN_COS_BETA)
    alpha_dot = q - sb / cb * (p * ca + r * sa)
    beta_dot = p * sa - r * ca
    if rig:
        return alpha_dot, beta_dot
    dcm = body_to_ned(sensors[ms.S_QUAT], sensors[ms.S_QUAT + 1], sensors[ms.S_QUAT + 2], sensors[ms.S_QUAT + 3])
    # g_b = R^T [0, 0, g]: the NED down axis's row of the body-to-NED matrix.
    a_x = sensors[ms.S_ACCEL] + g * dcm[6]
    a_y = sensors[ms.S_ACCEL + 1] + g * dcm[7]
    a_z = sensors[ms.S_ACCEL + 2] + g * dcm[8]
    v = max(sensors[ms.S_AIRSPEED], 1.0)
    alpha_dot += (ca * a_z - sa * a_x) / (v * cb)
    beta_dot += (-ca * sb * a_x + cb * a_y - sa * sb * a_z) / v
    return alpha_dot, beta_dot


@numba.njit(cache=True, error_model="numpy")
def filter_gain(omega_c, dt):
    """K = 1 - exp(-wc dt): the exact discretisation of the vane's first-order path wc / (s + wc)."""
    return 1.0 - math.exp(-omega_c * dt)


@numba.njit(cache=True, error_model="numpy")
def vanes_at_cg(sensors, arm):
    """(alpha, beta) (rad) of the vanes, beta moved to the CG. A vane `arm` m ahead of the CG on the x-axis sees
    the local flow alpha - q arm / V, beta + r arm / V (the body rates' velocity there), so the CG's sideslip is
    beta_v - r arm / V (the position correction of flight-test air data, Haering, NASA TM-104316, 1995).
    Uncorrected, beta_v feeds r back into the sideslip loop with the gain Omega_beta arm / V, 0.25 at 75 m/s on
    the full-scale: the yaw loop's phase margin at low speed. alpha is left as the vane reads it: the arm costs
    the q loop under 0.3 deg, and the same correction, made from the gyro, cost it 4 deg (75 m/s, truth plant;
    docs/control-laws.md, "Stability margins")."""
    v = max(sensors[ms.S_AIRSPEED], 1.0)
    return sensors[ms.S_ALPHA], sensors[ms.S_BETA] - sensors[ms.S_GYRO + 2] * arm / v


@numba.njit(cache=True, error_model="numpy")
def start_estimate(state, sensors, rig, g, arm):
    """The estimate at the vane reading moved to the CG, with the kinematic rates there (initial_state)."""
    alpha, beta = vanes_at_cg(sensors, arm)
    state[0], state[1] = alpha, beta
    state[2], state[3] = kinematic_rates(alpha, beta, sensors, rig, g)


@numba.njit(cache=True, error_model="numpy")
def update_estimate(state, sensors, gain, dt, rig, g, arm):
    """Advance the estimate by one sample (in place) and return (alpha_hat, beta_hat) (rad).

    Predict by the trapezoidal rule, the previous rates and the rates at the Euler-predicted angles with this
    sample's inertial data; then correct toward the vanes, moved to the CG (vanes_at_cg, `arm` m ahead of it), by
    `gain` (filter_gain), the innovation wrapped."""
    a0, b0, ad0, bd0 = state[0], state[1], state[2], state[3]
    ad1, bd1 = kinematic_rates(a0 + dt * ad0, b0 + dt * bd0, sensors, rig, g)
    alpha = a0 + 0.5 * dt * (ad0 + ad1)
    beta = b0 + 0.5 * dt * (bd0 + bd1)
    alpha_v, beta_v = vanes_at_cg(sensors, arm)
    alpha = wrap_angle(alpha + gain * wrap_angle(alpha_v - alpha))
    beta = beta + gain * (beta_v - beta)
    state[0], state[1], state[2], state[3] = alpha, beta, ad1, bd1
    return alpha, beta
