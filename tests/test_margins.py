"""ndido-sim margins (issue 24): the margin machinery on loops with known margins, the sampled closed loop at a
design point, and a condition with no trim."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ndido_sim.cli import main
from ndido_sim.margins import analysis as mg


def integrator_with_delay(k: float, delay_s: float, omega: np.ndarray) -> np.ndarray:
    """k e^{-sT} / s on the imaginary axis."""
    s = 1j * omega
    return k * np.exp(-s * delay_s) / s


def test_integrator_with_delay_has_the_analytic_margins():
    # PM = 90 deg - k T rad, GM = pi / (2 k T), DM = pi / (2 k) - T.
    k, delay = 4.0, 0.05
    omega = np.geomspace(0.1, 200.0, 4000)
    m = mg.margins_of_response(integrator_with_delay(k, delay, omega), omega)
    assert m.phase_margin_deg == pytest.approx(90.0 - math.degrees(k * delay), abs=0.05)
    assert m.gain_crossover_rad_s == pytest.approx(k, rel=1e-3)
    assert m.gain_up_db == pytest.approx(20.0 * math.log10(math.pi / (2.0 * k * delay)), abs=0.02)
    assert m.gain_up_rad_s == pytest.approx(math.pi / (2.0 * delay), rel=1e-3)
    assert m.delay_margin_s == pytest.approx(math.pi / (2.0 * k) - delay, rel=2e-3)
    assert m.gain_down_db == -math.inf  # no phase crossing with |L| > 1


def discrete_integrator_with_delay(k: float, dt: float, periods: int):
    """x[n+1] = x[n] + k dt u[n - periods] as (A_open, B, C) with y = x and L = -G broken at u = -y: the loop
    k dt z^-periods / (z - 1) (the state carries the pending inputs)."""
    n = periods + 1
    a = np.zeros((n, n))
    a[0, 0] = 1.0
    b = np.zeros(n)
    if periods == 0:
        b[0] = -k * dt
    else:
        a[0, n - 1] = -k * dt  # the oldest pending input acts now
        for i in range(2, n):
            a[i, i - 1] = 1.0
        b[1] = 1.0
    c = np.zeros(n)
    c[0] = 1.0
    return a, b, c


def test_discrete_loop_matches_its_exact_figures():
    # L(e^{jwT}) = k T e^{-j w T d} / (e^{jwT} - 1): |L| = k T / (2 sin(wT/2)), arg = -pi/2 - w T (d + 1/2).
    k, dt, periods = 5.0, 0.01, 3
    a, b, c = discrete_integrator_with_delay(k, dt, periods)
    omega = mg.frequency_grid(dt)
    m = mg.margins_of_response(mg.loop_frequency_response(a, b, c, omega, dt), omega)
    wc = 2.0 / dt * math.asin(k * dt / 2.0)
    phase_margin = 90.0 - math.degrees(wc * dt * (periods + 0.5))
    assert m.gain_crossover_rad_s == pytest.approx(wc, rel=1e-3)
    assert m.phase_margin_deg == pytest.approx(phase_margin, abs=0.1)
    w180 = math.pi / (2.0 * dt * (periods + 0.5))
    assert m.gain_up_rad_s == pytest.approx(w180, rel=1e-3)
    gm_db = 20.0 * math.log10(2.0 * math.sin(w180 * dt / 2.0) / (k * dt))
    assert m.gain_up_db == pytest.approx(gm_db, abs=0.05)
    # The continuous figures with T = (d + 1/2) dt, for k T small: the sampled loop is the delayed integrator.
    assert m.phase_margin_deg == pytest.approx(90.0 - math.degrees(k * dt * (periods + 0.5)), abs=0.5)
    # And the convention: the loop scaled by the gain margin is where the closed loop loses stability.
    assert mg.gain_margin_check(a, b, c, m)


@pytest.fixture(scope="module")
def design_point():
    trim = mg.condition_trim("full-scale", 200.0, 3000.0, None)
    # aero-angles: the middle loop outermost (in trajectory mode the vane's alpha also makes the outer loop's gamma)
    return mg.condition_margins(trim, ("ndi-do",), ("design", "truth"), ("q", "alpha", "mu"), mode="aero-angles")


def test_design_point_has_finite_checked_margins(design_point):
    for row in design_point:
        assert math.isfinite(row.phase_margin_deg) and row.phase_margin_deg > 0.0, row
        assert math.isfinite(row.gain_up_db) and row.gain_up_db > 0.0, row
        assert row.delay_margin_s > 0.0, row
        assert row.closed_loop_radius < 1.0, row
        assert row.convention_checked, row


def test_the_truth_delays_take_margin_from_the_rate_loop(design_point):
    # The truth plant's IMU filter, AHRS latency and computation delay add lag: its q loop has less delay margin.
    q = {r.plant: r for r in design_point if r.loop == "q"}
    assert q["truth"].delay_margin_s < q["design"].delay_margin_s


def test_mu_injection_turns_the_computed_bank_only():
    trim = mg.condition_trim("full-scale", 200.0, 3000.0, None)
    loop = mg.build_loop(trim, "ndi", "design")
    x, queue, _ = mg._split(loop, loop.s0)
    sensors = mg.sample(x, queue, loop.setup, loop.env)
    from autopilot.law.onboard_model import flight_path_angles
    from flight_model import measurements as ms

    def angles(s):
        q = s[ms.S_QUAT : ms.S_QUAT + 4]
        return np.array(flight_path_angles(q[0], q[1], q[2], q[3], s[ms.S_ALPHA], s[ms.S_BETA]))

    turned = sensors.copy()
    mg.inject("mu", turned, 1e-3)
    np.testing.assert_allclose(angles(turned) - angles(sensors), [0.0, 0.0, 1e-3], atol=1e-9)


def test_no_trim_exits_2_with_the_reason(capsys):
    assert main(["margins", "--speed", "30"]) == 2
    err = capsys.readouterr().err
    assert "no trim at 30 m/s" in err and "stall speed" in err


def test_bad_loop_name_exits_2(capsys):
    assert main(["margins", "--loops", "theta"]) == 2
    assert "choose from: p, q, r, alpha, beta, mu" in capsys.readouterr().err


def _phase_margin(speed: float, law: str, plant: str, channel: str, **params: float) -> float:
    from autopilot.law.parameters import ParameterSet

    trim = mg.condition_trim("full-scale", speed, 3000.0, None)
    loop = mg.build_loop(trim, law, plant, ParameterSet(params))
    margins, checked = mg.loop_margins(loop, mg.closed_loop_jacobian(loop), channel)
    assert checked
    return margins.phase_margin_deg


def test_the_filtered_lift_model_restores_the_low_speed_pitch_margin():
    # Issue 16's ndi-do pitch limit cycle at 80 m/s on the truth plant: fed the last command, the outer loop's alpha
    # solve closed a loop through the elevons' lift at the rate loop's frequency (8 deg of phase margin left); its
    # surfaces low-passed at 1 rad/s give the q loop its margin back (docs/control-laws.md, "Stability margins").
    filtered = _phase_margin(80.0, "ndi-do", "truth", "q")
    fast = _phase_margin(80.0, "ndi-do", "truth", "q", OUT_SURF_WF=100.0)  # a lag of about one period only
    assert filtered > 40.0
    assert fast < filtered - 15.0


def test_the_servo_model_increment_adds_rate_loop_margin():
    # The lag the servo model predicts is no disturbance: the observer no longer takes phase estimating it. On the
    # paper's inner loop (no lag compensation, which leaves the observer little lag to estimate: +0.2 deg with it).
    paper = _phase_margin(200.0, "ndi-do", "design", "p", NDO_INCREMENT=0, NDI_LAG_WC_P=0.0, NDI_LAG_WC_R=0.0)
    servo = _phase_margin(200.0, "ndi-do", "design", "p", NDO_INCREMENT=1, NDI_LAG_WC_P=0.0, NDI_LAG_WC_R=0.0)
    assert servo > paper + 3.0


def test_outer_loop_surfaces_lag_at_their_bandwidth():
    from autopilot.law.controller import outer_loop_surfaces
    from autopilot.law.parameters import ParameterSet

    params = ParameterSet({"OUT_SURF_WF": 2.0}).values
    filtered, command = np.zeros(6), np.full(6, 0.1)
    for _ in range(50):  # 0.5 s = one time constant
        outer_loop_surfaces(filtered, command, params)
    np.testing.assert_allclose(filtered, 0.1 * (1.0 - math.exp(-1.0)), rtol=1e-9)


@pytest.fixture(scope="module")
def lateral_rate_loops():
    """ndi-do's p and r loops on the truth plant at two sweep points (the law whose observer costs the most phase)."""
    rows = []
    for speed in (120.0, 200.0):
        trim = mg.condition_trim("full-scale", speed, 3000.0, None)
        rows += mg.condition_margins(trim, ("ndi-do",), ("truth",), ("p", "r"))
    return rows


def test_the_lag_compensated_roll_and_yaw_loops_meet_the_requirement(lateral_rate_loops):
    # Issue 24's finding: Table 2's 10 rad/s against the 20.2 rad/s servo and 11 ms of delay left p and r 27-34 deg.
    # NDI_LAG_WC_P/R = 80 rad/s (the command leading the servo model) gives them MIL-DTL-9490E's 45 deg / 6 dB; r's
    # gain margin too, its phase margin below (the sideslip vane's correction costs it 2-3 deg).
    for row in lateral_rate_loops:
        assert row.convention_checked, row
        if row.loop == "p":
            assert row.phase_margin_deg >= mg.REQUIRED_PHASE_MARGIN_DEG, row
        assert row.gain_up_db >= mg.REQUIRED_GAIN_MARGIN_DB and row.gain_down_db <= -mg.REQUIRED_GAIN_MARGIN_DB, row


@pytest.mark.xfail(strict=True, reason="r: 43.5 deg at 120 m/s, 44.0 at 200 with the sideslip vane moved to the CG")
def test_the_yaw_loop_keeps_its_phase_margin_at_high_speed(lateral_rate_loops):
    # Before ADC_VANE_ARM_MAC, 46.5-46.9 deg here. Moved to the CG from the gyro, the sideslip takes the gyro's
    # error into beta's estimate (l / V), and the rate loop's crossing loses 2-3 deg at every speed: does not hold.
    for row in lateral_rate_loops:
        assert row.phase_margin_deg >= mg.REQUIRED_PHASE_MARGIN_DEG, row


def test_without_the_lag_compensation_the_roll_loop_falls_short():
    # The same loop with the paper's inner loop (no compensation): the finding the compensation answers.
    assert _phase_margin(120.0, "ndi-do", "truth", "p", NDI_LAG_WC_P=0.0, NDI_LAG_WC_R=0.0) < 40.0


def test_the_compensated_command_moves_the_servo_model_as_the_faster_lag():
    # u = u_hat + rho (u_d - u_hat) drives u_hat+ = u_hat + b (u - u_hat) as b' = 1 - exp(-wc dt) would toward u_d;
    # through the moment demand of compensate_actuator_lag with a one-surface G, from a servo lagging the command.
    from autopilot.law.inner_loop import compensate_actuator_lag, lag_compensation_ratio

    dt, tau, wc, g = 0.01, 1.0 / 20.2, 80.0, 3.0e4
    rho = lag_compensation_ratio(wc, np.full(6, tau), 63, dt)
    assert rho == pytest.approx((1.0 - math.exp(-wc * dt)) / (1.0 - math.exp(-dt / tau)))
    assert lag_compensation_ratio(0.0, np.full(6, tau), 63, dt) == 1.0  # off
    assert lag_compensation_ratio(5.0, np.full(6, tau), 63, dt) == 1.0  # slower than the servo: no lag is added
    u_star, u_hat, u_d = 0.02, 0.01, 0.05
    demand = np.array([g * (u_d - u_star), 0.0, 0.0])  # Eq. 20's increment from u*
    compensate_actuator_lag(demand, np.array([g * (u_star - u_hat), 0.0, 0.0]), np.array([rho, 1.0, 1.0]))
    command = u_star + demand[0] / g
    moved = (1.0 - math.exp(-dt / tau)) * (command - u_hat)
    assert moved == pytest.approx((1.0 - math.exp(-wc * dt)) * (u_d - u_hat), rel=1e-12)


def _yaw_loop(speed: float, law: str = "ndi-do", truth_arm: bool = True, **params: float):
    """(Margins, [(PM deg, w rad/s) at each gain crossing]) of the r loop at a level trim on the truth plant; with
    truth_arm False the truth's vanes sit at the CG (the diagnosis: nothing else of the truth changed)."""
    from dataclasses import replace

    from autopilot.law.parameters import ParameterSet
    from sitl_plant import plant_model as pm

    trim = mg.condition_trim("full-scale", speed, 3000.0, None)
    loop = mg.build_loop(trim, law, "truth", ParameterSet(params))
    if not truth_arm:
        P = loop.setup.P.copy()
        P[pm.P_VANE_ARM] = 0.0
        loop = replace(loop, setup=loop.setup._replace(P=P))
        loop = replace(loop, s0=mg.settle(loop))
    omega = mg.frequency_grid()
    response = mg.loop_response(loop, mg.closed_loop_jacobian(loop), "r", omega)
    return mg.margins_of_response(response, omega), mg.crossing_phase_margins(response, omega)


def _sideslip_crossing(crossings):
    """The r loop's gain crossing below its rate loop's (near 2 rad/s, where the sideslip loop takes it over)."""
    low = [pm for pm, w in crossings if w < 5.0]
    assert len(low) == 1, crossings
    return low[0]


@pytest.fixture(scope="module")
def yaw_loop_at_75():
    return {
        "corrected": _yaw_loop(75.0, ADC_VANE_ARM_MAC=0.93),
        "uncorrected": _yaw_loop(75.0, ADC_VANE_ARM_MAC=0.0),
        "no arm": _yaw_loop(75.0, truth_arm=False, ADC_VANE_ARM_MAC=0.0),
    }


def test_the_vane_lever_arm_is_what_costs_the_yaw_loop_at_low_speed(yaw_loop_at_75):
    # Issue 24: ndi-do's r loop had 41-44 deg / -5.1 to -5.7 dB at 70-85 m/s, truth plant. The sideslip vane 9.4 m
    # ahead of the CG reads beta + r l / V, read as the CG's: r fed back into the beta loop at Omega_beta l / V =
    # 0.25. With the truth's vanes moved to the CG and nothing else changed, the loop meets 45 deg / 6 dB.
    uncorrected, crossings = yaw_loop_at_75["uncorrected"]
    assert _sideslip_crossing(crossings) < mg.REQUIRED_PHASE_MARGIN_DEG
    assert uncorrected.gain_down_db > -mg.REQUIRED_GAIN_MARGIN_DB
    assert yaw_loop_at_75["no arm"][0].meets()


def test_the_sideslip_moved_to_the_cg_gives_the_yaw_loop_its_low_speed_margin(yaw_loop_at_75):
    # ADC_VANE_ARM_MAC (beta_v - r l / V): the sideslip crossing and the gain margin meet MIL-DTL-9490E at 75 m/s.
    corrected, crossings = yaw_loop_at_75["corrected"]
    assert _sideslip_crossing(crossings) >= mg.REQUIRED_PHASE_MARGIN_DEG
    assert corrected.gain_down_db <= -mg.REQUIRED_GAIN_MARGIN_DB
    assert corrected.gain_up_db >= mg.REQUIRED_GAIN_MARGIN_DB


@pytest.mark.xfail(strict=True, reason="the rate loop's own crossing is 43.1 deg at 75 m/s (43-44 at 70-250 m/s)")
def test_the_yaw_loop_meets_the_requirement_at_75_m_s(yaw_loop_at_75):
    # The correction is made from the gyro: at the gyro's break the r error reaches beta's estimate with l / V,
    # and the rate loop's crossing loses 1-3 deg (docs/control-laws.md, "Stability margins"). Does not hold.
    assert yaw_loop_at_75["corrected"][0].meets()


def test_the_vanes_at_the_cg_move_the_sideslip_by_the_yaw_rate():
    from autopilot.law.air_data import vanes_at_cg
    from flight_model import measurements as ms

    sensors = np.zeros(ms.N_SENSORS)
    sensors[ms.S_ALPHA], sensors[ms.S_BETA], sensors[ms.S_AIRSPEED] = 0.2, 0.05, 75.0
    sensors[ms.S_GYRO + 1], sensors[ms.S_GYRO + 2] = 0.3, 0.4
    alpha, beta = vanes_at_cg(sensors, 9.424)
    assert alpha == 0.2  # alpha left as the vane reads it
    assert beta == pytest.approx(0.05 - 0.4 * 9.424 / 75.0, rel=1e-12)


def test_the_servo_model_input_gives_adrc_its_rate_loop_phase_back():
    # adrc's ESO predicting from the command counts the 20.2 rad/s servo's lag, below w_o = 30, in the total
    # disturbance: p 3.4 deg at 120 m/s, truth plant, w_o 30 (the default 20: under 10). From the servo model: 24.8
    # deg at 30, 24.2 at 20; the option (ADRC_ESO_INPUT), not the default (docs/control-laws.md, "adrc").
    servo = _phase_margin(120.0, "adrc", "truth", "p", ADRC_ESO_INPUT=1)
    command = _phase_margin(120.0, "adrc", "truth", "p")
    assert command < 10.0
    assert servo > command + 15.0
