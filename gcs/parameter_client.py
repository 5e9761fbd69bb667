"""The GCS side of the MAVLink parameter protocol: list, read and set, with refusals explained.

PARAM_REQUEST_LIST streams every PARAM_VALUE; the ones lost on UDP are fetched again by index with
PARAM_REQUEST_READ (as QGroundControl does). PARAM_SET is answered with the PARAM_VALUE in force:
an unchanged echo means the vehicle refused, and its STATUSTEXT gives the reason.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from gcs.vehicle_link import (
    VEHICLE_COMPONENT,
    VEHICLE_SYSTEM,
    CommandRefusedError,
    VehicleLink,
    VehicleUnreachableError,
)
from mavlink_bridge.enums import char_field
from mavlink_bridge.generated import ndido as mavlink

LIST_TIMEOUT_S = 5.0
READ_TIMEOUT_S = 1.0
READ_ATTEMPTS = 3


@dataclass(frozen=True)
class ParamValue:
    name: str
    value: float
    index: int
    count: int


def _value(msg: Any) -> ParamValue:
    return ParamValue(char_field(msg.param_id), float(msg.param_value), int(msg.param_index), int(msg.param_count))


def _is_param_value(msg: Any) -> bool:
    return msg.get_type() == "PARAM_VALUE" and msg.get_srcSystem() == VEHICLE_SYSTEM


def fetch_all(vehicle: VehicleLink, timeout: float = LIST_TIMEOUT_S) -> list[ParamValue]:
    """Every parameter, in index order."""
    got: dict[int, ParamValue] = {}
    count: int | None = None
    vehicle.send(mavlink.MAVLink_param_request_list_message(VEHICLE_SYSTEM, VEHICLE_COMPONENT))
    end = time.monotonic() + timeout
    quiet_until = time.monotonic() + READ_TIMEOUT_S
    while time.monotonic() < end and (count is None or len(got) < count):
        for msg in vehicle.pump(0.05):
            if _is_param_value(msg):
                p = _value(msg)
                got[p.index], count = p, p.count
                quiet_until = time.monotonic() + 0.2
        if count is not None and len(got) < count and time.monotonic() > quiet_until:
            for index in sorted(set(range(count)) - set(got)):  # lost on the way: ask again, one by one
                got[index] = read(vehicle, index)
    if count is None:
        raise vehicle.no_answer(f"no PARAM_VALUE from the vehicle within {timeout:g} s")
    missing = sorted(set(range(count)) - set(got))
    if missing:
        raise VehicleUnreachableError(f"parameters {missing} never arrived")
    return [got[i] for i in range(count)]


def read(vehicle: VehicleLink, key: str | int) -> ParamValue:
    """One parameter, by name or index."""
    name, index = (key.upper(), -1) if isinstance(key, str) else ("", key)
    since = time.monotonic()
    for _ in range(READ_ATTEMPTS):
        vehicle.send(
            mavlink.MAVLink_param_request_read_message(VEHICLE_SYSTEM, VEHICLE_COMPONENT, name.encode(), index)
        )
        msg = vehicle.wait_for(
            lambda m: _is_param_value(m) and (char_field(m.param_id) == name if index < 0 else m.param_index == index),
            READ_TIMEOUT_S,
        )
        if msg is not None:
            return _value(msg)
        refused = vehicle.warnings_since(since, about=name if index < 0 else f"index {index}")
        if refused:
            raise CommandRefusedError(f"parameter {key!r}: {refused[-1]}")
    raise vehicle.no_answer(f"parameter {key!r}: no answer from the vehicle")


def write(vehicle: VehicleLink, name: str, value: float) -> ParamValue:
    """PARAM_SET, checked against the echo; CommandRefusedError with the vehicle's reason if it kept its value."""
    name = name.upper()
    since = time.monotonic()
    wire = float(np.float32(value))
    for _ in range(READ_ATTEMPTS):
        vehicle.send(
            mavlink.MAVLink_param_set_message(
                VEHICLE_SYSTEM, VEHICLE_COMPONENT, name.encode(), wire, mavlink.MAV_PARAM_TYPE_REAL32
            )
        )
        echo = vehicle.wait_for(lambda m: _is_param_value(m) and char_field(m.param_id) == name, READ_TIMEOUT_S)
        refused = vehicle.warnings_since(since, about=name)
        if echo is not None:
            if float(np.float32(echo.param_value)) != wire:
                reason = refused[-1] if refused else f"the vehicle kept {name} = {echo.param_value:g}"
                raise CommandRefusedError(reason)
            return _value(echo)
        if refused:  # an unknown name gets no echo, only the reason
            raise CommandRefusedError(refused[-1])
    raise vehicle.no_answer(f"PARAM_SET {name}: no echo from the vehicle")
