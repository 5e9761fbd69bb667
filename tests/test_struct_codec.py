"""The plant link's struct codec against pymavlink, byte for byte, both ways; and its stream framing on bad input.

Frames are compared whole: header (sequence number, ids), payload with MAVLink 2's zero truncation, CRC with
CRC_EXTRA. Values are drawn by hypothesis over each field's type (floats that float32 holds, integers over
their range, zeros often so that the truncation of trailing fields is exercised).
"""

from __future__ import annotations

import math
import random
import socket
import struct
import time
from typing import Any

import hypothesis.strategies as st
import pytest
from hypothesis import given, settings

import mavlink_bridge  # noqa: F401
from mavlink_bridge.generated import ndido as mavlink
from mavlink_bridge.link import Link
from mavlink_bridge.struct_codec import PLANT_CODEC, PLANT_LINK_MESSAGES, Codec, FrameParser

INT_RANGES = {
    "uint8_t": (0, 2**8 - 1),
    "int8_t": (-(2**7), 2**7 - 1),
    "uint16_t": (0, 2**16 - 1),
    "int16_t": (-(2**15), 2**15 - 1),
    "uint32_t": (0, 2**32 - 1),
    "int32_t": (-(2**31), 2**31 - 1),
    "uint64_t": (0, 2**64 - 1),
    "int64_t": (-(2**63), 2**63 - 1),
}


def _value(kind: str) -> st.SearchStrategy:
    if kind == "float":
        return st.one_of(st.just(0.0), st.floats(width=32, allow_nan=False), st.just(math.inf))
    lo, hi = INT_RANGES[kind]
    return st.one_of(st.just(0), st.integers(lo, hi))


def _fields(name: str) -> st.SearchStrategy:
    """Constructor-ordered field values of message `name` (arrays as lists)."""
    cls = PLANT_CODEC[name].cls
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    parts = [
        st.lists(_value(kind), min_size=lengths[f], max_size=lengths[f]) if lengths[f] else _value(kind)
        for f, kind in zip(cls.fieldnames, cls.fieldtypes, strict=True)
    ]
    return st.tuples(*parts)


def _same(ours: Any, theirs: Any) -> bool:
    """Field by field, arrays compared as lists (records hold tuples, pymavlink lists); NaN equals NaN."""
    for name in theirs.fieldnames:
        a, b = getattr(ours, name), getattr(theirs, name)
        a, b = (list(a), list(b)) if isinstance(b, list) else ([a], [b])
        if not all(x == y or (x != x and y != y) for x, y in zip(a, b, strict=True)):
            return False
    return True


@pytest.mark.parametrize("name", PLANT_LINK_MESSAGES)
@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_frames_are_pymavlinks_byte_for_byte_both_ways(name: str, data: st.DataObject) -> None:
    fields = data.draw(_fields(name))
    seq = data.draw(st.integers(0, 255))
    system, component = data.draw(st.integers(0, 255)), data.draw(st.integers(0, 255))
    layout = PLANT_CODEC[name]
    encoder = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
    encoder.seq = seq
    theirs = layout.cls(*fields).pack(encoder)
    ours = layout.pack(fields, seq, system, component)
    assert ours == theirs
    # Decoding: our parser on pymavlink's frame, pymavlink's on ours (the same bytes, so one check covers both
    # directions of the wire; the values are compared to what pymavlink decodes).
    (record,) = FrameParser(PLANT_CODEC).parse(theirs)
    decoded = mavlink.MAVLink(None).decode(bytearray(ours))
    assert record.get_type() == name and record.get_msgId() == layout.msg_id
    assert (record.get_srcSystem(), record.get_srcComponent(), record.get_seq()) == (system, component, seq)
    assert record.get_msgbuf() == theirs
    assert _same(record, decoded)


def test_trailing_zero_fields_are_cut_as_mavlink2_requires_and_restored_on_decoding() -> None:
    layout = PLANT_CODEC["HIL_SENSOR"]
    fields = (123, 1.0, *([0.0] * 12), 0, 0)  # everything after xacc zero, HIL_SENSOR's `id` extension too
    frame = layout.pack(fields, 0, 1, 200)
    assert frame[1] == 12  # time_usec (8 bytes) and xacc (4): the rest was zeros
    assert layout.pack((0, *([0.0] * 13), 0, 0), 0, 1, 200)[1] == 1  # an all-zero payload keeps one byte
    (record,) = FrameParser(PLANT_CODEC).parse(frame)
    assert record.time_usec == 123 and record.xacc == 1.0 and record.fields_updated == 0 and record.id == 0
    # A longer payload than we know (a newer sender's extension fields) is decoded up to our fields.
    long_frame = _reframe(layout, frame[10:-2].ljust(layout.struct.size, b"\0") + b"\x07\x07")
    (record,) = FrameParser(PLANT_CODEC).parse(long_frame)
    assert record.time_usec == 123


def _reframe(layout: Any, payload: bytes, seq: int = 0) -> bytes:
    """A frame around an arbitrary payload, its CRC right."""
    body = struct.pack("<BBBBBBHB", len(payload), 0, 0, seq, 1, 200, layout.msg_id & 0xFFFF, layout.msg_id >> 16)
    body += payload
    crc = mavlink.x25crc(body)
    crc.accumulate(bytes([layout.crc_extra]))
    return b"\xfd" + body + struct.pack("<H", crc.crc)


def test_sequence_numbers_count_with_pymavlinks_on_one_link_and_wrap() -> None:
    """send_fields and send share the link's counter: a receiver's loss detection sees no gap."""
    server = Link.tcpin(0, source_system=1, source_component=200)
    client = Link.tcp("127.0.0.1", server.local_address[1], source_system=1, source_component=1, codec=PLANT_CODEC)
    try:
        assert server.accept(2.0)
        client.mav.seq = 250
        layout = PLANT_CODEC["HIL_ACTUATOR_CONTROLS"]
        for i in range(10):
            if i % 3 == 2:
                client.send(mavlink.MAVLink_command_ack_message(0, 0, 0, 0, 1, 200))
            else:
                client.send_fields(layout, (i, [0.5] * 16, 129, 0))
        got: list[Any] = []
        end = time.monotonic() + 2.0
        while len(got) < 10 and time.monotonic() < end:
            got += server.poll(0.05)
        assert [m.get_seq() for m in got] == [250, 251, 252, 253, 254, 255, 0, 1, 2, 3]
        assert [m.get_type() for m in got].count("COMMAND_ACK") == 3
    finally:
        client.close()
        server.close()


def test_a_stream_cut_anywhere_parses_the_same() -> None:
    """TCP hands over any cut of the stream: every split point gives the same messages, in order."""
    rng = random.Random(1)
    frames = [
        PLANT_CODEC["NDIDO_VANE_ANGLES"].pack((1, 0.1, 0.2), 0, 1, 200),
        mavlink.MAVLink_command_ack_message(246, 0, 0, 0, 1, 1).pack(mavlink.MAVLink(None, 1, 200)),
        PLANT_CODEC["HIL_SENSOR"].pack((1, *[rng.random() for _ in range(13)], 0x1FFF, 0), 1, 1, 200),
    ]
    stream = b"".join(frames)
    whole = [m.get_type() for m in FrameParser(PLANT_CODEC).parse(stream)]
    assert whole == ["NDIDO_VANE_ANGLES", "COMMAND_ACK", "HIL_SENSOR"]
    for cut in range(1, len(stream)):
        parser = FrameParser(PLANT_CODEC)
        first = parser.parse(stream[:cut])
        assert parser.buf_len() == cut - sum(len(f) for f in frames[: len(first)])
        assert [m.get_type() for m in first + parser.parse(stream[cut:])] == whole
        assert parser.buf_len() == 0


def test_bad_bytes_are_counted_and_the_good_frames_around_them_survive() -> None:
    layout = PLANT_CODEC["HIL_SENSOR"]
    good = [layout.pack((t, *([0.5] * 13), 0x1FFF, 0), t, 1, 200) for t in range(4)]
    bad_crc = bytearray(good[1])
    bad_crc[20] ^= 0x01
    long_claim = bytearray(good[2])
    long_claim[1] = 200  # a corrupt length: the frame would swallow the next one whole
    stream = b"junk" + good[0] + bytes(bad_crc) + bytes(long_claim) + good[3] + b"\x00" * 300
    messages = FrameParser(PLANT_CODEC).parse(stream)
    kinds = [m.get_type() for m in messages]
    assert [m.time_usec for m in messages if m.get_type() == "HIL_SENSOR"] == [0, 3]
    assert kinds[0] == "BAD_DATA" and kinds.count("BAD_DATA") >= 3  # the junk, the bad CRC, the bad length
    assert isinstance(messages[0], mavlink.MAVLink_bad_data)


def test_other_messages_mavlink1_signed_and_unknown_frames_go_through_pymavlink() -> None:
    encoder = mavlink.MAVLink(None, 1, 200)
    ack = mavlink.MAVLink_command_ack_message(246, 0, 0, 0, 1, 1)
    v1 = mavlink.MAVLink_heartbeat_message(1, 8, 0, 0, 4, 3).pack(encoder, force_mavlink1=True)
    signer = mavlink.MAVLink(None, 1, 200)
    signer.signing.secret_key, signer.signing.sign_outgoing, signer.signing.link_id = bytes(32), True, 0
    signed = PLANT_CODEC["NDIDO_VANE_ANGLES"].cls(5, 0.1, 0.2).pack(signer)
    # An id the dialect lacks, claiming 200 bytes: counted, and it costs one byte, not the frame after it.
    unknown = b"\xfd\xc8\x00\x00\x00\x01\xc8\x99\x99\x00"
    vane = PLANT_CODEC["NDIDO_VANE_ANGLES"].pack((9, 0.1, 0.2), 1, 1, 200)
    stream = ack.pack(encoder) + v1 + signed + unknown + vane + bytes(200)
    kinds = [m.get_type() for m in FrameParser(PLANT_CODEC).parse(stream)]
    messages = [m for m in FrameParser(PLANT_CODEC).parse(stream) if m.get_type() != "BAD_DATA"]
    assert [m.get_type() for m in messages] == [
        "COMMAND_ACK",
        "HEARTBEAT",
        "NDIDO_VANE_ANGLES",
        "UNKNOWN_39321",
        "NDIDO_VANE_ANGLES",
    ]
    assert kinds.count("BAD_DATA") >= 1  # the unknown frame's other bytes, and the zeros
    assert isinstance(messages[0], mavlink.MAVLink_command_ack_message) and messages[0].command == 246
    assert messages[2].time_usec == 5  # a signed frame: pymavlink's decode (the signature is the verifier's job)
    assert messages[4].time_usec == 9


def test_a_link_with_the_codec_counts_a_bad_crc_and_drops_it_as_before(tmp_path: Any) -> None:
    server = Link.tcpin(0, source_system=1, source_component=1, codec=PLANT_CODEC)
    raw = socket.create_connection(server.local_address)
    try:
        assert server.accept(2.0)
        layout = PLANT_CODEC["HIL_SENSOR"]
        bad = bytearray(layout.pack((1, *([0.5] * 13), 0x1FFF, 0), 0, 1, 200))
        bad[-1] ^= 0xFF
        raw.sendall(bytes(bad) + layout.pack((2, *([0.5] * 13), 0x1FFF, 0), 1, 1, 200))
        got: list[Any] = []
        end = time.monotonic() + 2.0
        while not got and time.monotonic() < end:
            got += server.poll(0.05)
        assert [m.time_usec for m in got] == [2] and server.stats.bad_data >= 1
    finally:
        raw.close()
        server.close()


def test_a_codec_refuses_field_names_its_records_need() -> None:
    class Clashing:  # a message with a field called `seq`
        msgname, id, crc_extra = "X", 1, 0
        fieldnames = ordered_fieldnames = ("seq",)
        array_lengths, unpacker = (0,), struct.Struct("<B")

    from mavlink_bridge.struct_codec import Layout

    with pytest.raises(ValueError, match="clash"):
        Layout(Clashing)
    assert set(Codec(["HIL_SENSOR"]).layouts) == {mavlink.MAVLINK_MSG_ID_HIL_SENSOR}
