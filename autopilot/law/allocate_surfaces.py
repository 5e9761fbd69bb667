"""Control allocation over the six surfaces, weighted by their deflection limits (Eq. 20).

    u = u* + Delta (G Delta)^+ v,        v = I w_dot_c - F - d_hat

with Delta = diag(surface limits) so that surfaces with more travel and more
effectiveness take more of the demand. (G Delta)^+ is the right pseudo-inverse
A^T (A A^T)^-1 of the 3 x 6 matrix A = G Delta, damped only when A is
near-singular: at high alpha the yaw row fades to a few percent of the others,
and an undamped inverse would then demand unbounded deflections. The damping
lambda^2 = max(0, rho^2 s_max - s_min) lifts the smallest eigenvalue of A A^T
to rho^2 times the largest (rho = ALLOC_SIGMA_MIN, a floor on
sigma_min / sigma_max), and is exactly zero for a well-conditioned A, where the
result equals numpy.linalg.pinv. Masked surfaces (ALLOC_MASK) get no demand and
are held at zero, as the inner-elevon-only tunnel test did (Section 5.2.2).

Saturation is to a per-period box [lower, upper]: the position limits, narrowed
by the controller to what the actuator's rate limit can reach in one period, so
that no command outruns the actuator (the paper's Section 1: allocation must
"avoid rate saturation") and the observer's sat(u) is what the surface can do.
"""

from __future__ import annotations

import math

import numba

N_SURFACES = 6


@numba.njit(cache=True, error_model="numpy")
def symmetric_eigenvalue_bounds(a00, a01, a02, a11, a12, a22):
    """(largest, smallest) eigenvalue of a symmetric 3x3 matrix, closed form (Smith, CACM 1961)."""
    off = a01 * a01 + a02 * a02 + a12 * a12
    if off == 0.0:
        return max(a00, max(a11, a22)), min(a00, min(a11, a22))
    mean = (a00 + a11 + a22) / 3.0
    b00, b11, b22 = a00 - mean, a11 - mean, a22 - mean
    spread = math.sqrt((b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * off) / 6.0)
    if spread == 0.0:
        return mean, mean
    det = (b00 * (b11 * b22 - a12 * a12) - a01 * (a01 * b22 - a12 * a02) + a02 * (a01 * a12 - b11 * a02)) / spread**3
    phi = math.acos(max(-1.0, min(1.0, 0.5 * det))) / 3.0
    largest = mean + 2.0 * spread * math.cos(phi)
    smallest = mean + 2.0 * spread * math.cos(phi + 2.0 * math.pi / 3.0)
    return largest, smallest


@numba.njit(cache=True, error_model="numpy", inline="always")
def _weight(limits, mask, j):
    """Delta_jj: the position limit of an active surface, 0 for a masked one."""
    return limits[j] if (mask >> j) & 1 else 0.0


@numba.njit(cache=True, error_model="numpy")
def axis_authority(g_matrix, limits, mask, out):
    """|row k of G Delta| (N m at full deflection) for the roll, pitch and yaw axes, into out[3]: what the
    active surfaces can do about each body axis. With the inner elevons alone the yaw row is exactly zero
    (they make no yawing moment): the axis the middle loop must then fly without (middle_loop)."""
    for k in range(3):
        s = 0.0
        for j in range(N_SURFACES):
            a = _weight(limits, mask, j) * g_matrix[k, j]
            s += a * a
        out[k] = math.sqrt(s)


@numba.njit(cache=True, error_model="numpy")
def allocate_surfaces(g_matrix, demand, u_star, limits, lower, upper, mask, sigma_floor, out):
    """Deflections (rad) for a moment demand (N m), saturated to [lower, upper], into out[6].

    limits: the position limits, which weight the allocation (Delta of Eq. 20).
    Returns True if any surface saturated.
    """
    # A = G Delta is never formed: its column j is weight_j * G[:, j] (no allocation on the 100 Hz path).
    m00 = m01 = m02 = m11 = m12 = m22 = 0.0
    for j in range(N_SURFACES):
        w2 = _weight(limits, mask, j) ** 2
        m00 += w2 * g_matrix[0, j] * g_matrix[0, j]
        m01 += w2 * g_matrix[0, j] * g_matrix[1, j]
        m02 += w2 * g_matrix[0, j] * g_matrix[2, j]
        m11 += w2 * g_matrix[1, j] * g_matrix[1, j]
        m12 += w2 * g_matrix[1, j] * g_matrix[2, j]
        m22 += w2 * g_matrix[2, j] * g_matrix[2, j]
    largest, smallest = symmetric_eigenvalue_bounds(m00, m01, m02, m11, m12, m22)
    damping = max(0.0, sigma_floor * sigma_floor * largest - smallest)
    if largest <= 0.0:
        damping = 1.0  # no authority at all: allocate nothing
    m00 += damping
    m11 += damping
    m22 += damping
    # y = (A A^T + lambda^2 I)^-1 demand, by the adjugate of the symmetric 3x3
    c00 = m11 * m22 - m12 * m12
    c01 = m02 * m12 - m01 * m22
    c02 = m01 * m12 - m02 * m11
    c11 = m00 * m22 - m02 * m02
    c12 = m01 * m02 - m00 * m12
    c22 = m00 * m11 - m01 * m01
    det = m00 * c00 + m01 * c01 + m02 * c02
    y0 = (c00 * demand[0] + c01 * demand[1] + c02 * demand[2]) / det
    y1 = (c01 * demand[0] + c11 * demand[1] + c12 * demand[2]) / det
    y2 = (c02 * demand[0] + c12 * demand[1] + c22 * demand[2]) / det
    saturated = False
    for j in range(N_SURFACES):
        if (mask >> j) & 1:
            w2 = limits[j] * limits[j]
            u = u_star[j] + w2 * (g_matrix[0, j] * y0 + g_matrix[1, j] * y1 + g_matrix[2, j] * y2)
        else:
            u = 0.0
        if not math.isfinite(u):
            u = u_star[j] if math.isfinite(u_star[j]) else 0.0
        clipped = min(max(u, lower[j]), upper[j])
        saturated = saturated or clipped != u
        out[j] = clipped
    return saturated
