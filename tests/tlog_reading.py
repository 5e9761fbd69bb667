"""Read a tlog back as a client does: pymavlink's own reader with our dialect bound (shared by the tests)."""

from __future__ import annotations

from pathlib import Path


def tlog_messages(path: Path) -> list:
    from mavlink_bridge.binding import bind_dialect

    bind_dialect()
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(path), dialect="ndido")
    out = []
    while (msg := log.recv_msg()) is not None:
        out.append(msg)
    return out
