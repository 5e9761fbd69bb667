"""Readable names of the dialect's enum values, for messages to users and logs."""

from __future__ import annotations

from mavlink_bridge.generated import ndido as mavlink


def enum_labels(enum: str) -> dict[int, str]:
    """{value: entry name without the enum's prefix} of one enum, e.g. MAV_RESULT -> {0: "ACCEPTED", ...};
    the prefix is the enum's own name (MAV_RESULT_ACCEPTED -> ACCEPTED), mavgen's *_ENUM_END left out."""
    prefix = enum + "_"
    return {
        value: entry.name.removeprefix(prefix)
        for value, entry in mavlink.enums[enum].items()
        if not entry.name.endswith("_ENUM_END")
    }


def command_name(command: int) -> str:
    """MAV_CMD_* name of a command value (its number when the dialect has none)."""
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else f"command {command}"
