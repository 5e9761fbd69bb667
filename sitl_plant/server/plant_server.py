"""The plant's MAVLink side: accept the autopilot, send each tick, apply its commands and resets, pace the clock.

The plant listens (as PX4's simulators do) on TCP 4560 and the autopilot connects; identities as in
``mavlink_bridge.identities`` (the plant 1/200, the autopilot 1/1). Every sample period (10 ms of sim
time, ``flight_model.measurements.SAMPLE_PERIOD_US``) the plant sends, with one time_usec (sim time since the last
reset, from 0), NDIDO_VANE_ANGLES, HIL_STATE_QUATERNION and HIL_SENSOR, the tick (``simulation``: what they
carry).

The autopilot answers each HIL_SENSOR with HIL_ACTUATOR_CONTROLS carrying the same time_usec,
controls[0..5] = surface command / position limit, controls[6] = thrust / thrust_max_n, and
mode = SAFETY_ARMED | HIL_ENABLED (without ARMED the plant holds the trim command).

Clocks. ``lockstep`` (default): the plant integrates one period (RK4, zero-order hold) only when it
has the answer to the pending tick, then sends the next, paced by --speed (1 = wall clock, N = N times
faster, max = no pacing). ``realtime``: a wall-clock timer (100 Hz x --speed) sends each tick, never
waiting; the period after it is integrated as soon as its answer arrives (the autopilot answers each sample at
once), so the timer's tick goes out with nothing before it but the send, or, when no answer came by the next
tick, then, with the latest command received (zero-order hold; counted, periods_unanswered).

MAV_CMD_NDIDO_RESET (COMMAND_LONG to 1/200; param1 airspeed m/s, param2 altitude m, param3 rig alpha
deg, 0 or NaN = the vehicle's default condition): re-trim, restart sim time and the noise stream (same seed),
COMMAND_ACK ACCEPTED, then tick from t = 0; or DENIED with a STATUSTEXT reason, the simulation unchanged.

Ground contact (free flight; sitl_plant.ground_contact): the plant logs it, sends a CRITICAL STATUSTEXT (which the
autopilot relays to the GCS) and EXTENDED_SYS_STATE with landed_state MAV_LANDED_STATE_ON_GROUND, and holds the
vehicle at rest at the contact point, ticking on, until a reset, after which it sends landed_state IN_AIR. It
sends its landed state to every autopilot that connects, too, and its exit summary has a line on the contacts.
A reset to an altitude below the terrain height is DENIED.

When the autopilot disconnects the simulation pauses (the pending tick is re-sent to the next client
that connects) unless exit_on_disconnect is set.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from typing import Any

from flight_model.measurements import SAMPLE_PERIOD_S
from flight_model.trim import TrimError
from mavlink_bridge.generated import ndido as mavlink
from mavlink_bridge.identities import PLANT_COMPONENT, PLANT_SYSTEM
from mavlink_bridge.link import Link, NoPeerError
from mavlink_bridge.statustext import StatusTextSender
from mavlink_bridge.struct_codec import PLANT_CODEC
from ndido_process.realtime import GarbageSchedule, spin_until, wait_timeout
from ndido_process.stop_flag import StopFlag
from sitl_plant.ground import terrain_height_error
from sitl_plant.server.simulation import (
    F_ABS_PRESSURE,
    F_ACCEL,
    F_DIFF_PRESSURE,
    F_GYRO,
    F_PRESSURE_ALT,
    F_QUAT,
    F_RATES,
    F_TEMPERATURE,
    F_VANE_ALPHA,
    F_VANE_BETA,
    I_ACCEL,
    I_ALT,
    I_IAS,
    I_LAT,
    I_LON,
    I_TAS,
    I_VEL,
    GroundContact,
    Plant,
    describe_trim,
)

EXIT_OK = 0
EXIT_DISCONNECTED = 3
FIELDS_UPDATED_ALL = 0x1FFF  # HIL_SENSOR: accel, gyro, mag, abs/diff pressure, pressure alt, temperature
NO_MAGNETOMETER = (0.0, 0.0, 0.0)  # HIL_SENSOR x/y/zmag (gauss): the plant has none
VANE_ANGLES = PLANT_CODEC["NDIDO_VANE_ANGLES"]
STATE_QUATERNION = PLANT_CODEC["HIL_STATE_QUATERNION"]
SENSOR = PLANT_CODEC["HIL_SENSOR"]
POLL_S = 0.05  # longest wait between checks of the stop flag and the connection
REBASE_LAG_S = 0.2  # pacing: when this far behind the wall-clock schedule, restart it instead of bursting


class PlantServer:
    """The MAVLink side: accept the autopilot, send ticks, apply commands and resets, pace the clock."""

    def __init__(
        self,
        plant: Plant,
        link: Link,
        log: Callable[[str], None],
        stop: StopFlag,
        *,
        clock: str,
        speed: float,
        exit_on_disconnect: bool,
    ) -> None:
        self.plant = plant
        self.link = link
        self.log = log
        self.stop = stop
        self.clock = clock
        self.speed = speed
        self.exit_on_disconnect = exit_on_disconnect
        self.ticks_sent = 0
        self.stale_controls = 0
        # Realtime: periods integrated before the answer to their tick came (on an older command, held). With the
        # autopilot's loop triggered by each sample the answer comes within a millisecond; with its own timer it
        # came anywhere in the period, and a late one left the plant flying the command of two ticks before.
        self.periods_unanswered = 0
        self._advanced = False  # realtime: the period after the tick sent is integrated, its tick due next
        self._tick_sent = False  # the current state's tick has gone out
        self._due = 0.0  # wall time (monotonic) at which the current tick may go out / the timer fires
        self._wall0 = 0.0  # lockstep pacing: wall time of sim time 0
        self._client: tuple[str, int] | None = None
        self._connections_seen = 0
        self._warned_controls = False
        self._warned_state = False
        self._texts = StatusTextSender()
        self.garbage = GarbageSchedule()
        self.contacts: list[GroundContact] = []  # every ground contact of the run, across resets

    # --- main loops ---------------------------------------------------------------------------

    def run(self) -> int:
        """Serve until a stop signal (EXIT_OK) or, with exit_on_disconnect, a disconnect (EXIT_DISCONNECTED)."""
        loop = self._lockstep_iteration if self.clock == "lockstep" else self._realtime_iteration
        while not self.stop.requested:
            if not self._connected():
                if self.exit_on_disconnect and self._connections_seen > 0:
                    self.log("exiting: the autopilot disconnected and --exit-on-disconnect is set")
                    return EXIT_DISCONNECTED
                continue
            loop()
        return EXIT_OK

    def _lockstep_iteration(self) -> None:
        if not self._tick_sent:
            delay = self._due - time.monotonic()
            if delay > 0.0:
                self._dispatch(self.link.poll(min(delay, POLL_S)))  # --speed N: until the tick is due
                return
            self._send_tick()
        # Waiting for the answer: the wait is the read itself (one system call a period, not a select and a
        # read). When none comes within POLL_S, poll() lets a new client in (the autopilot restarted).
        messages = self.link.receive_wait(POLL_S)
        self._dispatch(messages if messages else self.link.poll(0.0))

    def _realtime_iteration(self) -> None:
        now = spin_until(self._due)  # at once unless the tick is within the spin margin (see ndido_process.realtime)
        if now >= self._due:
            if self._tick_sent and not self._advanced:
                self.periods_unanswered += 1
                self._advance()  # no answer to the tick in time: with the latest command received (zero-order hold)
            self._send_tick()
            self._advanced = False
            period = SAMPLE_PERIOD_S / self.speed
            self._due += period
            if now - self._due > REBASE_LAG_S:
                self._due = now + period  # fell far behind (a stall): resume the timer, do not burst
            self.garbage.collect()  # the idle point: a period until the next tick
        self._dispatch(self.link.poll(wait_timeout(self._due, time.monotonic(), POLL_S)))

    # --- connection -----------------------------------------------------------------------------

    def _connected(self) -> bool:
        """True with a client; otherwise report a disconnect, wait a little for a client, and return False."""
        link = self.link
        if link.stats.connections != self._connections_seen:
            if self._client is not None:  # within one poll the old stream ended or was superseded
                self._on_disconnect("a new connection took its place")
                if self.exit_on_disconnect:
                    return False
            self._connections_seen = link.stats.connections
            if link.has_peer:
                self._on_connect()
        if link.has_peer:
            return True
        if self._client is not None:
            self._on_disconnect(link.closed_reason or "connection closed")
            if self.exit_on_disconnect:
                return False
        link.accept(POLL_S)
        return False

    def _on_connect(self) -> None:
        self._client = self.link.peer
        peer = f"{self._client[0]}:{self._client[1]}" if self._client else "?"
        self.log(f"autopilot connected from {peer}; sending the tick at t = {self.plant.time_usec * 1e-6:.2f} s")
        self._tick_sent = False  # (re)send the pending tick: a new client has not seen it
        self._send_landed_state()  # a new client does not know whether the vehicle stands on the ground
        self._rebase()

    def _on_disconnect(self, reason: str) -> None:
        peer = f"{self._client[0]}:{self._client[1]}" if self._client else "?"
        self._client = None
        action = "exiting" if self.exit_on_disconnect else "simulation paused, waiting for a new connection"
        self.log(
            f"autopilot {peer} disconnected: {reason}; t = {self.plant.time_usec * 1e-6:.2f} s, "
            f"{self.ticks_sent} ticks sent; {action}"
        )

    # --- ticks ----------------------------------------------------------------------------------

    def _rebase(self) -> None:
        now = time.monotonic()
        self._wall0 = now - self.plant.time_usec * 1e-6 / self.speed
        self._due = now

    def _send_tick(self) -> None:
        p = self.plant
        f, i, t = p.wire_f, p.wire_i, p.time_usec
        link = self.link
        try:
            # One batch, one sendall: the tick reaches the autopilot in one segment, so it wakes and parses
            # once per tick, with one system call here instead of one per packet. The fields go in the order
            # of the messages' constructors (MAVLink_hil_sensor_message(time_usec, xacc, ...)).
            with link.batch():
                link.send_fields(VANE_ANGLES, (t, f[F_VANE_ALPHA], f[F_VANE_BETA]))
                link.send_fields(
                    STATE_QUATERNION,
                    (
                        t,
                        f[F_QUAT : F_QUAT + 4],
                        *f[F_RATES : F_RATES + 3],
                        i[I_LAT],
                        i[I_LON],
                        i[I_ALT],
                        *i[I_VEL : I_VEL + 3],
                        i[I_IAS],
                        i[I_TAS],
                        *i[I_ACCEL : I_ACCEL + 3],
                    ),
                )
                link.send_fields(  # last: the tick the autopilot answers
                    SENSOR,
                    (
                        t,
                        *f[F_ACCEL : F_ACCEL + 3],
                        *f[F_GYRO : F_GYRO + 3],
                        *NO_MAGNETOMETER,
                        f[F_ABS_PRESSURE],
                        f[F_DIFF_PRESSURE],
                        f[F_PRESSURE_ALT],
                        f[F_TEMPERATURE],
                        FIELDS_UPDATED_ALL,
                        0,
                    ),
                )
        except NoPeerError:
            return  # the connection went; _connected() reports it, and the next client gets this tick
        self._tick_sent = True
        self.ticks_sent += 1

    def _advance(self) -> None:
        contact = self.plant.advance()
        if contact is not None:
            self._on_ground_contact(contact)
        if not self.plant.finite and not self._warned_state:
            self._warned_state = True
            self.log(
                f"the state became non-finite at t = {self.plant.time_usec * 1e-6:.2f} s "
                "(diverged); send MAV_CMD_NDIDO_RESET to restart"
            )

    def _on_ground_contact(self, contact: GroundContact) -> None:
        """Say it (log, CRITICAL STATUSTEXT, landed state) before the tick of the state held on the ground."""
        self.contacts.append(contact)
        # Short enough for one STATUSTEXT with the autopilot's "plant: " before it (50 characters).
        text = f"ground contact at t = {contact.time_s:.3f} s, {contact.speed_m_s:.1f} m/s"
        self.log(f"{text}, terrain {self.plant.terrain_height_m:g} m MSL: held there until a reset")
        for msg in self._texts.messages(mavlink.MAV_SEVERITY_CRITICAL, text):
            self._send_quietly(msg)
        self._send_landed_state()

    def _send_landed_state(self) -> None:
        """EXTENDED_SYS_STATE to the autopilot: on the ground (held at a contact) or in the air (flying, or the rig)."""
        landed = mavlink.MAV_LANDED_STATE_ON_GROUND if self.plant.contact else mavlink.MAV_LANDED_STATE_IN_AIR
        self._send_quietly(mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_UNDEFINED, landed))

    def summary(self) -> str:
        """The exit summary's line on the ground."""
        if self.plant.airframe.rig_mode:
            return "ground: none on the rig"
        terrain = f"terrain {self.plant.terrain_height_m:g} m MSL"
        if not self.contacts:
            return f"ground contacts: none ({terrain})"
        last = self.contacts[-1]
        return (
            f"ground contacts: {len(self.contacts)} ({terrain}); the last at t = {last.time_s:.3f} s after a start "
            f"or reset, {last.speed_m_s:.1f} m/s{', held there' if self.plant.contact else ''}"
        )

    # --- incoming -------------------------------------------------------------------------------

    def _dispatch(self, messages: list[Any]) -> None:
        for msg in messages:  # in arrival order: an answer, then a reset, is not the same as the reverse
            msg_id = msg.get_msgId()
            if msg_id == mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS:
                self._on_controls(msg)
            elif msg_id == mavlink.MAVLINK_MSG_ID_COMMAND_LONG:
                self._on_command(msg)

    def _on_controls(self, msg: Any) -> None:
        p = self.plant
        if self.clock == "lockstep":
            if not self._tick_sent or msg.time_usec != p.time_usec:
                self.stale_controls += 1  # an answer to an earlier tick, or from before a reset
                return
        elif msg.time_usec > p.time_usec:
            self.stale_controls += 1  # from before a reset (a later time than ours cannot be an answer)
            return
        armed = bool(msg.mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        if not p.set_command(msg.controls, armed) and not self._warned_controls:
            self._warned_controls = True
            self.log(f"non-finite actuator command at t = {p.time_usec * 1e-6:.2f} s: holding the previous one")
        if self.clock != "lockstep":
            if self._tick_sent and not self._advanced and msg.time_usec == p.time_usec:
                self._advance()  # the answer to the tick sent: integrate now, send the next tick on the timer
                self._advanced = True
            return
        self._advance()
        self._tick_sent = False
        self.garbage.collect()  # before the next tick goes out: a collection never holds a sent tick up
        self._due = self._wall0 + p.time_usec * 1e-6 / self.speed
        if time.monotonic() - self._due > REBASE_LAG_S:
            self._rebase()  # the autopilot is slower than the requested speed: do not burst to catch up

    def _on_command(self, msg: Any) -> None:
        if msg.target_system not in (0, PLANT_SYSTEM) or msg.target_component not in (0, PLANT_COMPONENT):
            return  # for someone else
        if msg.command != mavlink.MAV_CMD_NDIDO_RESET:
            self._ack(msg, mavlink.MAV_RESULT_UNSUPPORTED)
            return
        p = self.plant
        request = f"airspeed {msg.param1:g} m/s, altitude {msg.param2:g} m, rig alpha {msg.param3:g} deg"
        try:
            trim = p.trim_at(msg.param1, msg.param2, msg.param3)
        except TrimError as exc:
            self._deny_reset(msg, request, str(exc))
            return  # the simulation goes on unchanged: the pending tick stays pending
        if not trim.rig and terrain_height_error(p.terrain_height_m, trim.altitude_m) is not None:
            below = f"altitude {trim.altitude_m:g} m is below the terrain height, {p.terrain_height_m:g} m MSL"
            self._deny_reset(msg, request, below)
            return
        if (unstable := p.step_error(trim.speed_m_s)) is not None:
            self._deny_reset(msg, request, unstable)  # the vanes' and the GK lag's eigenvalues grow with V
            return
        p.reset(trim)
        self._warned_controls = self._warned_state = False
        self._ack(msg, mavlink.MAV_RESULT_ACCEPTED)
        self._send_landed_state()  # in the air again, before its first tick
        self.log(f"reset ({request}): {describe_trim(trim)}; t = 0")
        self._tick_sent = False  # tick t = 0 goes out next, after the ACK
        self._rebase()

    def _deny_reset(self, msg: Any, request: str, reason: str) -> None:
        self.log(f"reset denied ({request}): {reason}")
        for text in self._texts.messages(mavlink.MAV_SEVERITY_ERROR, f"reset denied: {reason}"):
            self._send_quietly(text)
        self._ack(msg, mavlink.MAV_RESULT_DENIED)

    def _ack(self, msg: Any, result: int) -> None:
        ack = mavlink.MAVLink_command_ack_message(
            msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )
        self._send_quietly(ack)

    def _send_quietly(self, msg: Any) -> None:
        with contextlib.suppress(NoPeerError):  # the client went away: _connected() reports it
            self.link.send(msg)
