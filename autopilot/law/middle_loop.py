"""Middle loop: airflow angles x = [alpha, beta, mu] -> body-rate command (Section 3.1.2, Eqs. 21-27).

Reference (Eq. 21):        x_dot_c = Omega_x (x_c - x),  |mu_dot_c| <= MID_MUDOT_MAX
Compensator (Eq. 25):      x_dot_eps = (K/s)(x_dot_c - x_dot) = (K/s) x_dot_c - K x
Inversion (Eqs. 22-23):    w_c = g^-1 (x_dot_c + x_dot_eps - f)

The wind-axis kinematics [alpha_dot, beta_dot, mu_dot] = f + g w, derived in
docs/control-laws.md from the wind-frame angular velocity, with F_w the force
(aerodynamic + thrust + gravity) in wind axes:

    alpha_dot = q - tan(b)(p cos a + r sin a)        + F_zw / (m V cos b)
    beta_dot  = p sin a - r cos a                    + F_yw / (m V)
    mu_dot    = (p cos a + r sin a) / cos b          + (-F_zw tan b + tan(g)(F_yw cos mu - F_zw sin mu)) / (m V)

g has determinant -1/cos(b), so it is invertible for |beta| < 90 deg, and its
inverse is closed-form (no matrix solve on the 100 Hz path). On the tunnel rig
the velocity vector does not turn (Eq. 7: V_dot = gamma_dot = chi_dot = 0), so f = 0.

The compensator integral is accumulated from the measured *increments* of x
(wrapped for mu), which realises Eq. 25 without differentiating x and without a
jump when mu crosses +/-180 deg.
"""

from __future__ import annotations

import math

import numba

MAX_TAN_GAMMA = math.tan(math.radians(85.0))  # f_mu has tan(gamma): bound it near a vertical flight path


@numba.njit(cache=True, error_model="numpy")
def wrap(angle):
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


@numba.njit(cache=True, error_model="numpy")
def wind_axis_drift(beta, mu, gamma, speed, mass, fyw, fzw, rig, out):
    """f of the wind-axis kinematics (rad/s), into out[3]; zero on the rig."""
    if rig:
        out[0] = out[1] = out[2] = 0.0
        return
    mv = mass * max(speed, 1.0)
    tan_gamma = max(-MAX_TAN_GAMMA, min(MAX_TAN_GAMMA, math.tan(gamma)))
    cb = max(math.cos(beta), 1e-3)
    out[0] = fzw / (mv * cb)
    out[1] = fyw / mv
    out[2] = (-fzw * math.tan(beta) + tan_gamma * (fyw * math.cos(mu) - fzw * math.sin(mu))) / mv


@numba.njit(cache=True, error_model="numpy")
def invert_wind_axis_kinematics(alpha, beta, rate_demand, drift, out):
    """w_c = g^-1 (rate_demand - f) (rad/s), into out[3] = [p, q, r]."""
    va = rate_demand[0] - drift[0]
    vb = rate_demand[1] - drift[1]
    vm = rate_demand[2] - drift[2]
    sa, ca = math.sin(alpha), math.cos(alpha)
    cb = math.cos(beta)
    out[0] = sa * vb + ca * cb * vm
    out[1] = va + math.sin(beta) * vm
    out[2] = -ca * vb + sa * cb * vm


UNREACHABLE_AUTHORITY = 1e-6  # an axis with less than this share of the best axis's authority has no surface


@numba.njit(cache=True, error_model="numpy")
def invert_on_reachable_axes(alpha, beta, rate_demand, drift, omega, authority, out):
    """w_c = g^-1 (rate_demand - f) when the surfaces can act on all three body axes; otherwise the rates of
    the axes they cannot act on stay as measured and the others are the least-squares solution of
    g w = rate_demand - f over them, into out[3] = [p, q, r].

    With the inner elevons alone (the tunnel test) the yaw axis has no surface: r is what it is, q flies
    alpha, and p splits between beta and mu as g's p column says: at high alpha body roll is wind-axis yaw
    (beta_dot = p sin(alpha) - r cos(alpha)), so sideslip is held through roll, and near alpha = 0 roll is
    bank. Equal weights on the three angle rates (all rad/s); the axis least reached is never asked for.
    """
    best = max(authority[0], max(authority[1], authority[2]))
    reach0 = authority[0] > UNREACHABLE_AUTHORITY * best
    reach1 = authority[1] > UNREACHABLE_AUTHORITY * best
    reach2 = authority[2] > UNREACHABLE_AUTHORITY * best
    if reach0 and reach1 and reach2:
        invert_wind_axis_kinematics(alpha, beta, rate_demand, drift, out)
        return
    sa, ca = math.sin(alpha), math.cos(alpha)
    cb = max(math.cos(beta), 1e-3)
    tb = math.sin(beta) / cb
    # g: rows alpha_dot, beta_dot, mu_dot; columns p, q, r (the kinematics above).
    g00, g01, g02 = -tb * ca, 1.0, -tb * sa
    g10, g11, g12 = sa, 0.0, -ca
    g20, g21, g22 = ca / cb, 0.0, sa / cb
    b0, b1, b2 = rate_demand[0] - drift[0], rate_demand[1] - drift[1], rate_demand[2] - drift[2]
    reach = (reach0, reach1, reach2)
    columns = ((g00, g10, g20), (g01, g11, g21), (g02, g12, g22))
    for k in range(3):  # the unreachable rates as they are
        if not reach[k]:
            out[k] = omega[k]
            b0 -= columns[k][0] * omega[k]
            b1 -= columns[k][1] * omega[k]
            b2 -= columns[k][2] * omega[k]
    first, second = -1, -1
    for k in range(3):
        if reach[k]:
            if first < 0:
                first = k
            else:
                second = k
    if first < 0:
        return
    a0, a1, a2 = columns[first]
    if second < 0:  # one reachable axis: the scalar least squares
        out[first] = (a0 * b0 + a1 * b1 + a2 * b2) / max(a0 * a0 + a1 * a1 + a2 * a2, 1e-12)
        return
    c0, c1, c2 = columns[second]
    m00 = a0 * a0 + a1 * a1 + a2 * a2
    m01 = a0 * c0 + a1 * c1 + a2 * c2
    m11 = c0 * c0 + c1 * c1 + c2 * c2
    y0 = a0 * b0 + a1 * b1 + a2 * b2
    y1 = c0 * b0 + c1 * b1 + c2 * b2
    det = max(m00 * m11 - m01 * m01, 1e-12)
    out[first] = (m11 * y0 - m01 * y1) / det
    out[second] = (m00 * y1 - m01 * y0) / det


@numba.njit(cache=True, error_model="numpy")
def angle_rate_reference(x_c, x, omegas, mudot_max, out):
    """x_dot_c = Omega (x_c - x), the mu error wrapped and mu_dot_c limited (Eq. 21), into out[3]."""
    out[0] = omegas[0] * (x_c[0] - x[0])
    out[1] = omegas[1] * (x_c[1] - x[1])
    out[2] = max(-mudot_max, min(mudot_max, omegas[2] * wrap(x_c[2] - x[2])))


MU_FLIP_RAD = 0.5 * math.pi  # a mu step this large in one period is the vertical-path flip, not motion


@numba.njit(cache=True, error_model="numpy")
def compensator_update(integral, x_prev, x, x_dot_c, gain, dt):
    """integral += K (x_dot_c dt - dx): the state of Eq. 25; its value is x_dot_eps.

    mu is undefined on a vertical flight path and flips by 180 deg through it; that jump
    (90 deg in 10 ms would be 157 rad/s) is not integrated.
    """
    integral[0] += gain * (x_dot_c[0] * dt - (x[0] - x_prev[0]))
    integral[1] += gain * (x_dot_c[1] * dt - (x[1] - x_prev[1]))
    d_mu = wrap(x[2] - x_prev[2])
    integral[2] += gain * (x_dot_c[2] * dt - (d_mu if abs(d_mu) < MU_FLIP_RAD else 0.0))


@numba.njit(cache=True, error_model="numpy")
def kinematics_transpose_times(alpha, beta, vector, out):
    """g^T vector (body axes), into out[3]: g's columns p, q, r dotted with an alpha, beta, mu vector.

    Backstepping's coupling term (ibks): with z1 = x - x_c, the inner loop's -g^T z1 cancels the
    cross term z1^T g z2 in the derivative of V = (z1^T z1 + z2^T z2) / 2."""
    sa, ca = math.sin(alpha), math.cos(alpha)
    cb = max(math.cos(beta), 1e-3)
    tb = math.sin(beta) / cb
    out[0] = -tb * ca * vector[0] + sa * vector[1] + ca / cb * vector[2]
    out[1] = vector[0]
    out[2] = -tb * sa * vector[0] - ca * vector[1] + sa / cb * vector[2]
