"""SITL timing benchmark: lockstep speed, realtime loop timing and a GCS flood, of the real `ndido-sitl` processes.

Each run is the real launcher (`python -m sitl_plant.launcher`, which starts the plant and the autopilot as
child processes) with a ground station in this process on a real UDP socket: it sends a GCS HEARTBEAT at 1 Hz
and, as a GCS does during a maneuver, asks ATTITUDE, NDIDO_OBSERVER and NDIDO_FLIGHT_STATE at 100 Hz of sim time
with MAV_CMD_SET_MESSAGE_INTERVAL. Every figure stands beside a reference measured in the same run:

* lockstep, `--speed max`: the real-time factor (sim seconds per wall second, from the sim-time stamps of the
  ATTITUDE stream against this process's clock) over --sim-seconds, and the plant <-> autopilot exchanges per
  second (100 per sim second) as a share of the bare ceiling: HIL_SENSOR -> HIL_ACTUATOR_CONTROLS between two
  processes doing nothing but pymavlink's encode and parse over the same kind of socket (TCP on 127.0.0.1,
  TCP_NODELAY, select then recv), timed just before and just after (target: 0.8 of it). Also the CPU time each
  child spent per exchange (from /proc, Linux): a figure that other load disturbs far less than the rate;
* realtime, `--clock realtime --speed 1`: over --seconds (default 600, the issue's 10 minutes), the
  autopilot's own figures, parsed from its exit summary (its STATUSTEXT reports as a fallback):
  overruns, period jitter p50/p99/max, compute and sensor-to-actuator latency, each beside its
  target (0 overruns, jitter p99 0.5 ms, compute p99 0.5 ms, latency p99 2 ms). Beside them, the
  machine's floor: a bare 100 Hz loop in this process (no sockets, ~0.1 ms of work per period, the
  autopilot's sleep-then-spin wait) run just before, whose lateness no SITL code can beat. On a VM
  whose virtual CPUs the host stops now and then, that floor, not the SITL, sets the p99;
* flood, `--speed 1` in lockstep and in realtime: tests/link_fuzz.py sends --flood-rate (30 000) datagrams a
  second of every kind it has (garbage, truncated, oversized, bit-flipped and re-checksummed frames, valid
  messages of every handled type with extreme values, unsolicited ones) to the autopilot's GCS socket for
  --flood-seconds, after a window without it. Figures: the vehicle clock (ATTITUDE.time_boot_ms against the
  wall time it arrived, the least-delayed sample of the first and last second) over wall time, flooded and
  not (target: >= 0.9 at --speed 1); the largest gap between heartbeats and the wall seconds without one
  (target: none); the datagrams the kernel dropped at the autopilot's socket (/proc/net/udp) and what the
  autopilot says it read and dropped; in realtime the overruns, those the autopilot blames on the GCS link
  apart (target 0) from the rest, the machine's stalls (see the bare loop's floor).

The GCS reads every datagram but decodes only the few it needs (the ATTITUDE timestamp from its raw
payload, COMMAND_ACK, STATUSTEXT, HEARTBEAT): on a 2-core machine a GCS that decoded 15 k messages/s would
take the CPU the SITL is being timed on. A benchmark: it prints figures and ratios; the lockstep case also prints
issue 25's verdict, PASS or FAIL, of its 0.8 share with the load average beside it.
Run: `.venv/bin/python bench/sitl_timing.py [--seconds 30] [--only lockstep|realtime|flood] [--repeats N] [--json]`.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import select
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import mavlink_bridge  # noqa: F401  (MAVLink 2 before pymavlink is imported)
from flight_model.measurements import SENSOR_MODELS
from mavlink_bridge.generated import ndido as mavlink
from mavlink_bridge.identities import AUTOPILOT_COMPONENT

REPO = Path(__file__).resolve().parent.parent
FLOODER = REPO / "tests" / "link_fuzz.py"
TARGET_CEILING_SHARE = 0.8  # lockstep exchanges/s over the bare pymavlink exchange's
TARGET_FLOOD_CLOCK = 0.9  # vehicle clock over wall time under the flood, at --speed 1
FLOOD_KINDS = ("random", "truncated", "oversized", "bitflip", "crc-extra", "extreme", "unsolicited")
CONTROL_WINDOW_S = 3.0  # the flood runs' unflooded window, before the flood
TARGETS_MS = {"jitter": 0.5, "compute": 0.5, "latency": 2.0}  # p99 targets
STREAMS = (
    mavlink.MAVLINK_MSG_ID_ATTITUDE,
    mavlink.MAVLINK_MSG_ID_NDIDO_OBSERVER,
    mavlink.MAVLINK_MSG_ID_NDIDO_FLIGHT_STATE,
)
STREAM_INTERVAL_US = 10_000  # 100 Hz of sim time: every control period
CONTROL_PERIOD_S = 0.01
STARTUP_TIMEOUT_S = 300.0  # a cold numba cache compiles both children
STOP_TIMEOUT_S = 20.0
GCS_HEARTBEAT_S = 1.0
RCVBUF_BYTES = 8 << 20
CLOCK_TICKS = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
MAVLINK2_STX = 0xFD
HEADER_LEN = 10  # MAVLink 2: STX len incompat compat seq sysid compid msgid[3]
SIGNATURE_LEN = 13
DECODED = {mavlink.MAVLINK_MSG_ID_COMMAND_ACK, mavlink.MAVLINK_MSG_ID_STATUSTEXT, mavlink.MAVLINK_MSG_ID_HEARTBEAT}
N_CONTROLS = 16  # HIL_ACTUATOR_CONTROLS.controls

_SUMMARY_STEPS = re.compile(r"RT (\d+) steps, (\d+) overruns(?: \((\d+) by the GCS link\))?")
_SUMMARY_GCS = re.compile(r"GCS datagrams read (\d+), dropped (\d+)")
_SUMMARY_SERIES = re.compile(r"RT (jitter|period|compute|latency) ms p50 ([\d.]+) p99 ([\d.]+) max ([\d.]+)")
_SUMMARY_PERIODS = re.compile(r"(\d+) control periods \(([\d.]+) s\) in ([\d.]+) s wall")


class BenchGcs:
    """A ground station on a UDP socket the autopilot sends to (udpout from its side)."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # 100 Hz of three streams at 50x real time is 15 k datagrams/s: room for this process's pauses.
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
        self.sock.bind(("127.0.0.1", 0))
        self.port: int = self.sock.getsockname()[1]
        self.peer: tuple[str, int] | None = None
        self.mav: Any = mavlink.MAVLink(self, srcSystem=255, srcComponent=190)
        self.parser: Any = mavlink.MAVLink(None, 0, 0)
        self.parser.robust_parsing = True
        self.datagrams = 0
        self.attitudes: list[tuple[float, int]] = []  # (wall time of receipt, time_boot_ms)
        self.record_attitudes = False
        self.acks: dict[int, int] = {}  # command -> last final result
        self.statustexts: list[str] = []
        self.heartbeats: list[float] = []  # wall times the autopilot's HEARTBEATs arrived
        self._next_heartbeat = 0.0

    def write(self, buf: bytes) -> None:  # the encoder's output file
        if self.peer is not None:
            self.sock.sendto(buf, self.peer)

    def pump(self, timeout: float) -> None:
        """Heartbeat when due, then read every datagram that arrives within timeout."""
        now = time.monotonic()
        if self.peer is not None and now >= self._next_heartbeat:
            self._next_heartbeat = now + GCS_HEARTBEAT_S
            self.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE)
        ready, _, _ = select.select([self.sock], [], [], timeout)
        if not ready:
            return
        while True:
            try:
                data, addr = self.sock.recvfrom(65536, socket.MSG_DONTWAIT)
            except BlockingIOError:
                return
            self.datagrams += 1
            if self.peer is None:
                self.peer = (addr[0], addr[1])
            self._packets(data, time.monotonic())

    def _packets(self, data: bytes, now: float) -> None:
        """Walk the packets of one datagram, decoding only those the benchmark needs."""
        i = 0
        while i + HEADER_LEN <= len(data) and data[i] == MAVLINK2_STX:
            length = data[i + 1]
            end = i + HEADER_LEN + length + 2 + (SIGNATURE_LEN if data[i + 2] & 1 else 0)
            msg_id = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
            if msg_id == mavlink.MAVLINK_MSG_ID_ATTITUDE and self.record_attitudes:
                # time_boot_ms is ATTITUDE's first field; MAVLink 2 may have cut the payload's trailing zeros.
                payload = data[i + HEADER_LEN : i + HEADER_LEN + min(length, 4)].ljust(4, b"\0")
                self.attitudes.append((now, struct.unpack("<I", payload)[0]))
            elif msg_id in DECODED:
                self._decode(data[i:end])
            i = end

    def _decode(self, packet: bytes) -> None:
        msg = self.parser.parse_char(packet)
        while msg is not None:
            kind = msg.get_type()
            if kind == "COMMAND_ACK" and msg.result != mavlink.MAV_RESULT_IN_PROGRESS:
                self.acks[msg.command] = msg.result
            elif kind == "STATUSTEXT":
                self.statustexts.append(msg.text)
            elif kind == "HEARTBEAT" and msg.get_srcComponent() == AUTOPILOT_COMPONENT:
                self.heartbeats.append(time.monotonic())
            msg = self.parser.parse_char(b"")

    def wait_for_vehicle(self, timeout: float) -> None:
        end = time.monotonic() + timeout
        while self.peer is None and time.monotonic() < end:
            self.pump(0.1)
        if self.peer is None:
            raise RuntimeError("the autopilot sent nothing to the GCS port")

    def set_streams(self, timeout: float = 10.0) -> None:
        """SET_MESSAGE_INTERVAL for each stream, resent until ACCEPTED (UDP may lose either way)."""
        for msg_id in STREAMS:
            self.acks.pop(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, None)
            end = time.monotonic() + timeout
            confirmation = 0
            while mavlink.MAV_CMD_SET_MESSAGE_INTERVAL not in self.acks:
                if time.monotonic() > end:
                    raise RuntimeError(f"no ACK for SET_MESSAGE_INTERVAL {msg_id}")
                self.mav.command_long_send(
                    1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, confirmation, msg_id, STREAM_INTERVAL_US, 0, 0, 0, 0, 0
                )
                confirmation = min(confirmation + 1, 255)
                wait_end = time.monotonic() + 0.5
                while mavlink.MAV_CMD_SET_MESSAGE_INTERVAL not in self.acks and time.monotonic() < wait_end:
                    self.pump(0.02)
            result = self.acks[mavlink.MAV_CMD_SET_MESSAGE_INTERVAL]
            if result != mavlink.MAV_RESULT_ACCEPTED:
                raise RuntimeError(f"SET_MESSAGE_INTERVAL {msg_id}: result {result}")

    def close(self) -> None:
        self.sock.close()


class Sitl:
    """`python -m sitl_plant.launcher` in a session of its own, stopped with SIGTERM to its group."""

    def __init__(self, gcs_port: int, log_dir: Path, extra: list[str]) -> None:
        self.log_dir = log_dir
        self.stdout_path = log_dir / "launcher.stdout"
        argv = [sys.executable, "-m", "sitl_plant.launcher", "--plant-port", "0"]
        argv += ["--gcs", f"udpout:127.0.0.1:{gcs_port}", "--log-dir", str(log_dir / "run"), *extra]
        with self.stdout_path.open("w") as out, (log_dir / "launcher.stderr").open("w") as err:
            self.proc = subprocess.Popen(argv, cwd=REPO, stdout=out, stderr=err, start_new_session=True)
        self.pids: dict[str, int] = {}

    def cpu_seconds(self) -> dict[str, float]:
        """User + system CPU time of each child so far (Linux /proc; NaN where unreadable)."""
        return _cpu_seconds(self.pids)

    def wait_started(self, timeout: float = STARTUP_TIMEOUT_S) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            text = self.stdout_path.read_text()
            pids = dict(re.findall(r"^ndido-sitl: (plant|autopilot) .*\(pid (\d+)\)", text, re.M))
            if len(pids) == 2:
                self.pids = {name: int(pid) for name, pid in pids.items()}
                return
            if self.proc.poll() is not None:
                raise RuntimeError(f"the launcher exited with {self.proc.returncode}: {self.stderr_tail()}")
            time.sleep(0.1)
        raise RuntimeError(f"the launcher did not start both children: {self.stderr_tail()}")

    def stderr_tail(self) -> str:
        return (self.log_dir / "launcher.stderr").read_text()[-2000:]

    def stop(self) -> int:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout=STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
        return self.proc.returncode

    def autopilot_stdout(self) -> str:
        path = self.log_dir / "run" / "autopilot.stdout"
        return path.read_text() if path.exists() else ""


# --- the bare ceiling -----------------------------------------------------------------------------


@dataclass
class BareExchange:
    exchanges_per_s: float
    cpu_us_per_exchange: dict[str, float]  # plant side (this process), autopilot side (the child)


def bare_peer(port: int) -> None:
    """The bare exchange's autopilot (a child process): answer each HIL_SENSOR with HIL_ACTUATOR_CONTROLS."""
    sock = socket.create_connection(("127.0.0.1", port))
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    sock.setblocking(False)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    parser = mavlink.MAVLink(None, 0, 0)
    controls = [0.0] * N_CONTROLS
    while (msgs := _bare_receive(sock, parser)) is not None:
        for msg in msgs:
            if msg.get_msgId() == mavlink.MAVLINK_MSG_ID_HIL_SENSOR:
                answer = mavlink.MAVLink_hil_actuator_controls_message(msg.time_usec, controls, 129, 0)
                sock.sendall(answer.pack(mav))
                mav.seq = (mav.seq + 1) % 256


def _bare_receive(sock: socket.socket, parser: Any) -> list[Any] | None:
    """The bare exchange's read, on either end: wait for data, then every message in it; None once the peer has
    closed."""
    while True:
        select.select([sock], [], [], 1.0)
        try:
            data = sock.recv(65536)
        except BlockingIOError:
            continue
        if not data:
            return None
        msgs, msg = [], parser.parse_char(data)
        while msg is not None:  # parse_char hands out one message per call: drain to None
            msgs.append(msg)
            msg = parser.parse_char(b"")
        return msgs


def bare_exchange(seconds: float) -> BareExchange:
    """HIL_SENSOR -> HIL_ACTUATOR_CONTROLS between this process and a child, pymavlink's encode and parse and the
    sockets' calls alone: the ceiling a lockstep exchange of Python processes on this machine has."""
    listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    listener.bind(("127.0.0.1", 0))
    listener.listen(1)
    child = subprocess.Popen([sys.executable, __file__, "--bare-peer", str(listener.getsockname()[1])], cwd=REPO)
    try:
        listener.settimeout(60.0)
        sock, _ = listener.accept()
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.setblocking(False)
        mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=200)
        parser = mavlink.MAVLink(None, 0, 0)
        sensor = mavlink.MAVLink_hil_sensor_message(
            0, 0.1, 0.2, -9.8, 0.01, 0.02, 0.03, 0, 0, 0, 701.1, 245.1, 3e3, -4.5, 0x1FFF, 0
        )

        def exchange(t_us: int) -> None:
            sensor.time_usec = t_us
            sock.sendall(sensor.pack(mav))
            mav.seq = (mav.seq + 1) % 256
            while (msgs := _bare_receive(sock, parser)) is not None:
                for msg in msgs:
                    if msg.get_msgId() == mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS and msg.time_usec == t_us:
                        return
            raise RuntimeError("the bare exchange's peer closed its socket")

        n, t_us = 0, 0
        warm_end = time.monotonic() + 0.5
        while time.monotonic() < warm_end:
            t_us += 10_000
            exchange(t_us)
        cpu0, t0 = _cpu_seconds({"plant": os.getpid(), "autopilot": child.pid}), time.monotonic()
        while time.monotonic() - t0 < seconds:
            for _ in range(100):
                t_us += 10_000
                exchange(t_us)
            n += 100
        wall = time.monotonic() - t0
        cpu1 = _cpu_seconds({"plant": os.getpid(), "autopilot": child.pid})
        sock.close()
    finally:
        listener.close()
        with contextlib.suppress(subprocess.TimeoutExpired):
            child.wait(timeout=5.0)
        if child.poll() is None:
            child.kill()
            child.wait()
    return BareExchange(n / wall, {k: 1e6 * (cpu1[k] - cpu0[k]) / n for k in cpu0})


def _cpu_seconds(pids: dict[str, int]) -> dict[str, float]:
    """User + system CPU time of each process so far (Linux /proc; NaN where unreadable)."""
    out = {}
    for name, pid in pids.items():
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
            out[name] = (int(fields[11]) + int(fields[12])) / CLOCK_TICKS
        except (OSError, IndexError, ValueError):
            out[name] = float("nan")
    return out


# --- lockstep -------------------------------------------------------------------------------------


@dataclass
class LockstepResult:
    sim_seconds: float
    wall_seconds: float
    real_time_factor: float
    exchanges_per_s: float
    ceiling_exchanges_per_s: float  # the bare exchange's, the mean of the runs before and after
    ceiling_runs: list[float]
    ceiling_share: float  # exchanges_per_s / ceiling: >= TARGET_CEILING_SHARE meets the target
    target_share: float
    attitude_coverage: float  # fraction of the periods whose ATTITUDE the GCS received
    gcs_datagrams_per_s: float
    cpu_us_per_exchange: dict[str, float]  # plant, autopilot: CPU time (user + system) per exchange
    ceiling_cpu_us_per_exchange: dict[str, float]
    autopilot_summary: str


def run_lockstep(sim_seconds: float, sensors: str, tmp: Path, ceiling_seconds: float) -> LockstepResult:
    before = bare_exchange(ceiling_seconds)
    gcs = BenchGcs()
    sitl = Sitl(gcs.port, tmp, ["--speed", "max", "--sensors", sensors])
    try:
        sitl.wait_started()
        gcs.wait_for_vehicle(60.0)
        gcs.set_streams()
        gcs.pump(0.2)  # the streams have started at the new rate
        gcs.record_attitudes = True
        datagrams0 = gcs.datagrams
        while not gcs.attitudes:
            gcs.pump(0.1)
        cpu0 = sitl.cpu_seconds()
        t0_wall, t0_ms = gcs.attitudes[0]
        end_ms = t0_ms + round(sim_seconds * 1e3)
        deadline = time.monotonic() + max(120.0, 10.0 * sim_seconds)  # even at 0.1x real time
        while gcs.attitudes[-1][1] < end_ms and time.monotonic() < deadline:
            gcs.pump(0.05)
        t1_wall, t1_ms = gcs.attitudes[-1]
        cpu1 = sitl.cpu_seconds()
        datagrams = gcs.datagrams - datagrams0
    finally:
        sitl.stop()
        gcs.close()
    after = bare_exchange(ceiling_seconds)
    sim = (t1_ms - t0_ms) * 1e-3
    wall = t1_wall - t0_wall
    rtf = sim / wall if wall > 0 else float("nan")
    periods = round(sim / CONTROL_PERIOD_S) + 1
    received = sum(1 for _, ms in gcs.attitudes if t0_ms <= ms <= t1_ms)
    summary = next((m.group(0) for m in _SUMMARY_PERIODS.finditer(sitl.autopilot_stdout())), "")
    exchanges = max(1, periods - 1)
    cpu = {name: 1e6 * (cpu1[name] - cpu0[name]) / exchanges for name in cpu0}
    ceiling = 0.5 * (before.exchanges_per_s + after.exchanges_per_s)
    return LockstepResult(
        sim_seconds=sim,
        wall_seconds=wall,
        real_time_factor=rtf,
        exchanges_per_s=rtf / CONTROL_PERIOD_S,
        ceiling_exchanges_per_s=ceiling,
        ceiling_runs=[before.exchanges_per_s, after.exchanges_per_s],
        ceiling_share=rtf / CONTROL_PERIOD_S / ceiling,
        target_share=TARGET_CEILING_SHARE,
        attitude_coverage=received / periods,
        gcs_datagrams_per_s=datagrams / wall if wall > 0 else float("nan"),
        cpu_us_per_exchange=cpu,
        ceiling_cpu_us_per_exchange={
            k: 0.5 * (before.cpu_us_per_exchange[k] + v) for k, v in after.cpu_us_per_exchange.items()
        },
        autopilot_summary=summary,
    )


# --- realtime -------------------------------------------------------------------------------------


@dataclass
class Series:
    p50_ms: float
    p99_ms: float
    max_ms: float
    target_p99_ms: float
    ratio: float  # p99 / target: <= 1 meets it


@dataclass
class RealtimeResult:
    seconds: float
    steps: int
    overruns: int
    source: str  # "exit summary" or "statustext"
    series: dict[str, Series] = field(default_factory=dict)
    machine_floor: dict[str, float] = field(default_factory=dict)  # bare_loop_floor's figures


def parse_timing(lines: list[str]) -> tuple[int, int, dict[str, tuple[float, float, float]]] | None:
    """(steps, overruns, {series: (p50, p99, max)}) from the autopilot's "RT ..." lines, or None."""
    steps = None
    series: dict[str, tuple[float, float, float]] = {}
    for line in lines:
        if (m := _SUMMARY_STEPS.search(line)) is not None:
            steps = int(m.group(1)), int(m.group(2))
        elif (m := _SUMMARY_SERIES.search(line)) is not None:
            series[m.group(1)] = (float(m.group(2)), float(m.group(3)), float(m.group(4)))
    if steps is None:
        return None
    return steps[0], steps[1], series


def run_realtime(seconds: float, sensors: str, tmp: Path, floor_seconds: float) -> RealtimeResult:
    floor = bare_loop_floor(floor_seconds) if floor_seconds > 0 else {}
    gcs = BenchGcs()
    sitl = Sitl(gcs.port, tmp, ["--clock", "realtime", "--speed", "1", "--sensors", sensors])
    try:
        sitl.wait_started()
        gcs.wait_for_vehicle(60.0)
        gcs.set_streams()
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            gcs.pump(0.1)
    finally:
        sitl.stop()
        gcs.close()
    # The exit summary covers the whole run; without it (the autopilot killed), the last periodic report.
    summary = [line for line in sitl.autopilot_stdout().splitlines() if line.startswith("ndido-autopilot: RT ")]
    parsed, source = parse_timing(summary), "exit summary"
    if parsed is None:
        last = max((i for i, t in enumerate(gcs.statustexts) if _SUMMARY_STEPS.search(t)), default=None)
        parsed = parse_timing(gcs.statustexts[last:]) if last is not None else None
        source = "statustext (last report only)"
    if parsed is None:
        raise RuntimeError(f"no timing figures from the autopilot: {sitl.stderr_tail()}")
    steps, overruns, stats = parsed
    result = RealtimeResult(seconds=seconds, steps=steps, overruns=overruns, source=source, machine_floor=floor)
    for name, target in TARGETS_MS.items():
        if name in stats:
            p50, p99, worst = stats[name]
            result.series[name] = Series(p50, p99, worst, target, p99 / target)
    return result


def bare_loop_floor(seconds: float) -> dict[str, float]:
    """Lateness (ms) of a bare 100 Hz timer loop waiting as the autopilot does: select, then spin."""
    from ndido_process.realtime import spin_until, wait_timeout

    late, steps, overruns = [], 0, 0
    deadline = time.monotonic() + CONTROL_PERIOD_S
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        timeout = wait_timeout(deadline, time.monotonic(), 1.0)
        if timeout > 0.0:
            select.select([], [], [], timeout)
        now = spin_until(deadline)
        if now < deadline:
            continue
        late.append(now - deadline)
        sum(range(2000))  # about the autopilot's compute per step
        steps += 1
        deadline += CONTROL_PERIOD_S
        if now >= deadline:
            overruns += 1
            deadline = now + CONTROL_PERIOD_S
    late.sort()
    n = len(late)
    return {
        "seconds": seconds,
        "steps": steps,
        "overruns": overruns,
        "p50_ms": 1e3 * late[n // 2],
        "p99_ms": 1e3 * late[min(n - 1, int(n * 0.99))],
        "max_ms": 1e3 * late[-1],
    }


# --- flood --------------------------------------------------------------------------------------


@dataclass
class FloodResult:
    clock: str
    seconds: float
    sent: int
    sent_per_s: float
    clock_rate: float  # vehicle clock over wall time during the flood
    clock_rate_unflooded: float  # in the window before it
    target_clock_rate: float
    heartbeats: int
    max_heartbeat_gap_s: float
    seconds_without_heartbeat: int  # whole wall seconds of the flood in which no heartbeat arrived
    kernel_drops: int | None  # datagrams the kernel dropped at the autopilot's GCS socket (/proc/net/udp)
    autopilot_gcs: str  # the autopilot's own count (its exit summary), where it has one
    steps: int | None = None  # realtime: the whole run's steps and overruns, and those blamed on the GCS link
    overruns: int | None = None
    gcs_overruns: int | None = None
    machine_floor: dict[str, float] = field(default_factory=dict)  # realtime: bare_loop_floor just before


def clock_rate(samples: list[tuple[float, int]], start: float, end: float) -> float:
    """Sim seconds per wall second between the least-delayed ATTITUDE (wall time minus sim time smallest) of
    the first and of the last second of [start, end]: a sample's delay is never negative, so the least-delayed
    of a second's ~100 is within a millisecond or two of its send, even on a loaded machine."""
    window = [(w, ms * 1e-3) for w, ms in samples if start <= w <= end]
    first = [x for x in window if x[0] < start + 1.0]
    last = [x for x in window if x[0] > end - 1.0]
    if not first or not last:
        return float("nan")
    w0, s0 = min(first, key=lambda x: x[0] - x[1])
    w1, s1 = min(last, key=lambda x: x[0] - x[1])
    return (s1 - s0) / (w1 - w0) if w1 > w0 else float("nan")


def udp_drops(port: int) -> int | None:
    """The kernel's drop count of the UDP socket bound to 127.0.0.1:port (Linux /proc/net/udp), or None."""
    try:
        lines = Path("/proc/net/udp").read_text().splitlines()[1:]
    except OSError:
        return None
    local = f"0100007F:{port:04X}"
    for line in lines:
        fields = line.split()
        if len(fields) >= 13 and fields[1] == local:
            return int(fields[-1])
    return None


def run_flood(clock: str, seconds: float, rate: float, sensors: str, tmp: Path) -> FloodResult:
    floor = bare_loop_floor(seconds) if clock == "realtime" else {}
    gcs = BenchGcs()
    sitl = Sitl(gcs.port, tmp, ["--clock", clock, "--speed", "1", "--sensors", sensors])
    try:
        sitl.wait_started()
        gcs.wait_for_vehicle(60.0)
        gcs.set_streams()
        gcs.record_attitudes = True
        control_start = time.monotonic()
        while time.monotonic() < control_start + CONTROL_WINDOW_S:
            gcs.pump(0.01)
        assert gcs.peer is not None
        kinds = [arg for kind in FLOOD_KINDS for arg in ("--kind", kind)]
        argv = [
            sys.executable,
            str(FLOODER),
            "--port",
            str(gcs.peer[1]),
            "--seconds",
            str(seconds),
            "--rate",
            str(rate),
        ]
        # At nice 19, as in the tests: an attacker's CPU is not the vehicle's, and on a 2-core machine a flooder at
        # normal priority would take the CPU the loops being measured need.
        flooder = subprocess.Popen(
            [*argv, "--nice", "19", *kinds], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        while flooder.poll() is None:
            gcs.pump(0.01)
        out, err = flooder.communicate(timeout=30)
        if flooder.returncode != 0:
            raise RuntimeError(f"the flooder failed: {err[-2000:]}")
        sent = json.loads(out)
        flood_start, flood_end = sent["start"], sent["start"] + sent["seconds"]  # its sending, not its start-up
        drops = udp_drops(gcs.peer[1])
        beats = [t for t in gcs.heartbeats if flood_start <= t <= flood_end]
    finally:
        sitl.stop()
        gcs.close()
    gaps = [b - a for a, b in zip([flood_start, *beats], [*beats, flood_end], strict=True)]
    silent = sum(
        1
        for k in range(int(flood_end - flood_start))
        if not any(flood_start + k <= t < flood_start + k + 1 for t in beats)
    )
    stdout = sitl.autopilot_stdout()
    summary = [line for line in stdout.splitlines() if line.startswith("ndido-autopilot: ")]
    gcs_line = next((m.group(0) for line in summary if (m := _SUMMARY_GCS.search(line)) is not None), "")
    result = FloodResult(
        clock=clock,
        seconds=flood_end - flood_start,
        sent=sent["total"],
        sent_per_s=sent["rate"],
        clock_rate=clock_rate(gcs.attitudes, flood_start, flood_end),
        clock_rate_unflooded=clock_rate(gcs.attitudes, control_start, control_start + CONTROL_WINDOW_S),
        target_clock_rate=TARGET_FLOOD_CLOCK,
        heartbeats=len(beats),
        max_heartbeat_gap_s=max(gaps),
        seconds_without_heartbeat=silent,
        kernel_drops=drops,
        autopilot_gcs=gcs_line,
        machine_floor=floor,
    )
    if clock == "realtime":
        steps = next((m for line in summary if (m := _SUMMARY_STEPS.search(line)) is not None), None)
        if steps is not None:
            result.steps, result.overruns = int(steps.group(1)), int(steps.group(2))
            result.gcs_overruns = int(steps.group(3)) if steps.group(3) is not None else None
    return result


# --- output ---------------------------------------------------------------------------------------


def _load_average() -> str:
    """The machine's 1, 5 and 15 minute load averages: other work on a shared machine takes the cores timed here."""
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def print_lockstep(r: LockstepResult) -> None:
    print(f"lockstep --speed max, {r.sim_seconds:.1f} sim s in {r.wall_seconds:.2f} s wall:")
    print(f"  real-time factor {r.real_time_factor:7.1f}x")
    runs = " and ".join(f"{x:.0f}" for x in r.ceiling_runs)
    print(
        f"  exchanges/s      {r.exchanges_per_s:7.0f}    bare pymavlink exchange {r.ceiling_exchanges_per_s:.0f} "
        f"(before and after: {runs})"
    )
    print(
        f"  target: exchanges/s >= {r.target_share:g} x the bare exchange's (measured in this run); ours "
        f"{r.exchanges_per_s:.0f}, reference {r.ceiling_exchanges_per_s:.0f}, ratio {r.ceiling_share:.2f}: "
        f"{'PASS' if r.ceiling_share >= r.target_share else 'FAIL'}   (load average {_load_average()})"
    )
    cpu = ", ".join(f"{name} {us:.0f} us" for name, us in r.cpu_us_per_exchange.items())
    bare = ", ".join(f"{name} {us:.0f} us" for name, us in r.ceiling_cpu_us_per_exchange.items())
    print(f"  CPU per exchange: {cpu}   (bare exchange: {bare})")
    print(f"  GCS: {r.gcs_datagrams_per_s:.0f} datagrams/s, ATTITUDE coverage {r.attitude_coverage:.1%}")
    if r.autopilot_summary:
        print(f"  autopilot: {r.autopilot_summary}")


def print_realtime(r: RealtimeResult) -> None:
    print(f"realtime --speed 1, {r.seconds:g} s ({r.steps} steps; figures from the autopilot's {r.source}):")
    print(f"  overruns         {r.overruns:7d}    target 0        {'meets' if r.overruns == 0 else 'misses'}")
    for name, s in r.series.items():
        print(
            f"  {name:<8} ms  p50 {s.p50_ms:7.3f}  p99 {s.p99_ms:7.3f}  max {s.max_ms:8.3f}   "
            f"target p99 {s.target_p99_ms:g}   ratio {s.ratio:.2f}  (<= 1 meets)"
        )
    f = r.machine_floor
    if f:
        print(
            f"  machine floor, bare 100 Hz loop over {f['seconds']:g} s: {f['overruns']} overruns, lateness ms "
            f"p50 {f['p50_ms']:.3f}  p99 {f['p99_ms']:.3f}  max {f['max_ms']:.3f}"
        )


def print_flood(r: FloodResult) -> None:
    print(f"flood of the GCS port, {r.clock} --speed 1: {r.sent} datagrams in {r.seconds:.1f} s ({r.sent_per_s:.0f}/s)")
    meets = "meets" if r.clock_rate >= r.target_clock_rate else "misses"
    print(
        f"  vehicle clock / wall clock {r.clock_rate:.3f}   target >= {r.target_clock_rate:g}   {meets}   "
        f"(unflooded, just before: {r.clock_rate_unflooded:.3f})"
    )
    print(
        f"  heartbeats {r.heartbeats}, largest gap {r.max_heartbeat_gap_s:.2f} s, "
        f"{r.seconds_without_heartbeat} wall seconds without one   target: none"
    )
    drops = (
        "unknown"
        if r.kernel_drops is None
        else f"{r.kernel_drops} ({r.kernel_drops / max(1, r.sent):.1%} of those sent)"
    )
    print(f"  kernel drops at the autopilot's socket {drops}; autopilot: {r.autopilot_gcs or 'no count (older build)'}")
    if r.overruns is not None:
        by_gcs = "not told apart (older build)" if r.gcs_overruns is None else f"{r.gcs_overruns}"
        print(
            f"  realtime overruns over the run: {r.overruns} of {r.steps} steps; by the GCS link: {by_gcs}   target 0; "
            "the rest are the machine's"
        )
    f = r.machine_floor
    if f:
        print(
            f"  machine floor, bare 100 Hz loop over {f['seconds']:g} s just before: {f['overruns']} overruns "
            f"of {f['steps']} steps, lateness ms p99 {f['p99_ms']:.3f} max {f['max_ms']:.3f}"
        )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sim-seconds", type=float, default=120.0, help="lockstep: sim seconds timed (default 120)")
    parser.add_argument("--seconds", type=float, default=600.0, help="realtime: wall seconds (default 600)")
    parser.add_argument("--only", choices=("lockstep", "realtime", "flood"), help="run one of the three")
    parser.add_argument(
        "--ceiling-seconds", type=float, default=5.0, help="lockstep: each bare exchange run's length (default 5)"
    )
    parser.add_argument(
        "--repeats",
        type=int,
        default=1,
        help="lockstep: runs (each with its own bare exchanges); the verdict is the median's",
    )
    parser.add_argument("--flood-seconds", type=float, default=5.0, help="flood: its length (default 5)")
    parser.add_argument("--flood-rate", type=float, default=30000.0, help="flood: datagrams/s (default 30000)")
    parser.add_argument("--bare-peer", type=int, help=argparse.SUPPRESS)  # the bare exchange's child
    parser.add_argument(
        "--floor-seconds", type=float, default=20.0, help="realtime: the bare loop's run before the SITL's (default 20)"
    )
    parser.add_argument("--sensors", choices=SENSOR_MODELS, default="realistic", help="plant sensors")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--log-dir", type=Path, help="keep the runs' logs here (default: a temporary directory)")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error(f"--repeats {args.repeats}: at least 1 run")
    if args.bare_peer is not None:
        bare_peer(args.bare_peer)
        return
    out: dict[str, Any] = {}
    with contextlib.ExitStack() as stack:
        if args.log_dir is not None:
            args.log_dir.mkdir(parents=True, exist_ok=True)
            tmp = str(args.log_dir)
        else:
            tmp = stack.enter_context(tempfile.TemporaryDirectory(prefix="sitl-timing-"))
        if args.only in (None, "lockstep"):
            runs = []
            for i in range(args.repeats):
                (Path(tmp) / f"lockstep-{i}").mkdir(exist_ok=True)
                runs.append(
                    run_lockstep(args.sim_seconds, args.sensors, Path(tmp) / f"lockstep-{i}", args.ceiling_seconds)
                )
                if not args.json:
                    print_lockstep(runs[-1])
            # On a loaded machine one run's share moves by a third: the verdict is the median run's.
            median = sorted(runs, key=lambda r: r.ceiling_share)[len(runs) // 2]
            out["lockstep"] = asdict(median)
            out["lockstep_runs"] = [asdict(r) for r in runs]
            if not args.json and len(runs) > 1:
                shares = ", ".join(f"{r.ceiling_share:.2f}" for r in runs)
                verdict = "PASS" if median.ceiling_share >= median.target_share else "FAIL"
                print(
                    f"lockstep, {len(runs)} runs: shares {shares}; median {median.ceiling_share:.2f} "
                    f"(target {median.target_share:g}): {verdict}"
                )
        if args.only in (None, "realtime"):
            (Path(tmp) / "realtime").mkdir(exist_ok=True)
            realtime = run_realtime(args.seconds, args.sensors, Path(tmp) / "realtime", args.floor_seconds)
            out["realtime"] = asdict(realtime)
            if not args.json:
                print_realtime(realtime)
        if args.only in (None, "flood"):
            out["flood"] = []
            for clock in ("lockstep", "realtime"):
                (Path(tmp) / f"flood-{clock}").mkdir(exist_ok=True)
                flood = run_flood(
                    clock, args.flood_seconds, args.flood_rate, args.sensors, Path(tmp) / f"flood-{clock}"
                )
                out["flood"].append(asdict(flood))
                if not args.json:
                    print_flood(flood)
    if args.json:
        print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
