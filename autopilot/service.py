"""``ndido-autopilot`` (``python -m autopilot.service``): the SITL autopilot as a MAVLink vehicle.

One process, one thread, one select loop over two links:

  plant (TCP client, default tcp:127.0.0.1:4560)   HIL_SENSOR & co. in, HIL_ACTUATOR_CONTROLS out
  GCS   (UDP, default udpout:127.0.0.1:14550)       the vehicle side of MAVLink: heartbeat, telemetry,
                                                    parameters, commands, setpoints, maneuvers

Clocks: ``--clock lockstep`` (default) runs exactly one control period per HIL_SENSOR, so the plant
sets the pace and a scenario flies the periods ndido-sim flies, equal to the float32 rounding of the
wire; ``--clock realtime`` runs its own 100 Hz wall-clock timer on whatever sensor data arrived last
and measures its timing.

The modules, one responsibility each:
  vehicle_config    the airframe flown, its default condition and nominal trim (as ndido-sim's)
  vehicle_state     plant messages -> the controller's sensor vector
  flight_control    the controller's arrays and controller_step (the simulator's own step)
  commander         custom modes, arming, setpoints (envelope.py checks them)
  maneuver(_upload) upload reassembly, scenario validation, the onboard period-indexed runner
  param_protocol    the parameter protocol over ParameterSet
  command_handler   COMMAND_LONG/INT routing and COMMAND_ACK;  vehicle_commands  the commands
  gcs_messages      setpoint messages, SET_MODE, uploads;      gcs_services      connect-sequence answers
  telemetry         stream scheduler (control-period clock) and message builders
  failsafe          GCS and plant timeouts;  reset_sequence  plant resets;  loop_timing  realtime stats
  plant_link        the plant connection;    service (this)  wiring, the loop, the CLI
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import select
import signal
import sys
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

import mavlink_bridge  # noqa: F401  (sets MAVLINK20 before anything could import pymavlink.mavutil)
from autopilot import commander as modes
from autopilot import maneuver as mstate
from autopilot.command_handler import (
    ACCEPTED,
    FAILED,
    CommandRouter,
)
from autopilot.commander import Commander, FailsafeCause
from autopilot.controller import CONTROL_PERIOD_S
from autopilot.envelope import Envelope
from autopilot.failsafe import FailsafeMonitor
from autopilot.flight_control import FlightControl
from autopilot.gcs_messages import GcsMessages
from autopilot.loop_timing import LoopTiming, phase_correction
from autopilot.maneuver import DIVERGENCE_RATE_RAD_S, ManeuverRunner
from autopilot.maneuver_upload import UploadAssembler
from autopilot.mavlink_util import (
    AUTOPILOT_COMPONENT,
    AUTOPILOT_SYSTEM,
    clamp_float32_fields,
    statustext_messages,
)
from autopilot.param_protocol import MESSAGE_TYPES as PARAM_MESSAGE_TYPES
from autopilot.param_protocol import ParamProtocol
from autopilot.parameters import LAW_NAMES, ParameterError, ParameterSet, law_code
from autopilot.plant_link import PlantLink
from autopilot.reset_sequence import PLANT_ACK_TIMEOUT_S, ResetRequest, ResetSequencer
from autopilot.telemetry import CONTROL_PERIOD_US, LinkCounters, TelemetryBuilder, TelemetryScheduler
from autopilot.vehicle_commands import VehicleCommands
from autopilot.vehicle_config import VehicleConfig
from autopilot.vehicle_state import VehicleState, airspeed_from_diff_pressure
from mavlink_bridge.generated import ndido as mavlink
from mavlink_bridge.link import Link, LinkError, NoPeerError, check_exposure
from mavlink_bridge.signing import SigningError, load_key
from mavlink_bridge.tlog import TlogRecorder
from sitl_plant.aircraft.vehicle import VEHICLE_NAMES, VehicleError
from sitl_plant.cli_arguments import finite_number
from sitl_plant.realtime import GarbageSchedule, spin_until, use_realtime_scheduling, wait_timeout
from sitl_plant.sensors import S_GYRO
from sitl_plant.trim import Trim, TrimError

PROG = "ndido-autopilot"
EXIT_BAD_INPUT = 2
HEARTBEAT_PERIOD_S = 1.0
IDLE_WAIT_S = 0.01  # longest select wait: bounds the latency of wall-clock housekeeping
LOCKSTEP_FRESH_S = 1.0  # lockstep: plant data older than this is reported as absent (a paused plant)
# Lockstep: a period's telemetry may wait this long (wall clock) for the next periods' to share its datagram.
# At --speed max that is several periods per sendto instead of one; at --speed 1 it delays each by 2 ms.
# Realtime sends every period's at once: a later flush would be one more wake-up inside the timed loop.
TELEMETRY_LINGER_S = 0.002
# Realtime: GCS datagrams are read until this long before the control deadline, and for at most
# GCS_READ_BUDGET_S of each period; the rest wait in the kernel's buffer, which drops what overflows. A flood
# on the GCS port (parsing costs ~20 us a packet) must neither delay a period (one takes 1-2 ms) nor keep
# the process busy all the time: SCHED_FIFO is throttled at 95 % of the CPU (sched_rt_runtime_us), which
# would cost the loop 5 % of its periods.
GCS_READ_MARGIN_S = 0.003
GCS_READ_BUDGET_S = 0.004
GCS_READS_PER_PASS = 16  # datagrams read, then handled, per pass of the loop: handling counts in the budget
TLOG_FLUSH_S = 0.05  # the tlog is written to disk at most this often (a flush per period cost a system call)

# Every message type the service acts on from a GCS (what the fuzzers aim at): the rest is dropped.
GCS_MESSAGE_TYPES = ("HEARTBEAT", "COMMAND_LONG", "COMMAND_INT", *PARAM_MESSAGE_TYPES, *GcsMessages.HANDLERS)

log = logging.getLogger("ndido.autopilot")


@dataclass(frozen=True)
class Options:
    plant: str = "tcp:127.0.0.1:4560"
    gcs: str = "udpout:127.0.0.1:14550"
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
    def __init__(self, options: Options, config: VehicleConfig, startup_trim: Trim, gcs: Link) -> None:
        self.options = options
        self.config = config
        self.startup_trim = startup_trim
        self.gcs = gcs
        self.realtime = options.realtime
        self.envelope = Envelope.for_vehicle(config)
        self.params = ParameterSet()
        self.params.set("CTRL_LAW", law_code(options.law))
        self.flight = FlightControl(config.vehicle, self.params)
        self.flight.sync_parameters()
        self.state = VehicleState()
        self.commander = Commander(self.flight, self.envelope, startup_trim, self._on_mode_change)
        self.commander.abort_maneuver = self.abort_maneuver
        self.runner = ManeuverRunner()
        self.assembler = UploadAssembler()
        self.resets = ResetSequencer()
        self.failsafe = FailsafeMonitor(self.realtime)
        self.timing = LoopTiming()
        self.garbage = GarbageSchedule()
        self.plant = PlantLink(options.plant, options.allow_remote)
        self.scheduler = TelemetryScheduler()
        self.builder = TelemetryBuilder(self)
        self.counters = LinkCounters()
        self.router = CommandRouter(self.send_gcs, self.statustext)
        self.param_protocol = ParamProtocol(self.params, self.send_gcs, self.statustext, self.on_param_change)
        self.commands = VehicleCommands(self)
        self.commands.register(self.router)
        self.messages = GcsMessages(self)
        self.sim_time_us = 0  # the control-period clock: 10 ms per period flown
        self.periods = 0
        self.home_alt_mm = 0
        self.last_compute_s = 0.0
        self.after_ack: list[Any] = []  # messages a command handler wants sent after its COMMAND_ACK
        self.pending_start: ResetRequest | None = None  # a maneuver start waiting for its reset
        self._content_errors = 0
        self._unanswered_tick = False  # lockstep: a tick held back while a reset awaits the plant's ACK
        self._plant_content_errors = 0
        self._statustext_id = 0
        self._stop = False
        self._last_used_seq = 0
        self._last_tick_wall = -math.inf
        self._gcs_back_reported = True
        self._gcs_read_s = 0.0  # realtime: time spent reading the GCS link in the current period
        self._error_log_budget = 20  # tracebacks logged for bad input before going quiet
        self._started = time.monotonic()
        self._samples_mark = (0, 0)  # (lost, expected) at the last timing report

    def warm_up(self) -> None:
        """Compile or load from numba's cache everything a period calls, before the first one is due:
        the controller, and the compiled helpers of the sensor fusion and telemetry (density, Euler
        angles), whose first call would otherwise cost a realtime period tens of milliseconds."""
        self.flight.warm_up()
        airspeed_from_diff_pressure(1.0, 0.0)
        for msg_id in self.builder.builders:
            self.builder.build(msg_id)

    # --- GCS output ---------------------------------------------------------------------------

    def send_gcs(self, msg: Any) -> None:
        if msg is None:
            return
        try:
            self.gcs.send(msg)
        except NoPeerError:
            pass  # udpin before a GCS spoke: nobody to tell
        except OverflowError:  # a finite float beyond float32 (extreme sensor input): sent clamped to FLT_MAX
            with contextlib.suppress(NoPeerError):
                self.gcs.send(clamp_float32_fields(msg))
        except Exception:  # an unencodable field must cost one message, never the loop
            self._content_errors += 1
            self._log_exception("cannot send %s", msg.get_type())

    def statustext(self, severity: int, text: str) -> None:
        level = logging.WARNING if severity <= mavlink.MAV_SEVERITY_WARNING else logging.INFO
        log.log(level, "STATUSTEXT %s", text)
        self._statustext_id = self._statustext_id % 0xFFFF + 1
        for msg in statustext_messages(severity, text, self._statustext_id):
            self.send_gcs(msg)

    def _log_exception(self, fmt: str, *args: Any) -> None:
        if self._error_log_budget > 0:
            self._error_log_budget -= 1
            log.exception(fmt, *args)

    def _on_mode_change(self, old: int, new: int) -> None:
        log.info("mode %s -> %s", modes.MODE_LABELS.get(old, old), modes.MODE_LABELS.get(new, new))
        self.send_gcs(self.builder.heartbeat())  # the GCS sees the new mode at once, not within a second

    @property
    def plant_data_fresh(self) -> bool:
        limit = self.failsafe.plant_timeout_s if self.realtime else LOCKSTEP_FRESH_S
        return self.plant.connected and self.state.age(time.monotonic()) <= limit

    # --- the loop -------------------------------------------------------------------------------

    def stop(self, *_: Any) -> None:
        self._stop = True

    def run(self) -> int:
        self._started = time.monotonic()
        next_heartbeat = time.monotonic()
        next_report = time.monotonic() + self.options.timing_report_s
        deadline = time.monotonic() + CONTROL_PERIOD_S
        while not self._stop:
            now = time.monotonic()
            if self.plant.ensure(now):
                self._on_plant_connected()
            wait = IDLE_WAIT_S
            if self.realtime:
                wait = wait_timeout(deadline, now, wait)  # wakes just before the deadline, to spin the rest
            held = self.gcs.held_deadline
            if held is not None:
                wait = min(wait, max(0.0, held - now))
            gcs_open = not self.realtime or self._gcs_read_s < GCS_READ_BUDGET_S
            plant_ready, gcs_ready = self._wait(wait, gcs_open)
            if plant_ready:
                self._service_plant()
            if gcs_ready:
                self._service_gcs_within_budget(deadline)
            now = time.monotonic()
            held = self.gcs.held_deadline
            if held is not None and now >= held:
                self._flush_telemetry()
            if self.realtime:
                now = spin_until(deadline)  # returns at once unless the deadline is within the spin margin
                if now >= deadline:
                    deadline = self._realtime_tick(now, deadline)
                    self._gcs_read_s = 0.0
                    self.garbage.collect()  # the idle point: the next sample is most of a period away
            if now >= next_heartbeat:
                next_heartbeat = max(next_heartbeat + HEARTBEAT_PERIOD_S, now)
                self._heartbeat(now)
            if self.realtime and now >= next_report:
                next_report = now + self.options.timing_report_s
                for line in [*self.timing.lines(since_mark=True), self._samples_line(since_mark=True)]:
                    self.statustext(mavlink.MAV_SEVERITY_INFO, line)
                self.timing.mark()
                self._samples_mark = (self.state.counters.samples_lost, self.state.counters.samples_expected)
            self._housekeeping(now)
        return 0

    def _wait(self, timeout: float, gcs_open: bool = True) -> tuple[bool, bool]:
        """Wait for either link to be readable (the GCS link only if gcs_open); (plant ready, GCS ready).
        Polling only a ready link saves a select per period, a few percent of a lockstep exchange."""
        plant, gcs = self.plant.sockets(), self.gcs.sockets() if gcs_open else []
        if not plant and not gcs:
            time.sleep(timeout)
            return False, False
        try:
            ready, _, _ = select.select(plant + gcs, [], [], timeout)
        except (OSError, ValueError):
            return True, True  # a socket closed under us: the polls find out which
        return any(s in ready for s in plant), any(s in ready for s in gcs)

    def _service_plant(self) -> None:
        for msg in self.plant.receive():
            try:
                self._on_plant_message(msg)
            except Exception:
                self._plant_content_errors += 1
                self._log_exception("plant message %s", msg.get_type())

    def _service_gcs_within_budget(self, deadline: float) -> None:
        if not self.realtime:
            self._service_gcs()
            return
        start = time.monotonic()
        self._service_gcs(
            min(deadline - GCS_READ_MARGIN_S, start + GCS_READ_BUDGET_S - self._gcs_read_s), GCS_READS_PER_PASS
        )
        self._gcs_read_s += time.monotonic() - start

    def _service_gcs(self, read_until: float | None = None, max_reads: int = 1024) -> None:
        for msg in self.gcs.receive(read_until, max_reads):
            try:
                self._on_gcs_message(msg)
            except Exception:
                self._content_errors += 1  # malformed content: counted with the bad packets
                self._log_exception("GCS message %s", msg.get_type())
            finally:
                for reply in self.after_ack:
                    self.send_gcs(reply)
                self.after_ack.clear()

    def _heartbeat(self, now: float) -> None:
        self.send_gcs(self.builder.heartbeat())
        if now - self._last_tick_wall > HEARTBEAT_PERIOD_S:
            self.refresh_counters()  # no periods flown: SYS_STATUS rides on the heartbeat instead
            self.send_gcs(self.builder.sys_status())

    def _housekeeping(self, now: float) -> None:
        req = self.resets.timed_out(now)
        if req is not None:
            self.statustext(
                mavlink.MAV_SEVERITY_ERROR, f"plant did not answer the reset within {PLANT_ACK_TIMEOUT_S:g} s"
            )
            req.on_ack(FAILED)
            self._answer_held_tick()
        if self.failsafe.gcs_lost(now, self.runner.running):
            silence = self.failsafe.gcs_silence(now)
            self.commander.enter_failsafe(FailsafeCause.GCS_LOST)
            self._gcs_back_reported = False
            self.statustext(
                mavlink.MAV_SEVERITY_CRITICAL, f"FAILSAFE: no GCS heartbeat for {silence:.1f} s, wings-level trim"
            )
        if (
            self.commander.failsafe is FailsafeCause.GCS_LOST
            and not self._gcs_back_reported
            and self.failsafe.gcs_alive(now)
        ):
            self._gcs_back_reported = True
            self.statustext(mavlink.MAV_SEVERITY_NOTICE, "GCS heartbeat back: FAILSAFE until a mode is set")
        if (
            self.realtime
            and math.isfinite(self.state.arrival)  # data came once: its age counts across reconnections
            and self.commander.failsafe is not FailsafeCause.PLANT_LOST
            and self.failsafe.plant_lost(self.state.age(now))
        ):
            age_ms = 1e3 * self.state.age(now)
            self.commander.enter_failsafe(FailsafeCause.PLANT_LOST)
            self.statustext(mavlink.MAV_SEVERITY_CRITICAL, f"FAILSAFE: no plant data for {age_ms:.0f} ms, trim held")

    # --- plant side -----------------------------------------------------------------------------

    def _on_plant_connected(self) -> None:
        """A (re)connected plant starts from its default trim: so do we, in HOLD."""
        unanswered = self.resets.cancel()
        if unanswered is not None:
            unanswered.on_ack(FAILED)
        self._unanswered_tick = False
        self.pending_start = None
        if self.runner.running:
            self.abort_maneuver("plant reconnected")
        # The counters are the run's, not the connection's; and the last data's arrival stays until new data comes,
        # so a connection that brings none (a plant dying as we reconnect) still ages into the plant-lost failsafe.
        self.state = VehicleState(self.state.counters, self.state.arrival)
        self._last_used_seq = 0
        self.flight.initialized = False
        self.commander.trim = self.startup_trim
        if self.commander.failsafe is not FailsafeCause.PLANT_LOST:
            self.commander.hold()
        self.statustext(mavlink.MAV_SEVERITY_INFO, f"plant connected ({self.options.plant})")

    def _on_plant_message(self, msg: Any) -> None:
        now = time.monotonic()
        if self.state.update(msg, now):
            if self.realtime:
                return
            if self.resets.busy:
                # Not answered: the plant handles the reset without waiting for this answer and then re-sends
                # its tick from t = 0, which an answer to this (old) tick could be mistaken for when this
                # one is t = 0 too. It is answered after all if the plant refuses the reset or never replies.
                self._unanswered_tick = True
                return
            self._control_period()
            return
        kind = msg.get_type()
        if kind == "COMMAND_ACK" and msg.command == mavlink.MAV_CMD_NDIDO_RESET:
            req = self.resets.plant_ack(msg.result == ACCEPTED, self.state.seq)
            if req is None:
                log.warning("plant sent a reset ACK nobody asked for")
                return
            req.on_ack(msg.result)
            if msg.result != ACCEPTED:
                self._answer_held_tick()  # the plant's old tick is still pending
        elif kind == "STATUSTEXT":
            self.statustext(msg.severity, f"plant: {msg.text}")

    def _answer_held_tick(self) -> None:
        if self._unanswered_tick:
            self._control_period()

    def _control_period(self) -> float:
        """One control period on the latest data: re-initialise if due, step, answer the plant, stream."""
        t0 = time.perf_counter()
        self._unanswered_tick = False
        if self.state.valid:
            req = self.resets.take_reinit(self.state.seq)
            if req is not None:
                self._reinitialize(req.trim)
                req.on_reinit()
            elif not self.flight.initialized:
                self._reinitialize(self.commander.trim)
        command = self._decide_command()
        self.plant.send_actuators(
            self.state.time_usec, command, self.flight.limits, self.flight.thrust_range[1], self.commander.armed
        )
        self.last_compute_s = time.perf_counter() - t0
        self.periods += 1
        self._last_tick_wall = time.monotonic()
        self._stream_telemetry()  # stamped with the period's start: the time of the sensor sample it flew on
        self.sim_time_us += CONTROL_PERIOD_US
        if not self.realtime:
            self.garbage.collect()  # the plant integrates meanwhile
        return self.last_compute_s

    def _reinitialize(self, trim: Trim) -> None:
        self.commander.trim = trim
        self.flight.sync_parameters()
        self.flight.initialize(self.state.sensors, trim.surfaces_rad, trim.thrust_n)
        self.home_alt_mm = self.state.state.alt if self.state.state is not None else 0

    def _decide_command(self) -> np.ndarray:
        trim = self.commander.trim
        pending = self.resets.awaiting_data
        if pending is not None:  # reset acknowledged, its data not here yet (realtime): hold its trim
            return self.flight.trim_command(pending.trim.surfaces_rad, pending.trim.thrust_n)
        if not self.flight.initialized:
            return self.flight.trim_command(trim.surfaces_rad, trim.thrust_n)
        if not self.state.valid:  # counted in VehicleState (incomplete or non-finite ticks)
            return self.flight.command  # the last command stands: nothing better to fly
        if self.commander.failsafe is FailsafeCause.PLANT_LOST:
            return self.flight.trim_command(trim.surfaces_rad, trim.thrust_n)
        if not self.commander.armed:
            return self.flight.trim_command(trim.surfaces_rad, self.flight.thrust_range[0])
        if self.runner.running:
            assert self.runner.loaded is not None
            row = self.runner.next_row()
            if row is not None:
                self.flight.set_setpoint_row(self.runner.loaded.scenario.mode_code, row)
        command = self.flight.step(self.state.sensors)
        if not self.flight.command_is_finite():
            self.statustext(mavlink.MAV_SEVERITY_CRITICAL, "controller output not finite: re-initialised, HOLD")
            if self.runner.running:
                self.runner.diverged()
                self.end_maneuver()
            self.flight.initialize(self.state.sensors, trim.surfaces_rad, trim.thrust_n)
            self.commander.hold()
            return self.flight.trim_command(trim.surfaces_rad, trim.thrust_n)
        if self.runner.running:
            self._maneuver_period_done()
        return command

    def _maneuver_period_done(self) -> None:
        rates = self.state.sensors[S_GYRO : S_GYRO + 3]
        if float(np.max(np.abs(rates))) > DIVERGENCE_RATE_RAD_S:
            self.runner.diverged()
            self.end_maneuver()
            self.commander.hold()
            self.statustext(mavlink.MAV_SEVERITY_CRITICAL, "maneuver diverged (body rate > 720 deg/s): HOLD")
        elif self.runner.advance():
            self.end_maneuver()
            self.commander.hold()
            self.statustext(mavlink.MAV_SEVERITY_INFO, f"maneuver {self.runner.name} completed: HOLD")

    def _stream_telemetry(self) -> None:
        due = self.scheduler.due(self.sim_time_us)
        if mavlink.MAVLINK_MSG_ID_SYS_STATUS in due:
            self.refresh_counters()
        # The period's messages in one datagram: one sendto instead of one per stream, which at 100 Hz of
        # three streams was the largest cost of a lockstep period (and in lockstep, several periods' at once).
        with (
            contextlib.suppress(NoPeerError),  # as in send_gcs: nobody to tell yet
            self.gcs.batch(linger_s=0.0 if self.realtime else TELEMETRY_LINGER_S),
        ):
            for msg_id in due:
                self.send_gcs(self.builder.build(msg_id))
            if self.runner.changed:
                self.runner.changed = False
                self.send_gcs(self.builder.maneuver_status())

    def _flush_telemetry(self) -> None:
        with contextlib.suppress(NoPeerError):  # as in send_gcs: nobody to tell yet
            self.gcs.flush_held()

    def refresh_counters(self) -> None:
        s = self.gcs.stats
        self.counters.errors_comm = s.bad_data + s.unknown + s.rejected + self._content_errors
        self.counters.rejected_signature = s.rejected
        self.counters.plant_errors = self.plant.bad_data + self._plant_content_errors
        self.counters.overruns = self.timing.overruns
        self.counters.non_finite = self.state.counters.incomplete + self.state.counters.non_finite
        self.counters.plant_drop_rate = round(10000 * self.state.counters.lost_fraction)

    def _realtime_tick(self, now: float, deadline: float) -> float:
        """The 100 Hz timer fired: fly one period on the latest data; returns the next deadline."""
        lateness = now - deadline
        next_deadline = deadline + CONTROL_PERIOD_S
        overrun = now >= next_deadline  # a whole period lost: re-anchor instead of bursting to catch up
        if overrun:
            next_deadline = now + CONTROL_PERIOD_S
        if not self.plant.connected or self.state.seq == 0:
            return next_deadline
        fresh_data = self.state.seq != self._last_used_seq
        if (
            self.commander.failsafe is FailsafeCause.PLANT_LOST
            and fresh_data
            and not self.failsafe.plant_lost(self.state.age(now))
        ):
            self._recover_plant()
        compute = self._control_period()
        latency = time.monotonic() - self.state.arrival if fresh_data else None
        self._last_used_seq = self.state.seq
        self.timing.record(lateness, compute, latency, overrun)
        if fresh_data:
            next_deadline += phase_correction(next_deadline, self.state.arrival, CONTROL_PERIOD_S)
        return next_deadline

    def _recover_plant(self) -> None:
        """Plant data is back: fly HOLD from the trim surfaces held meanwhile."""
        if self.flight.initialized and self.state.valid:
            self.flight.initialize(self.state.sensors, self.flight.command[:6].copy(), float(self.flight.command[6]))
        self.commander.failsafe = None
        self.commander.hold()
        self.statustext(mavlink.MAV_SEVERITY_NOTICE, "plant data back: HOLD")

    # --- GCS side: messages ---------------------------------------------------------------------

    def _on_gcs_message(self, msg: Any) -> None:
        if msg.get_type() == "HEARTBEAT":
            if (msg.get_srcSystem(), msg.get_srcComponent()) != (AUTOPILOT_SYSTEM, AUTOPILOT_COMPONENT):
                self.failsafe.gcs_heartbeat(time.monotonic())
            return
        if not self.router.handle(msg) and not self.param_protocol.handle(msg):
            self.messages.handle(msg)

    def on_param_change(self, name: str, value: float) -> None:
        log.info("parameter %s = %g", name, value)
        self.flight.sync_parameters()
        if name == "CTRL_LAW" and self.state.valid:
            # A new law starts with fresh observer and compensator states (MAV_CMD_NDIDO_SET_LAW's contract).
            self.flight.reset_law_states(self.state.sensors)

    # --- maneuvers ------------------------------------------------------------------------------

    def begin_maneuver(self, loaded: mstate.LoadedManeuver) -> None:
        self.commander.armed = True
        self.commander.failsafe = None
        self.flight.set_alloc_override(loaded.scenario.surface_mask)
        self.runner.begin()
        self.failsafe.maneuver_start(time.monotonic())
        self.commander.enter_maneuver()
        self.statustext(mavlink.MAV_SEVERITY_INFO, f"maneuver {loaded.name} started ({loaded.periods} periods)")

    def end_maneuver(self) -> None:
        self.flight.set_alloc_override(None)

    def abort_maneuver(self, reason: str) -> None:
        """Stop the maneuver; the caller sets the mode that follows (HOLD, another mode, FAILSAFE)."""
        self.pending_start = None
        if self.runner.running:
            self.runner.abort()
            self.end_maneuver()
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"maneuver {self.runner.name} aborted: {reason}")

    # --- shutdown -------------------------------------------------------------------------------

    def _samples_line(self, since_mark: bool) -> str:
        """The plant samples lost (gaps in their time_usec), of those expected: the plant link's degradation."""
        c = self.state.counters
        lost, expected = c.samples_lost, c.samples_expected
        if since_mark:
            lost, expected = lost - self._samples_mark[0], expected - self._samples_mark[1]
        share = 100.0 * lost / expected if expected > 0 else 0.0
        return f"plant samples lost {lost} of {expected} ({share:.2f}%)"

    def summary(self) -> list[str]:
        wall = time.monotonic() - self._started
        lines = [f"{self.periods} control periods ({self.periods * CONTROL_PERIOD_S:.2f} s) in {wall:.1f} s wall"]
        if self.realtime:
            lines += self.timing.lines(since_mark=False)
        c = self.state.counters
        lines.append(
            f"ticks {c.ticks}, incomplete {c.incomplete}, mismatched {c.mismatched}, non-finite {c.non_finite}; "
            f"GCS bad {self.gcs.stats.bad_data}, unknown {self.gcs.stats.unknown}, rejected {self.gcs.stats.rejected}"
        )
        lines.append(self._samples_line(since_mark=False))
        return lines

    def close(self) -> None:
        self.plant.close()
        self.gcs.close()


# --- CLI ----------------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=PROG,
        description=(
            "The ndido SITL autopilot: flies the NDI-DO controller against the plant process (HIL MAVLink over TCP) "
            "and is a MAVLink vehicle to a ground station (UDP)."
        ),
    )
    p.add_argument("--plant", default=Options.plant, help="plant link, tcp:HOST:PORT (default %(default)s)")
    p.add_argument(
        "--gcs", default=Options.gcs, help="GCS link, udpout:HOST:PORT or udpin:HOST:PORT (default %(default)s)"
    )
    p.add_argument(
        "--clock",
        choices=("lockstep", "realtime"),
        default=Options.clock,
        help="lockstep: one control period per HIL_SENSOR (default); realtime: own 100 Hz timer",
    )
    p.add_argument("--vehicle", default=Options.vehicle, help=f"one of: {', '.join(VEHICLE_NAMES)}")
    p.add_argument("--rig", action="store_true", help="the 3-DOF wind-tunnel rig (scale-model only)")
    p.add_argument(
        "--speed", type=finite_number, help="initial trim airspeed, m/s (must match the plant's; default per vehicle)"
    )
    p.add_argument("--altitude", type=finite_number, help="initial trim altitude, m (must match the plant's)")
    p.add_argument("--rig-alpha-deg", type=finite_number, default=0.0, help="rig: initial balanced alpha, deg")
    p.add_argument("--law", default=Options.law, help=f"initial CTRL_LAW: {', '.join(LAW_NAMES)} (default %(default)s)")
    p.add_argument(
        "--signing-key-file", help="MAVLink 2 signing passphrase file: sign and require signatures on the GCS link"
    )
    p.add_argument("--log-dir", help="write the GCS link's .tlog and the autopilot log here")
    p.add_argument("--allow-remote", action="store_true", help="allow non-loopback addresses")
    p.add_argument(
        "--timing-report-s",
        type=finite_number,
        default=Options.timing_report_s,
        help="realtime: timing STATUSTEXT period, s",
    )
    return p


def _setup_logging(log_dir: Path | None, stamp: str) -> Path | None:
    root = logging.getLogger("ndido")
    root.setLevel(logging.INFO)
    fmt = logging.Formatter("%(asctime)s %(levelname)s %(message)s")
    err = logging.StreamHandler(sys.stderr)
    err.setFormatter(fmt)
    root.addHandler(err)
    if log_dir is None:
        return None
    path = log_dir / f"autopilot-{stamp}.log"
    handler = logging.FileHandler(path)
    handler.setFormatter(fmt)
    root.addHandler(handler)
    return path


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    options = Options(
        plant=args.plant,
        gcs=args.gcs,
        clock=args.clock,
        vehicle=args.vehicle,
        rig=args.rig,
        speed=args.speed,
        altitude=args.altitude,
        rig_alpha_deg=args.rig_alpha_deg,
        law=args.law,
        signing_key_file=args.signing_key_file,
        log_dir=args.log_dir,
        allow_remote=args.allow_remote,
        timing_report_s=max(0.5, args.timing_report_s),
    )
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    log_dir = Path(options.log_dir) if options.log_dir else None
    recorder = None
    try:
        if log_dir is not None:
            log_dir.mkdir(parents=True, exist_ok=True)
        log_path = _setup_logging(log_dir, stamp)
        law_code(options.law)
        if not options.plant.startswith("tcp:"):
            raise ValueError(f"--plant {options.plant}: the plant protocol runs over TCP (tcp:HOST:PORT)")
        config = VehicleConfig.load(
            options.vehicle, options.rig, options.speed, options.altitude, options.rig_alpha_deg
        )
        startup_trim = config.trim(config.default)
        key = load_key(options.signing_key_file) if options.signing_key_file else None
        exposed = check_exposure(options.gcs, options.allow_remote, signed=key is not None)
        if exposed:
            print(f"{PROG}: {exposed}", file=sys.stderr, flush=True)
        if log_dir is not None:
            recorder = TlogRecorder(log_dir / f"gcs-{stamp}.tlog", max_flush_delay_s=TLOG_FLUSH_S)
        gcs = Link.open(
            options.gcs,
            source_system=AUTOPILOT_SYSTEM,
            source_component=AUTOPILOT_COMPONENT,
            allow_remote=options.allow_remote,
            signing_key=key,
            recorder=recorder,
        )
    except (ParameterError, VehicleError, TrimError, SigningError, LinkError, OSError, ValueError) as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        if recorder is not None:
            recorder.close()
        return EXIT_BAD_INPUT
    service = AutopilotService(options, config, startup_trim, gcs)
    signal.signal(signal.SIGTERM, service.stop)  # before the warm-up: a stop during it still exits cleanly
    signal.signal(signal.SIGINT, service.stop)
    service.warm_up()  # compile or load the numba cache before the plant's first tick waits on it
    service.garbage.freeze()  # no collector pause in the loop: it collects at its idle point instead
    scheduling = use_realtime_scheduling() if options.realtime else "normal priority (lockstep)"
    print(f"{PROG}: plant {options.plant}, gcs {options.gcs}", flush=True)
    log.info(
        "vehicle %s%s, trim %s (alpha %.3f deg, thrust %.1f N), clock %s (%s), law %s, signing %s, GCS socket %s:%d%s",
        config.name,
        " (rig)" if config.rig else "",
        config.default.describe(config.rig),
        math.degrees(startup_trim.alpha_rad),
        startup_trim.thrust_n,
        options.clock,
        scheduling,
        options.law,
        "on" if key else "off",
        *gcs.local_address,
        f", log {log_path}" if log_dir else "",
    )
    try:
        code = service.run()
    finally:
        for line in service.summary():
            print(f"{PROG}: {line}", flush=True)
            log.info("%s", line)
        service.close()
        if recorder is not None:
            recorder.close()
    return code


if __name__ == "__main__":
    sys.exit(main())
