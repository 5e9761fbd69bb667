"""The names the ground station shows for the vehicle's enum values: modes, laws, maneuver and system states.

Derived from the dialect's own enums (one source), in the command line's spelling: lower case, words joined
by "-" (``NDIDO_CUSTOM_MODE_AERO_ANGLES`` -> ``aero-angles``, ``NDIDO_LAW_NDI_DO`` -> ``ndi-do``, the
spelling ``ndido-sim --law`` and the parameter table use too).
"""

from __future__ import annotations

from mavlink_bridge.enums import enum_labels


def _cli_names(enum: str) -> dict[int, str]:
    return {value: name.lower().replace("_", "-") for value, name in enum_labels(enum).items()}


MODE_NAMES = _cli_names("NDIDO_CUSTOM_MODE")  # hold, rates, aero-angles, trajectory, maneuver, failsafe
LAW_NAMES = _cli_names("NDIDO_LAW")  # ndi, ndi-do, indi, adrc, smc, ibks, indi-sync
MANEUVER_STATE_NAMES = _cli_names("NDIDO_MANEUVER_STATE")  # idle, uploading, loaded, running, completed, ...
SYSTEM_STATE_NAMES = _cli_names("MAV_STATE")  # standby, active, critical, ...
