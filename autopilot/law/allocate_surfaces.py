"""Control allocation over the six surfaces: weighted least squares in the per-period box, by an active set.

The problem (Harkegard 2002, "Efficient active set algorithms for solving constrained least squares
problems in aircraft control allocation", CDC; the QCAT toolbox's wls_alloc):

    min ||W_u (u - u_p)||^2 + gamma' ||W_v (G (u - u_p) - v)||^2   s.t.  lower <= u <= upper

with u_p the point the increment is taken from (u* for the model-based laws, Eq. 20), W_u = Delta^-1
(Delta = diag(position limits), so surfaces with more travel take more of the demand, as in Eq. 20),
W_v = diag(ALLOC_W_ROLL, ALLOC_W_PITCH, ALLOC_W_YAW) and v = I w_dot_c - F - d_hat (N m). In the
scaled deflection x = Delta^-1 (u - u_p) and with A~ = W_v G Delta, v~ = W_v v it reads

    min ||A~ x - v~||^2 + e ||x||^2,   e = 1 / gamma' = l^2 + s_max / ALLOC_GAMMA,

s_max and s_min the largest and smallest eigenvalue of A~ A~^T. s_max / ALLOC_GAMMA makes gamma
dimensionless (relative to the largest authority); l^2 = max(0, rho^2 s_max - s_min) is the damping
that keeps a near-singular axis (the high-alpha yaw row) from taking unbounded deflections: it lifts
sigma_min / sigma_max of A~ to rho = ALLOC_SIGMA_MIN and is exactly zero where A~ is well conditioned.

Unsaturated limit (the paper's Eq. 20). With every surface free the optimum is

    x = A~^T (A~ A~^T + e I)^-1 v~,

and for e -> 0 the weights cancel: u = u_p + Delta (G Delta)^+ v, Eq. 20. With e = s_max / ALLOC_GAMMA
(no damping) it differs from Eq. 20 by at most (sigma_max / sigma_min)^2 / ALLOC_GAMMA relatively: below
4e-4 for the floor rho = 0.05 and gamma = 1e6, so where nothing saturates the paper's figures do not move.
The axis weights matter only where the allocation cannot meet the demand: on saturation, and where the
damping is active. There a miss of roll or yaw moment costs (w_roll / w_pitch)^2 times a pitch miss.

The box is the controller's per-period box: the position limits narrowed to what the actuator's rate limit
reaches in one period, so that no command outruns the actuator (the paper's Section 1: allocation must
"avoid rate saturation") and the observer's sat(u) is what the surface can do. Masked surfaces (ALLOC_MASK)
are not variables: they are driven to zero as far as their box allows, as the inner-elevon-only tunnel test
held them (Section 5.2.2).

Solver: Harkegard's primal active set (his Section 3, wls_alloc) on the 6 scaled deflections, started from
x = 0 clipped to the box (a feasible point). Each iterate solves the free surfaces' least squares with the
others fixed at their bounds; by the push-through identity that is one 3x3 solve,
x_F = A~_F^T (A~_F A~_F^T + e I)^-1 (v~ - A~_X x_X), so the first iterate is the unsaturated optimum above.
A step that leaves the box stops at the first bound and fixes that surface; an optimum of the free set
releases the fixed surface whose Lagrange multiplier is most negative, or ends. The QP is strictly convex
(e > 0), so the optimum is unique and the method finite; MAX_ITERATIONS = 100 is QCAT's imax. Everything
works in a preallocated workspace (ALLOC_WORK_ROWS x 6): no allocation on the 100 Hz path.

allocate_with_nose_down_priority (ALLOC_PRIORITY = nose-down, not the default) solves the same problem in stages while
the envelope protection is active: the lateral rate hold, then the protection's pitch demand, then the rest of the
lateral demand (its docstring; docs/control-laws.md, "Control allocation": the nose-down priority).
"""

from __future__ import annotations

import math

import numba

N_SURFACES = 6
ALL_SURFACES = (1 << N_SURFACES) - 1  # ALLOC_MASK with every surface active
MAX_ITERATIONS = 100  # QCAT wls_alloc's default imax; a 6-surface problem takes a few (tests: the count)

# Workspace rows (each N_SURFACES wide): the scaled deflection x, its box [lo, hi], each surface's state,
# A~ = W_v G Delta (three rows), the free set's optimum z, a prioritised stage's [demand, axis weights] and
# stage a's deflections, and [iterations, converged, e] last.
ALLOC_WORK_ROWS = 11
_X, _LO, _HI, _STATE, _A, _Z, _STAGE, _HELD, _INFO = 0, 1, 2, 3, 4, 7, 8, 9, 10
FREE, AT_LOWER, AT_UPPER, PINNED, MASKED = 0.0, -1.0, 1.0, 2.0, 3.0  # PINNED: an empty box, never released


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
def _setup(g_matrix, base, limits, lower, upper, mask, axis_weights, ws):
    """A~ = W_v G Delta, the scaled box [lo, hi] = Delta^-1 ([lower, upper] - u_p) and the start x = clip(0)."""
    for j in range(N_SURFACES):
        active = (mask >> j) & 1
        d = limits[j] if active else 0.0
        for k in range(3):
            ws[_A + k, j] = axis_weights[k] * g_matrix[k, j] * d
        ws[_X, j] = 0.0
        if not active or not d > 0.0:
            ws[_STATE, j] = MASKED
            continue
        b = base[j] if math.isfinite(base[j]) else 0.0
        lo, hi = (lower[j] - b) / d, (upper[j] - b) / d
        ws[_LO, j], ws[_HI, j] = lo, hi
        if not lo < hi:  # an empty or one-point box: the surface sits at its upper edge (as a clip would put it)
            ws[_X, j], ws[_STATE, j] = hi, PINNED
        elif lo > 0.0:
            ws[_X, j], ws[_STATE, j] = lo, AT_LOWER
        elif hi < 0.0:
            ws[_X, j], ws[_STATE, j] = hi, AT_UPPER
        else:
            ws[_STATE, j] = FREE


@numba.njit(cache=True, error_model="numpy")
def _gram(ws, free_only):
    """The upper triangle of sum_j a~_j a~_j^T over the active (or only the free) surfaces."""
    m00 = m01 = m02 = m11 = m12 = m22 = 0.0
    for j in range(N_SURFACES):
        state = ws[_STATE, j]
        if state == MASKED or (free_only and state != FREE):
            continue
        a0, a1, a2 = ws[_A, j], ws[_A + 1, j], ws[_A + 2, j]
        m00 += a0 * a0
        m01 += a0 * a1
        m02 += a0 * a2
        m11 += a1 * a1
        m12 += a1 * a2
        m22 += a2 * a2
    return m00, m01, m02, m11, m12, m22


@numba.njit(cache=True, error_model="numpy")
def _solve_free_set(ws, v0, v1, v2, e):
    """z_F = A~_F^T (A~_F A~_F^T + e I)^-1 (v~ - A~_X x_X) into ws[_Z] (the free surfaces' optimum)."""
    r0, r1, r2 = v0, v1, v2
    for j in range(N_SURFACES):
        state = ws[_STATE, j]
        if state != FREE and state != MASKED:
            x = ws[_X, j]
            r0 -= ws[_A, j] * x
            r1 -= ws[_A + 1, j] * x
            r2 -= ws[_A + 2, j] * x
    m00, m01, m02, m11, m12, m22 = _gram(ws, True)
    m00 += e
    m11 += e
    m22 += e
    # (M + e I)^-1 r by the adjugate of the symmetric positive-definite 3x3 (e > 0)
    c00 = m11 * m22 - m12 * m12
    c01 = m02 * m12 - m01 * m22
    c02 = m01 * m12 - m02 * m11
    c11 = m00 * m22 - m02 * m02
    c12 = m01 * m02 - m00 * m12
    c22 = m00 * m11 - m01 * m01
    det = m00 * c00 + m01 * c01 + m02 * c02
    y0 = (c00 * r0 + c01 * r1 + c02 * r2) / det
    y1 = (c01 * r0 + c11 * r1 + c12 * r2) / det
    y2 = (c02 * r0 + c12 * r1 + c22 * r2) / det
    for j in range(N_SURFACES):
        ws[_Z, j] = ws[_A, j] * y0 + ws[_A + 1, j] * y1 + ws[_A + 2, j] * y2 if ws[_STATE, j] == FREE else 0.0


@numba.njit(cache=True, error_model="numpy")
def _step_to_first_bound(ws):
    """Move the free surfaces toward z; stop at the first bound and fix it there. True if z was feasible."""
    alpha, blocking, side = 1.0, -1, FREE
    for j in range(N_SURFACES):
        if ws[_STATE, j] != FREE:
            continue
        x, z = ws[_X, j], ws[_Z, j]
        if z < ws[_LO, j]:  # x >= lo > z: the step leaves through lo at t = (lo - x) / (z - x) in [0, 1)
            t, edge = (ws[_LO, j] - x) / (z - x), AT_LOWER
        elif z > ws[_HI, j]:
            t, edge = (ws[_HI, j] - x) / (z - x), AT_UPPER
        else:
            continue
        if t < alpha:
            alpha, blocking, side = t, j, edge
    for j in range(N_SURFACES):
        if ws[_STATE, j] == FREE:
            ws[_X, j] = ws[_Z, j] if blocking < 0 else ws[_X, j] + max(alpha, 0.0) * (ws[_Z, j] - ws[_X, j])
    if blocking < 0:
        return True
    ws[_X, blocking] = ws[_LO, blocking] if side == AT_LOWER else ws[_HI, blocking]
    ws[_STATE, blocking] = side
    return False


@numba.njit(cache=True, error_model="numpy")
def _release_most_negative_multiplier(ws, v0, v1, v2, e, tol):
    """At the free set's optimum: free the fixed surface whose multiplier is most negative; False if none is.

    The gradient of J/2 is g = A~^T (A~ x - v~) + e x; a surface at its lower bound is optimal there if
    g_j >= 0, at its upper bound if g_j <= 0 (the KKT conditions of Harkegard's Section 3)."""
    e0, e1, e2 = -v0, -v1, -v2
    for j in range(N_SURFACES):
        if ws[_STATE, j] != MASKED:
            x = ws[_X, j]
            e0 += ws[_A, j] * x
            e1 += ws[_A + 1, j] * x
            e2 += ws[_A + 2, j] * x
    worst, release = -tol, -1
    for j in range(N_SURFACES):
        state = ws[_STATE, j]
        if state == AT_LOWER or state == AT_UPPER:  # noqa: SIM109 (numba: no tuple membership here)
            gradient = ws[_A, j] * e0 + ws[_A + 1, j] * e1 + ws[_A + 2, j] * e2 + e * ws[_X, j]
            multiplier = -state * gradient
            if multiplier < worst:
                worst, release = multiplier, j
    if release < 0:
        return False
    ws[_STATE, release] = FREE
    return True


@numba.njit(cache=True, error_model="numpy")
def _active_set(ws, v0, v1, v2, e, tol):
    """Harkegard's primal active-set iteration from the feasible start in ws; returns (iterations, converged)."""
    for iteration in range(MAX_ITERATIONS):
        _solve_free_set(ws, v0, v1, v2, e)
        if _step_to_first_bound(ws) and not _release_most_negative_multiplier(ws, v0, v1, v2, e, tol):
            return iteration + 1, True
    return MAX_ITERATIONS, False  # the last iterate is feasible; the tests show this is not reached


@numba.njit(cache=True, error_model="numpy")
def about_preferred_point(g_matrix, base, mask, demand, levels, preferred, shifted):
    """Restate the demand about the preferred point: preferred[6] = u_p (rad), u* = base with each left/right pair's
    antisymmetric part removed, the pairs being surfaces (0, 1), (2, 3), (4, 5) (every airframe file's order: inner,
    outer elevons, tip rudders); shifted[0:3] = demand + G (u* - u_p) and shifted[3:6] = levels + G (u* - u_p) (N m),
    so that allocating them about u_p solves the same G (u - u*) = v with W_u (u - u_p) fixing the null space.

    Taken about u* itself (Eq. 20's increment) the null space of six surfaces for three moments is pulled nowhere: it
    random-walks with every roll and yaw demand. After a climbing turn on the design plant the inner elevons sat at
    -14/+11 deg and the outer at +12/-1 deg, cancelling each other's roll, and the tip rudders at -2/+2 deg, wings
    level at zero rates: travel the next lateral demand no longer had (docs/control-laws.md, "Low energy (issue
    24)"). QCAT's wls_alloc takes u_p as the preferred position; ours is u*'s symmetric part, so the lateral null
    space returns to zero differential, and a symmetric (longitudinal) flight, whose u* has no antisymmetric part,
    allocates exactly as before. With a surface masked (the tunnel test's inner elevons alone) there is no null space
    to fix, only the damping's pull toward u_p, and u_p stays u* (Eq. 20's)."""
    every_surface = mask & ALL_SURFACES == ALL_SURFACES
    for j in range(0, N_SURFACES, 2):
        if not every_surface:
            preferred[j], preferred[j + 1] = base[j], base[j + 1]
            continue
        left = base[j] if math.isfinite(base[j]) else 0.0
        right = base[j + 1] if math.isfinite(base[j + 1]) else 0.0
        preferred[j] = preferred[j + 1] = 0.5 * (left + right)
    for k in range(3):
        shift = 0.0
        for j in range(N_SURFACES):
            if (mask >> j) & 1 and math.isfinite(base[j]) and math.isfinite(preferred[j]):
                shift += g_matrix[k, j] * (base[j] - preferred[j])
        shifted[k] = demand[k] + shift
        shifted[3 + k] = levels[k] + shift


@numba.njit(cache=True, error_model="numpy")
def _allocate(g_matrix, demand, base, limits, lower, upper, mask, sigma_floor, axis_weights, gamma, damping, ws, out):
    """The weighted problem above for these axis weights, into out[6]; returns whether any surface is saturated.

    damping < 0: e is this problem's own (l^2 + s_max / gamma, stored in ws[_INFO, 2]); damping >= 0: e is that value,
    the prioritised stage's (allocate_with_nose_down_priority), whose reweighted rows must not move the damping."""
    _setup(g_matrix, base, limits, lower, upper, mask, axis_weights, ws)
    v0, v1, v2 = axis_weights[0] * demand[0], axis_weights[1] * demand[1], axis_weights[2] * demand[2]
    if not (math.isfinite(v0) and math.isfinite(v1) and math.isfinite(v2)):
        v0 = v1 = v2 = 0.0  # no information in the demand: no increment
    m00, m01, m02, m11, m12, m22 = _gram(ws, False)
    largest, smallest = symmetric_eigenvalue_bounds(m00, m01, m02, m11, m12, m22)
    iterations, converged = 0, True
    e = damping
    if largest > 0.0 and math.isfinite(largest):  # else no authority at all: allocate nothing
        if e < 0.0:
            e = max(0.0, sigma_floor * sigma_floor * largest - smallest) + largest / gamma
        tol = 1e-12 * math.sqrt(largest) * (math.sqrt(v0 * v0 + v1 * v1 + v2 * v2) + math.sqrt(largest))
        iterations, converged = _active_set(ws, v0, v1, v2, e, tol)
    ws[_INFO, 0], ws[_INFO, 1], ws[_INFO, 2] = iterations, 1.0 if converged else 0.0, e
    saturated = False
    for j in range(N_SURFACES):
        if ws[_STATE, j] == MASKED:
            u = min(max(0.0, lower[j]), upper[j])
            saturated = saturated or u != 0.0
        else:
            x = ws[_X, j] if math.isfinite(ws[_X, j]) else min(max(0.0, ws[_LO, j]), ws[_HI, j])
            b = base[j] if math.isfinite(base[j]) else 0.0
            u = min(max(b + limits[j] * x, lower[j]), upper[j])  # the clip only absorbs rounding
            saturated = saturated or ws[_STATE, j] != FREE
        out[j] = u
    return saturated


@numba.njit(cache=True, error_model="numpy")
def allocate_surfaces(
    g_matrix, demand, base, limits, lower, upper, mask, sigma_floor, axis_weights, gamma, workspace, out
):
    """Deflections (rad) for a moment demand (N m) in the box [lower, upper], into out[6].

    base: u_p, the point the increment is taken from; limits: the position limits (W_u = Delta^-1);
    axis_weights: W_v's diagonal (roll, pitch, yaw); gamma: ALLOC_GAMMA; workspace: ALLOC_WORK_ROWS x 6.
    Returns True if any surface ends at an edge of its box (a saturated allocation).
    """
    return _allocate(
        g_matrix, demand, base, limits, lower, upper, mask, sigma_floor, axis_weights, gamma, -1.0, workspace, out
    )


# --- the nose-down priority while the envelope protection flies the nose down --------------------------------------

PITCH_MET_SHARE = 1e-3  # the pitch demand counts as met within this share of the pitch authority (see below)
# Stage b's pitch weight over the lateral weights: the lateral-first ratio (ALLOC_W_ROLL / ALLOC_W_PITCH = 10) mirrored,
# a pitch miss costing 100 times a lateral miss of the same moment. What pitch still leaks (1e-2 of the lateral miss)
# the step back toward stage a takes back. A stricter ratio only conditions the active set worse: at sqrt(gamma) =
# 1000 it stalled on random problems (100 iterations, the multiplier test losing the lateral digits against a pitch
# row 1e3 x larger), and at 100 it stopped 4e-8 above daqp's cost (tests/test_allocation.py found both).
STAGE_PITCH_RATIO = 10.0


@numba.njit(cache=True, error_model="numpy")
def _pitch_increment(g_matrix, base, limits, mask, u):
    """G_pitch (u - u_p) over the active surfaces (N m): the pitching moment an allocation makes."""
    m = 0.0
    for j in range(N_SURFACES):
        if _weight(limits, mask, j) > 0.0:
            m += g_matrix[1, j] * (u[j] - (base[j] if math.isfinite(base[j]) else 0.0))
    return m


@numba.njit(cache=True, error_model="numpy")
def _pitch_authority(g_matrix, limits, mask):
    """sum_j |G_pitch,j| Delta_j (N m): the pitching moment of every active surface at its limit."""
    s = 0.0
    for j in range(N_SURFACES):
        s += abs(g_matrix[1, j]) * _weight(limits, mask, j)
    return s


@numba.njit(cache=True, error_model="numpy")
def _at_an_edge(u, lower, upper, limits, mask):
    """Whether an active surface is at an edge of its box, or a masked one off zero: a saturated allocation."""
    for j in range(N_SURFACES):
        if _weight(limits, mask, j) > 0.0:
            if u[j] <= lower[j] or u[j] >= upper[j]:
                return True
        elif u[j] != 0.0:
            return True
    return False


@numba.njit(cache=True, error_model="numpy")
def bounded_by(part, demand):
    """The share of `part` that lies between 0 and `demand` (same sign, no larger): a priority level's amount, which
    never asks for more than the demand, nor for the opposite."""
    if demand == 0.0 or not math.isfinite(part) or not math.isfinite(demand):
        return 0.0
    return demand * min(max(part / demand, 0.0), 1.0)


@numba.njit(cache=True, error_model="numpy")
def allocate_with_nose_down_priority(
    g_matrix,
    demand,
    levels,
    prioritise,
    base,
    limits,
    lower,
    upper,
    mask,
    sigma_floor,
    axis_weights,
    gamma,
    workspace,
    out,
):
    """allocate_surfaces, with the envelope protection's share of the pitch demand given way to only by the lateral
    moment that holds the present roll and yaw rates (docs/control-laws.md, "Control allocation": the nose-down
    priority). levels[0], levels[2]: the lateral moment increments (N m) of w_dot = 0 (-F - d_hat); levels[1]: the
    pitch demand (N m) at the protection's own pitch rate (envelope_protection.protection_pitch_rate).

    Levels, in order (a lexicographic allocation: Harkegard 2002's sequential least squares taken across axes):
      1. the lateral hold, bounded by the lateral demand (bounded_by): what keeps a departure from growing;
      2. the protection's pitch demand, bounded by the pitch demand: what flies alpha (or n) back to its limit;
      3. the rest of the lateral demand (the rates' return to their command);
      4. the rest of the pitch demand, as far as stage a reached it.
    Where the lateral-first optimum already makes level 2 it is kept (nothing to give way). Else stage a solves
    levels 1-2 at the lateral-first weights, and stage b level 3 with the pitch held at what stage a reached, its
    weight STAGE_PITCH_RATIO times the lateral's, then stepped back toward stage a until the pitch is within the
    tolerance. Both stages keep the lateral-first problem's damping e, so that raising the pitch row does not damp
    the yaw row. prioritise: whether a protection is active (levels[1] defined); if not, this is allocate_surfaces.
    Returns True if any surface ends at an edge of its box."""
    ws = workspace
    saturated = _allocate(
        g_matrix, demand, base, limits, lower, upper, mask, sigma_floor, axis_weights, gamma, -1.0, ws, out
    )
    if not prioritise or not (math.isfinite(demand[0]) and math.isfinite(demand[1]) and math.isfinite(demand[2])):
        return saturated
    v_pitch = bounded_by(levels[1], demand[1])  # level 2
    if v_pitch == 0.0:
        return saturated
    tolerance = PITCH_MET_SHARE * _pitch_authority(g_matrix, limits, mask)
    reached = _pitch_increment(g_matrix, base, limits, mask, out)
    if (v_pitch - reached) * math.copysign(1.0, v_pitch) <= tolerance:
        return saturated
    e = ws[_INFO, 2]
    stage_demand, stage_weights = ws[_STAGE, :3], ws[_STAGE, 3:6]
    stage_demand[0] = bounded_by(levels[0], demand[0])
    stage_demand[1] = v_pitch
    stage_demand[2] = bounded_by(levels[2], demand[2])
    for k in range(3):
        stage_weights[k] = axis_weights[k]
    _allocate(g_matrix, stage_demand, base, limits, lower, upper, mask, sigma_floor, stage_weights, gamma, e, ws, out)
    held = ws[_HELD]
    for j in range(N_SURFACES):
        held[j] = out[j]
    pitch_held = _pitch_increment(g_matrix, base, limits, mask, out)
    stage_demand[0], stage_demand[1], stage_demand[2] = demand[0], pitch_held, demand[2]
    stage_weights[1] = STAGE_PITCH_RATIO * max(axis_weights[0], axis_weights[2])
    _allocate(g_matrix, stage_demand, base, limits, lower, upper, mask, sigma_floor, stage_weights, gamma, e, ws, out)
    # Stage b's weights leak pitch to the lateral miss (1e-2 of it); where that exceeds the tolerance, go back along
    # the segment to stage a's deflections (inside the box, which is convex) until the pitch is within it: the
    # pitching moment is linear along the segment, and the lateral miss, convex along it, stays no worse than the
    # interpolation between stage a's and stage b's (stage b's is no worse than stage a's: J_b(b) <= J_b(a)).
    slip = (pitch_held - _pitch_increment(g_matrix, base, limits, mask, out)) * math.copysign(1.0, pitch_held)
    if slip > tolerance:
        keep = tolerance / slip
        for j in range(N_SURFACES):
            out[j] = min(max(held[j] + keep * (out[j] - held[j]), lower[j]), upper[j])
    return _at_an_edge(out, lower, upper, limits, mask)
