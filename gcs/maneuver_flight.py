"""``ndido-gcs maneuver``: upload a scenario, start it onboard, follow it, and score it from the telemetry.

1. The scenario file is uploaded in NDIDO_MANEUVER_UPLOAD chunks, each acknowledged; the vehicle
   refuses one it cannot fly (another airframe, the rig, outside the envelope): the ack's result and
   reason code decide, its STATUSTEXT says why.
2. The tracking streams go to the control rate, 100 Hz of *simulation* time (the vehicle counts
   intervals on its period clock), so the record is complete whatever the lockstep speed.
3. MAV_CMD_NDIDO_MANEUVER_START resets the plant to the scenario's initial condition and starts the
   timed segments onboard (IN_PROGRESS until the plant has reset).
4. The GCS follows NDIDO_MANEUVER_STATUS to its end, with a progress bar of maneuver time, while the
   flight record fills from NDIDO_FLIGHT_STATE.
5. The streams go back to their defaults, also after Ctrl-C or a lost link (sent, not waited for).
"""

from __future__ import annotations

import contextlib
import random
import time
import zlib
from dataclasses import dataclass
from typing import Any

from tqdm import tqdm

from autopilot.law.interface import CONTROL_PERIOD_US
from autopilot.scenario import Scenario
from gcs.errors import CommandRefusedError, VehicleUnreachableError
from gcs.flight_record import FlightRecord
from gcs.vehicle_link import VEHICLE_COMPONENT, VEHICLE_SYSTEM, VehicleLink
from gcs.vehicle_names import LAW_NAMES
from mavlink_bridge.enums import enum_labels
from mavlink_bridge.generated import ndido as mavlink
from mavlink_bridge.refusals import upload_refused

CHUNK_BYTES = 200
CHUNK_TIMEOUT_S = 1.0
CHUNK_ATTEMPTS = 5
LINK_LOST_S = 5.0  # no vehicle HEARTBEAT for this long during a maneuver: the link is lost
TAIL_S = 0.5  # wall time to keep listening after the end, for the last periods' samples
STALL_S = 20.0  # wall time without maneuver progress (2 Hz of sim time normally) before giving up
COMMAND_RESENDS = 1  # a start whose ACK was lost, and that did not start, is sent once more
START_EVIDENCE_S = 3.0  # how long a RUNNING status of our upload is waited for when the start's ACK is lost
UPLOAD_RESULT_NAMES = enum_labels("NDIDO_UPLOAD_RESULT")
UPLOAD_REASON_NAMES = enum_labels("NDIDO_UPLOAD_REASON")
TRACKING_STREAMS = (
    mavlink.MAVLINK_MSG_ID_NDIDO_FLIGHT_STATE,
    mavlink.MAVLINK_MSG_ID_NDIDO_OBSERVER,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
)


@dataclass
class ManeuverOutcome:
    record: FlightRecord
    law: str
    wall_time_s: float
    reason: str | None  # why it did not complete (a vehicle's STATUSTEXT), None when it did

    @property
    def completed(self) -> bool:
        return self.record.state == mavlink.NDIDO_MANEUVER_STATE_COMPLETED

    def report(self) -> dict[str, Any]:
        """The document of ``ndido-sim run --json`` (same keys), plus what the ground station adds."""
        scenario = self.record.scenario
        sim_time = self.record.time_in_maneuver_s
        return {
            "scenario": scenario.name,
            "law": self.law,
            "vehicle": scenario.vehicle,
            "rig": scenario.rig,
            "diverged": self.record.state == mavlink.NDIDO_MANEUVER_STATE_FAILED,
            "divergence_reason": None if self.completed else self.reason,
            "sim_time_s": sim_time,
            "wall_time_s": self.wall_time_s,
            "real_time_factor": sim_time / self.wall_time_s if self.wall_time_s > 0 else None,
            "metrics": self.record.metrics(),
            "maneuver_state": self.record.state_name,
            "telemetry_coverage": self.record.coverage(),
        }


def upload(vehicle: VehicleLink, text: bytes, upload_id: int, name: str) -> None:
    """Send the file in acknowledged chunks; CommandRefusedError with the vehicle's reason if it is refused."""
    chunks = [text[i : i + CHUNK_BYTES] for i in range(0, len(text), CHUNK_BYTES)] or [b""]
    crc = zlib.crc32(text)
    since = time.monotonic()
    for seq, chunk in enumerate(chunks):
        msg = mavlink.MAVLink_ndido_maneuver_upload_message(
            VEHICLE_SYSTEM,
            VEHICLE_COMPONENT,
            upload_id,
            seq,
            len(chunks),
            crc,
            name.encode("ascii", "replace")[:16],
            len(chunk),
            list(chunk.ljust(CHUNK_BYTES, b"\0")),
        )
        ack = None
        for _ in range(CHUNK_ATTEMPTS):
            vehicle.send(msg)
            ack = vehicle.wait_for(lambda m, seq=seq: _is_upload_ack(m, upload_id, seq), CHUNK_TIMEOUT_S)
            if ack is not None:
                break
        if ack is None:
            raise vehicle.no_answer(f"upload: no acknowledgement of chunk {seq + 1}/{len(chunks)}")
        if ack.result not in (mavlink.NDIDO_UPLOAD_RESULT_CHUNK_OK, mavlink.NDIDO_UPLOAD_RESULT_COMPLETE):
            raise CommandRefusedError(_upload_refusal(vehicle, ack, since))


def _upload_refusal(vehicle: VehicleLink, ack: Any, since_s: float) -> str:
    """The refusal as the ack says it (its result, and for REJECTED its reason code), with the vehicle's reason
    when its STATUSTEXT for this upload came (sent just before the ack)."""
    text = f"upload {ack.upload_id}: {UPLOAD_RESULT_NAMES.get(ack.result, ack.result)}"
    if ack.reason != mavlink.NDIDO_UPLOAD_REASON_NONE:
        text += f", {UPLOAD_REASON_NAMES.get(ack.reason, ack.reason)}"
    reason = vehicle.reason_since(since_s, upload_refused(ack.upload_id))
    return f"{text} ({reason})" if reason else text


def _is_upload_ack(msg: Any, upload_id: int, seq: int) -> bool:
    return msg.get_type() == "NDIDO_MANEUVER_UPLOAD_ACK" and msg.upload_id == upload_id and msg.seq == seq


def request_streams(vehicle: VehicleLink, interval_us: int) -> None:
    """The tracking streams at interval_us, each acknowledged (CommandRefusedError if one is refused)."""
    for msg_id in TRACKING_STREAMS:
        vehicle.set_message_interval(msg_id, interval_us)


def restore_streams(vehicle: VehicleLink) -> None:
    """Back to the default rates (interval 0), sent once without waiting for the ACKs: this runs on every
    exit, Ctrl-C and a lost link included, and must not hold it up. Lost, the streams just stay fast."""
    for msg_id in TRACKING_STREAMS:
        with contextlib.suppress(VehicleUnreachableError):
            vehicle.send(
                mavlink.MAVLink_command_long_message(
                    VEHICLE_SYSTEM, VEHICLE_COMPONENT, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, 0, 0, 0, 0, 0, 0
                )
            )


def active_law(vehicle: VehicleLink) -> str:
    msg = vehicle.wait_for(lambda m: m.get_type() == "NDIDO_OBSERVER", 2.0)
    return LAW_NAMES.get(msg.law, str(msg.law)) if msg is not None else "unknown"


def fly(
    vehicle: VehicleLink,
    scenario: Scenario,
    text: str,
    progress: bool = True,
) -> ManeuverOutcome:
    """Upload, start and follow one maneuver; the streams are restored to their defaults on every exit."""
    upload_id = random.randint(1, 65535)
    record = FlightRecord(scenario, upload_id)
    vehicle.listeners.append(record.take)
    try:
        # The upload first, at the default rates: every period of four streams, at --speed max dozens of
        # periods a wall second, can outrun a loaded ground station, and the chunks' ACKs would queue behind them.
        upload(vehicle, text.encode(), upload_id, scenario.name)
        law = active_law(vehicle)
        request_streams(vehicle, CONTROL_PERIOD_US)
        started = time.monotonic()
        start(vehicle, record)
        _follow(vehicle, record, progress)
        wall = time.monotonic() - started
        vehicle.wait_for(lambda m: False, TAIL_S)
        completed = record.state == mavlink.NDIDO_MANEUVER_STATE_COMPLETED
        reason = None if completed else why_not_completed(vehicle.warnings_since(started))
        return ManeuverOutcome(record, law, wall, reason)
    finally:
        vehicle.listeners.remove(record.take)
        restore_streams(vehicle)


def start(vehicle: VehicleLink, record: FlightRecord) -> None:
    """MAV_CMD_NDIDO_MANEUVER_START, sent once. It is deferred (IN_PROGRESS while the plant resets), and a
    resend of a start under way would be refused as "reset under way" while the first one flies: so when no
    ACK comes, the maneuver's own status decides whether it started, and only if it did not is it resent."""
    for attempt in range(COMMAND_RESENDS + 1):
        try:
            vehicle.command(mavlink.MAV_CMD_NDIDO_MANEUVER_START, record.upload_id, attempts=1)
            return
        except VehicleUnreachableError:
            if vehicle.wait_for(lambda m: record.started, START_EVIDENCE_S) is not None or record.started:
                return
            if attempt == COMMAND_RESENDS:
                raise


def _follow(vehicle: VehicleLink, record: FlightRecord, progress: bool) -> None:
    duration = record.scenario.duration_s
    bar = tqdm(total=duration, unit="s", desc=record.scenario.name, disable=not progress, bar_format=_BAR)
    last_progress, progressed_at = -1.0, time.monotonic()
    try:
        while not record.finished:
            vehicle.pump(0.05)
            _advance(bar, min(record.time_in_maneuver_s, duration))
            now = time.monotonic()
            if record.time_in_maneuver_s != last_progress:
                last_progress, progressed_at = record.time_in_maneuver_s, now
            if not vehicle.link_alive(LINK_LOST_S):
                raise VehicleUnreachableError(
                    f"link lost: no HEARTBEAT from the vehicle for {LINK_LOST_S:g} s during the maneuver "
                    f"(at {record.time_in_maneuver_s:.2f} s of {duration:g} s)"
                )
            if now - progressed_at > STALL_S:
                raise VehicleUnreachableError(
                    f"the maneuver stalled: its time stayed at {record.time_in_maneuver_s:.2f} s for {STALL_S:g} s "
                    "of wall time (a paused plant, or another ground station's upload replaced it)"
                )
        _advance(bar, min(record.time_in_maneuver_s, duration))
    finally:
        bar.close()


def _advance(bar: tqdm, n: float) -> None:
    if n > bar.n:
        bar.update(n - bar.n)  # tqdm throttles its own redraws


_BAR = "{desc}: {percentage:3.0f}%|{bar}| {n:.2f}/{total:.2f} s sim [{elapsed}<{remaining}]"


def why_not_completed(warnings: list[str]) -> str | None:
    """The reason a maneuver ended early, from the vehicle's warnings since it started: its own "maneuver NAME
    aborted: ..." text, newest first (the HOLD it hands over to may warn after it, e.g. an envelope cut), else the
    newest warning (a vehicle that gives no abort text)."""
    aborts = [text for text in warnings if text.startswith("maneuver ") and " aborted" in text]
    return (aborts or warnings or [None])[-1]
