"""Bad MAVLink traffic for the fuzz tests: generators of malformed frames and extreme-valued messages, and a
UDP flooder run as its own process (``python tests/link_fuzz.py --port P --kind K --seconds S``).

The flooder is a separate process, not a thread of the test, so that it never competes for the test's GIL (the
fake plant and the measuring GCS are threads of the test process). It sends as fast as one Python process can,
or at --rate (the kernel drops what the autopilot does not read), and prints a JSON line of what it sent. The
tests run it with --nice 19: an attacker's CPU is not the vehicle's, and on a 2-core machine already loaded a
flooder at normal priority would take the CPU the loop being measured needs.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import socket
import sys
import time
from collections.abc import Callable
from typing import Any

from pymavlink.generator.mavcrc import x25crc

import mavlink_bridge  # noqa: F401  (MAVLink 2 before pymavlink's mavutil is imported; the package is installed)
from autopilot.vehicle.service import GCS_MESSAGE_TYPES
from mavlink_bridge.generated import ndido as mavlink

GCS_IDS = (255, 190)
FLOAT_EXTREMES = (math.nan, math.inf, -math.inf, 3.4e38, -3.4e38, 1e-45, -0.0, 1e9, -1e9)
INT_RANGES = {
    "int8_t": (-(2**7), 2**7 - 1),
    "uint8_t": (0, 2**8 - 1),
    "int16_t": (-(2**15), 2**15 - 1),
    "uint16_t": (0, 2**16 - 1),
    "int32_t": (-(2**31), 2**31 - 1),
    "uint32_t": (0, 2**32 - 1),
    "int64_t": (-(2**63), 2**63 - 1),
    "uint64_t": (0, 2**64 - 1),
}
HANDLED = GCS_MESSAGE_TYPES  # every message the autopilot acts on from a GCS
# Commands given extreme parameters: every registered one but SET_MESSAGE_INTERVAL, whose extreme (and valid)
# intervals would stop the telemetry streams the tests measure the loop rate with.
COMMANDS = (
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
    mavlink.MAV_CMD_DO_SET_MODE,
    mavlink.MAV_CMD_GET_MESSAGE_INTERVAL,
    mavlink.MAV_CMD_REQUEST_MESSAGE,
    mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
    mavlink.MAV_CMD_NDIDO_SET_LAW,
    mavlink.MAV_CMD_NDIDO_RESET,
    mavlink.MAV_CMD_NDIDO_MANEUVER_START,
    mavlink.MAV_CMD_NDIDO_MANEUVER_ABORT,
    mavlink.MAV_CMD_NAV_LAND,  # unsupported
)
# Valid messages a vehicle does not expect from a GCS: parsed, then ignored.
UNSOLICITED = ("ATTITUDE", "PARAM_VALUE", "COMMAND_ACK", "STATUSTEXT", "HIL_SENSOR", "GLOBAL_POSITION_INT")


def message_class(name: str) -> Any:
    return mavlink.mavlink_map[getattr(mavlink, f"MAVLINK_MSG_ID_{name}")]


def _field_value(kind: str, length: int, rng: random.Random) -> Any:
    if kind in ("float", "double"):
        values = [rng.choice(FLOAT_EXTREMES) for _ in range(max(1, length))]
    elif kind == "char":
        return bytes(rng.randrange(256) for _ in range(length or 1))
    else:
        lo, hi = INT_RANGES[kind]
        values = [rng.choice((lo, hi, 0, 1, rng.randint(lo, hi))) for _ in range(max(1, length))]
    return values if length else values[0]


def extreme_message(name: str, rng: random.Random, targeted: bool = True) -> Any:
    """A message of type `name` with every field at an extreme (NaN, inf, +-3.4e38, integer bounds, random bytes);
    targeted: addressed to the autopilot (1/1 or broadcast), so that it is handled, not ignored."""
    cls = message_class(name)
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))  # in wire order
    values = {f: _field_value(kind, lengths[f], rng) for f, kind in zip(cls.fieldnames, cls.fieldtypes, strict=True)}
    if targeted:
        for field in ("target_system", "target_component"):
            if field in values:
                values[field] = rng.choice((0, 1))
    if "command" in values and name.startswith("COMMAND"):
        values["command"] = rng.choice(COMMANDS)
    return cls(*(values[f] for f in cls.fieldnames))


class Encoder:
    """Packs messages as a GCS would (sysid 255, compid 190), MAVLink 2 or 1."""

    def __init__(self) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=GCS_IDS[0], srcComponent=GCS_IDS[1])

    def pack(self, msg: Any, mavlink1: bool = False) -> bytes:
        return msg.pack(self.mav, force_mavlink1=mavlink1)


def with_crc_extra(frame: bytes, crc_extra: int) -> bytes:
    """An unsigned frame re-checksummed with another CRC_EXTRA: well framed, but of a different message definition."""
    crc = x25crc(frame[1:-2])
    crc.accumulate(bytes([crc_extra & 0xFF]))
    return frame[:-2] + crc.crc.to_bytes(2, "little")


def bit_flipped(frame: bytes, rng: random.Random) -> bytes:
    data = bytearray(frame)
    for _ in range(rng.randint(1, 3)):
        i = rng.randrange(len(data))
        data[i] ^= 1 << rng.randrange(8)
    return bytes(data)


def _valid_frame(enc: Encoder, rng: random.Random) -> tuple[Any, bytes, bool]:
    msg = extreme_message(rng.choice(HANDLED), rng)
    v1 = rng.random() < 0.3 and msg.id < 256  # MAVLink 1 carries only ids below 256
    return msg, enc.pack(msg, mavlink1=v1), v1


def gen_random_bytes(enc: Encoder, rng: random.Random) -> bytes:
    data = rng.randbytes(rng.randint(1, 600))
    if rng.random() < 0.5:  # a start marker first, so the parser tries to frame it
        data = bytes([rng.choice((0xFD, 0xFE))]) + data
    return data


def gen_truncated(enc: Encoder, rng: random.Random) -> bytes:
    _, frame, _ = _valid_frame(enc, rng)
    return frame[: rng.randint(1, len(frame) - 1)]


def gen_oversized(enc: Encoder, rng: random.Random) -> bytes:
    """A frame whose length byte claims more than is there (or than the message has), or with bytes appended."""
    data = bytearray(_valid_frame(enc, rng)[1])
    if rng.random() < 0.5:
        data[1] = 255  # the length byte: a payload longer than the datagram
    else:
        data += rng.randbytes(rng.randint(1, 300))
    return bytes(data)


def gen_bit_flipped(enc: Encoder, rng: random.Random) -> bytes:
    return bit_flipped(_valid_frame(enc, rng)[1], rng)


def gen_wrong_crc_extra(enc: Encoder, rng: random.Random) -> bytes:
    msg, frame, _ = _valid_frame(enc, rng)
    return with_crc_extra(frame, msg.crc_extra ^ rng.randint(1, 255))


def gen_extreme_values(enc: Encoder, rng: random.Random) -> bytes:
    return _valid_frame(enc, rng)[1]


def gen_unsolicited(enc: Encoder, rng: random.Random) -> bytes:
    return enc.pack(extreme_message(rng.choice(UNSOLICITED), rng, targeted=False))


GENERATORS: dict[str, Callable[[Encoder, random.Random], bytes]] = {
    "random": gen_random_bytes,
    "truncated": gen_truncated,
    "oversized": gen_oversized,
    "bitflip": gen_bit_flipped,
    "crc-extra": gen_wrong_crc_extra,
    "extreme": gen_extreme_values,
    "unsolicited": gen_unsolicited,
}
BAD_KINDS = ("random", "truncated", "oversized", "bitflip", "crc-extra")  # never a valid packet


def flood(
    port: int, kinds: list[str], seconds: float, seed: int, pool_size: int = 2000, rate: float = 0.0
) -> dict[str, Any]:
    """Send datagrams of the given kinds round-robin to 127.0.0.1:port for `seconds`; the counts sent.

    rate: datagrams per second (0: as fast as this process sends). The datagrams are generated beforehand
    (pool_size per kind) so that the send loop runs at the socket's rate, not the generators'."""
    rng = random.Random(seed)
    enc = Encoder()
    pools = {k: [GENERATORS[k](enc, rng) for _ in range(pool_size)] for k in kinds}
    sent = dict.fromkeys(kinds, 0)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setblocking(False)
    dropped, i = 0, 0
    start = time.monotonic()
    end = start + seconds
    while (now := time.monotonic()) < end:
        if rate > 0.0 and i > (now - start) * rate:
            time.sleep(min(end - now, (i - (now - start) * rate) / rate))  # ahead of the schedule
            continue
        for _ in range(64):  # the clock read costs more than a send: check it every 64
            kind = kinds[i % len(kinds)]
            try:
                sock.sendto(pools[kind][(i // len(kinds)) % pool_size], ("127.0.0.1", port))
                sent[kind] += 1
            except BlockingIOError:
                dropped += 1  # our own send buffer is full: the receiver is the bottleneck
            i += 1
    sock.close()
    elapsed = time.monotonic() - start
    total = sum(sent.values())
    # start: time.monotonic() when sending began (CLOCK_MONOTONIC, the same in every process of the machine)
    return {"sent": sent, "total": total, "start": start, "seconds": elapsed, "rate": total / elapsed}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--port", type=int, required=True)
    p.add_argument("--kind", action="append", choices=sorted(GENERATORS), required=True)
    p.add_argument("--seconds", type=float, default=3.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--rate", type=float, default=0.0, help="datagrams per second (default 0: as fast as it goes)")
    p.add_argument("--nice", type=int, default=0, help="lower this process's priority by N first (os.nice)")
    args = p.parse_args(argv)
    if args.nice:
        os.nice(args.nice)
    print(json.dumps(flood(args.port, args.kind, args.seconds, args.seed, rate=args.rate)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
