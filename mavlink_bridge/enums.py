"""Readable names of the dialect's enum values, and the text of char[] fields, for users and logs."""

from __future__ import annotations

from typing import Any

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


def char_field(raw: Any) -> str:
    """The text of a MAVLink char[] field (str, bytes or a list of byte values, as pymavlink may give it): up
    to its first NUL."""
    if isinstance(raw, list):
        raw = bytes(raw)
    text = raw.decode("ascii", "replace") if isinstance(raw, bytes | bytearray) else str(raw)
    return text.split("\x00", 1)[0]
