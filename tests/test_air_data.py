"""The air-data estimate (autopilot/law/air_data.py, docs/control-laws.md "Air-data estimate"): on perfect sensors it
is the vane over a maneuver, it starts at the vane reading, and it cuts the vanes' white noise by the analytic
factor sqrt(K / (2 - K)), K = 1 - exp(-wc dt).

The maneuvers are flown in process on the design plant with perfect sensors (no vane lag, no lever arm: the vane
is the CG's alpha and beta there), and the recorded sensors are replayed through the estimate.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.law import air_data
from autopilot.law.controller import CS_AIR, N_CSTATE, initial_state
from autopilot.law.interface import CONTROL_PERIOD_S
from autopilot.law.parameters import ParameterSet
from flight_model import measurements as ms
from flight_model.kinematics import body_to_ned, quaternion_from_euler

G = 9.80665
DT = CONTROL_PERIOD_S


def _gain() -> float:
    return air_data.filter_gain(ParameterSet().get("ADC_OMEGA_C"), DT)


def _replay(sensors: np.ndarray, rig: bool = False) -> np.ndarray:
    """The estimate over recorded sensors (one row a period): (n, 2) alpha_hat, beta_hat."""
    state = np.zeros(air_data.N_AIR_STATE)
    air_data.start_estimate(state, sensors[0], rig, G, 0.0)
    out = np.zeros((len(sensors), 2))
    out[0] = state[:2]
    gain = _gain()
    for k in range(1, len(sensors)):
        out[k] = air_data.update_estimate(state, sensors[k], gain, DT, rig, G, 0.0)
    return out


def _level_sensors(alpha: float, speed: float) -> np.ndarray:
    """Steady level flight at `alpha`, wings level: the accelerometer reads minus gravity in body axes."""
    sensors = np.zeros(ms.N_SENSORS)
    quat = quaternion_from_euler(0.0, alpha, 0.3)
    sensors[ms.S_QUAT : ms.S_QUAT + 4] = quat
    dcm = body_to_ned(*quat)
    sensors[ms.S_ACCEL : ms.S_ACCEL + 3] = -G * np.array([dcm[6], dcm[7], dcm[8]])
    sensors[ms.S_ALPHA] = alpha
    sensors[ms.S_AIRSPEED] = speed
    return sensors


@pytest.mark.parametrize("scenario", ["cobra", "climbing-turn"])
def test_on_perfect_sensors_the_estimate_is_the_vane_over_a_maneuver(scenario: str) -> None:
    """The Cobra (alpha to ~70 deg and back in a few seconds) and a climbing turn (beta, bank, lateral force): the
    inertial kinematics are exact on perfect sensors, and the trapezoidal rule's error over a period, ~dt^3 x''' / 12,
    divided by K, is what is left."""
    from autopilot.scenario import load_scenario
    from ndido_sim.run import run_scenario

    result = run_scenario(load_scenario(scenario), law="ndi-do", plant="design")
    sensors = result.sensors[: result.periods]
    estimate = _replay(sensors)
    error = np.degrees(np.abs(estimate - sensors[:, [ms.S_ALPHA, ms.S_BETA]]))
    assert float(np.max(error)) < 0.005, float(np.max(error))  # deg; measured 0.0009 (Cobra), 0.0002 (turn)


def test_a_gravity_or_sign_error_would_drift_the_estimate_off_a_steady_vane() -> None:
    """Level flight at 8 deg and 80 m/s: the accelerometer's -g and the AHRS's gravity cancel (A = 0), so the
    kinematic rates are zero and the estimate holds the vane; a sign slip in the gravity term would give g / V."""
    sensors = _level_sensors(math.radians(8.0), 80.0)
    alpha_dot, beta_dot = air_data.kinematic_rates(math.radians(8.0), 0.0, sensors, False, G)
    assert abs(alpha_dot) < 1e-12 and abs(beta_dot) < 1e-12
    estimate = _replay(np.tile(sensors, (500, 1)))
    assert np.allclose(estimate[:, 0], math.radians(8.0), atol=1e-12)


def test_the_estimate_cuts_white_vane_noise_by_the_analytic_factor() -> None:
    """White vane noise sigma on a steady flight: the first-order discrete filter x_k = (1 - K) x_k-1 + K n_k has
    variance sigma^2 K / (2 - K) (~ wc dt / 2). 100 000 samples: the sample SD to within 2 %."""
    alpha, sigma = math.radians(8.0), math.radians(0.3)
    sensors = np.tile(_level_sensors(alpha, 80.0), (100_000, 1))
    rng = np.random.default_rng(1)
    sensors[:, ms.S_ALPHA] += sigma * rng.standard_normal(len(sensors))
    sensors[:, ms.S_BETA] += sigma * rng.standard_normal(len(sensors))
    estimate = _replay(sensors)[1000:]  # past the start's transient (1000 periods = 80 time constants)
    gain = _gain()
    factor = math.sqrt(gain / (2.0 - gain))
    assert factor == pytest.approx(math.sqrt(ParameterSet().get("ADC_OMEGA_C") * DT / 2.0), rel=0.05)
    assert np.std(estimate[:, 0] - alpha) / sigma == pytest.approx(factor, rel=0.02)
    assert np.std(estimate[:, 1]) / sigma == pytest.approx(factor, rel=0.02)


def test_on_the_rig_the_angles_follow_the_rotation_alone() -> None:
    """Translation locked (P_RIG): the wind does not turn, A = 0 whatever the accelerometer reads, alpha_dot = q."""
    sensors = _level_sensors(math.radians(10.0), 30.0)
    sensors[ms.S_GYRO + 1] = 0.2
    sensors[ms.S_ACCEL : ms.S_ACCEL + 3] = 0.0  # what a rig's accelerometer reads plays no part
    alpha_dot, beta_dot = air_data.kinematic_rates(math.radians(10.0), 0.0, sensors, True, G)
    assert alpha_dot == pytest.approx(0.2) and beta_dot == pytest.approx(0.0)


def test_the_estimate_starts_at_the_vane_reading() -> None:
    from ndido_sim.run import prepare_flight
    from tests.test_hold import _scenario

    flight = prepare_flight(_scenario(120.0, "trajectory"), "ndi-do", plant="truth", sensors="realistic", seed=3)
    sensors = np.zeros(ms.N_SENSORS)
    sensors[:] = _level_sensors(math.radians(5.0), 120.0)
    sensors[ms.S_ALPHA], sensors[ms.S_BETA] = math.radians(5.3), math.radians(-0.4)  # the vanes' error included
    cstate = np.zeros(N_CSTATE)
    initial_state(
        flight.trim.surfaces_rad, flight.trim.thrust_n, sensors, ParameterSet().values, flight.law_setup.P, cstate
    )
    assert cstate[CS_AIR] == sensors[ms.S_ALPHA] and cstate[CS_AIR + 1] == sensors[ms.S_BETA]
