"""Telemetry log (.tlog) recording, the format QGroundControl, MAVProxy and mavlogdump read.

A .tlog is a plain concatenation of records: an 8-byte big-endian unsigned timestamp in
microseconds since the Unix epoch, then one raw MAVLink packet. There is no header and no
direction marker; both directions go into the same file in the order they happened.

What we change on the way in:
- SETUP_SIGNING is never written: it carries the secret key in clear.
- Signatures are stripped. A log with signatures is replay material (each packet is a valid signed
  packet for its stream), and its signed bytes are of no use to a reader. Removing the 13-byte block
  alone would leave the "signed" incompat flag set, and the flag is covered by the CRC, so we clear
  the flag and recompute the CRC with the message's CRC_EXTRA. A signed packet whose message ID is
  not in our dialect has no known CRC_EXTRA and is skipped (counted in `skipped_unknown_signed`).
Stamps: a Link records a sent batch (one write on the wire) and each read's messages with `record_many`, one
clock read and one stamp for all of them, in one write to the file's buffer: they happened at the same instant as
far as the log can tell, and a record costs a few operations instead of a clock read, a pack and a write each.
Flushing: a Link flushes once per received batch (one poll's drain) and once per sent batch; a recorder
made with `max_flush_delay_s` (the SITL's, at thousands of packets a second) flushes at most that often.
A process killed mid-write leaves a truncated last record, which readers stop at; nothing before it is lost
beyond the unflushed tail (one batch, or at most `max_flush_delay_s` of traffic).

Size cap and a full disk: a recorder made with `max_bytes` writes whole records up to that size and then stops
(the record that would cross the cap is not written); an OSError while writing or flushing (ENOSPC: the disk is
full, EIO, EDQUOT) stops it too. Either way the recorder says why once, through `on_stop` (a warning for the
process's log), keeps the reason in `stopped`, drops what comes after (counted in `dropped`) and never raises:
the recording ends, the link and the flight go on.
"""

from __future__ import annotations

import math
import struct
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from types import TracebackType
from typing import BinaryIO

from mavlink_bridge.generated import ndido as mavlink
from mavlink_bridge.signing import IFLAG_SIGNED, SIGNATURE_BLOCK_LEN

# The SITL processes' flush delay: at thousands of packets a second a flush per batch was a system call per
# period; every 50 ms keeps a follower (a tail of the file) within a few dozen writes a second.
SITL_FLUSH_DELAY_S = 0.05

_V2_HEADER_LEN = 10
_V1_MSGID_OFFSET = 5
_STAMP = struct.Struct(">Q")  # a record's timestamp: microseconds since the epoch, big-endian
_SETUP_SIGNING = mavlink.MAVLINK_MSG_ID_SETUP_SIGNING


def _unix_us() -> int:
    return time.time_ns() // 1000


def _warn(text: str) -> None:
    print(f"warning: {text}", file=sys.stderr, flush=True)


def packet_msgid(packet: bytes) -> int | None:
    """Message ID of a raw MAVLink 1 or 2 packet, or None if it is not one."""
    if len(packet) >= _V2_HEADER_LEN and packet[0] == mavlink.PROTOCOL_MARKER_V2:
        return packet[7] | (packet[8] << 8) | (packet[9] << 16)
    if len(packet) >= 6 and packet[0] == mavlink.PROTOCOL_MARKER_V1:
        return packet[_V1_MSGID_OFFSET]
    return None


def strip_signature(packet: bytes) -> bytes | None:
    """The packet without its signature block, flag cleared and CRC redone; unchanged if unsigned.

    None when it is signed but its message ID is unknown to the dialect (CRC_EXTRA unknown).
    """
    if len(packet) < _V2_HEADER_LEN or packet[0] != mavlink.PROTOCOL_MARKER_V2 or not packet[2] & IFLAG_SIGNED:
        return bytes(packet)
    msgid = packet_msgid(packet)
    msgtype = mavlink.mavlink_map.get(msgid)
    if msgtype is None:
        return None
    body = bytearray(packet[: -(SIGNATURE_BLOCK_LEN + 2)])  # header + payload, without CRC and signature
    body[2] &= ~IFLAG_SIGNED & 0xFF
    crc = mavlink.x25crc(body[1:])
    crc.accumulate(struct.pack("B", msgtype.crc_extra))
    return bytes(body) + struct.pack("<H", crc.crc)


class TlogRecorder:
    """Append packets, either direction, to a .tlog file; use as a context manager or close()."""

    def __init__(
        self,
        path: str | Path,
        clock_us: Callable[[], int] = _unix_us,
        append: bool = False,
        max_flush_delay_s: float = 0.0,
        max_bytes: int | None = None,
        on_stop: Callable[[str], None] = _warn,
    ) -> None:
        """max_flush_delay_s > 0: a flush that comes sooner than that after the previous one is put off to the
        next record or flush after it (or close). A SITL at thousands of packets per second then writes the
        file a few dozen times a second rather than per packet, and a follower sees every record whole,
        at most that late while traffic flows. 0 (the default) flushes every time.

        max_bytes: the file's size cap (None: none); on_stop(reason) is called once when the recording stops
        early, at the cap or on a write error (default: a warning on stderr)."""
        self.path = Path(path)
        self._clock_us = clock_us
        self._max_flush_delay_s = max_flush_delay_s
        self._last_flush = -math.inf
        self._file: BinaryIO | None = open(self.path, "ab" if append else "wb")  # noqa: SIM115 - closed in close()
        self.max_bytes = max_bytes
        self._on_stop = on_stop
        self.bytes_written = self._file.tell()  # appending: what is there counts toward the cap
        self.records = 0
        self.dropped = 0  # records not written because the recording had stopped
        self.stopped: str | None = None  # why the recording stopped early (the cap, a full disk), None while it runs
        self.skipped_setup_signing = 0
        self.skipped_unknown_signed = 0

    def record(self, packet: bytes, timestamp_us: int | None = None, *, flush: bool = True) -> bool:
        """Write one raw packet (as sent or as received). Returns False if it was withheld.

        flush=False leaves it buffered until flush() (a link recording a batch of packets flushes once
        per batch: one write per tick instead of one per packet, and still only whole records)."""
        written = self.record_many((packet,), timestamp_us)
        if flush:
            self.flush()
        return written == 1

    def record_many(self, packets: Sequence[bytes], timestamp_us: int | None = None) -> int:
        """Write packets that went (or came) together, all stamped with one time (one clock read, one pack) in one
        write to the file's buffer; not flushed (see flush()). Each is withheld, stripped and capped as record()
        does it. Returns how many were written.

        One stamp for a batch: its packets left in one write (or came in one read), so they happened at the
        same instant as far as the log's microseconds can tell; the cost per packet is then a few operations,
        which at the SITL's thousands of packets a second was a fifth of the lockstep plant's CPU time."""
        if self.stopped is not None:
            self.dropped += len(packets)
            return 0
        if self._file is None:
            raise ValueError(f"{self.path}: recorder is closed")
        stamp = _STAMP.pack(self._clock_us() if timestamp_us is None else timestamp_us)
        parts: list[bytes] = []
        size = 0
        for index, packet in enumerate(packets):
            data = self._kept(packet)
            if data is None:
                continue
            n = len(data) + _STAMP.size
            if self.max_bytes is not None and self.bytes_written + size + n > self.max_bytes:
                if not self._write_parts(parts, size):  # the whole records before the cap stay
                    self.dropped += len(packets) - index  # the disk refused them first: stopped, said once
                    return 0
                self._stop(
                    f"{self.path}: the recording reached its cap (--max-log-mb {self.max_bytes / 1e6:g}) after "
                    f"{self.records} records; it stops here, the flight goes on"
                )
                self.dropped += len(packets) - index  # this one and the rest of the batch
                return len(parts) // 2
            # The timestamp and its packet go into the buffer together: a follower (mavlogdump -f) reading the
            # file while it grows never waits on a timestamp whose packet is still in our buffer.
            parts.append(stamp)
            parts.append(data)
            size += n
        return len(parts) // 2 if self._write_parts(parts, size) else 0

    def _kept(self, packet: bytes) -> bytes | None:
        """The bytes a packet is recorded as (without a signature), or None when it is withheld (counted)."""
        if len(packet) >= _V2_HEADER_LEN and packet[0] == mavlink.PROTOCOL_MARKER_V2:
            # The common case inline (an unsigned MAVLink 2 packet): no copy, no CRC.
            msgid = packet[7] | (packet[8] << 8) | (packet[9] << 16)
            signed = packet[2] & IFLAG_SIGNED
        else:
            msgid, signed = packet_msgid(packet), 0
        if msgid == _SETUP_SIGNING:
            self.skipped_setup_signing += 1
            return None
        stripped = strip_signature(packet) if signed else bytes(packet)
        if stripped is None:
            self.skipped_unknown_signed += 1
        return stripped

    def _write_parts(self, parts: list[bytes], size: int) -> bool:
        """Append whole records (timestamp, packet pairs) in one write; False (and the recording stopped) on an
        OSError, those records counted dropped."""
        if not parts or self._file is None:
            return True
        try:
            self._file.write(b"".join(parts))
        except OSError as exc:
            self._stop_on_error(exc)
            self.dropped += len(parts) // 2
            return False
        self.bytes_written += size
        self.records += len(parts) // 2
        return True

    def flush(self) -> None:
        if self._file is None:
            return
        if self._max_flush_delay_s > 0.0:
            now = time.monotonic()
            if now - self._last_flush < self._max_flush_delay_s:
                return
            self._last_flush = now
        try:
            self._file.flush()
        except OSError as exc:
            self._stop_on_error(exc)

    def _stop_on_error(self, exc: OSError) -> None:
        self._stop(
            f"{self.path}: cannot write the recording ({exc.strerror or exc}); it stops after {self.records} "
            "records, the flight goes on"
        )

    def _stop(self, reason: str) -> None:
        """End the recording early: close the file (what reached the disk stays readable) and say why, once."""
        self.stopped = reason
        self._close_file()
        self._on_stop(reason)

    def _close_file(self) -> None:
        file, self._file = self._file, None
        if file is None:
            return
        try:
            file.close()
        except OSError as exc:  # the buffered tail could not be written (a full disk): the rest stays
            if self.stopped is None:
                self.stopped = f"{self.path}: the last records could not be written ({exc.strerror or exc})"
                self._on_stop(self.stopped)

    def close(self) -> None:
        self._close_file()

    def __enter__(self) -> TlogRecorder:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
