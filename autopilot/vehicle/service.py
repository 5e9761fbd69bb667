"""The autopilot's event loop: one process, one thread, one select loop over the plant link and the GCS links.

  plant (TCP client, default tcp:127.0.0.1:4560)   HIL_SENSOR & co. in, HIL_ACTUATOR_CONTROLS out
  GCS   (every --gcs; by default udpout 14550,      the vehicle side of MAVLink: heartbeat, telemetry,
         udpout 14540 and tcpin 5760, gcs_links)    parameters, commands, setpoints, maneuvers

Several GCS links, as PX4 and ArduPilot serve them (gcs_links.py): each link has its own stream rates, signing
state, statistics and share of the GCS budget. A message is handled with the link it came in on as the one to
answer: a command's ACK and replies, a parameter read or list, an upload's ACKs go there only. What changes the
vehicle for everyone is said on every link: HEARTBEAT and CURRENT_MODE on a mode change, a changed parameter's
PARAM_VALUE, HOME_POSITION, STATUSTEXT. The GCS-lost failsafe hears a heartbeat on any link: it fires when
every link is silent.

Clocks: ``--clock lockstep`` (default) runs exactly one control period per HIL_SENSOR, so the plant
sets the pace and a scenario flies the periods ndido-sim flies, equal to the float32 rounding of the
wire; ``--clock realtime`` flies a period when each sample arrives, as PX4's rate controller runs on each
gyro sample, with a wall-clock watchdog that flies the previous sample again when the next is late or
lost (loop_timing.SampleSchedule), and measures its timing.

The service owns the links and the timers and wires them to the rest, one responsibility each:
  flight_computer   the FlightComputer: mode, law, maneuver, setpoints, failsafe state, and one control period
  airframe_config   the airframe flown, its default condition and nominal trim (as ndido-sim's)
  plant_data        plant messages -> the controller's sensor vector
  flight_control    the controller's arrays and controller_step (the simulator's own step)
  commander         custom modes, arming, setpoints (setpoint_acceptance checks them)
  maneuver          scenario validation, the onboard period-indexed runner
  reset_sequence    a plant reset's state machine
  telemetry         stream scheduler (control-period clock) and message builders
  failsafe          GCS and plant timeouts;  loop_timing  realtime stats;  plant_link  the plant connection
  gcs_budget        how much GCS input a control period reads and handles (both clocks): the plant exchange
                    and the control step keep at least 90 % of every period whatever arrives from a GCS
  cli               ``ndido-autopilot``'s command line

The GCS's messages go through one table from message type to handler, built at start from the services that
declare them (``HANDLERS``), named after the MAVLink microservices as MAVSDK names its plugins; a message not
addressed to us (addressing) or of a type no service declares is dropped:
  command_router    COMMAND_LONG/INT routing and COMMAND_ACK (the command protocol; MAVSDK's Action)
  vehicle_commands  arming, modes (and SET_MODE), law, resets, maneuvers;  stream_commands  rates and requests
  param_protocol    the parameter protocol over ParameterSet (Param)
  offboard          the setpoint messages (Offboard)
  maneuver_upload   NDIDO_MANEUVER_UPLOAD, the project's upload (as Mission uploads one)
  mission, ftp      the connect sequence's answers: no missions, no file system;  info  AUTOPILOT_VERSION
"""

from __future__ import annotations

import contextlib
import logging
import math
import select
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import mavlink_bridge  # noqa: F401  (sets MAVLINK20 before anything could import pymavlink.mavutil)
from autopilot.law.interface import CONTROL_PERIOD_S, MODE_RECOVER
from autopilot.vehicle import commander as modes
from autopilot.vehicle.addressing import addressed_to_us
from autopilot.vehicle.airframe_config import AirframeConfig
from autopilot.vehicle.command_router import ACCEPTED, FAILED, CommandRouter
from autopilot.vehicle.commander import FailsafeCause
from autopilot.vehicle.flight_computer import FlightComputer, Home
from autopilot.vehicle.ftp import Ftp
from autopilot.vehicle.gcs_budget import GCS_READ_MARGIN_S, GcsBudget
from autopilot.vehicle.gcs_links import GcsLinks, GcsPeer
from autopilot.vehicle.loop_timing import LoopTiming, SampleSchedule
from autopilot.vehicle.maneuver_upload import ManeuverUploads
from autopilot.vehicle.mission import Mission
from autopilot.vehicle.offboard import Offboard
from autopilot.vehicle.param_protocol import ParamProtocol
from autopilot.vehicle.plant_data import airspeed_from_diff_pressure
from autopilot.vehicle.plant_link import PlantLink
from autopilot.vehicle.reset_sequence import PLANT_ACK_TIMEOUT_S
from autopilot.vehicle.stream_commands import StreamCommands
from autopilot.vehicle.telemetry import (
    STOPPED,
    LinkStatus,
    PeriodClock,
    TelemetryBuilder,
    TelemetryScheduler,
    clamp_float32_fields,
)
from autopilot.vehicle.vehicle_commands import VehicleCommands
from flight_model.trim import Trim
from mavlink_bridge.generated import ndido as mavlink
from mavlink_bridge.identities import AUTOPILOT_COMPONENT, AUTOPILOT_SYSTEM, PLANT_ENDPOINT, VEHICLE_GCS_ENDPOINTS
from mavlink_bridge.link import Link, LinkStats, NoPeerError
from mavlink_bridge.statustext import StatusTextSender
from mavlink_bridge.struct_codec import Values
from ndido_process.realtime import GarbageSchedule, spin_until, wait_timeout

HEARTBEAT_PERIOD_S = 1.0
IDLE_STREAMS = (mavlink.MAVLINK_MSG_ID_SYS_STATUS, mavlink.MAVLINK_MSG_ID_CURRENT_MODE)  # sent while no period flies
IDLE_WAIT_S = 0.01  # longest select wait: bounds the latency of wall-clock housekeeping
# Lockstep: the failsafe and reset timers are checked at most this often (their timeouts are 100 ms and up),
# not on each of the thousands of periods a second of --speed max.
HOUSEKEEPING_S = 0.001
LOCKSTEP_FRESH_S = 1.0  # lockstep: plant data older than this is reported as absent (a paused plant)
# Lockstep: a period's telemetry may wait this long (wall clock) for the next periods' to share its datagram.
# At --speed max that is several periods per sendto instead of one; at --speed 1 it delays each by 2 ms.
# Realtime sends every period's at once: a later flush would be one more wake-up inside the timed loop.
TELEMETRY_LINGER_S = 0.002
GCS_DROP_REPORT_S = 10.0  # at most one STATUSTEXT (and log line) this often about GCS datagrams dropped

# The GCS-facing services, each declaring the message types it handles (HANDLERS: type -> its method); the
# service itself takes HEARTBEAT. GCS_MESSAGE_TYPES, at the end, lists them all.
GCS_SERVICES = (CommandRouter, ParamProtocol, VehicleCommands, Offboard, ManeuverUploads, Mission, Ftp)
MessageHandler = Callable[[Any], None]


def dispatch_table(*services: Any) -> dict[str, MessageHandler]:
    """Message type -> the bound method that handles it, from each service's HANDLERS; a type claimed twice is
    a wiring error, found at start."""
    table: dict[str, MessageHandler] = {}
    for service in services:
        for kind, method in service.HANDLERS.items():
            if kind in table:
                raise ValueError(f"{kind} is claimed by two services")
            table[kind] = getattr(service, method)
    return table


log = logging.getLogger("ndido.autopilot")


@dataclass(frozen=True)
class Options:
    plant: str = PLANT_ENDPOINT
    gcs: tuple[str, ...] = VEHICLE_GCS_ENDPOINTS
    clock: str = "lockstep"
    vehicle: str = "full-scale"
    rig: bool = False
    speed: float | None = None
    altitude: float | None = None
    rig_alpha_deg: float = 0.0
    law: str = "ndi-do"
    signing_key_file: str | None = None
    log_dir: str | None = None
    allow_remote: bool = False
    timing_report_s: float = 10.0

    @property
    def realtime(self) -> bool:
        return self.clock == "realtime"


class AutopilotService:
    HANDLERS: ClassVar[dict[str, str]] = {"HEARTBEAT": "_on_gcs_heartbeat"}  # the GCS-lost failsafe's input

    def __init__(self, options: Options, config: AirframeConfig, startup_trim: Trim, gcs: Link | GcsLinks) -> None:
        self.options = options
        self.links = gcs if isinstance(gcs, GcsLinks) else GcsLinks.from_links([gcs])
        self._reply_peer: GcsPeer | None = None  # the link whose message is being handled: answers go there
        self.realtime = options.realtime
        self.computer = FlightComputer(
            config,
            startup_trim,
            options.law,
            self.realtime,
            self.statustext,
            self._on_mode_change,
            self._on_home_change,
        )
        self.plant = PlantLink(options.plant, options.allow_remote)
        self.clock = PeriodClock()
        self.timing = LoopTiming()
        self.garbage = GarbageSchedule()
        self.builder = TelemetryBuilder(self.computer, self.clock, self.link_status)
        self.router = CommandRouter(
            self.send_gcs, self.statustext, current_link=lambda: self._reply_peer, send_to=self._send_to_link
        )
        self.param_protocol = ParamProtocol(
            self.computer.params, self.send_gcs, self.statustext, self.computer.on_param_change, self.broadcast
        )
        commands = VehicleCommands(
            self.computer,
            lambda: self.plant.connected,
            self.plant.send_reset,
            self.router.ack,
            self._param_value_announced,
        )
        commands.register(self.router)
        StreamCommands(self._scheduler_of, self.builder, self.clock).register(self.router)
        # One table, built once: a GCS message costs one lookup (_on_gcs_message).
        self.handlers = dispatch_table(
            self,
            self.router,
            self.param_protocol,
            commands,
            Offboard(self.computer, self.statustext),
            ManeuverUploads(self.computer, self.send_gcs, self.statustext),
            Mission(self.send_gcs),
            Ftp(self.send_gcs),
        )
        self.last_compute_s = 0.0
        self._actuators_sent = -math.inf  # time.monotonic() when the last period's actuators went out
        self._texts = StatusTextSender()
        self._plant_content_errors = 0
        self._stop = False
        self._last_used_seq = 0
        self._last_tick_wall = -math.inf
        self._gcs_back_reported = True
        # The last GCS pass: (start, end, CPU seconds), to tell an overrun it caused from a stall of the machine.
        self._gcs_pass = (-math.inf, -math.inf, 0.0)
        self._error_log_budget = 20  # tracebacks logged for bad input before going quiet
        self._started = time.monotonic()
        self._samples_mark = (0, 0, 0)  # (lost, expected, time jumps) at the last timing report

    def warm_up(self) -> None:
        """Compile or load from numba's cache everything a period calls, before the first one is due:
        the controller, and the compiled helpers of the sensor fusion and telemetry (density, Euler
        angles), whose first call would otherwise cost a realtime period tens of milliseconds."""
        self.computer.flight.warm_up()
        airspeed_from_diff_pressure(1.0, 0.0)
        for msg_id in self.builder.builders:
            self.builder.build(msg_id)

    # --- GCS output ---------------------------------------------------------------------------

    @property
    def gcs(self) -> Link:
        """The first GCS link's Link (one link's tests and tools read its stats)."""
        return self.links.peers[0].link

    @property
    def gcs_budget(self) -> GcsBudget:
        """The first GCS link's budget."""
        return self.links.peers[0].budget

    @property
    def scheduler(self) -> TelemetryScheduler:
        """The first GCS link's stream rates."""
        return self.links.peers[0].scheduler

    def send_gcs(self, msg: Any) -> None:
        """An answer: to the link whose message is being handled; outside a handler, to every link."""
        if self._reply_peer is not None:
            self._send_on(self._reply_peer, msg)
        else:
            self.broadcast(msg)

    def broadcast(self, msg: Any) -> None:
        """To every GCS link: what changes the vehicle for every client (mode, parameters, home, texts)."""
        for peer in self.links.peers:
            self._send_on(peer, msg)

    def _send_to_link(self, msg: Any, link: Any) -> None:
        """To the link a command came in on (CommandRouter's send_to): None is the one being handled; a link that
        has gone since (a TCP client) has nobody to tell."""
        if link is None:
            self.send_gcs(msg)
        elif link in self.links.peers:
            self._send_on(link, msg)

    def _send_on(self, peer: GcsPeer, msg: Any) -> None:
        """msg (a pymavlink message object, or telemetry's Values of a fast stream) on peer's link."""
        if msg is None:
            return
        try:
            if type(msg) is Values:
                peer.link.send_values(msg)  # the same frame, packed by struct (telemetry.FAST_STREAMS)
            else:
                peer.link.send(msg)
        except NoPeerError:
            pass  # udpin before a GCS spoke, a TCP client gone: nobody to tell
        except OverflowError:  # a finite float beyond float32 (extreme sensor input): sent clamped to FLT_MAX
            with contextlib.suppress(NoPeerError):
                peer.link.send(clamp_float32_fields(msg.message() if type(msg) is Values else msg))
        except Exception:  # an unencodable field must cost one message, never the loop
            peer.content_errors += 1
            self._log_exception("cannot send %s", msg.get_type())

    def _param_value_announced(self, name: str) -> Any:
        """A parameter's PARAM_VALUE said on every other link now; returned for the requester's reply (SET_LAW
        answers with CTRL_LAW's after its ACK)."""
        msg = self.param_protocol.value_message(name)
        for peer in self.links.peers:
            if peer is not self._reply_peer:
                self._send_on(peer, msg)
        return msg

    def _scheduler_of(self, cmd: Any) -> TelemetryScheduler:
        """The stream rates of the link cmd came in on (StreamCommands)."""
        peer = cmd.link if cmd.link is not None else self._reply_peer
        if peer is None and self.links.peers:
            peer = self.links.peers[0]
        return peer.scheduler if peer is not None else TelemetryScheduler()  # no link: nobody to stream to

    def statustext(self, severity: int, text: str) -> None:
        level = logging.WARNING if severity <= mavlink.MAV_SEVERITY_WARNING else logging.INFO
        log.log(level, "STATUSTEXT %s", text)
        for msg in self._texts.messages(severity, text):
            self.broadcast(msg)

    def _log_exception(self, fmt: str, *args: Any) -> None:
        if self._error_log_budget > 0:
            self._error_log_budget -= 1
            log.exception(fmt, *args)

    def _on_mode_change(self, old: int, new: int) -> None:
        log.info("mode %s -> %s", modes.MODE_LABELS.get(old, old), modes.MODE_LABELS.get(new, new))
        self.broadcast(self.builder.heartbeat())  # every GCS sees the new mode at once, not within a second
        self.broadcast(self.builder.current_mode())  # "emitted on any mode change" (standard modes)

    def _on_home_change(self, home: Home) -> None:
        log.info("home %.7f, %.7f, %.1f m", home.lat * 1e-7, home.lon * 1e-7, home.alt_mm * 1e-3)
        self.broadcast(self.builder.home_position())  # once whenever home changes, as PX4 and ArduPilot do

    @property
    def plant_data_fresh(self) -> bool:
        limit = self.computer.failsafe.plant_timeout_s if self.realtime else LOCKSTEP_FRESH_S
        return self.plant.connected and self.computer.plant_data.age(time.monotonic()) <= limit

    @property
    def gcs_dropped(self) -> int:
        """GCS datagrams dropped on every link, open or gone: by the kernel (a receive buffer full while the loop
        kept to its budget) and cut at the budget's byte limit."""
        return sum(peer.dropped for peer in (*self.links.peers, *self.links.departed))

    def link_status(self, peer: GcsPeer | None = None) -> LinkStatus:
        """The loop's figures and one GCS link's (peer; default the one being handled, else the first) for
        SYS_STATUS and HEARTBEAT, as they are now: SYS_STATUS on a link reports that link."""
        if peer is None:
            peer = self._reply_peer or (self.links.peers[0] if self.links.peers else None)
        counters = self.computer.plant_data.counters
        gcs = peer.link.stats if peer is not None else LinkStats()
        gcs_dropped = peer.dropped if peer is not None else 0
        content_errors = peer.content_errors if peer is not None else 0
        # Dropped over both links (MAVLink's definition of drop_rate_comm): plant samples lost and this GCS link's
        # datagrams dropped, of the samples expected and the datagrams that reached its socket.
        dropped = counters.samples_lost + gcs_dropped
        arrived = counters.samples_expected + gcs.reads + gcs.dropped_in
        return LinkStatus(
            plant_data_fresh=self.plant_data_fresh,
            load=self.last_compute_s / CONTROL_PERIOD_S,
            errors_comm=gcs.bad_data + gcs.unknown + gcs.rejected + content_errors + gcs_dropped,
            rejected_signature=gcs.rejected,
            plant_errors=self.plant.bad_data + self._plant_content_errors,
            overruns=self.timing.overruns,
            non_finite=counters.incomplete + counters.non_finite,
            drop_rate=round(10000 * dropped / arrived) if arrived else 0,
        )

    # --- the loop -------------------------------------------------------------------------------

    def stop(self, *_: Any) -> None:
        self._stop = True

    def run(self) -> int:
        self._started = time.monotonic()
        next_heartbeat = time.monotonic()
        next_report = time.monotonic() + self.options.timing_report_s
        schedule = SampleSchedule(CONTROL_PERIOD_S, time.monotonic())
        next_housekeeping = time.monotonic()
        links = self.links
        links.renew(time.monotonic(), schedule.expected - GCS_READ_MARGIN_S if self.realtime else math.inf)
        while not self._stop:
            now = time.monotonic()
            if self.plant.ensure(now):
                self._on_plant_connected()
            wait = IDLE_WAIT_S
            if self.realtime:
                # Wakes on the plant's sample (select), or just before the watchdog's deadline, to spin the rest.
                wait = wait_timeout(schedule.due(self._unflown_arrival()), now, wait)
            else:
                links.renew_if_due(now)
            held = self._held_deadline()
            if held is not None:
                wait = min(wait, max(0.0, held - now))
            readable = links.readable(now)
            if len(readable) < len(links.peers):
                wait = min(wait, max(0.0, links.renews_at - now))  # realtime: the step renews them first
            if any(peer.pending for peer in readable):
                wait = 0.0  # messages read and not yet handled: no select needed to handle them
            plant_ready, ready = self._wait(wait, readable)
            if plant_ready:  # first: the plant exchange and the control step
                self._service_plant()
            if self.realtime:  # the step before the GCS pass: a sample waits for nothing but its step
                due = schedule.due(self._unflown_arrival())
                now = spin_until(due)  # returns at once unless the deadline is within the spin margin
                if now >= due:
                    self._realtime_tick(now, due, schedule)
                    links.renew(time.monotonic(), schedule.expected - GCS_READ_MARGIN_S)
                    self.garbage.collect()  # the idle point: the next sample is most of a period away
            if ready:
                self._service_gcs(ready)
            now = time.monotonic()
            held = self._held_deadline()
            if held is not None and now >= held:
                self._flush_telemetry(now)
            if now >= next_heartbeat:
                next_heartbeat = max(next_heartbeat + HEARTBEAT_PERIOD_S, now)
                self._heartbeat(now)
            if self.realtime and now >= next_report:
                next_report = now + self.options.timing_report_s
                for line in [*self.timing.lines(since_mark=True), self._samples_line(since_mark=True)]:
                    self.statustext(mavlink.MAV_SEVERITY_INFO, line)
                self.timing.mark()
                counters = self.computer.plant_data.counters
                self._samples_mark = (counters.samples_lost, counters.samples_expected, counters.time_jumps)
            if self.realtime or now >= next_housekeeping:
                next_housekeeping = now + HOUSEKEEPING_S
                self._housekeeping(now)
        return 0

    def _held_deadline(self) -> float | None:
        """When the earliest lingering telemetry batch of any GCS link must go."""
        held = [d for peer in self.links.peers if (d := peer.link.held_deadline) is not None]
        return min(held) if held else None

    def _wait(self, timeout: float, readable: list[GcsPeer]) -> tuple[bool, list[Any]]:
        """Wait for the plant link, a tcpin listener or one of the readable GCS links; (plant ready, the GCS
        sockets ready, and a mark for each link with messages pending). Polling only a ready link saves a select
        per period, a few percent of a lockstep exchange."""
        plant = self.plant.sockets()
        gcs = self.links.listener_sockets() + [s for peer in readable for s in peer.link.sockets()]
        pending: list[Any] = [peer for peer in readable if peer.pending]
        if not plant and not gcs:
            time.sleep(timeout)
            return False, pending
        try:
            ready, _, _ = select.select(plant + gcs, [], [], timeout)
        except (OSError, ValueError):
            return True, gcs + pending  # a socket closed under us: the polls find out which
        return any(s in ready for s in plant), [s for s in ready if s not in plant] + pending

    def _service_plant(self) -> None:
        for msg in self.plant.receive():
            try:
                self._on_plant_message(msg)
            except Exception:
                self._plant_content_errors += 1
                self._log_exception("plant message %s", msg.get_type())

    def _service_gcs(self, ready: list[Any] | None = None) -> None:
        """Accept the TCP clients waiting, then serve each GCS link found ready (ready: its sockets, or the link
        itself when it has messages pending; None: every link) within its own budget, and drop the TCP clients
        that have gone."""
        start = time.monotonic()
        cpu = time.thread_time() if self.realtime else 0.0
        if ready is None:
            ready = [s for peer in self.links.peers for s in peer.link.sockets()]
        for peer in self.links.accept(ready):
            log.info("GCS link %s connected", peer.name)
        for peer in list(self.links.peers):
            if peer in ready or any(s in ready for s in peer.link.sockets()):
                self._service_peer(peer)
        for peer in self.links.prune():
            log.info("GCS link %s closed: %s", peer.name, peer.link.closed_reason)
        if self.realtime:
            self._gcs_pass = (start, time.monotonic(), time.thread_time() - cpu)

    def _service_peer(self, peer: GcsPeer) -> None:
        """Read and handle one link's messages while its budget lasts (gcs_budget.py): the counts checked before
        each read, the time after each message; what was read and not handled waits for the next period."""
        budget, stats, pending = peer.budget, peer.link.stats, peer.pending
        now = time.monotonic()
        while True:
            if not pending:
                if not budget.open(now):
                    break
                reads, nbytes = stats.reads, stats.bytes_in
                pending.extend(peer.link.receive(max_reads=1, max_bytes=budget.nbytes))
                if stats.reads == reads:
                    break  # nothing more in the socket
                budget.spend(1, min(stats.bytes_in - nbytes, budget.nbytes), 0.0)
                continue
            if not budget.has_time(now):
                break
            msg = pending.popleft()
            self._reply_peer = peer
            try:
                self._on_gcs_message(msg)
            except Exception:
                peer.content_errors += 1  # malformed content: counted with the bad packets
                self._log_exception("GCS message %s", msg.get_type())
            finally:
                self._reply_peer = None
            later = time.monotonic()
            budget.spend(0, 0, later - now)
            now = later

    def _heartbeat(self, now: float) -> None:
        self.broadcast(self.builder.heartbeat())
        if now - self._last_tick_wall > HEARTBEAT_PERIOD_S:
            # no periods flown: the 1 Hz streams ride on the heartbeat, unless that link's GCS stopped them
            for peer in self.links.peers:
                for msg_id in IDLE_STREAMS:
                    if peer.scheduler.interval(msg_id) != STOPPED:
                        self._send_on(peer, self._stream_message(msg_id, peer))

    def _report_gcs_drops(self, now: float) -> None:
        """A STATUSTEXT (and log line) for each link that dropped GCS datagrams, at most every GCS_DROP_REPORT_S."""
        for peer in self.links.peers:
            dropped = peer.dropped
            if dropped == peer.drops_reported or now < peer.next_drop_report:
                continue
            self.statustext(
                mavlink.MAV_SEVERITY_WARNING,
                f"GCS link over its budget: {dropped - peer.drops_reported} datagrams dropped on {peer.name}",
            )
            peer.drops_reported = dropped
            peer.next_drop_report = now + GCS_DROP_REPORT_S

    def _gcs_line(self) -> str:
        """Every GCS link's reads and drops together (each link's own are on its line of the summary)."""
        peers = (*self.links.peers, *self.links.departed)
        reads = sum(p.link.stats.reads for p in peers)
        kernel = sum(p.link.stats.dropped_in for p in peers)
        cut = sum(p.link.stats.truncated_in for p in peers)
        return f"GCS datagrams read {reads}, dropped {kernel + cut} ({kernel} by the kernel, {cut} cut at the budget)"

    def _housekeeping(self, now: float) -> None:
        self._report_gcs_drops(now)
        fc = self.computer
        req = fc.resets.timed_out(now)
        if req is not None:
            self.statustext(
                mavlink.MAV_SEVERITY_ERROR, f"plant did not answer the reset within {PLANT_ACK_TIMEOUT_S:g} s"
            )
            req.on_ack(FAILED)
            self._answer_held_tick()
        commander, failsafe = fc.commander, fc.failsafe
        if failsafe.gcs_lost(now, fc.runner.running):
            silence = failsafe.gcs_silence(now)
            commander.enter_failsafe(FailsafeCause.GCS_LOST)
            self._gcs_back_reported = False
            action = "recover, then the wings-level trim" if fc.flight.mode == MODE_RECOVER else "wings-level trim"
            self.statustext(mavlink.MAV_SEVERITY_CRITICAL, f"FAILSAFE: no GCS heartbeat for {silence:.1f} s, {action}")
        if commander.failsafe is FailsafeCause.GCS_LOST and not self._gcs_back_reported and failsafe.gcs_alive(now):
            self._gcs_back_reported = True
            self.statustext(mavlink.MAV_SEVERITY_NOTICE, "GCS heartbeat back: FAILSAFE until a mode is set")
        data = fc.plant_data
        if (
            self.realtime
            and math.isfinite(data.arrival)  # data came once: its age counts across reconnections
            and commander.failsafe is not FailsafeCause.PLANT_LOST
            and failsafe.plant_lost(data.age(now))
        ):
            age_ms = 1e3 * data.age(now)
            commander.enter_failsafe(FailsafeCause.PLANT_LOST)
            self.statustext(mavlink.MAV_SEVERITY_CRITICAL, f"FAILSAFE: no plant data for {age_ms:.1f} ms, trim held")

    # --- plant side -----------------------------------------------------------------------------

    def _on_plant_connected(self) -> None:
        unanswered = self.computer.plant_connected()
        if unanswered is not None:
            unanswered.on_ack(FAILED)
        self._last_used_seq = 0
        self.statustext(mavlink.MAV_SEVERITY_INFO, f"plant connected ({self.options.plant})")

    def _on_plant_message(self, msg: Any) -> None:
        fc = self.computer
        if fc.plant_data.update(msg, time.monotonic()):
            if self.realtime:
                return
            if fc.resets.awaiting_ack:
                # Not answered: the plant handles the reset without waiting for this answer and then re-sends
                # its tick from t = 0, which an answer to this (old) tick could be mistaken for when this
                # one is t = 0 too. It is answered after all if the plant refuses the reset or never replies.
                fc.resets.hold_tick()
                return
            self._control_period()
            return
        kind = msg.get_type()
        if kind == "COMMAND_ACK" and msg.command == mavlink.MAV_CMD_NDIDO_RESET:
            req = fc.resets.plant_ack(msg.result == ACCEPTED, fc.plant_data.seq)
            if req is None:
                log.warning("plant sent a reset ACK nobody asked for")
                return
            req.on_ack(msg.result)
            if msg.result != ACCEPTED:
                self._answer_held_tick()  # the plant's old tick is still pending
        elif kind == "STATUSTEXT":
            self.statustext(msg.severity, f"plant: {msg.text}")
        elif kind == "EXTENDED_SYS_STATE" and fc.plant_landed(msg.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND):
            self.broadcast(self.builder.extended_sys_state())  # the GCS learns it at once, not within a second

    def _answer_held_tick(self) -> None:
        if self.computer.resets.take_held_tick():
            self._control_period()

    def _control_period(self) -> float:
        """One control period on the latest data: fly it, answer the plant, stream the telemetry."""
        t0 = time.perf_counter()
        fc = self.computer
        fc.resets.tick_answered()
        command = fc.fly_period(time.monotonic())
        flight = fc.flight
        self.plant.send_actuators(
            fc.plant_data.time_usec, command, flight.limits, flight.thrust_range[1], fc.commander.armed
        )
        self._actuators_sent = time.monotonic()
        self.last_compute_s = time.perf_counter() - t0
        self._last_tick_wall = time.monotonic()
        self._stream_telemetry()  # stamped with the period's start: the time of the sensor sample it flew on
        self.clock.tick()
        if not self.realtime:
            self.garbage.collect()  # the plant integrates meanwhile
        return self.last_compute_s

    def _stream_telemetry(self) -> None:
        """Each link's due streams, at its own rates; a message due on several links is built once."""
        runner = self.computer.runner
        status = self.builder.maneuver_status() if runner.changed else None  # on every link, once per change
        runner.changed = False
        built: dict[int, Any] = {}
        for peer in self.links.peers:
            due = peer.scheduler.due(self.clock.time_us)
            if not due and status is None:
                continue  # most periods at the default rates: no batch to open
            # The period's messages in one datagram: one sendto instead of one per stream, which at 100 Hz of
            # three streams was the largest cost of a lockstep period (and in lockstep, several periods' at once).
            with (
                contextlib.suppress(NoPeerError),  # as in _send_on: nobody to tell yet
                peer.link.batch(linger_s=0.0 if self.realtime else TELEMETRY_LINGER_S),
            ):
                for msg_id in due:
                    if msg_id not in built or msg_id == mavlink.MAVLINK_MSG_ID_SYS_STATUS:
                        built[msg_id] = self._stream_message(msg_id, peer)
                    self._send_on(peer, built[msg_id])
                if status is not None:
                    self._send_on(peer, status)

    def _stream_message(self, msg_id: int, peer: GcsPeer) -> Any:
        """A stream's message for peer: SYS_STATUS reports that link's own figures, the others are the vehicle's."""
        if msg_id == mavlink.MAVLINK_MSG_ID_SYS_STATUS:
            return self.builder.sys_status(self.link_status(peer))
        return self.builder.prepare(msg_id)

    def _flush_telemetry(self, now: float) -> None:
        for peer in self.links.peers:
            held = peer.link.held_deadline
            if held is not None and now >= held:
                with contextlib.suppress(NoPeerError):  # as in _send_on: nobody to tell yet
                    peer.link.flush_held()

    def _unflown_arrival(self) -> float | None:
        """The arrival of the newest sample not flown yet (None: every sample taken in has been flown)."""
        data = self.computer.plant_data
        return data.arrival if self.plant.connected and data.seq not in (0, self._last_used_seq) else None

    def _realtime_tick(self, now: float, due: float, schedule: SampleSchedule) -> None:
        """A period is due (a new sample arrived, or the watchdog fired): fly it on the latest data."""
        data = self.computer.plant_data
        fresh_data = self._unflown_arrival() is not None
        previous = schedule.last_start
        lateness, overrun = schedule.started(now, due, fresh_data)
        if not self.plant.connected or data.seq == 0:
            return
        if (
            self.computer.commander.failsafe is FailsafeCause.PLANT_LOST
            and fresh_data
            and not self.computer.failsafe.plant_lost(data.age(now))
        ):
            self.computer.plant_data_back()
        compute = self._control_period()
        latency = self._actuators_sent - data.arrival if fresh_data else None
        self._last_used_seq = data.seq
        interval = now - previous if math.isfinite(previous) else None
        self.timing.record(lateness, compute, latency, overrun, overrun and self._gcs_held_up(due), interval)

    def _gcs_held_up(self, deadline: float) -> bool:
        """Whether the GCS link made the step due at `deadline` late: a GCS pass was under way at the deadline
        and its own work (CPU time) reached past it. A pass the machine stalled (little CPU time for its wall
        time) leaves the lateness to the machine."""
        start, end, cpu = self._gcs_pass
        return start < deadline <= end and start + cpu >= deadline

    # --- GCS side -------------------------------------------------------------------------------

    def _on_gcs_message(self, msg: Any) -> None:
        """One lookup: the handler of msg's type, if it has one and msg is addressed to us (or broadcast)."""
        handler = self.handlers.get(msg.get_type())
        if handler is not None and addressed_to_us(msg):
            handler(msg)

    def _on_gcs_heartbeat(self, msg: Any) -> None:
        if (msg.get_srcSystem(), msg.get_srcComponent()) != (AUTOPILOT_SYSTEM, AUTOPILOT_COMPONENT):
            self.computer.failsafe.gcs_heartbeat(time.monotonic())

    # --- shutdown -------------------------------------------------------------------------------

    def _samples_line(self, since_mark: bool) -> str:
        """The plant samples lost (gaps in their time_usec), of those expected: the plant link's degradation."""
        c = self.computer.plant_data.counters
        lost, expected, jumps = c.samples_lost, c.samples_expected, c.time_jumps
        if since_mark:
            lost, expected, jumps = (
                now - then for now, then in zip((lost, expected, jumps), self._samples_mark, strict=True)
            )
        share = 100.0 * lost / expected if expected > 0 else 0.0
        said_jumps = f", {jumps} time jumps (new baselines)" if jumps else ""
        return f"plant samples lost {lost} of {expected} ({share:.2f}%){said_jumps}"

    def summary(self) -> list[str]:
        wall = time.monotonic() - self._started
        periods = self.clock.periods
        lines = [f"{periods} control periods ({periods * CONTROL_PERIOD_S:.2f} s) in {wall:.1f} s wall"]
        if self.realtime:
            lines += self.timing.lines(since_mark=False)
        c = self.computer.plant_data.counters
        peers = (*self.links.peers, *self.links.departed)
        bad, unknown, rejected = (
            sum(getattr(p.link.stats, k) for p in peers) for k in ("bad_data", "unknown", "rejected")
        )
        lines.append(
            f"ticks {c.ticks}, incomplete {c.incomplete}, mismatched {c.mismatched}, non-finite {c.non_finite}; "
            f"GCS bad {bad}, unknown {unknown}, rejected {rejected}"
        )
        lines.append(self._samples_line(since_mark=False))
        lines += [peer.summary() for peer in peers]
        lines.append(self._gcs_line())
        return lines

    def close(self) -> None:
        self.plant.close()
        self.links.close()


# Every message type the service acts on from a GCS (what the fuzzers aim at): the rest is dropped.
GCS_MESSAGE_TYPES = tuple(kind for service in (AutopilotService, *GCS_SERVICES) for kind in service.HANDLERS)
