"""A loss/delay shim for the plant link: a TCP proxy on 127.0.0.1 that forwards whole MAVLink frames.

    shim = LinkShim(plant_port, loss=0.05, delay_s=0.002, jitter_s=0.002, seed=1).start()
    ... autopilot --plant tcp:127.0.0.1:{shim.port} ...
    shim.stats  # frames forwarded and dropped, per direction and message id
    shim.close()

Each direction's byte stream is cut into MAVLink 1/2 frames (header, payload, CRC, signature); each frame
is dropped with probability `loss` (a seeded generator: a run is reproducible up to the kernel's timing),
otherwise sent after `delay_s` plus a uniform 0..`jitter_s`. Frames keep their order, as TCP would: a
frame is never sent before the one ahead of it. Bytes that do not start a frame are forwarded at once,
unchanged (the shim models a lossy radio, not a corrupting one). When either side closes, both are closed,
so the plant sees its client go and the autopilot reconnects through the shim.

One thread, one select loop; usable from a test or a bench (`python -m` it is not: import it).
"""

from __future__ import annotations

import heapq
import random
import select
import socket
import threading
import time
from collections import Counter
from dataclasses import dataclass, field

MAVLINK1_STX = 0xFE
MAVLINK2_STX = 0xFD
MAVLINK2_SIGNED = 0x01
SIGNATURE_LEN = 13
UP = "autopilot->plant"
DOWN = "plant->autopilot"


def split_frames(buffer: bytearray) -> list[tuple[int | None, bytes]]:
    """Whole frames (msgid, bytes) taken off the front of `buffer`; a partial frame stays in it.

    A byte that is not a start marker comes out alone with msgid None: it is forwarded, never dropped."""
    out: list[tuple[int | None, bytes]] = []
    while buffer:
        stx = buffer[0]
        if stx == MAVLINK2_STX:
            if len(buffer) < 10:
                break
            size = 10 + buffer[1] + 2 + (SIGNATURE_LEN if buffer[2] & MAVLINK2_SIGNED else 0)
            msgid = buffer[7] | buffer[8] << 8 | buffer[9] << 16
        elif stx == MAVLINK1_STX:
            if len(buffer) < 6:
                break
            size = 6 + buffer[1] + 2
            msgid = buffer[5]
        else:
            out.append((None, bytes(buffer[:1])))
            del buffer[:1]
            continue
        if len(buffer) < size:
            break
        out.append((msgid, bytes(buffer[:size])))
        del buffer[:size]
    return out


@dataclass
class ShimStats:
    forwarded: Counter = field(default_factory=Counter)  # (direction, msgid) -> frames
    dropped: Counter = field(default_factory=Counter)
    connections: int = 0

    def count(self, which: Counter, direction: str, msgid: int | None = None) -> int:
        return sum(n for (d, m), n in which.items() if d == direction and (msgid is None or m == msgid))


class _Direction:
    def __init__(self, name: str, src: socket.socket, dst: socket.socket) -> None:
        self.name, self.src, self.dst = name, src, dst
        self.buffer = bytearray()
        self.queue: list[tuple[float, int, bytes]] = []  # (due, order, frame): a heap
        self.order = 0
        self.last_due = 0.0


class LinkShim:
    """Listens on 127.0.0.1 (a free port: `port`); each client gets its own connection to the upstream port."""

    def __init__(
        self,
        upstream_port: int,
        loss: float = 0.0,
        delay_s: float = 0.0,
        jitter_s: float = 0.0,
        seed: int = 0,
        directions: tuple[str, ...] = (UP, DOWN),
    ) -> None:
        self.upstream = ("127.0.0.1", upstream_port)
        self.loss, self.delay_s, self.jitter_s = loss, delay_s, jitter_s
        self.directions = directions
        self.rng = random.Random(seed)
        self.stats = ShimStats()
        self.lock = threading.Lock()  # stats are read from another thread
        self._listener = socket.create_server(("127.0.0.1", 0))
        self.port: int = self._listener.getsockname()[1]
        self._pair: tuple[_Direction, _Direction] | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="link-shim", daemon=True)

    def start(self) -> LinkShim:
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self._drop_pair()
        self._listener.close()

    def snapshot(self) -> ShimStats:
        with self.lock:
            return ShimStats(Counter(self.stats.forwarded), Counter(self.stats.dropped), self.stats.connections)

    # --- the loop -------------------------------------------------------------------------------

    def _run(self) -> None:
        while not self._stop.is_set():
            timeout = 0.05
            pair = self._pair
            if pair is not None:
                dues = [d.queue[0][0] for d in pair if d.queue]
                if dues:
                    timeout = max(0.0, min(timeout, min(dues) - time.monotonic()))
            readable = [self._listener] + ([d.src for d in pair] if pair else [])
            try:
                ready, _, _ = select.select(readable, [], [], timeout)
            except (OSError, ValueError):
                self._drop_pair()
                continue
            if self._listener in ready:
                self._accept()
            if pair is not None and pair is self._pair:
                for d in pair:
                    if d.src in ready and not self._read(d):
                        self._drop_pair()
                        break
            if self._pair is not None and not self._send_due():
                self._drop_pair()

    def _accept(self) -> None:
        client, _ = self._listener.accept()
        try:
            upstream = socket.create_connection(self.upstream, timeout=1.0)
        except OSError:
            client.close()  # no plant: the client sees a closed connection and retries, as without the shim
            return
        self._drop_pair()  # one client at a time, as the plant itself serves one
        for s in (client, upstream):
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            s.settimeout(1.0)
        self._pair = (_Direction(UP, client, upstream), _Direction(DOWN, upstream, client))
        with self.lock:
            self.stats.connections += 1

    def _read(self, d: _Direction) -> bool:
        try:
            data = d.src.recv(65536)
        except OSError:
            return False
        if not data:
            return False
        d.buffer += data
        now = time.monotonic()
        lossy = d.name in self.directions
        for msgid, frame in split_frames(d.buffer):
            if msgid is not None and lossy and self.rng.random() < self.loss:
                with self.lock:
                    self.stats.dropped[(d.name, msgid)] += 1
                continue
            delay = self.delay_s + (self.rng.uniform(0.0, self.jitter_s) if self.jitter_s > 0 else 0.0)
            due = max(d.last_due, now + delay) if lossy else now  # never ahead of the frame before it
            d.last_due = due
            d.order += 1
            heapq.heappush(d.queue, (due, d.order, frame))
            with self.lock:
                self.stats.forwarded[(d.name, msgid)] += 1
        return True

    def _send_due(self) -> bool:
        assert self._pair is not None
        now = time.monotonic()
        for d in self._pair:
            chunk = bytearray()
            while d.queue and d.queue[0][0] <= now:
                chunk += heapq.heappop(d.queue)[2]
            if chunk:
                try:
                    d.dst.sendall(chunk)
                except OSError:
                    return False
        return True

    def _drop_pair(self) -> None:
        pair, self._pair = self._pair, None
        if pair is not None:
            for s in (pair[0].src, pair[0].dst):
                s.close()
