"""The lateral loops' region of attraction at high speed (issue 24; docs/control-laws.md, "The lateral limit cycle
at high speed").

Flown by hand, `trajectory --V 180 --gamma 10 --chi 45` from a departure reached its command, then beta
oscillated by +-13..18 deg with a period of about 4 s at 150-178 m/s and the vehicle departed again. In process
the same flight from level trim is clean, so the oscillation is not reached from small errors: it is a limit cycle
of the closed loop that a large enough sideslip starts. On the design plant (the law's own model, exact, perfect
sensors) at 175 m/s, a trajectory hold entered with 3 deg of sideslip settles (|beta| 4e-4 deg at 8-12 s); with
5 deg it oscillates by +-16 deg, with 8 deg by +-17, for as long as it is flown. The strict xfail is the
requirement: a vehicle that holds must take back a sideslip it can be given.
"""

from __future__ import annotations

import numpy as np
import pytest

from autopilot.scenario import parse_scenario
from autopilot.tracking_metrics import T_BETA, T_TIME
from ndido_sim.run import run_scenario

SPEED_M_S = 175.0
SETTLED_DEG = 2.0  # |beta| from 8 to 12 s: the 2 rad/s sideslip loop has had 16 time constants


def _max_late_sideslip_deg(beta_deg: float) -> float:
    scenario = parse_scenario(
        f"""
name = "sideslip-{beta_deg:g}"
vehicle = "full-scale"
mode = "trajectory"
duration_s = 12.0
[initial]
speed_m_s = {SPEED_M_S}
altitude_m = 3000.0
beta_deg = {beta_deg}
[tracking]
error_bound = 10.0
error_time_s = 12.0
[[segment]]
start_s = 0.0
speed_m_s = 180.0
gamma_deg = 10.0
chi_deg = 0.0
""",
        source="test_lateral_region",
    )
    result = run_scenario(scenario, "ndi-do", plant="design", sensors="perfect")
    t, beta = result.truth[:, T_TIME], np.degrees(result.truth[:, T_BETA])
    return float(np.max(np.abs(beta[(t > 8.0) & (t <= 12.0)])))


def test_a_small_sideslip_at_high_speed_is_held_back() -> None:
    assert _max_late_sideslip_deg(3.0) < SETTLED_DEG


@pytest.mark.xfail(strict=True, reason="a 5 deg sideslip at 175 m/s starts a +-16 deg lateral limit cycle")
def test_a_5_deg_sideslip_at_high_speed_is_held_back() -> None:
    assert _max_late_sideslip_deg(5.0) < SETTLED_DEG
