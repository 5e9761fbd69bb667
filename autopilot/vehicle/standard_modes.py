"""The MAVLink standard-modes microservice over the custom modes (https://mavlink.io/en/services/standard_modes.html).

A client that knows no ndido firmware learns the modes from AVAILABLE_MODES (one message per mode, with its
name, asked for with MAV_CMD_REQUEST_MESSAGE param1 = 435, param2 = the 1-based index or 0 for all), and the
current one from CURRENT_MODE (sent on every mode change and streamed at 1 Hz). The custom modes stay what
they are (NDIDO_CUSTOM_MODE in HEARTBEAT.custom_mode); the set never changes at run time, so
AVAILABLE_MODES_MONITOR, which "is only emitted after the first change", is never sent.

Standard modes (MAV_STANDARD_MODE): none of ours is one, so every mode says MAV_STANDARD_MODE_NON_STANDARD and
MAV_CMD_DO_SET_STANDARD_MODE answers MAV_RESULT_FAILED ("If the specified mode is not supported, the vehicle
should ACK with MAV_RESULT_FAILED", common.xml):
  HOLD         not ALTITUDE_HOLD: it holds the trim's angle of attack and thrust, under which every altitude
               is an equilibrium (lift and drag scale with rho V^2, and the trim's thrust balances them at any
               altitude with the trim's rho V^2), so a disturbance leaves the vehicle level at another altitude.
               ALTITUDE_HOLD promises that it "holds its altitude", which needs altitude feedback HOLD lacks.
  TRAJECTORY   not CRUISE: it holds a flight-path angle and a course, not an altitude and a track.
  FAILSAFE     not SAFE_RECOVERY: it holds wings level where it is and takes the vehicle nowhere.
STANDARD_MODES is the one place a mapping would go; AVAILABLE_MODES and DO_SET_STANDARD_MODE both read it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from autopilot.vehicle import commander as modes
from mavlink_bridge.generated import ndido as mavlink

NON_STANDARD = mavlink.MAV_STANDARD_MODE_NON_STANDARD
ADVANCED = mavlink.MAV_MODE_PROPERTY_ADVANCED
NOT_USER_SELECTABLE = mavlink.MAV_MODE_PROPERTY_NOT_USER_SELECTABLE

# The standard mode each custom mode is (none, as the docstring says why); absent means NON_STANDARD.
STANDARD_MODES: dict[int, int] = {}

# Properties (MAV_MODE_PROPERTY): RATES is a rate-controlled mode, which the property's description names as
# advanced; MANEUVER is entered with MAV_CMD_NDIDO_MANEUVER_START and FAILSAFE only by the vehicle itself.
PROPERTIES = {modes.RATES: ADVANCED, modes.MANEUVER: NOT_USER_SELECTABLE, modes.FAILSAFE: NOT_USER_SELECTABLE}


@dataclass(frozen=True)
class ModeEntry:
    custom_mode: int
    name: str
    standard_mode: int
    properties: int


def mode_table() -> tuple[ModeEntry, ...]:
    """Every custom mode, in NDIDO_CUSTOM_MODE order (AVAILABLE_MODES index k + 1 is entry k), named as a
    ground station shows it: the dialect's entry in words (NDIDO_CUSTOM_MODE_AERO_ANGLES -> "Aero angles")."""
    return tuple(
        ModeEntry(
            code, label.replace("_", " ").capitalize(), STANDARD_MODES.get(code, NON_STANDARD), PROPERTIES.get(code, 0)
        )
        for code, label in sorted(modes.MODE_LABELS.items())
    )


MODES = mode_table()


def available_modes(index: int) -> list[Any] | None:
    """AVAILABLE_MODES for `index` (1-based; 0 asks for every mode); None when there is no such mode."""
    if index == 0:
        return [_available_mode(k) for k in range(len(MODES))]
    if 1 <= index <= len(MODES):
        return [_available_mode(index - 1)]
    return None


def _available_mode(k: int) -> Any:
    entry = MODES[k]
    return mavlink.MAVLink_available_modes_message(
        len(MODES), k + 1, entry.standard_mode, entry.custom_mode, entry.properties, entry.name.encode("ascii")
    )


def current_mode(custom_mode: int, intended_custom_mode: int) -> Any:
    """CURRENT_MODE. intended_custom_mode is the mode last commanded (it differs from custom_mode in FAILSAFE);
    the field's 0 also reads as "unknown", which HOLD, custom mode 0, cannot help."""
    return mavlink.MAVLink_current_mode_message(
        STANDARD_MODES.get(custom_mode, NON_STANDARD), custom_mode, intended_custom_mode
    )


def custom_mode_of_standard(standard_mode: int) -> int | None:
    """The custom mode that is `standard_mode` (MAV_CMD_DO_SET_STANDARD_MODE); None when none is."""
    if standard_mode == NON_STANDARD:
        return None
    return next((custom for custom, standard in STANDARD_MODES.items() if standard == standard_mode), None)
