"""Bad commands, walked as a table against one running autopilot: each gets its answer and changes nothing.

The answer is the one the protocol has: a COMMAND_ACK with the right MAV_RESULT (and a STATUSTEXT saying
why) for commands; the STATUSTEXT alone for setpoint messages, which MAVLink does not acknowledge; an
NDIDO_MANEUVER_UPLOAD_ACK result for uploads; the unchanged PARAM_VALUE echo for PARAM_SET; and silence for
what is addressed to another system or component. "Changes nothing" is checked on the vehicle's state as a
GCS sees it, before and after each case: mode and law (NDIDO_OBSERVER), the setpoint in force
(NDIDO_FLIGHT_STATE), the maneuver state (NDIDO_MANEUVER_STATUS) and every parameter (PARAM_REQUEST_LIST).
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
from test_autopilot_service import Q_DOUBLET, Gcs, Sitl

import mavlink_bridge  # noqa: F401
from autopilot.law.parameters import TABLE
from mavlink_bridge.generated import ndido as mavlink

pytestmark = pytest.mark.xdist_group("bad-commands")
CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
RATES_ONLY = mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE | mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
DEG = math.pi / 180.0


@pytest.fixture(scope="module")
def sitl(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Sitl]:
    rig = Sitl(tmp_path_factory.mktemp("bad-commands"))
    for msg_id in (mavlink.MAVLINK_MSG_ID_NDIDO_OBSERVER, mavlink.MAVLINK_MSG_ID_NDIDO_FLIGHT_STATE):
        rig.gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 50_000)  # 20 Hz: quick snapshots
        assert rig.gcs.ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL).result == mavlink.MAV_RESULT_ACCEPTED
    # A loaded maneuver, so that a refused upload or start visibly leaves it loaded.
    assert rig.gcs.upload(Q_DOUBLET, 11, "loaded")[-1] == mavlink.NDIDO_UPLOAD_RESULT_COMPLETE
    yield rig
    rc, _ = rig.stop()
    assert rc == 0


def snapshot(gcs: Gcs) -> dict[str, Any]:
    """The vehicle's state as a GCS sees it."""
    gcs.drain(0.1)
    observer = gcs.wait_for(lambda m: m.get_type() == "NDIDO_OBSERVER", 10.0)
    flight = gcs.wait_for(lambda m: m.get_type() == "NDIDO_FLIGHT_STATE", 10.0)
    status = gcs.wait_for(lambda m: m.get_type() == "NDIDO_MANEUVER_STATUS", 10.0)
    assert observer is not None and flight is not None and status is not None
    gcs.link.mav.param_request_list_send(1, 1)
    params = {m.param_id: m.param_value for m in gcs.collect(lambda m: m.get_type() == "PARAM_VALUE", 1.0)}
    assert len(params) == len(TABLE)
    return {
        "mode": observer.custom_mode,
        "law": observer.law,
        "setpoint_kind": flight.setpoint_kind,
        "setpoint": [float(np.float32(v)) for v in flight.setpoint],
        "maneuver": (status.state, status.upload_id),
        "params": params,
    }


@dataclass(frozen=True)
class Case:
    name: str
    send: Callable[[Gcs], None]
    answer: Callable[[Gcs], bool]  # the expected answer arrived (or, for silence, did not)


def command(cmd: int, *params: float, target: tuple[int, int] = (1, 1)) -> Callable[[Gcs], None]:
    return lambda gcs: gcs.command(cmd, *params, target=target)


def acked(cmd: int, result: int, reason: str | None = None) -> Callable[[Gcs], bool]:
    def check(gcs: Gcs) -> bool:
        ack = gcs.ack(cmd, timeout=3.0)
        return ack is not None and ack.result == result and (reason is None or gcs.wait_statustext(reason) is not None)

    return check


def no_ack(cmd: int) -> Callable[[Gcs], bool]:
    return lambda gcs: gcs.ack(cmd, timeout=1.0) is None


def said(fragment: str) -> Callable[[Gcs], bool]:
    return lambda gcs: gcs.wait_statustext(fragment, 3.0) is not None


def aero(alpha: float, beta: float = 0.0, mu: float = 0.0, target: tuple[int, int] = (1, 1)) -> Callable[[Gcs], None]:
    return lambda gcs: gcs.link.mav.ndido_aero_angle_target_send(0, *target, alpha, beta, mu, math.nan)


def rates(p: float, q: float = 0.0, r: float = 0.0, mask: int = RATES_ONLY) -> Callable[[Gcs], None]:
    return lambda gcs: gcs.link.mav.set_attitude_target_send(0, 1, 1, mask, [1, 0, 0, 0], p, q, r, 0.0)


def trajectory(speed: float, gamma: float = 0.0, chi: float = 0.0) -> Callable[[Gcs], None]:
    return lambda gcs: gcs.link.mav.ndido_trajectory_target_send(0, 1, 1, speed, gamma, chi)


def param_set(name: str, value: float, target: tuple[int, int] = (1, 1)) -> Callable[[Gcs], None]:
    return lambda gcs: gcs.link.mav.param_set_send(*target, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32)


def echoed_unchanged(name: str, reason: str) -> Callable[[Gcs], bool]:
    def check(gcs: Gcs) -> bool:
        echo = gcs.wait_for(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name, 3.0)
        default = next(p.default for p in TABLE if p.name == name)
        return echo is not None and echo.param_value == pytest.approx(default) and said(reason)(gcs)

    return check


def upload_chunks(upload_id: int, chunks: list[bytes], total: int | None = None, crc: int | None = None):
    def send(gcs: Gcs) -> None:
        n = len(chunks) if total is None else total
        whole = zlib.crc32(b"".join(chunks)) if crc is None else crc
        for seq, chunk in enumerate(chunks):
            gcs.link.mav.ndido_maneuver_upload_send(
                1, 1, upload_id, seq, n, whole, b"bad", len(chunk), list(chunk.ljust(200, b"\0"))
            )
            ack = gcs.wait_for(lambda m, seq=seq: m.get_type() == "NDIDO_MANEUVER_UPLOAD_ACK" and m.seq == seq, 3.0)
            assert ack is not None, f"no ACK for chunk {seq}"
            if ack.result != mavlink.NDIDO_UPLOAD_RESULT_CHUNK_OK:
                return  # refused: a GCS stops there

    return send


def _split(text: bytes) -> list[bytes]:
    return [text[i : i + 200] for i in range(0, len(text), 200)]


TOO_LONG = b"# padding to overflow the upload bound\n" * 1700  # 66 kB, over the 64 kB limit
MALFORMED = b"name = 'bad'\nmode = 'rates'\nduration_s = 'long'\n[[segment]]\nstart_s = 0.0\n"

CASES = [
    Case("set mode: NaN custom mode", command(mavlink.MAV_CMD_DO_SET_MODE, CUSTOM, math.nan),
         acked(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_DENIED, "NaN")),
    Case("set mode: infinite custom mode", command(mavlink.MAV_CMD_DO_SET_MODE, CUSTOM, math.inf),
         acked(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_DENIED, "NaN or infinite")),
    Case("set mode: unknown mode 42", command(mavlink.MAV_CMD_DO_SET_MODE, CUSTOM, 42),
         acked(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_DENIED, "42")),
    Case("set mode: MANEUVER is only entered by a start", command(mavlink.MAV_CMD_DO_SET_MODE, CUSTOM, 4),
         acked(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_DENIED)),
    Case("set mode: no custom-mode flag", command(mavlink.MAV_CMD_DO_SET_MODE, 0, 1),
         acked(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_DENIED, "CUSTOM_MODE_ENABLED")),
    Case("set law: no law 7", command(mavlink.MAV_CMD_NDIDO_SET_LAW, 7),
         acked(mavlink.MAV_CMD_NDIDO_SET_LAW, mavlink.MAV_RESULT_DENIED, "6 indi-sync")),
    Case("set law: NaN", command(mavlink.MAV_CMD_NDIDO_SET_LAW, math.nan),
         acked(mavlink.MAV_CMD_NDIDO_SET_LAW, mavlink.MAV_RESULT_DENIED, "NaN")),
    Case("arm/disarm: param1 0.5", command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0.5),
         acked(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_RESULT_DENIED, "1 arms, 0 disarms")),
    Case("disarm in flight, not forced", command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0),
         acked(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_RESULT_DENIED, "21196")),
    Case("unknown command", command(mavlink.MAV_CMD_NAV_LAND),
         acked(mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_RESULT_UNSUPPORTED)),
    Case("message interval: negative", command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 30, -5),
         acked(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_RESULT_DENIED)),
    Case("message interval: not a stream", command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 12345, 1000),
         acked(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_RESULT_DENIED, "not a stream")),
    Case("start: an upload that is not loaded", command(mavlink.MAV_CMD_NDIDO_MANEUVER_START, 999),
         acked(mavlink.MAV_CMD_NDIDO_MANEUVER_START, mavlink.MAV_RESULT_DENIED, "999")),
    Case("abort with nothing running", command(mavlink.MAV_CMD_NDIDO_MANEUVER_ABORT),
         acked(mavlink.MAV_CMD_NDIDO_MANEUVER_ABORT, mavlink.MAV_RESULT_DENIED)),
    Case("reset: negative airspeed", command(mavlink.MAV_CMD_NDIDO_RESET, -10.0),
         acked(mavlink.MAV_CMD_NDIDO_RESET, mavlink.MAV_RESULT_DENIED)),
    Case("aero angles: NaN alpha", aero(math.nan), said("NDIDO_AERO_ANGLE_TARGET refused")),
    Case("aero angles: infinite beta", aero(0.05, math.inf), said("NDIDO_AERO_ANGLE_TARGET refused")),
    Case("aero angles: alpha 95 deg, beyond free flight", aero(95 * DEG), said("alpha 95.0 deg outside")),
    Case("aero angles: beta 40 deg", aero(0.05, 40 * DEG), said("beta 40.0 deg beyond")),
    Case("rates: 400 deg/s", rates(400 * DEG), said("beyond the 360 deg/s limit")),
    Case("rates: NaN", rates(math.nan), said("SET_ATTITUDE_TARGET refused")),
    Case("rates: an attitude, not rates", rates(0.0, mask=0), said("only body rates are supported")),
    Case("trajectory: 500 m/s", trajectory(500.0), said("airspeed 500.0 m/s outside")),
    Case("trajectory: gamma 80 deg", trajectory(200.0, 80 * DEG), said("gamma 80.0 deg beyond")),
    Case("trajectory: infinite chi", trajectory(200.0, 0.0, math.inf), said("NDIDO_TRAJECTORY_TARGET refused")),
    Case("param set: out of range", param_set("NDO_L_P", 1e6), echoed_unchanged("NDO_L_P", "outside its range")),
    Case("param set: NaN", param_set("NDO_L_Q", math.nan), echoed_unchanged("NDO_L_Q", "PARAM_SET refused")),
    Case("param set: a new law's gain out of range", param_set("SMC_PHI", 9.0),
         echoed_unchanged("SMC_PHI", "outside its range")),
    Case("param set: no SMC variant 2", param_set("SMC_VARIANT", 2.0),
         echoed_unchanged("SMC_VARIANT", "outside its range")),
    Case("param set: unknown name", param_set("NO_SUCH_PARAM", 1.0), said("unknown parameter 'NO_SUCH_PARAM'")),
    Case("upload: malformed scenario", upload_chunks(21, _split(MALFORMED)), said("scenario refused")),
    Case("upload: over 64 kB", upload_chunks(22, _split(TOO_LONG)), said("exceeds 64 kB")),
    Case("upload: over 400 chunks", upload_chunks(23, [b"x"], total=401), said("refused: 1..400 allowed")),
    Case("upload: CRC mismatch", upload_chunks(24, _split(b"# x\n" * 10), crc=1), said("CRC mismatch")),
    Case("another system's command", command(mavlink.MAV_CMD_DO_SET_MODE, CUSTOM, 1, target=(2, 1)),
         no_ack(mavlink.MAV_CMD_DO_SET_MODE)),
    Case("another component's command", command(mavlink.MAV_CMD_NDIDO_SET_LAW, 0, target=(1, 50)),
         no_ack(mavlink.MAV_CMD_NDIDO_SET_LAW)),
    Case("another component's setpoint", aero(0.1, target=(1, 50)),
         lambda gcs: gcs.wait_statustext("NDIDO_AERO_ANGLE_TARGET", 1.0) is None),  # ignored: not even refused
    Case("another system's PARAM_SET", param_set("NDO_L_R", 5.0, target=(2, 1)),
         lambda gcs: gcs.wait_for(lambda m: m.get_type() == "PARAM_VALUE", 1.0) is None),
]  # fmt: skip


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_bad_input_is_answered_and_changes_nothing(sitl: Sitl, case: Case) -> None:
    gcs = sitl.gcs
    before = snapshot(gcs)
    gcs.statustexts.clear()
    case.send(gcs)
    assert case.answer(gcs), f"{case.name}: not answered as expected; vehicle said {gcs.statustexts[-5:]}"
    after = snapshot(gcs)
    assert after == before, f"{case.name} changed the vehicle's state"
    assert before["maneuver"] == (mavlink.NDIDO_MANEUVER_STATE_LOADED, 11)  # still the loaded maneuver
