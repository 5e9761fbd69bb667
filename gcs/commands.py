"""``ndido-gcs``'s commands: the session (link, tlog, Rerun) and what each command does on it.

``gcs.cli`` parses the command line and imports this module (and with it the dialect) only when a command runs.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import mavlink_bridge  # noqa: F401  (MAVLINK20 before pymavlink.mavutil)
from autopilot.scenario import parse_scenario
from autopilot.scenario_files import scenario_text
from autopilot.tracking_metrics import format_metrics
from flight_model.airframe import load_airframe
from gcs import parameter_client, setpoints
from gcs.console import CLEAR_LINE, log, warn
from gcs.errors import EXIT_NOT_COMPLETED, EXIT_OK, VehicleUnreachableError
from gcs.flight_status import FlightStatusTracker, status_line
from gcs.maneuver_flight import ManeuverOutcome, fly
from gcs.vehicle_link import VehicleLink
from gcs.vehicle_names import LAW_CODES, LAW_NAMES, MODE_CODES, MODE_NAMES, cli_names
from mavlink_bridge.addresses import check_exposure
from mavlink_bridge.enums import enum_labels
from mavlink_bridge.generated import ndido as mavlink
from mavlink_bridge.signing import load_key
from mavlink_bridge.tlog import TlogRecorder
from ndido_process.recording_cap import max_bytes_of

SYSTEM_STATE_NAMES = cli_names(enum_labels("MAV_STATE"))  # standby, active, critical, ... (the common dialect's)
FORCE_DISARM_MAGIC = 21196
STATUS_REFRESH_S = 1.0 / 3.0  # the live line's refresh: 3 Hz


# --- the session: link, tlog, Rerun -------------------------------------------------------------


class Session:
    """One ground-station session: the tlog, the link, and (when streaming) the Rerun recording."""

    def __init__(self, args: argparse.Namespace, streaming: bool) -> None:
        self.args = args
        self.run_dir = Path(args.out) if args.out else Path("runs") / datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
        self.tlog_path = Path(args.tlog) if args.tlog else self.run_dir / "gcs.tlog"
        self.tlog: TlogRecorder | None = None
        self.vehicle: VehicleLink | None = None
        self.telemetry: Any | None = None  # gcs.rerun_telemetry.RerunTelemetry when streaming
        self.rerun_note: str | None = None
        self._streaming = streaming
        self._max_bytes = max_bytes_of(getattr(args, "max_log_mb", 0.0))
        self._mode: int | None = None

    def __enter__(self) -> Session:
        # Everything that can be refused is checked before anything is opened or written.
        key = load_key(self.args.signing_key_file) if self.args.signing_key_file else None
        exposed = check_exposure(self.args.master, self.args.allow_remote, signed=key is not None)
        if self._streaming:
            from gcs.rerun_sink import parse_sink

            parse_sink(self.args.rerun)
        if exposed:
            log(exposed)
        try:
            self.tlog_path.parent.mkdir(parents=True, exist_ok=True)
            self.tlog = TlogRecorder(self.tlog_path, max_bytes=self._max_bytes, on_stop=warn)
            self.vehicle = VehicleLink.open(
                self.args.master,
                signing_key=key,
                tlog=self.tlog,
                allow_remote=self.args.allow_remote,
                connect_timeout=self.args.heartbeat_timeout,
            )
            self.vehicle.text_listeners.append(self._on_text)
            self.vehicle.listeners.append(self._on_message)
            if self._streaming and self.args.rerun != "none":
                self._open_rerun()
        except BaseException:
            self.__exit__()
            raise
        return self

    def _open_rerun(self) -> None:
        from gcs.rerun_sink import open_recording, recording_file, send_default_blueprint
        from gcs.rerun_telemetry import RerunTelemetry

        # A file's RRD footer (its index) costs memory per chunk for the session's whole length: written for one
        # maneuver, whose length the scenario bounds, not for `watch`, which runs until stopped (gcs.rerun_sink).
        footer = self.args.command == "maneuver"
        recording, self.rerun_note = open_recording(self.args.rerun, self.run_dir, footer=footer)
        log(self.rerun_note)
        send_default_blueprint(recording)
        if recording is not None:
            # Both airframes share one surface order (checked in tests/test_gcs.py), so the names are known
            # before the vehicle says which one it is.
            self.telemetry = RerunTelemetry(
                recording,
                load_airframe("full-scale").surface_names,
                file=recording_file(recording),
                max_bytes=self._max_bytes,
                on_stop=warn,
            )
            self.vehicle.listeners.append(lambda msg: self.telemetry.log_message(msg, time.time()))
            self.vehicle.idle_hooks.append(lambda: self.telemetry.poll(time.time()))

    def _on_text(self, severity: int, text: str) -> None:
        log(f"vehicle: {text}")  # the Rerun recording logs STATUSTEXT itself, in /events

    def _on_message(self, msg: Any) -> None:
        if msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == 1 and msg.get_srcSystem() == 1:
            if self._mode is not None and msg.custom_mode != self._mode:
                old, new = (MODE_NAMES.get(m, str(m)) for m in (self._mode, msg.custom_mode))
                log(f"mode {old} -> {new}")
            self._mode = msg.custom_mode

    def __exit__(self, *exc: object) -> None:
        # Each record is closed even if closing another fails (or a second Ctrl-C arrives meanwhile).
        try:
            if self.telemetry is not None:
                self.telemetry.close()
        finally:
            try:
                if self.vehicle is not None:
                    self.vehicle.close()
            finally:
                if self.tlog is not None:
                    self.tlog.close()

    def connect(self) -> VehicleLink:
        assert self.vehicle is not None
        self.vehicle.wait_heartbeat(self.args.heartbeat_timeout)
        return self.vehicle


# --- commands -----------------------------------------------------------------------------------


def emit(args: argparse.Namespace, document: dict, text: str) -> None:
    print(json.dumps(_json_safe(document), indent=2) if getattr(args, "json", False) else text, flush=True)


def _json_safe(value: Any) -> Any:
    """NaN and infinity become null: strict JSON for scripts."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    return value


def cmd_status(args: argparse.Namespace, session: Session) -> int:
    vehicle = session.connect()
    tracker = FlightStatusTracker()
    tracker.take(vehicle.heartbeat)  # the one connect() waited for: the mode even if no other comes in the second
    vehicle.listeners.append(tracker.take)
    law = parameter_client.read(vehicle, "CTRL_LAW")
    vehicle.wait_for(lambda m: False, 1.0)  # a second of traffic for the link quality and the flight values
    hb = vehicle.heartbeat
    document = {
        "system": hb.get_srcSystem(),
        "component": hb.get_srcComponent(),
        "type": "fixed-wing" if hb.type == mavlink.MAV_TYPE_FIXED_WING else str(hb.type),
        "mode": MODE_NAMES.get(hb.custom_mode, str(hb.custom_mode)),
        "law": LAW_NAMES.get(round(law.value), str(law.value)),
        "armed": bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED),
        "system_status": SYSTEM_STATE_NAMES.get(hb.system_status, str(hb.system_status)),
        "link_received": vehicle.quality.received,
        "link_lost": vehicle.quality.lost,
        "link_quality_percent": vehicle.quality.percent,
        "signing": bool(args.signing_key_file),
        "flight": tracker.status.to_json(),
    }
    text = (
        f"vehicle {document['system']}/{document['component']} ({document['type']}): mode {document['mode']}, "
        f"law {document['law']}, {'armed' if document['armed'] else 'disarmed'}, {document['system_status']}; "
        f"link {document['link_quality_percent']:.1f}% "
        f"({vehicle.quality.received} received, {vehicle.quality.lost} lost)\n"
        f"{status_line(tracker.status)}"
    )
    emit(args, document, text)
    return EXIT_OK


def cmd_params(args: argparse.Namespace, session: Session) -> int:
    vehicle = session.connect()
    if args.action == "list":
        values = parameter_client.fetch_all(vehicle)
        document = {p.name: p.value for p in values}
        emit(args, document, "\n".join(f"{p.name:<16s} {p.value:g}" for p in values))
    elif args.action == "get":
        p = parameter_client.read(vehicle, args.name)
        emit(args, {p.name: p.value}, f"{p.name} = {p.value:g}")
    else:
        p = parameter_client.write(vehicle, args.name, args.value)
        emit(args, {p.name: p.value}, f"{p.name} = {p.value:g}")
    return EXIT_OK


def cmd_arm(args: argparse.Namespace, session: Session) -> int:
    session.connect().command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    log("armed")
    return EXIT_OK


def cmd_disarm(args: argparse.Namespace, session: Session) -> int:
    session.connect().command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, FORCE_DISARM_MAGIC if args.force else 0)
    log("disarmed")
    return EXIT_OK


def cmd_mode(args: argparse.Namespace, session: Session) -> int:
    session.connect().command(
        mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MODE_CODES[args.name]
    )
    log(f"mode {args.name}")
    return EXIT_OK


def cmd_recover(args: argparse.Namespace, session: Session) -> int:
    args.name = "recover"  # the same as `mode recover`
    return cmd_mode(args, session)


def cmd_law(args: argparse.Namespace, session: Session) -> int:
    session.connect().command(mavlink.MAV_CMD_NDIDO_SET_LAW, LAW_CODES[args.name])
    log(f"law {args.name}")
    return EXIT_OK


def cmd_setpoint(args: argparse.Namespace, session: Session) -> int:
    if args.command == "rates":
        sp, thrust = setpoints.rates(args.p, args.q, args.r), args.throttle
    elif args.command == "aero-angles":
        sp, thrust = setpoints.aero_angles(args.alpha, args.beta, args.mu), args.thrust_n
    else:
        sp, thrust = setpoints.trajectory(args.V, args.gamma, args.chi), None
    setpoints.send_setpoint(session.connect(), sp, thrust)
    log(f"flying {sp.label}")
    return EXIT_OK


def load_maneuver_file(args: argparse.Namespace) -> None:
    """Read and parse the scenario before the session opens anything: a bad file writes nothing."""
    text, source = scenario_text(args.scenario)
    args.scenario_file = (text, source, parse_scenario(text, source=source))


def cmd_maneuver(args: argparse.Namespace, session: Session) -> int:
    text, source, scenario = args.scenario_file
    vehicle = session.connect()
    if args.law is not None:
        vehicle.command(mavlink.MAV_CMD_NDIDO_SET_LAW, LAW_CODES[args.law])
    if session.telemetry is not None:
        session.telemetry.log_event(f"maneuver {scenario.name} ({source})", time.time())
    outcome = fly(vehicle, scenario, text, progress=not args.no_progress)
    report = outcome.report()
    report["tlog"] = str(session.tlog_path)
    report["rerun"] = session.rerun_note
    emit(args, report, format_outcome(outcome, report))
    return EXIT_OK if outcome.completed else EXIT_NOT_COMPLETED


def format_outcome(outcome: ManeuverOutcome, report: dict) -> str:
    status = "completed" if outcome.completed else f"{report['maneuver_state'].upper()} ({outcome.reason})"
    head = (
        f"{report['scenario']} under {report['law']} ({report['vehicle']}{', rig' if report['rig'] else ''}): "
        f"{status} after {report['sim_time_s']:.2f} s sim in {report['wall_time_s']:.1f} s wall; "
        f"telemetry coverage {100 * report['telemetry_coverage']:.1f}%"
    )
    return "\n".join([head, *format_metrics(report["metrics"])])


def cmd_watch(args: argparse.Namespace, session: Session) -> int:
    vehicle = session.connect()
    counts: dict[str, int] = {}

    def count(msg: Any) -> None:
        counts[msg.get_type()] = counts.get(msg.get_type(), 0) + 1

    tracker = FlightStatusTracker()
    vehicle.listeners += [count, tracker.take]
    live = sys.stderr.isatty() and not args.json  # the live line on a terminal only; off it, the summary alone
    log("watching; Ctrl-C to stop")
    end = time.monotonic() + (args.seconds if args.seconds is not None else math.inf)
    shown_at = -math.inf
    try:
        while time.monotonic() < end:
            vehicle.pump(0.05)
            if not vehicle.link_alive(5.0):
                raise VehicleUnreachableError("link lost: no HEARTBEAT from the vehicle for 5 s")
            if live and time.monotonic() - shown_at >= STATUS_REFRESH_S:
                # One screen row: a line wider than the terminal would wrap, and CLEAR_LINE erases one row only.
                width = shutil.get_terminal_size().columns - 1
                print(f"{CLEAR_LINE}{status_line(tracker.status)[:width]}", end="", file=sys.stderr, flush=True)
                shown_at = time.monotonic()
    finally:
        if live:
            print(CLEAR_LINE, end="", file=sys.stderr, flush=True)
    document = {"messages": counts, "flight": tracker.status.to_json()}
    summary = [f"{k:<28s}{v:8d}" for k, v in sorted(counts.items())] + [status_line(tracker.status)]
    emit(args, document, "\n".join(summary))
    return EXIT_OK
