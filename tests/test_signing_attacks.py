"""With signing on, nobody without the key changes anything: unsigned, wrong-key, replayed and forged-timestamp
packets, each sent over a real socket to a running autopilot, each proven to leave the vehicle as it was, and
the keyed ground station still in command afterwards. (The verifier's own rules are unit-tested in
tests/test_mavlink_bridge_signing.py; this is the service end to end.)
"""

from __future__ import annotations

import socket
from collections.abc import Callable, Iterator

import pytest
from test_autopilot_service import Sitl

import mavlink_bridge  # noqa: F401
from mavlink_bridge.generated import ndido as mavlink
from mavlink_bridge.signing import enable_signing, load_key

pytestmark = pytest.mark.xdist_group("signing-attacks")
PARAM = "NDO_L_P"
PASSPHRASE = "ndido signing attacks\n"


@pytest.fixture(scope="module")
def signed(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Sitl, bytes]]:
    tmp = tmp_path_factory.mktemp("signed")
    (tmp / "key.txt").write_text(PASSPHRASE)
    key = load_key(tmp / "key.txt")
    rig = Sitl(tmp, "--signing-key-file", str(tmp / "key.txt"), key=key)
    yield rig, key
    rc, _ = rig.stop()
    assert rc == 0


def encoder(key: bytes | None, timestamp: int | None = None, link_id: int = 0) -> mavlink.MAVLink:
    """A sender with the GCS's identity: unsigned, or signing with `key` (from `timestamp`) on `link_id`."""
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    if key is not None:
        enable_signing(mav, key, link_id=link_id, initial_timestamp=timestamp)
    return mav


def param_set(mav: mavlink.MAVLink, value: float) -> bytes:
    return mav.param_set_encode(1, 1, PARAM.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32).pack(mav)


def set_mode_rates(mav: mavlink.MAVLink) -> bytes:
    msg = mav.command_long_encode(
        1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 1, 0, 0, 0, 0, 0
    )
    return msg.pack(mav)


def state(rig: Sitl) -> tuple[float, int]:
    """(the parameter's value, the mode), read by the keyed GCS."""
    gcs = rig.gcs
    gcs.drain(0.1)
    gcs.link.mav.param_request_read_send(1, 1, PARAM.encode(), -1)
    value = gcs.wait_for(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == PARAM, 5.0)
    beat = gcs.wait_for(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1, 5.0)
    assert value is not None and beat is not None
    return value.param_value, beat.custom_mode


def send_raw(rig: Sitl, *packets: bytes) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
        for packet in packets:
            raw.sendto(packet, rig.gcs.link.peer)


def rejected_count(rig: Sitl) -> int:
    status = rig.gcs.wait_for(lambda m: m.get_type() == "SYS_STATUS", 5.0)
    assert status is not None
    return status.errors_count1


ATTACKS: dict[str, Callable[[bytes], list[bytes]]] = {
    "unsigned": lambda key: [param_set(encoder(None), 7.0), set_mode_rates(encoder(None))],
    "wrong key": lambda key: [param_set(encoder(bytes(32)), 7.0), set_mode_rates(encoder(bytes(32)))],
    "forged timestamp": lambda key: [
        param_set(encoder(bytes(range(32)), timestamp=(1 << 48) - 1), 7.0),
        set_mode_rates(encoder(bytes(range(32)), timestamp=(1 << 48) - 1)),
    ],
}


@pytest.mark.parametrize("attack", list(ATTACKS))
def test_packets_without_the_key_change_nothing(signed: tuple[Sitl, bytes], attack: str) -> None:
    rig, key = signed
    before = state(rig)
    rejected = rejected_count(rig)
    send_raw(rig, *ATTACKS[attack](key))
    assert rig.gcs.wait_for(lambda m: m.get_type() == "PARAM_VALUE" and m.param_value == 7.0, 1.5) is None
    assert state(rig) == before
    assert rejected_count(rig) >= rejected + 2  # counted, in SYS_STATUS.errors_count1
    _keyed_gcs_still_commands(rig)


def test_a_replayed_signed_packet_changes_nothing(signed: tuple[Sitl, bytes]) -> None:
    rig, key = signed
    original = state(rig)[0]
    # A genuine keyed sender on a stream of its own (link 7): sharing the test GCS's stream (link 0) from a later
    # clock would make the GCS's own packets look old, which is the protocol working, not the attack.
    sender = encoder(key, link_id=7)
    genuine = param_set(sender, 6.0)
    send_raw(rig, genuine)
    echo = rig.gcs.wait_for(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == PARAM, 5.0)
    assert echo is not None and echo.param_value == pytest.approx(6.0)  # taken once
    send_raw(rig, param_set(sender, original))  # the owner sets it back (a later timestamp)
    assert state(rig)[0] == pytest.approx(original)
    send_raw(rig, genuine, genuine)  # the captured bytes again: an old timestamp on that stream
    assert rig.gcs.wait_for(lambda m: m.get_type() == "PARAM_VALUE" and m.param_value == 6.0, 1.5) is None
    assert state(rig)[0] == pytest.approx(original)
    _keyed_gcs_still_commands(rig)


def _keyed_gcs_still_commands(rig: Sitl) -> None:
    gcs = rig.gcs
    value = state(rig)[0]
    gcs.link.mav.param_set_send(1, 1, PARAM.encode(), 4.0, mavlink.MAV_PARAM_TYPE_REAL32)
    echo = gcs.wait_for(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == PARAM, 5.0)
    assert echo is not None and echo.param_value == pytest.approx(4.0)
    gcs.link.mav.param_set_send(1, 1, PARAM.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32)
    echo = gcs.wait_for(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == PARAM, 5.0)
    assert echo is not None and echo.param_value == pytest.approx(value)
