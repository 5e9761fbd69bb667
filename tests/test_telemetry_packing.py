"""The fast telemetry path (issue 25): FAST_STREAMS packed by struct byte for byte as pymavlink packs them, over a
real link signed and unsigned; the builder's values; and the tlog's batched records (one stamp, one write)."""

from __future__ import annotations

import math
import socket
import struct
from pathlib import Path
from typing import Any

import hypothesis.strategies as st
import pytest
from hypothesis import given, settings

import mavlink_bridge  # noqa: F401
from autopilot.vehicle.telemetry import FAST_STREAMS
from mavlink_bridge.generated import ndido as mavlink
from mavlink_bridge.link import Link
from mavlink_bridge.signing import SignatureVerifier, passphrase_to_key
from mavlink_bridge.struct_codec import Values
from mavlink_bridge.tlog import TlogRecorder
from tests.test_struct_codec import INT_RANGES

FAST_NAMES = sorted(FAST_STREAMS.by_name)
KEY = passphrase_to_key("telemetry packing test")


def _value(kind: str) -> st.SearchStrategy:
    if kind == "float":  # float32's values, its extremes, zeros (the MAVLink 2 cut) and the non-finite ones
        return st.one_of(st.just(0.0), st.floats(width=32), st.sampled_from([math.inf, -math.inf, math.nan]))
    lo, hi = INT_RANGES[kind]
    return st.one_of(st.just(0), st.integers(lo, hi))


def _fields(name: str) -> st.SearchStrategy:
    cls = FAST_STREAMS[name].cls
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    return st.tuples(
        *[
            st.lists(_value(kind), min_size=lengths[f], max_size=lengths[f]) if lengths[f] else _value(kind)
            for f, kind in zip(cls.fieldnames, cls.fieldtypes, strict=True)
        ]
    )


@pytest.mark.parametrize("name", FAST_NAMES)
@settings(max_examples=100, deadline=None)
@given(data=st.data())
def test_fast_stream_frames_are_pymavlinks_byte_for_byte(name: str, data: st.DataObject) -> None:
    fields = data.draw(_fields(name))
    seq, system, component = (data.draw(st.integers(0, 255)) for _ in range(3))
    layout = FAST_STREAMS[name]
    encoder = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
    encoder.seq = seq
    assert layout.pack(fields, seq, system, component) == Values(layout, fields).message().pack(encoder)


def _receiver() -> tuple[socket.socket, int]:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(5.0)
    return sock, sock.getsockname()[1]


def _sample_values() -> list[Values]:
    """One message of every fast stream, with field values that are not all zeros."""
    out = []
    for name in FAST_NAMES:
        cls = FAST_STREAMS[name].cls
        lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
        fields: list[Any] = []
        for i, (f, kind) in enumerate(zip(cls.fieldnames, cls.fieldtypes, strict=True)):
            v = 0.25 * (i + 1) if kind == "float" else i + 1
            fields.append([v] * lengths[f] if lengths[f] else v)
        out.append(Values(FAST_STREAMS[name], tuple(fields)))
    return out


def test_send_values_on_a_link_is_send_of_the_message_unsigned_and_signed() -> None:
    sock, port = _receiver()
    try:
        for key in (None, KEY):
            fast = Link.udpout("127.0.0.1", port, source_system=1, source_component=1, signing_key=key)
            slow = Link.udpout("127.0.0.1", port, source_system=1, source_component=1, signing_key=key)
            try:
                for values in _sample_values():
                    fast.send_values(values)
                    ours = sock.recv(4096)
                    slow.send(values.message())
                    theirs = sock.recv(4096)
                    if key is None:
                        assert ours == theirs, values.layout.name
                        continue
                    # Signed: the signature's timestamp differs; the frame is signed, verifies and says the same.
                    assert ours[2] & mavlink.MAVLINK_IFLAG_SIGNED
                    decoder = mavlink.MAVLink(None, 0, 0)
                    msg = decoder.parse_char(ours)
                    assert SignatureVerifier(KEY).check(msg).accepted
                    assert msg.get_payload() == decoder.parse_char(theirs).get_payload()
                assert fast.mav.seq == slow.mav.seq == len(FAST_NAMES)  # one sequence number per message
            finally:
                fast.close()
                slow.close()
    finally:
        sock.close()


def test_send_values_refuses_what_pymavlink_refuses_without_taking_a_sequence_number() -> None:
    sock, port = _receiver()
    link = Link.udpout("127.0.0.1", port, source_system=1, source_component=1)
    try:
        layout = FAST_STREAMS["ATTITUDE"]
        with pytest.raises(OverflowError):  # a finite float beyond float32: the service clamps it and resends
            link.send_values(Values(layout, (0, 1e39, 0.0, 0.0, 0.0, 0.0, 0.0)))
        with pytest.raises(struct.error):  # an integer out of its field's range
            link.send_values(Values(layout, (-1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)))
        assert link.mav.seq == 0
    finally:
        link.close()
        sock.close()


def test_record_many_stamps_a_batch_once_withholds_and_caps_per_record(tmp_path: Path) -> None:
    enc = mavlink.MAVLink(None, 1, 1)
    packets = [mavlink.MAVLink_heartbeat_message(1, 8, 0, 0, 0, 3).pack(enc) for _ in range(3)]
    setup = mavlink.MAVLink_setup_signing_message(1, 1, bytes(32), 0).pack(enc)
    stamps = iter([100, 200])
    path = tmp_path / "a.tlog"
    with TlogRecorder(path, clock_us=lambda: next(stamps)) as rec:
        assert rec.record_many([packets[0], setup, packets[1]]) == 2
        assert rec.record_many([packets[2]]) == 1
        assert rec.skipped_setup_signing == 1
    data = path.read_bytes()
    expected = b"".join(struct.pack(">Q", t) + p for t, p in ((100, packets[0]), (100, packets[1]), (200, packets[2])))
    assert data == expected
    # The cap inside a batch: the whole records before it stay, the rest of the batch is counted dropped.
    record_len = 8 + len(packets[0])
    capped = tmp_path / "b.tlog"
    reasons: list[str] = []
    with TlogRecorder(capped, clock_us=lambda: 1, max_bytes=2 * record_len, on_stop=reasons.append) as rec:
        assert rec.record_many(packets) == 2
        assert rec.dropped == 1 and rec.records == 2 and len(reasons) == 1
        assert rec.record_many(packets) == 0
        assert rec.dropped == 4
    assert len(capped.read_bytes()) == 2 * record_len


def test_the_builders_values_are_whole_messages_that_pymavlink_packs_the_same() -> None:
    """Every fast stream's values, as the vehicle builds them, name every field of the message (extensions too:
    a short tuple packs nothing) and pack to pymavlink's frame of the same message."""
    from autopilot.vehicle import telemetry as tm
    from autopilot.vehicle.airframe_config import AirframeConfig
    from autopilot.vehicle.flight_computer import FlightComputer

    config = AirframeConfig.load("full-scale")
    computer = FlightComputer(config, config.trim(config.default), "ndi-do", True, lambda s, t: None, lambda o, n: None)
    builder = tm.TelemetryBuilder(computer, tm.PeriodClock(time_us=123_456_789), lambda: tm.LinkStatus())
    for msg_id, (layout, _) in builder.fields.items():
        values = builder.prepare(msg_id)
        assert isinstance(values, Values) and values.layout is layout
        assert len(values.fields) == len(layout.cls.fieldnames), layout.name
        encoder = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        assert layout.pack(values.fields, 0, 1, 1) == builder.build(msg_id).pack(encoder), layout.name
    assert set(builder.fields) == set(FAST_STREAMS.layouts)


def test_a_fast_stream_beyond_float32_is_sent_clamped_not_lost() -> None:
    """The service's send of Values: pack's OverflowError (a finite float beyond float32) costs nothing but the
    clamp, as it did with the message objects (clamp_float32_fields on the message the values make)."""
    from types import SimpleNamespace

    from autopilot.vehicle.service import AutopilotService
    from autopilot.vehicle.telemetry import FLOAT32_MAX

    sock, port = _receiver()
    link = Link.udpout("127.0.0.1", port, source_system=1, source_component=1)
    try:
        peer = SimpleNamespace(link=link, content_errors=0)
        values = Values(
            FAST_STREAMS["NDIDO_OBSERVER"], (5, [1e39, -1e300, math.nan], [0.0] * 3, [math.inf] * 3, 0, 1, 0)
        )
        AutopilotService._send_on(SimpleNamespace(), peer, values)  # type: ignore[arg-type]
        msg = mavlink.MAVLink(None, 0, 0).parse_char(sock.recv(4096))
        assert msg.get_type() == "NDIDO_OBSERVER" and msg.time_usec == 5 and peer.content_errors == 0
        assert msg.d_hat[:2] == [pytest.approx(FLOAT32_MAX, rel=1e-7), pytest.approx(-FLOAT32_MAX, rel=1e-7)]
        assert math.isnan(msg.d_hat[2]) and msg.x_c == [math.inf] * 3
    finally:
        link.close()
        sock.close()
