"""A small MAVLink 2 link over raw sockets, avoiding the known pymavlink/mavutil pitfalls.

Encoding and decoding use the generated dialect's MAVLink class; the sockets are ours. Pitfalls
handled (each has a test in tests/test_mavlink_bridge_link.py):

- `mavutil.recv_match(type=...)` reads and *discards* every message of another type. We never
  filter while receiving: `poll(timeout)` returns every message parsed, in arrival order.
- One UDP datagram (and one TCP read) can carry several packets, but pymavlink's parse_char returns
  one message per call and keeps the rest buffered until the next call. We drain the parser until
  it returns None, and drain the socket until it has nothing ready, before the next select.
- A udpin endpoint learns its peer's address from the first datagram it receives; mavutil silently
  drops sends before that (as its tcpin does before a client connects). `send` raises NoPeerError
  saying so, and `has_peer` tells the caller beforehand.
- mavutil's tcpin only accepts a connection inside recv(), so a server that sends first never
  connects. Our tcpin accepts whenever poll(), receive() or accept() runs and the listener is ready; a new
  connection replaces the old one (the usual cause is the client restarting), and the accepted socket
  gets TCP_NODELAY (Nagle's algorithm plus delayed ACKs would hold small packets for up to ~40 ms,
  which a lockstep SITL loop feels at once). A send always completes or fails within send_timeout
  (mavutil's tcpin uses send() on a non-blocking socket and can silently drop the tail of a packet
  when the socket buffer is full).
- Sockets bind to 127.0.0.1 unless `allow_remote=True` is given: a SITL link exposed on every
  interface would accept commands from the network.

Structure: `Link` is the one interface, and holds what every transport shares: the parser and the drain loop
within the receive budget, signing, the tlog, the stats, batch and linger, the peer checks. `DatagramLink` (UDP)
and `StreamLink` (TCP) add how their sockets are read and written (datagrams parsed one by one and cut at the
budget; a stream that is dropped when its peer goes, and can wait in the read); `UdpInLink` (learns its peer),
`UdpOutLink`, `TcpServerLink` (tcpin: listens and accepts) and `TcpClientLink` (tcp: connects) how each opens.
`Link.open(spec)` and `Link.udpin/udpout/tcpin/tcp(...)` return the transport's class; callers need only `Link`.

Cost: the data sockets are non-blocking and reads and writes go straight to the kernel, one system
call each (a Python socket with a timeout polls before every recv and send: twice the calls).
`batch()` sends the packets of a tick together: one bounded write (TCP) or one datagram (UDP, several
packets, which every MAVLink receiver parses) and one tlog flush. Callers that wait on several links
in one select use `sockets()` and then `receive()`, which reads without selecting again.

Receive budget: `receive(deadline, max_reads, max_bytes)` stops reading at any of the three, leaving the rest in
the kernel's buffer, and cuts a datagram at max_bytes (the cut is counted, `stats.truncated_in`); a UDP socket
on Linux also reports how many datagrams the kernel dropped for want of buffer room (SO_RXQ_OVFL,
`stats.dropped_in`). The autopilot's GCS link reads within such a budget every control period.

The plant link's codec: with `codec=mavlink_bridge.struct_codec.PLANT_CODEC` a link parses with
struct_codec.FrameParser (precompiled structs for the plant link's messages, pymavlink's decode for the rest)
and `send_fields()` packs those messages without pymavlink's objects. For unsigned links only.

Security: with `signing_key`, everything sent is signed and incoming packets are checked by
mavlink_bridge.signing.SignatureVerifier (unsigned accepted only for HEARTBEAT and RADIO_STATUS);
rejected packets are counted and neither returned nor logged.
"""

from __future__ import annotations

import contextlib
import select
import socket
import struct
import sys
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass
from types import TracebackType
from typing import Any, ClassVar, Literal, Self

from mavlink_bridge.addresses import LOOPBACK, LinkError, check_address
from mavlink_bridge.generated import ndido as mavlink
from mavlink_bridge.signing import SignatureVerifier, enable_signing, follow_wall_clock
from mavlink_bridge.struct_codec import Codec, FrameParser, Layout, Values
from mavlink_bridge.tlog import TlogRecorder

Kind = Literal["udpin", "udpout", "tcpin", "tcp"]
Address = tuple[str, int]

_RECV_SIZE = 65536
_MAX_READS_PER_POLL = 1024  # bound the drain so that a flood cannot keep poll() from returning
# A UDP batch is cut into datagrams of at most this much (whole packets): a remote GCS then gets
# datagrams that fit one Ethernet frame instead of IP fragments, any of which lost loses them all.
_MAX_BATCH_DATAGRAM = 1400
# Linux: SO_RXQ_OVFL makes every datagram read carry the socket's count of datagrams dropped so far for want of
# receive-buffer room (socket(7)); Python's socket module does not name it.
# A stream peer that takes nothing for this long is dropped by a sender that never waits (_send_or_drop): a
# client stopped with Ctrl-Z would otherwise hold its socket buffer full for ever.
STALLED_PEER_S = 5.0
_SO_RXQ_OVFL = 40 if sys.platform.startswith("linux") else None
_DROP_COUNTER = struct.Struct("=I")
_ANCILLARY_SIZE = socket.CMSG_SPACE(_DROP_COUNTER.size)
# receive_wait: a blocking read bounded by SO_RCVTIMEO (struct timeval, two longs on Linux) on a socket whose other
# reads and sends pass MSG_DONTWAIT; elsewhere receive_wait is a select and a read (poll).
_DONTWAIT = getattr(socket, "MSG_DONTWAIT", 0)
_WAITING_READS = sys.platform.startswith("linux") and _DONTWAIT != 0
_TIMEVAL = struct.Struct("@ll")


class NoPeerError(LinkError):
    """Nothing to send to yet (udpin before the first datagram, tcpin before a client) or any more."""


@dataclass
class LinkStats:
    packets_in: int = 0  # messages returned by poll()
    packets_out: int = 0
    bad_data: int = 0  # bytes pymavlink could not frame or whose CRC failed
    unknown: int = 0  # well-framed packets of message IDs outside the dialect (dropped)
    rejected: int = 0  # failed signature verification (dropped)
    connections: int = 0  # tcpin: clients accepted
    dropped_out: int = 0  # UDP datagrams the kernel refused (send buffer full): lost, as UDP may lose them
    dropped_in: int = 0  # UDP datagrams the kernel dropped, its receive buffer full (Linux; 0 elsewhere)
    truncated_in: int = 0  # datagrams cut at receive()'s max_bytes (the rest of each is dropped unparsed)
    reads: int = 0  # recv calls that returned data (datagrams, for UDP)
    bytes_in: int = 0  # bytes those returned (before any cut)


class PymavlinkParser:
    """pymavlink's own parser, drained to the last message of each chunk of input: every link's but the plant's
    (its struct codec), the GCS link's among them."""

    def __init__(self) -> None:
        # Keyless on purpose: a keyed pymavlink object verifies signatures itself, with issue #961.
        # robust_parsing turns framing and CRC errors into MAVLink_bad_data messages instead of
        # exceptions, so one bad byte cannot stop the drain loop with good packets still buffered.
        self._mav = mavlink.MAVLink(None, 0, 0)
        self._mav.robust_parsing = True

    def buf_len(self) -> int:
        return self._mav.buf_len()

    def parse(self, data: bytes) -> list[Any]:
        out: list[Any] = []
        msg = self._mav.parse_char(data)
        while msg is not None:  # parse_char hands out one message per call: drain to None
            out.append(msg)
            msg = self._mav.parse_char(b"")
        return out


class _SocketWriter:
    """The `file` pymavlink's MAVLink.send writes packed bytes to."""

    def __init__(self, link: Link) -> None:
        self._link = link

    def write(self, buf: bytes) -> None:
        self._link._write(buf)


class _Batch:
    """Link.batch()'s context: a plain class, as a generator context manager cost a few microseconds per use, at
    every tick of a lockstep plant and every period of the vehicle's telemetry. The held packets go at the end
    even when the body raised (a NoPeerError for them then replaces its exception, as a finally would)."""

    __slots__ = ("_linger_s", "_link", "_outer")

    def __init__(self, link: Link, linger_s: float) -> None:
        self._link, self._linger_s, self._outer = link, linger_s, False

    def __enter__(self) -> None:
        self._outer = not self._link._batching  # a batch inside a batch joins the outer one
        self._link._batching = True

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if self._outer:
            self._link._end_batch(self._linger_s)


class Link(ABC):
    """One MAVLink endpoint: udpin/tcpin listen on (host, port); udpout/tcp talk to (host, port).

    `mav` is the encoder (a pymavlink MAVLink object): `link.mav.heartbeat_send(...)` works, as does
    `link.send(link.mav.heartbeat_encode(...))`. Port 0 binds a free port; see `local_address`. `Link.open(spec)`
    and `Link.udpin/udpout/tcpin/tcp(...)` return the transport's subclass; callers need only this interface.
    """

    kind: ClassVar[Kind]

    def __init__(
        self,
        host: str,
        port: int,
        *,
        source_system: int,
        source_component: int,
        allow_remote: bool = False,
        signing_key: bytes | None = None,
        link_id: int = 0,
        verifier: SignatureVerifier | None = None,
        recorder: TlogRecorder | None = None,
        connect_timeout: float = 5.0,
        send_timeout: float = 1.0,
        codec: Codec | None = None,
    ) -> None:
        if codec is not None and signing_key is not None:
            raise LinkError("the struct codec packs unsigned frames: it is for the (unsigned) plant link only")
        self.stats = LinkStats()
        self.recorder = recorder
        self.verifier = verifier if verifier is not None or signing_key is None else SignatureVerifier(signing_key)
        self.mav: Any = mavlink.MAVLink(_SocketWriter(self), srcSystem=source_system, srcComponent=source_component)
        self._signs = signing_key is not None
        if self._signs:
            enable_signing(self.mav, signing_key, link_id=link_id)
        self._codec = codec
        self._parser = self._new_parser()
        self._send_timeout = send_timeout
        self._peer: Address | None = None
        self._closed_reason: str | None = None
        self._sock: socket.socket | None = None  # the data socket (UDP, or the connected TCP stream)
        self._batching = False  # inside batch(): packets go to _held
        self._held: list[bytes] = []  # packets not sent yet (a batch, or lingering batches)
        self._held_bytes = 0
        self._held_deadline: float | None = None  # lingering packets must go by then (monotonic)
        host = check_address(host, allow_remote)
        try:
            self._open(host, port, allow_remote, connect_timeout)
        except BaseException:
            self.close()
            raise

    # --- construction -------------------------------------------------------------------------

    @staticmethod
    def udpin(port: int, host: str = LOOPBACK, **kwargs: Any) -> UdpInLink:
        return UdpInLink(host, port, **kwargs)

    @staticmethod
    def udpout(host: str, port: int, **kwargs: Any) -> UdpOutLink:
        return UdpOutLink(host, port, **kwargs)

    @staticmethod
    def tcpin(port: int, host: str = LOOPBACK, **kwargs: Any) -> TcpServerLink:
        return TcpServerLink(host, port, **kwargs)

    @staticmethod
    def tcp(host: str, port: int, **kwargs: Any) -> TcpClientLink:
        return TcpClientLink(host, port, **kwargs)

    @staticmethod
    def open(spec: str, **kwargs: Any) -> Link:
        """From a mavutil-style string: "udpin:127.0.0.1:14550", "tcp:127.0.0.1:5760", "udpin::14550"."""
        try:
            kind, host, port = spec.split(":")
            number = int(port)
            transport = _TRANSPORTS.get(kind)
            if transport is None:
                raise LinkError(f"unknown link kind {kind!r}")
            return transport(host or LOOPBACK, number, **kwargs)
        except ValueError:
            raise LinkError(
                f"bad link spec {spec!r}: expected KIND:HOST:PORT, KIND one of {' '.join(_TRANSPORTS)}"
            ) from None

    @abstractmethod
    def _open(self, host: str, port: int, allow_remote: bool, connect_timeout: float) -> None:
        """Make the transport's socket(s), bound or connected (host already checked)."""

    def _new_parser(self) -> PymavlinkParser | FrameParser:
        return FrameParser(self._codec) if self._codec is not None else PymavlinkParser()

    # --- state --------------------------------------------------------------------------------

    @property
    def local_address(self) -> Address:
        """Where this end is bound: its first socket's address (the listener, for tcpin)."""
        sockets = self.sockets()
        if not sockets:
            raise LinkError("link is closed")
        host, port = sockets[0].getsockname()[:2]
        return host, port

    @property
    def peer(self) -> Address | None:
        return self._peer

    @property
    def has_peer(self) -> bool:
        return self._peer is not None and self._sock is not None

    @property
    def closed_reason(self) -> str | None:
        """Why the data stream ended (a tcp/tcpin peer went away, or close()); None while it is up."""
        return self._closed_reason

    def sockets(self) -> list[socket.socket]:
        """The sockets to wait on for reading (a tcpin's listener, then the data socket), for a caller that
        selects over several links at once and then calls receive() on the ready ones."""
        return [self._sock] if self._sock is not None else []

    def set_receive_buffer(self, nbytes: int) -> None:
        """SO_RCVBUF of the data socket (the kernel may cap it; Linux doubles it for bookkeeping). A receiver
        of high-rate UDP telemetry that cannot always read at once needs room for its pauses."""
        if self._sock is None:
            raise LinkError("link is closed")
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, nbytes)

    # --- sending ------------------------------------------------------------------------------

    def send(self, msg: Any) -> None:
        """Encode and send one message (signed if the link signs). NoPeerError if there is no one to send to."""
        self._require_peer()  # before packing: a refused send must not consume a sequence number
        if self._signs:
            follow_wall_clock(self.mav)
        self.mav.send(msg)

    def send_fields(self, layout: Layout, fields: Any) -> None:
        """Send one message by its layout (struct_codec) and field values, in the order its generated class's
        constructor takes them: the frame pymavlink would send, with the same sequence counter, without building
        a message object. NoPeerError as send()."""
        if self._signs:
            raise LinkError("send_fields packs unsigned frames: use send() on a signed link")
        self._require_peer()
        mav = self.mav
        frame = layout.pack(fields, mav.seq, mav.srcSystem, mav.srcComponent)
        mav.seq = (mav.seq + 1) % 256
        self._write(frame)

    def send_values(self, values: Values) -> None:
        """The frame send(values.message()) would send: packed by the layout's struct on an unsigned link (as
        send_fields), through the message object and pymavlink's signing on a signed one. NoPeerError as send();
        OverflowError for a finite float beyond float32, as pymavlink's pack raises it."""
        if self._signs:
            self.send(values.message())
        else:
            self.send_fields(values.layout, values.fields)

    def _require_peer(self) -> None:
        if not self.has_peer:
            raise self._no_peer_error()

    def _no_peer_error(self) -> NoPeerError:
        """Why there is nobody to send to: closed by us, or a tcp client whose connection ended (the listening
        transports add their own reason while they wait for a peer)."""
        return NoPeerError(f"{self.kind}: {self._closed_reason or 'link is closed'}")

    def batch(self, linger_s: float = 0.0) -> _Batch:
        """Hold what is sent inside and send it together at the end: one write (a UDP batch is cut into
        datagrams of whole packets within _MAX_BATCH_DATAGRAM bytes) and one tlog write and flush. Each packet is
        still encoded and counted on its own. A NoPeerError for the held packets comes at the end. Inside
        another batch, it joins that one.

        linger_s > 0 lets the batch wait for later ones, up to linger_s after the first held packet or until
        a datagram's worth is held: a vehicle running many times faster than real time then sends its
        telemetry a few periods per datagram. The caller sends what is due with flush_held() once
        held_deadline has passed; any send outside a lingering batch sends the held packets first, in order."""
        return _Batch(self, linger_s)

    def _end_batch(self, linger_s: float) -> None:
        self._batching = False
        if self._held and (linger_s <= 0.0 or self._held_bytes >= _MAX_BATCH_DATAGRAM or self._linger_over(linger_s)):
            self.flush_held()

    def _linger_over(self, linger_s: float) -> bool:
        now = time.monotonic()
        if self._held_deadline is None:
            self._held_deadline = now + linger_s
        return now >= self._held_deadline

    @property
    def held_deadline(self) -> float | None:
        """When the packets lingering from batch(linger_s=...) must be sent (time.monotonic()); None if none."""
        return self._held_deadline if self._held else None

    def flush_held(self) -> None:
        """Send every held packet now (NoPeerError if there is nobody to send them to: they are dropped)."""
        packets = self._held
        self._held, self._held_bytes, self._held_deadline = [], 0, None
        if packets:
            self._send_batch(packets)

    def _send_batch(self, packets: list[bytes]) -> None:
        self._send_packets(packets)
        self.stats.packets_out += len(packets)
        if self.recorder is not None:
            self.recorder.record_many(packets)  # they left together: one stamp, one write
            self.recorder.flush()

    def _write(self, buf: bytes) -> None:
        if self._batching:
            self._held.append(buf)
            self._held_bytes += len(buf)
            return
        if self._held:  # lingering packets go first: the peer sees everything in the order it was sent
            self._held.append(buf)
            self.flush_held()
            return
        self._send_bytes(buf)
        self.stats.packets_out += 1
        if self.recorder is not None:
            self.recorder.record(buf)

    @abstractmethod
    def _send_packets(self, packets: list[bytes]) -> None:
        """A batch's packets on the wire in as few writes as the transport allows (NoPeerError as _send_bytes)."""

    @abstractmethod
    def _send_bytes(self, buf: bytes) -> None:
        """buf to the peer, now: NoPeerError if there is none or the send failed."""

    # --- receiving ----------------------------------------------------------------------------

    def accept(self, timeout: float) -> bool:
        """tcpin: wait up to timeout s for a client (returns at once if one is connected)."""
        raise LinkError(f"accept() is for tcpin links, not {self.kind}")

    def poll(self, timeout: float) -> list[Any]:
        """Every message that arrives within timeout s: returns as soon as at least one has been parsed
        (after draining everything already readable), or [] when the timeout passes."""
        deadline = time.monotonic() + max(0.0, timeout)
        while True:
            sockets = self.sockets()
            if not sockets:  # closed: still honour the timeout, so a caller's poll loop does not spin
                time.sleep(max(0.0, deadline - time.monotonic()))
                return []
            remaining = max(0.0, deadline - time.monotonic())
            ready, _, _ = select.select(sockets, [], [], remaining)
            messages = self._read_ready(ready)
            if messages or time.monotonic() >= deadline:
                return messages

    def _read_ready(self, ready: list[socket.socket]) -> list[Any]:
        """poll()'s step after its select: what is readable on the sockets() found ready."""
        return self._drain() if self._sock is not None and self._sock in ready else []

    def receive(
        self, deadline: float | None = None, max_reads: int = _MAX_READS_PER_POLL, max_bytes: int | None = None
    ) -> list[Any]:
        """Every message readable now, without waiting: for a caller whose own select over sockets() found
        this link ready (poll(0) would select once more). A tcpin accepts a waiting client first.

        deadline (time.monotonic()), max_reads and max_bytes: stop reading once the deadline has passed (after at
        least one read), after max_reads reads or max_bytes bytes, leaving the rest in the kernel's buffer for
        the next call: a flood must not hold the caller's loop. A datagram that would go past max_bytes is parsed
        up to it and the rest dropped (stats.truncated_in)."""
        self._accept_waiting()
        return self._drain(deadline, max_reads, max_bytes) if self._sock is not None else []

    def _accept_waiting(self) -> None:  # noqa: B027 - a hook, not abstract: only tcpin has anything to accept
        """Before receive() reads: a tcpin accepts a client waiting on its listener; the others have none."""

    def receive_wait(self, timeout: float) -> list[Any]:
        """The messages arriving within timeout s, for a caller that waits on this link alone: poll(timeout), but
        on Linux a TCP link waits in the read itself (StreamLink.receive_wait)."""
        return self.poll(timeout)

    def _drain(
        self, deadline: float | None = None, max_reads: int = _MAX_READS_PER_POLL, max_bytes: int | None = None
    ) -> list[Any]:
        """Read everything ready on the data socket (not blocking) and parse all of it (within the limits)."""
        messages: list[Any] = []
        room = max_bytes if max_bytes is not None else -1  # bytes left to parse; -1: no limit
        for reads in range(max_reads):
            if (deadline is not None and reads and time.monotonic() >= deadline) or room == 0:
                break
            sock = self._sock
            if sock is None:
                break
            used = self._read_into(messages, sock, room)
            if used is None:
                break
            if room >= 0:
                room = max(0, room - used)
        if messages and self.recorder is not None:
            self.recorder.flush()
        return messages

    @abstractmethod
    def _read_into(self, out: list[Any], sock: socket.socket, room: int) -> int | None:
        """One non-blocking read of sock, its accepted messages appended to out: the bytes it took of the room
        left to parse (-1: no limit), or None when another read now would find nothing (or the link ended)."""

    def _take(self, data: bytes, size: int, cut: bool = False) -> list[Any]:
        """The accepted messages of data, one read's (size bytes before a cut)."""
        self.stats.reads += 1
        self.stats.bytes_in += size
        self.stats.truncated_in += cut
        return self._parse(data)

    def _parse(self, data: bytes) -> list[Any]:
        out: list[Any] = []
        for msg in self._parser.parse(data):
            self._accept_message(msg, out)
        if out and self.recorder is not None:
            # One read's messages came together: one stamp, one write; flushed once per drain. Nothing is sent
            # between the read and this, so the log keeps the order things happened in.
            self.recorder.record_many([msg.get_msgbuf() for msg in out])
        return out

    def _accept_message(self, msg: Any, out: list[Any]) -> None:
        if isinstance(msg, mavlink.MAVLink_bad_data):
            self.stats.bad_data += 1
            return
        if isinstance(msg, mavlink.MAVLink_unknown):
            self.stats.unknown += 1
            return
        if self.verifier is not None and not self.verifier.check(msg).accepted:
            self.stats.rejected += 1
            return
        self.stats.packets_in += 1
        out.append(msg)

    # --- teardown -----------------------------------------------------------------------------

    def close(self) -> None:
        if self._held:
            with contextlib.suppress(NoPeerError):
                self.flush_held()  # lingering telemetry is sent, not lost, by a clean close
        if self._sock is not None:
            self._sock.close()
        self._sock = None
        self._peer = None
        if self._closed_reason is None:
            self._closed_reason = "link is closed"

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


class DatagramLink(Link):
    """UDP: one non-blocking socket. A batch goes as datagrams of whole packets; each datagram is parsed on its own
    and may be cut at receive()'s max_bytes."""

    def _open(self, host: str, port: int, allow_remote: bool, connect_timeout: float) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock = sock
        sock.setblocking(False)  # reads follow a select; a full send buffer drops a datagram, never blocks
        if _SO_RXQ_OVFL is not None:
            with contextlib.suppress(OSError):  # without it, dropped_in stays 0
                sock.setsockopt(socket.SOL_SOCKET, _SO_RXQ_OVFL, 1)
        self._bind(sock, host, port, allow_remote)

    @abstractmethod
    def _bind(self, sock: socket.socket, host: str, port: int, allow_remote: bool) -> None:
        """Bind the new socket (and name the peer, if it is known from the start)."""

    def _heard_from(self, addr: Any) -> None:
        """A datagram from addr held an accepted message (udpin follows its sender; udpout's peer is fixed)."""

    def _send_packets(self, packets: list[bytes]) -> None:
        start, size = 0, 0
        for i, packet in enumerate(packets):
            if size + len(packet) > _MAX_BATCH_DATAGRAM and i > start:
                self._send_bytes(b"".join(packets[start:i]))
                start, size = i, 0
            size += len(packet)
        self._send_bytes(b"".join(packets[start:]))

    def _send_bytes(self, buf: bytes) -> None:
        self._require_peer()
        sock, peer = self._sock, self._peer
        assert sock is not None and peer is not None
        try:
            sock.sendto(buf, peer)
        except BlockingIOError:
            self.stats.dropped_out += 1  # a datagram lost here rather than the caller's loop stalled
        except OSError as exc:
            raise NoPeerError(f"{self.kind}: send failed: {exc}") from None

    def _read_into(self, out: list[Any], sock: socket.socket, room: int) -> int | None:
        try:
            data, addr = self._recv_datagram(sock)
        except BlockingIOError:
            return None
        except OSError:
            # An ICMP error for an earlier send (e.g. port unreachable) surfaces on some systems as an exception
            # from recv; the socket itself is still fine.
            return 0
        cut = 0 <= room < len(data)
        parsed = data[:room] if cut else data
        accepted = self._take(parsed, len(data), cut)
        if accepted:
            self._heard_from(addr)
        if self._parser.buf_len():
            # MAVLink packets never span datagrams: leftovers are a truncated packet that would
            # otherwise swallow the start of the next datagram (unless we cut it: counted then).
            self.stats.bad_data += 0 if cut else 1
            self._parser = self._new_parser()
        out.extend(accepted)
        return len(parsed)

    def _recv_datagram(self, sock: socket.socket) -> tuple[bytes, Any]:
        """One datagram and its sender; on Linux also the kernel's drop count that comes with it."""
        if _SO_RXQ_OVFL is None:
            return sock.recvfrom(_RECV_SIZE)
        data, ancillary, _, addr = sock.recvmsg(_RECV_SIZE, _ANCILLARY_SIZE)
        for level, kind, value in ancillary:
            if level == socket.SOL_SOCKET and kind == _SO_RXQ_OVFL and len(value) >= _DROP_COUNTER.size:
                self.stats.dropped_in = _DROP_COUNTER.unpack_from(value)[0]  # the socket's total so far
        return data, addr


class UdpInLink(DatagramLink):
    """udpin: bound to (host, port); the peer is learnt from the datagrams that arrive."""

    kind = "udpin"

    def _bind(self, sock: socket.socket, host: str, port: int, allow_remote: bool) -> None:
        sock.bind((host, port))

    def _heard_from(self, addr: Any) -> None:
        # One peer: the latest sender of an accepted message (a link is point to point; mavutil's
        # udpin instead sends to every address it has heard from). Garbage and rejected
        # datagrams cannot redirect our replies.
        self._peer = (addr[0], addr[1])

    def _no_peer_error(self) -> NoPeerError:
        if self._sock is None:
            return super()._no_peer_error()
        host, port = self.local_address
        return NoPeerError(
            f"udpin on {host}:{port}: no peer yet (its address is learnt from the first datagram it sends)"
        )


class UdpOutLink(DatagramLink):
    """udpout: sends to (host, port) from a free local port."""

    kind = "udpout"

    def _bind(self, sock: socket.socket, host: str, port: int, allow_remote: bool) -> None:
        # Receive replies on loopback only, unless remote use was asked for.
        sock.bind(("0.0.0.0" if allow_remote else LOOPBACK, 0))
        self._peer = (host, port)


class StreamLink(Link):
    """TCP: one connected stream (TCP_NODELAY, non-blocking; a send waits for room at most send_timeout). When
    the peer goes, the stream is dropped and closed_reason says why."""

    def _attach_stream(self, sock: socket.socket, peer: Address) -> None:
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.setblocking(False)  # reads follow a select; _send_stream bounds a blocked send by send_timeout
        self._sock = sock
        self._peer = peer
        self._closed_reason = None
        self._read_timeout: float | None = None  # receive_wait's SO_RCVTIMEO (None: a non-blocking socket)
        self._unsent = b""  # _send_or_drop: the tail of a write the kernel did not take yet
        self._unsent_since = 0.0
        self._parser = self._new_parser()  # a new stream must not inherit half a packet

    def _send_packets(self, packets: list[bytes]) -> None:
        self._send_bytes(b"".join(packets))

    def _send_bytes(self, buf: bytes) -> None:
        self._require_peer()
        sock, peer = self._sock, self._peer
        assert sock is not None and peer is not None
        try:
            self._send_stream(sock, buf)
        except OSError as exc:
            self._drop_stream(f"connection to {peer[0]}:{peer[1]} lost: {exc}")
            raise NoPeerError(f"{self.kind}: send failed: {exc}") from None

    def _send_stream(self, sock: socket.socket, buf: bytes) -> None:
        """All of buf on the non-blocking stream, waiting for room at most send_timeout (then TimeoutError); with
        send_timeout 0, never waiting (_send_or_drop)."""
        if self._send_timeout <= 0.0:
            self._send_or_drop(sock, buf)
            return
        try:
            sent = sock.send(buf, _DONTWAIT)  # nearly always all of it: a loopback socket buffer holds many ticks
        except BlockingIOError:
            sent = 0
        if sent == len(buf):
            return
        view = memoryview(buf)[sent:]
        deadline = time.monotonic() + self._send_timeout
        while view:
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                raise TimeoutError(f"the peer took nothing for {self._send_timeout:g} s")
            select.select([], [sock], [], remaining)
            try:
                view = view[sock.send(view, _DONTWAIT) :]
            except BlockingIOError:
                continue

    def _send_or_drop(self, sock: socket.socket, buf: bytes) -> None:
        """A write that never waits, for a sender whose loop must not stall on a peer that stopped reading (the
        vehicle's TCP clients): what the kernel does not take of buf is kept and sent first by the next write;
        while such a tail waits, a new buf is dropped whole (stats.dropped_out), so the stream never carries a
        partial packet. A peer that takes nothing for STALLED_PEER_S is dropped (closed_reason says so)."""
        if self._unsent:
            self._unsent = self._unsent[self._write_some(sock, self._unsent) :]
            if self._unsent:
                if time.monotonic() - self._unsent_since > STALLED_PEER_S:
                    raise OSError(f"the peer took nothing for {STALLED_PEER_S:g} s")  # _send_bytes drops it
                self.stats.dropped_out += 1
                return
        sent = self._write_some(sock, buf)
        if sent < len(buf):
            self._unsent, self._unsent_since = bytes(buf[sent:]), time.monotonic()

    @staticmethod
    def _write_some(sock: socket.socket, buf: bytes) -> int:
        try:
            return sock.send(buf, _DONTWAIT)
        except BlockingIOError:
            return 0

    def receive_wait(self, timeout: float) -> list[Any]:
        """The messages arriving within timeout s, the wait done by the read itself (SO_RCVTIMEO on a blocking
        socket; every other read and send of the link passes MSG_DONTWAIT) instead of a select first: one system
        call per wait, not two, for a caller that waits on this link alone (the lockstep plant waiting for its
        answer). [] at the timeout. A tcpin's listener is not watched meanwhile: poll() accepts a new client.
        Elsewhere than Linux it is poll(timeout)."""
        sock = self._sock
        if sock is None or not _WAITING_READS:
            return self.poll(timeout)
        if timeout != self._read_timeout:
            sock.setblocking(True)  # its sends and other reads stay non-blocking with MSG_DONTWAIT
            seconds = max(timeout, 1e-6)  # a zero SO_RCVTIMEO would mean "never time out"
            sock.setsockopt(
                socket.SOL_SOCKET, socket.SO_RCVTIMEO, _TIMEVAL.pack(int(seconds), round(seconds % 1 * 1e6))
            )
            self._read_timeout = timeout
        data = self._recv(sock, 0)
        if data is None:
            return []
        messages = self._take(data, len(data))
        if messages and self.recorder is not None:
            self.recorder.flush()
        return messages

    def _read_into(self, out: list[Any], sock: socket.socket, room: int) -> int | None:
        # A stream is read up to the room left and no further: the rest stays in the kernel (and a packet cut
        # by the read waits in the parser for its tail), so a budgeted reader parses no more than its bytes.
        size = room if 0 < room < _RECV_SIZE else _RECV_SIZE
        data = self._recv(sock, _DONTWAIT, size)
        if data is None:
            return None
        out.extend(self._take(data, len(data)))
        # A short read: the kernel handed over all it had, and another recv would only say so (a system call).
        return len(data) if len(data) == size else None

    def _recv(self, sock: socket.socket, flags: int, size: int = _RECV_SIZE) -> bytes | None:
        """One read of the stream; None if nothing came (non-blocking, or SO_RCVTIMEO) or the stream ended."""
        try:
            data = sock.recv(size, flags)
        except BlockingIOError:
            return None
        except OSError as exc:
            self._drop_stream(f"connection lost: {exc}")
            return None
        if not data:
            self._drop_stream("connection closed by peer")
            return None
        return data

    def _drop_stream(self, reason: str) -> None:
        if self._sock is not None:
            self._sock.close()
        self._sock = None
        self._peer = None
        self._closed_reason = reason


class TcpServerLink(StreamLink):
    """tcpin: listens on (host, port) and accepts whenever poll(), receive() or accept() runs and the listener is
    ready; a new connection replaces the old one (the usual cause is the client restarting)."""

    kind = "tcpin"
    _listener: socket.socket | None = None  # a class default: close() may run before _open has made one

    def _open(self, host: str, port: int, allow_remote: bool, connect_timeout: float) -> None:
        listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._listener = listener
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # rebind at once after a restart
        listener.bind((host, port))
        listener.listen(1)

    def sockets(self) -> list[socket.socket]:
        return [s for s in (self._listener, self._sock) if s is not None]

    def _no_peer_error(self) -> NoPeerError:
        if self._listener is None:
            return super()._no_peer_error()
        host, port = self.local_address
        last = f"; last client: {self._closed_reason}" if self._closed_reason else ""
        return NoPeerError(f"tcpin on {host}:{port}: no client connected (poll() or accept() accepts one){last}")

    def accept(self, timeout: float) -> bool:
        if self.has_peer:
            return True
        assert self._listener is not None
        ready, _, _ = select.select([self._listener], [], [], max(0.0, timeout))
        if ready:
            self._accept_one()
        return self.has_peer

    def _read_ready(self, ready: list[socket.socket]) -> list[Any]:
        if self._listener is not None and self._listener in ready:
            self._accept_one()
        return super()._read_ready(ready)

    def _accept_waiting(self) -> None:
        if self._listener is not None:
            ready, _, _ = select.select([self._listener], [], [], 0.0)
            if ready:
                self._accept_one()

    def _accept_one(self) -> None:
        assert self._listener is not None
        try:
            sock, addr = self._listener.accept()
        except OSError:
            return  # the client gave up between select and accept
        if self._sock is not None:
            self._sock.close()  # the new client replaces the old (typically the same one, restarted)
        self._attach_stream(sock, (addr[0], addr[1]))
        self.stats.connections += 1

    def close(self) -> None:
        super().close()
        if self._listener is not None:
            self._listener.close()
        self._listener = None


class AcceptedStreamLink(StreamLink):
    """One client of a TcpListener: the stream it was accepted on, as a link of its own (its own parser, signing
    state and stats). Once the stream ends it stays down: the client reconnects as a new one."""

    kind = "tcpin"

    def __init__(self, sock: socket.socket, peer: Address, **kwargs: Any) -> None:
        self._accepted: tuple[socket.socket, Address] | None = (sock, peer)
        super().__init__(peer[0], peer[1], **kwargs)

    def _open(self, host: str, port: int, allow_remote: bool, connect_timeout: float) -> None:
        assert self._accepted is not None
        sock, peer = self._accepted
        self._accepted = None
        self._attach_stream(sock, peer)


class TcpListener:
    """A TCP server of several clients at once, as ArduPilot's SITL serves its ports: accept() hands each
    client over as an AcceptedStreamLink built with link_kwargs (signing, tlog, ids), which the caller then
    reads and writes like any link; the listener itself only accepts. Binds loopback unless allow_remote."""

    def __init__(self, host: str, port: int, *, allow_remote: bool = False, **link_kwargs: Any) -> None:
        host = check_address(host, allow_remote)
        self._allow_remote = allow_remote
        self._link_kwargs = link_kwargs
        self._sock: socket.socket | None = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # rebind at once after a restart
            self._sock.bind((host, port))
            self._sock.listen(8)
            self._sock.setblocking(False)
        except OSError:
            self.close()
            raise

    @property
    def local_address(self) -> Address:
        if self._sock is None:
            raise LinkError("listener is closed")
        host, port = self._sock.getsockname()[:2]
        return host, port

    def sockets(self) -> list[socket.socket]:
        return [self._sock] if self._sock is not None else []

    def accept(self, **overrides: Any) -> AcceptedStreamLink | None:
        """The next waiting client as a link (link_kwargs updated by overrides), or None if none waits."""
        if self._sock is None:
            return None
        try:
            sock, addr = self._sock.accept()
        except OSError:  # nobody waiting, or the client gave up meanwhile
            return None
        kwargs = {**self._link_kwargs, **overrides, "allow_remote": self._allow_remote}
        try:
            link = AcceptedStreamLink(sock, (addr[0], addr[1]), **kwargs)
        except LinkError:
            sock.close()  # a remote client on a listener that allows none (cannot happen on loopback)
            return None
        link.stats.connections = 1
        return link

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
        self._sock = None


class TcpClientLink(StreamLink):
    """tcp: connected to (host, port) within connect_timeout, or a LinkError; once the stream ends it stays down
    (the caller opens a new link to reconnect)."""

    kind = "tcp"

    def _open(self, host: str, port: int, allow_remote: bool, connect_timeout: float) -> None:
        try:
            sock = socket.create_connection((host, port), timeout=connect_timeout)
        except OSError as exc:
            raise LinkError(f"tcp: cannot connect to {host}:{port}: {exc}") from None
        if sock.getsockname() == sock.getpeername():
            # Linux TCP self-connect: with nobody listening on a port of the ephemeral range, a connect that
            # draws that same port as its source "succeeds" to itself (simultaneous open) and would read
            # back its own packets as the peer's.
            sock.close()
            raise LinkError(f"tcp: cannot connect to {host}:{port}: nobody listening (connected to itself)")
        self._attach_stream(sock, (host, port))


_TRANSPORTS: dict[str, type[Link]] = {cls.kind: cls for cls in (UdpInLink, UdpOutLink, TcpServerLink, TcpClientLink)}
