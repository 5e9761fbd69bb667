"""The plant link's codec: MAVLink 2 frames of its few messages packed and parsed with precompiled structs.

pymavlink builds a message object per packet and parses a stream one call per message; for the four messages
the plant link carries every 10 ms of sim time that was about half of the autopilot's CPU time in lockstep
(issue 14). Here each of them has a `Layout` taken from the generated dialect class, so nothing is written
twice: its `struct.Struct` (the fields in wire order: sorted by type size, extensions last), CRC_EXTRA, id and
field names. A frame is the MAVLink 2 spec's (https://mavlink.io/en/guide/serialization.html):

    0xFD, len, incompat_flags, compat_flags, seq, sysid, compid, msgid (3 bytes, LE), payload, CRC (LE)

with the payload's trailing zero bytes cut (at least one kept) and the CRC the X.25 CRC-16/MCRF4XX of
everything after the 0xFD, then CRC_EXTRA. `tests/test_struct_codec.py` checks it byte for byte against
pymavlink both ways: the frames, the cut, the sequence numbers, and the values decoded.

Decoded messages are `Layout.record` tuples: the fields by name in the generated constructor's order (arrays as
tuples), then src_system, src_component, seq and the frame itself, with pymavlink's get_type(), get_msgId(),
get_srcSystem(), get_srcComponent(), get_seq() and get_msgbuf(). `FrameParser` frames a byte stream: the plant
link's messages by struct, every other message of the dialect through pymavlink's own decode once the frame and
its CRC have checked out, and bad bytes as counted `MAVLink_bad_data` (a frame whose CRC fails, or whose id the
dialect does not have, costs one byte and parsing resumes at the next start marker, so a corrupt length cannot
swallow the good frames after it).

This is for the plant link only, which is loopback TCP between our own processes and unsigned. The GCS link
keeps pymavlink's parser, whose handling of arbitrary input has far more users behind it.
"""

from __future__ import annotations

import collections
import re
import struct
from collections.abc import Callable, Iterable, Sequence
from typing import Any, NamedTuple

from mavlink_bridge.generated import ndido as mavlink

STX_V2 = mavlink.PROTOCOL_MARKER_V2
STX_V1 = mavlink.PROTOCOL_MARKER_V1
HEADER_LEN_V2 = 10  # STX, len, incompat, compat, seq, sysid, compid, msgid[3]
HEADER_LEN_V1 = 6  # STX, len, seq, sysid, compid, msgid
CRC_LEN = 2
SIGNATURE_LEN = mavlink.MAVLINK_SIGNATURE_BLOCK_LEN
IFLAG_SIGNED = mavlink.MAVLINK_IFLAG_SIGNED
PLANT_LINK_MESSAGES = ("NDIDO_VANE_ANGLES", "HIL_STATE_QUATERNION", "HIL_SENSOR", "HIL_ACTUATOR_CONTROLS")
RECORD_TRAILER = ("src_system", "src_component", "seq", "frame")  # after the message's own fields

_V2_HEADER = struct.Struct("<BBBBBBBHB")  # STX, len, incompat, compat, seq, sysid, compid, msgid low 16, high 8
_HEADER_AFTER_STX = struct.Struct("<BBBBBBHB")  # len, incompat, compat, seq, sysid, compid, msgid low 16, high 8
_CRC = struct.Struct("<H")
_STX_V2_BYTE = bytes([STX_V2])
_START_MARKER = re.compile(b"[\xfd\xfe]")
_new_tuple = tuple.__new__


def _crc16(data: bytes) -> int:
    """CRC-16/MCRF4XX (MAVLink's X.25 CRC) of data: fastcrc's (pymavlink's own dependency) or pymavlink's."""
    if mavlink.mcrf4xx is not None:
        return mavlink.mcrf4xx(data, 0xFFFF)
    return mavlink.x25crc(data).crc


class _RecordBase(tuple):
    """pymavlink's message accessors over a record tuple (subclasses add the fields by name)."""

    __slots__ = ()
    msgname = ""
    msg_id = -1

    def get_type(self) -> str:
        return self.msgname

    def get_msgId(self) -> int:  # noqa: N802 - pymavlink's name
        return self.msg_id

    def get_srcSystem(self) -> int:  # noqa: N802
        return self[-4]

    def get_srcComponent(self) -> int:  # noqa: N802
        return self[-3]

    def get_seq(self) -> int:
        return self[-2]

    def get_msgbuf(self) -> bytes:
        return self[-1]


def _record_class(cls: Any) -> type:
    names = list(cls.fieldnames)
    clash = set(names) & set(RECORD_TRAILER)
    if clash:
        raise ValueError(f"{cls.msgname}: field names {sorted(clash)} clash with the record's trailer")
    fields = collections.namedtuple(f"{cls.msgname.title().replace('_', '')}Fields", [*names, *RECORD_TRAILER])
    namespace = {"__slots__": (), "msgname": cls.msgname, "msg_id": cls.id}
    return type(fields.__name__.removesuffix("Fields"), (_RecordBase, fields), namespace)


def _arranger(wire: list[tuple[int, bool]]) -> Callable[[Sequence[Any]], tuple[Any, ...]]:
    """A function of the constructor-ordered fields returning the wire-ordered values, arrays spread out, for
    wire = [(constructor index, is an array), ...] in wire order. Compiled from its source (as namedtuple builds
    its methods): for HIL_STATE_QUATERNION ``lambda f: (f[0], *f[1], f[2], ...)``, a third of a loop's cost."""
    items = ", ".join(f"*f[{i}]" if is_array else f"f[{i}]" for i, is_array in wire)
    return eval(f"lambda f: ({items},)", {})  # the source is built here from integers only


def _gatherer(spans: list[tuple[int, int | None]]) -> Callable[[Sequence[Any]], tuple[Any, ...]]:
    """_arranger's inverse: a function of the wire-ordered flat values returning the constructor-ordered fields,
    arrays as tuples, for spans = [(start, end or None for a scalar), ...] per constructor field. Compiled from its
    source as _arranger is (``lambda f: (f[0], f[1:5], f[5], ...)``): a per-field loop was a third of a parse."""
    items = ", ".join(f"f[{start}]" if end is None else f"f[{start}:{end}]" for start, end in spans)
    return eval(f"lambda f: ({items},)", {})  # the source is built here from integers only


class Layout:
    """One message's wire layout (from the generated class `cls`): pack its frame, unpack its payload."""

    def __init__(self, cls: Any) -> None:
        self.cls = cls
        self.name: str = cls.msgname
        self.msg_id: int = cls.id
        self.crc_extra: int = cls.crc_extra
        self.struct: struct.Struct = cls.unpacker
        self.record = _record_class(cls)
        self._size = cls.unpacker.size
        self._unpack_from = cls.unpacker.unpack_from
        self._padding = bytes(self._size)
        self.crc_extra_byte = bytes([cls.crc_extra])
        self._id_low, self._id_high = cls.id & 0xFFFF, cls.id >> 16
        # Wire order -> constructor order: ordered_fieldnames are the wire's, fieldnames the constructor's.
        lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
        spans, start = {}, 0
        for name in cls.ordered_fieldnames:
            n = lengths[name]
            spans[name] = (start, start + n if n else None)
            start += max(n, 1)
        self._spans = [spans[name] for name in cls.fieldnames]  # per constructor field: (start, end or None)
        self._from_wire = _gatherer(self._spans)
        # The common case needs no rearranging: scalars only, constructor order = wire order.
        self._flat = all(n == 0 for n in cls.array_lengths) and list(cls.fieldnames) == list(cls.ordered_fieldnames)
        self._to_wire = _arranger(
            [(list(cls.fieldnames).index(name), lengths[name] > 0) for name in cls.ordered_fieldnames]
        )

    def array_length(self, field: str) -> int:
        """How many elements array field `field` has (0: not an array)."""
        return self.cls.array_lengths[self.cls.ordered_fieldnames.index(field)]

    def wire_values(self, fields: Sequence[Any]) -> Sequence[Any]:
        """The values in wire order, arrays spread out, from the constructor's order (arrays as sequences)."""
        return fields if self._flat else self._to_wire(fields)

    def pack(self, fields: Sequence[Any], seq: int, system: int, component: int) -> bytes:
        """The unsigned MAVLink 2 frame of a message with these field values (constructor order, as
        ``cls(*fields)`` takes them). struct raises as pymavlink would on a value out of its field's range."""
        payload = self.struct.pack(*self.wire_values(fields)).rstrip(b"\0") or b"\0"
        body = _HEADER_AFTER_STX.pack(len(payload), 0, 0, seq, system, component, self._id_low, self._id_high) + payload
        return _STX_V2_BYTE + body + _CRC.pack(_crc16(body + self.crc_extra_byte))

    def unpack(self, payload: bytes) -> tuple[Any, ...]:
        """The field values of a payload (cut trailing zeros restored; bytes beyond the struct ignored, as
        pymavlink does with a newer sender's extensions), in the constructor's order, arrays as tuples."""
        short = self._size - len(payload)
        flat = self._unpack_from(payload + self._padding[:short] if short > 0 else payload)
        return flat if self._flat else self._from_wire(flat)

    def decode(self, payload: bytes, system: int, component: int, seq: int, frame: bytes) -> Any:
        """A record of the message of a checked frame."""
        return _new_tuple(self.record, (*self.unpack(payload), system, component, seq, frame))


class Values(NamedTuple):
    """A message as its layout and field values (in the generated constructor's order): what Link.send_values
    packs with the layout's struct, without a pymavlink message object; message() builds that object."""

    layout: Layout
    fields: tuple[Any, ...]

    def message(self) -> Any:
        return self.layout.cls(*self.fields)

    def get_type(self) -> str:
        return self.layout.name


class Codec:
    """The layouts of a set of messages, by id."""

    def __init__(self, names: Iterable[str]) -> None:
        self.layouts: dict[int, Layout] = {}
        self.by_name: dict[str, Layout] = {}
        for name in names:
            layout = Layout(mavlink.mavlink_map[getattr(mavlink, f"MAVLINK_MSG_ID_{name}")])
            self.layouts[layout.msg_id] = layout
            self.by_name[name] = layout

    def __getitem__(self, name: str) -> Layout:
        return self.by_name[name]


PLANT_CODEC = Codec(PLANT_LINK_MESSAGES)


class FrameParser:
    """Frames a MAVLink byte stream: `parse(data)` returns every message completed by data, in order; an
    incomplete frame at the end waits for the next call (`buf_len()` bytes)."""

    def __init__(self, codec: Codec) -> None:
        self.codec = codec
        self._rest = b""
        self._decoder = mavlink.MAVLink(None, 0, 0)  # keyless: it only decodes frames checked here

    def buf_len(self) -> int:
        return len(self._rest)

    def parse(self, data: bytes) -> list[Any]:
        buf = self._rest + data if self._rest else data
        out: list[Any] = []
        layouts = self.codec.layouts
        i, n = 0, len(buf)
        while i < n:
            # The fast path: an unsigned MAVLink 2 frame of one of the codec's messages, whole in buf.
            if buf[i] == STX_V2 and n - i >= HEADER_LEN_V2:
                _, length, incompat, _, seq, system, component, id_low, id_high = _V2_HEADER.unpack_from(buf, i)
                crc_end = i + HEADER_LEN_V2 + length
                layout = layouts.get(id_low | id_high << 16)
                if (
                    layout is not None
                    and not incompat & IFLAG_SIGNED
                    and crc_end + CRC_LEN <= n
                    and _crc16(buf[i + 1 : crc_end] + layout.crc_extra_byte) == _CRC.unpack_from(buf, crc_end)[0]
                ):
                    end = crc_end + CRC_LEN
                    out.append(layout.decode(buf[i + HEADER_LEN_V2 : crc_end], system, component, seq, buf[i:end]))
                    i = end
                    continue
            i = self._other(buf, i, n, out)
            if i < 0:  # an incomplete frame: wait for the rest
                i = -i - 1
                break
        self._rest = buf[i:]
        return out

    def _other(self, buf: bytes, i: int, n: int, out: list[Any]) -> int:
        """Anything but the fast path at buf[i]: appends what it found to out and returns where to go on, or
        -(i + 1) when the frame at i is not complete yet."""
        stx = buf[i]
        if stx != STX_V2 and stx != STX_V1:
            found = _START_MARKER.search(buf, i)
            j = found.start() if found is not None else n
            out.append(mavlink.MAVLink_bad_data(buf[i:j], "bad prefix"))
            return j
        if n - i < HEADER_LEN_V1:
            return -(i + 1)
        if stx == STX_V2:
            if n - i < HEADER_LEN_V2:
                return -(i + 1)
            header_len, signed = HEADER_LEN_V2, buf[i + 2] & IFLAG_SIGNED
            msg_id = buf[i + 7] | buf[i + 8] << 8 | buf[i + 9] << 16
        else:
            header_len, signed, msg_id = HEADER_LEN_V1, 0, buf[i + 5]
        crc_end = i + header_len + buf[i + 1]
        end = crc_end + CRC_LEN + (SIGNATURE_LEN if signed else 0)
        if end > n:
            return -(i + 1)
        msg = self._checked(buf, i, crc_end, end, msg_id)
        out.append(msg)
        # After a bad CRC or an id outside the dialect (on the plant link only corruption makes one), resynchronise
        # at the next start marker: the length byte may be the corrupt one, and the frames after it good.
        return i + 1 if isinstance(msg, (mavlink.MAVLink_bad_data, mavlink.MAVLink_unknown)) else end

    def _checked(self, buf: bytes, i: int, crc_end: int, end: int, msg_id: int) -> Any:
        """The message of the complete frame buf[i:end] (pymavlink's decode once the CRC is right), or
        MAVLink_bad_data / MAVLink_unknown."""
        layout = self.codec.layouts.get(msg_id)
        if layout is not None:
            cls = layout.cls
        elif msg_id in mavlink.mavlink_map:
            cls = mavlink.mavlink_map[msg_id]
        else:
            return mavlink.MAVLink_unknown(msg_id, bytearray(buf[i:end]))  # no CRC_EXTRA to check it with
        if _crc16(buf[i + 1 : crc_end] + bytes([cls.crc_extra])) != _CRC.unpack_from(buf, crc_end)[0]:
            return mavlink.MAVLink_bad_data(buf[i:end], f"invalid MAVLink CRC in msgID {msg_id}")
        try:
            return self._decoder.decode(bytearray(buf[i:end]))
        except mavlink.MAVError as exc:
            return mavlink.MAVLink_bad_data(buf[i:end], str(exc))
