"""`ndido-plant` as the autopilot sees it: a real child process on real TCP (127.0.0.1, a free port),
driven by a minimal fake autopilot that answers each HIL_SENSOR with HIL_ACTUATOR_CONTROLS.

Reference values come from the plant's own models run in this process (trim, integrate_period, measure), so
the checks are "the wire carries the model's numbers", to float32 precision.
"""

from __future__ import annotations

import math
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pytest

import mavlink_bridge  # noqa: F401 - MAVLink 2
from flight_model.aero.aero_database import load_aero_database
from flight_model.airframe import load_airframe
from flight_model.atmosphere import density, isa
from flight_model.equations_of_motion import N_ENV, X_QUAT
from flight_model.integrator import DEFAULT_STEP_S
from flight_model.measurements import N_SENSORS, S_ACCEL, S_ALPHA, S_BETA, S_GYRO, S_QUAT
from flight_model.trim import trim_level_flight, trim_rig
from mavlink_bridge.addresses import LOOPBACK
from mavlink_bridge.generated import ndido as mavlink
from mavlink_bridge.link import Link
from sitl_plant.integrator import integrate_period, make_command_queue, make_workspace, plant_setup, push_command
from sitl_plant.plant_model import PlantModel
from sitl_plant.sensors import N_NOISE, SensorSpec, draw_sensor_noise, draw_turn_on_bias, measure
from sitl_plant.server import cli as plant_cli
from sitl_plant.server import plant_server
from sitl_plant.server.simulation import Plant
from sitl_plant.truth_dynamics import plant_derivative, plant_state

STARTUP_TIMEOUT_S = 240.0  # the first start after a source change compiles the per-tick kernel
ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_HIL_ENABLED
DISARMED = mavlink.MAV_MODE_FLAG_HIL_ENABLED
PERIOD_US = 10_000
REPO = Path(__file__).resolve().parent.parent
DEFAULT_STEPS = round(0.01 / DEFAULT_STEP_S)  # RK4 steps a period at the default step (ndido-plant's, ndido-sim's)

FULL_SCALE = load_airframe("full-scale")
TRUTH_PLANT = PlantModel.load("full-scale", plant="truth")  # what ndido-plant flies by default
TRIM = trim_level_flight(FULL_SCALE, 200.0, 3000.0)
TRIM_STATE = plant_state(TRIM.state, FULL_SCALE.parameters(), load_aero_database().as_tuple(), np.zeros(N_ENV))
SCALE = np.append(FULL_SCALE.surface_limits_rad, FULL_SCALE.thrust_max_n)


def normalised(command: np.ndarray) -> list[float]:
    """HIL_ACTUATOR_CONTROLS.controls of a command (rad, N), as the autopilot encodes it."""
    return [float(v) for v in command / SCALE] + [0.0] * 9


TRIM_CONTROLS = normalised(TRIM.command)


# --- the plant process ------------------------------------------------------------------------------


class PlantProcess:
    """`python -m sitl_plant.server --port 0 ...`, its endpoint parsed from the startup line."""

    started: ClassVar[list[PlantProcess]] = []  # every one of this module's plants: killed at its end, whatever failed

    def __init__(self, tmp: Path, *args: str) -> None:
        self.stderr_path = tmp / f"plant-{os.getpid()}-{time.monotonic_ns()}.stderr"
        self._stderr = self.stderr_path.open("w")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "sitl_plant.server", "--port", "0", *args],
            stdout=subprocess.PIPE,
            stderr=self._stderr,
            text=True,
        )
        PlantProcess.started.append(self)
        self._lines: queue.Queue[str] = queue.Queue()
        threading.Thread(target=self._read_stdout, daemon=True).start()
        self.port = self._wait_listening()

    def _read_stdout(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self._lines.put(line)

    def _wait_listening(self) -> int:
        deadline = time.monotonic() + STARTUP_TIMEOUT_S
        while time.monotonic() < deadline:
            try:
                line = self._lines.get(timeout=0.2)
            except queue.Empty:
                if self.proc.poll() is not None:
                    raise AssertionError(f"plant exited with {self.proc.returncode}: {self.stderr()}") from None
                continue
            if line.startswith("ndido-plant listening on tcp:127.0.0.1:"):
                return int(line.rsplit(":", 1)[1])
        self.kill()
        raise AssertionError(f"plant did not announce its endpoint: {self.stderr()}")

    def stderr(self) -> str:
        return self.stderr_path.read_text()  # the child writes to the file itself: nothing buffered here

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            return self.proc.wait(timeout)
        finally:
            self.kill()

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)
        self._stderr.close()


@pytest.fixture(scope="module", autouse=True)
def no_plant_outlives_the_module() -> Iterator[None]:
    """A test that fails between a start and its stop must not leave a plant running (and its port bound)."""
    yield
    for plant in PlantProcess.started:
        plant.kill()
    PlantProcess.started.clear()


@pytest.fixture(scope="module")
def perfect_plant(tmp_path_factory) -> Iterator[PlantProcess]:
    """One lockstep, perfect-sensor, --speed max plant shared by the tests that reset it first."""
    plant = PlantProcess(tmp_path_factory.mktemp("plant"), "--sensors", "perfect", "--speed", "max")
    yield plant
    assert plant.stop() == 0, plant.stderr()


# --- the fake autopilot -----------------------------------------------------------------------------


@dataclass
class Tick:
    vane: Any
    state: Any
    sensor: Any
    seq: int  # arrival order among everything received

    @property
    def time_usec(self) -> int:
        return self.sensor.time_usec


class FakeAutopilot:
    """The autopilot's side of the protocol, reduced to what the tests need.

    Everything received is kept, in arrival order: complete ticks in `ticks`, other messages in `others`.
    """

    def __init__(self, port: int) -> None:
        self.link = Link.tcp(LOOPBACK, port, source_system=1, source_component=1)
        self.ticks: deque[Tick] = deque()
        self.others: list[tuple[int, Any]] = []
        self._seq = 0
        self._vane: Any = None
        self._state: Any = None
        self.found_seq = 0  # arrival order of the message wait_for returned last

    def close(self) -> None:
        self.link.close()

    def _pump(self, timeout: float) -> None:
        for msg in self.link.poll(timeout):
            self._seq += 1
            kind = msg.get_type()
            if kind == "NDIDO_VANE_ANGLES":
                self._vane, self._state = msg, None
            elif kind == "HIL_STATE_QUATERNION":
                assert self._vane is not None and self._vane.time_usec == msg.time_usec, "vane angles come first"
                self._state = msg
            elif kind == "HIL_SENSOR":
                assert self._state is not None and self._state.time_usec == msg.time_usec, "HIL_SENSOR comes last"
                self.ticks.append(Tick(self._vane, self._state, msg, self._seq))
                self._vane = self._state = None
            else:
                self.others.append((self._seq, msg))

    def next_tick(self, timeout: float = 5.0) -> Tick | None:
        """The oldest complete tick not yet taken (vane, state, sensor with one time_usec), or None."""
        deadline = time.monotonic() + timeout
        while not self.ticks:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            self._pump(min(remaining, 0.05))
        return self.ticks.popleft()

    def wait_for(self, kind: str, timeout: float = 10.0) -> Any:
        """The oldest non-tick message of `kind` (ticks keep queueing meanwhile), or None."""
        deadline = time.monotonic() + timeout
        while True:
            for i, (seq, msg) in enumerate(self.others):
                if msg.get_type() == kind:
                    del self.others[i]
                    self.found_seq = seq
                    return msg
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            self._pump(min(remaining, 0.05))

    def answer(self, tick: Tick | int, controls: list[float] = TRIM_CONTROLS, mode: int = ARMED) -> None:
        t = tick if isinstance(tick, int) else tick.time_usec
        self.link.send(mavlink.MAVLink_hil_actuator_controls_message(t, controls, mode, 0))

    def reset(self, airspeed: float = 0.0, altitude: float = 0.0, alpha_deg: float = 0.0, component: int = 200):
        self.link.send(
            mavlink.MAVLink_command_long_message(
                1, component, mavlink.MAV_CMD_NDIDO_RESET, 0, airspeed, altitude, alpha_deg, 0, 0, 0, 0
            )
        )

    def acknowledged_reset(self, *args: float) -> Any:
        """Send a reset and return its COMMAND_ACK, dropping the ticks that arrived before it."""
        self.reset(*args)
        ack = self.wait_for("COMMAND_ACK")
        assert ack is not None, "no COMMAND_ACK"
        while self.ticks and self.ticks[0].seq < self.found_seq:
            self.ticks.popleft()
        return ack

    def fresh_start(self) -> Tick:
        """Reset to the default trim and return tick 0 (whatever a previous test left pending)."""
        assert self.acknowledged_reset().result == mavlink.MAV_RESULT_ACCEPTED
        tick = self.next_tick()
        assert tick is not None and tick.time_usec == 0
        return tick


@pytest.fixture
def autopilot(perfect_plant) -> Iterator[FakeAutopilot]:
    fake = FakeAutopilot(perfect_plant.port)
    yield fake
    fake.close()


# --- reference model --------------------------------------------------------------------------------


@dataclass
class Reference:
    """The plant's model stepped in this process, for comparison with what the wire carries: the truth plant
    (the plant's default), one period as the physics library integrates it (integrate_period: the earlier
    commands acting through the computation delay, the AHRS latched at its latency)."""

    x: np.ndarray
    spec: np.ndarray = field(default_factory=lambda: SensorSpec.perfect().as_array())
    noise: np.ndarray = field(default_factory=lambda: np.zeros((1000, N_NOISE)))
    bias: np.ndarray = field(default_factory=lambda: np.zeros(N_NOISE))
    tick: int = 0

    def __post_init__(self) -> None:
        self.x = self.x.copy()
        self.P = TRUTH_PLANT.parameters()
        self.tables = load_aero_database()
        self.work = make_workspace()
        self.setup = plant_setup(TRUTH_PLANT, DEFAULT_STEPS, self.spec, self.bias)  # the server's default step
        self.queue = make_command_queue(self.setup, TRIM.command)

    def sensors(self) -> np.ndarray:
        env = np.zeros(N_ENV)
        out = np.zeros(N_SENSORS)
        measure(
            self.x,
            plant_derivative(self.x, self.P, self.tables.as_tuple(), env),
            env,
            self.P,
            self.spec,
            self.noise[self.tick],
            self.bias,
            out,
        )
        return out

    def advance(self, controls: list[float]) -> None:
        """One period with the controls as the plant decodes them (float32 on the wire, times the limits)."""
        command = np.array(controls[:7], dtype=np.float32).astype(np.float64) * SCALE
        push_command(self.queue, command)
        integrate_period(self.x, self.queue, np.zeros(N_ENV), self.setup, self.work)
        self.tick += 1


def assert_sensor_matches(tick: Tick, s: np.ndarray) -> None:
    """HIL_SENSOR / vane / AHRS fields equal the model's sensor vector to float32 precision."""
    got = [tick.sensor.xgyro, tick.sensor.ygyro, tick.sensor.zgyro, tick.sensor.xacc, tick.sensor.yacc]
    got += [tick.sensor.zacc, tick.vane.alpha, tick.vane.beta, *tick.state.attitude_quaternion]
    want = [*s[S_GYRO : S_GYRO + 3], *s[S_ACCEL : S_ACCEL + 3], s[S_ALPHA], s[S_BETA], *s[S_QUAT : S_QUAT + 4]]
    np.testing.assert_allclose(got, want, rtol=2e-7, atol=1e-9)


def decoded_airspeed(sensor: Any) -> float:
    """The inversion the autopilot does: V = sqrt(200 dp / density(pressure_alt))."""
    return math.sqrt(200.0 * sensor.diff_pressure / density(float(sensor.pressure_alt)))


# --- lockstep -------------------------------------------------------------------------------------


def test_lockstep_advances_exactly_one_period_per_answer(autopilot):
    tick = autopilot.fresh_start()
    assert autopilot.next_tick(0.3) is None, "no answer: the plant must not advance"
    for k in range(1, 21):
        autopilot.answer(tick)
        tick = autopilot.next_tick()
        assert tick is not None and tick.time_usec == k * PERIOD_US
        assert tick.vane.time_usec == tick.state.time_usec == tick.time_usec
    autopilot.answer(tick.time_usec + 1)  # answers no tick
    autopilot.answer(tick.time_usec - PERIOD_US)  # answers an old one
    assert autopilot.next_tick(0.3) is None
    autopilot.answer(tick)
    assert autopilot.next_tick().time_usec == 21 * PERIOD_US


def test_tick_at_trim_carries_the_trim(autopilot):
    tick = autopilot.fresh_start()
    sensor, state, vane = tick.sensor, tick.state, tick.vane
    assert sensor.fields_updated == 0x1FFF and sensor.id == 0
    assert (sensor.xmag, sensor.ymag, sensor.zmag) == (0.0, 0.0, 0.0)
    assert decoded_airspeed(sensor) == pytest.approx(200.0, abs=1e-4)  # float32 rounding: ~1e-5
    assert sensor.pressure_alt == pytest.approx(3000.0, abs=1e-3)
    t_k, p_pa, _ = isa(3000.0)
    assert sensor.abs_pressure == pytest.approx(p_pa / 100.0, rel=1e-6)
    assert sensor.temperature == pytest.approx(t_k - 273.15, abs=1e-4)
    np.testing.assert_allclose(state.attitude_quaternion, TRIM.state[X_QUAT : X_QUAT + 4], atol=1e-7)
    assert vane.alpha == pytest.approx(TRIM.alpha_rad, abs=1e-7) and vane.beta == pytest.approx(0.0, abs=1e-7)
    assert (state.rollspeed, state.pitchspeed, state.yawspeed) == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
    assert (sensor.xgyro, sensor.ygyro, sensor.zgyro) == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
    assert_sensor_matches(tick, Reference(TRIM_STATE).sensors())
    # Ground truth: at the origin, 3000 m MSL, 200 m/s level, specific force = lift / m ~ -1 g along body z.
    assert (state.lat, state.lon, state.alt) == (473_977_420, 85_455_940, 3_000_000)
    assert (state.vx, state.vy, state.vz) == (20000, 0, 0)
    assert state.ind_airspeed == state.true_airspeed == 20000
    f = Reference(TRIM_STATE).sensors()[S_ACCEL : S_ACCEL + 3] / 9.80665 * 1000.0
    assert [state.xacc, state.yacc, state.zacc] == [round(v) for v in f]


def test_ticks_follow_the_model_under_a_command(autopilot):
    """Away from trim (an elevon step, full thrust): each tick equals the model stepped here."""
    tick = autopilot.fresh_start()
    command = TRIM.command.copy()
    command[:4] += math.radians(3.0)
    command[6] = FULL_SCALE.thrust_max_n
    controls = normalised(command)
    ref = Reference(TRIM_STATE)
    for _ in range(30):
        autopilot.answer(tick, controls)
        ref.advance(controls)
        tick = autopilot.next_tick()
        assert_sensor_matches(tick, ref.sensors())
    assert abs(tick.sensor.ygyro) > 0.01  # it did move: the comparison is not trivially at trim
    np.testing.assert_allclose([tick.state.rollspeed, tick.state.pitchspeed], ref.x[10:12], rtol=2e-7, atol=1e-9)


def test_disarmed_holds_the_trim_command(autopilot):
    tick = autopilot.fresh_start()
    wild = [0.9, -0.9, 0.9, -0.9, 0.5, 0.5, 1.0] + [0.0] * 9
    for _ in range(20):
        autopilot.answer(tick, wild, mode=DISARMED)
        tick = autopilot.next_tick()
    assert_sensor_matches(tick, Reference(TRIM_STATE).sensors())  # still exactly at trim
    for _ in range(20):
        autopilot.answer(tick, wild, mode=ARMED)
        tick = autopilot.next_tick()
    assert abs(tick.sensor.xgyro) > 0.05  # armed, the same controls roll it


def test_reset_retrims_and_restarts_time(autopilot):
    tick = autopilot.fresh_start()
    for _ in range(5):
        autopilot.answer(tick)
        tick = autopilot.next_tick()
    assert tick.time_usec == 5 * PERIOD_US
    ack = autopilot.acknowledged_reset(180.0, 2000.0)
    assert ack.command == mavlink.MAV_CMD_NDIDO_RESET and ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert (ack.target_system, ack.target_component) == (1, 1)
    tick = autopilot.next_tick()
    assert tick.time_usec == 0
    assert decoded_airspeed(tick.sensor) == pytest.approx(180.0, abs=1e-3)
    assert tick.sensor.pressure_alt == pytest.approx(2000.0, abs=1e-3)
    trim = trim_level_flight(FULL_SCALE, 180.0, 2000.0)
    assert tick.vane.alpha == pytest.approx(trim.alpha_rad, abs=1e-7)
    autopilot.answer(tick)
    assert autopilot.next_tick().time_usec == PERIOD_US


def test_reset_without_trim_is_denied_with_a_reason(autopilot):
    tick = autopilot.fresh_start()
    autopilot.answer(tick)
    tick = autopilot.next_tick()
    ack = autopilot.acknowledged_reset(40.0, 3000.0)  # far below the stall speed
    assert ack.result == mavlink.MAV_RESULT_DENIED
    text = autopilot.wait_for("STATUSTEXT")
    assert text.severity == mavlink.MAV_SEVERITY_ERROR and "reset denied" in text.text
    autopilot.answer(tick)  # nothing changed: the pending tick is still the one to answer
    assert autopilot.next_tick().time_usec == 2 * PERIOD_US


def test_reset_to_a_speed_whose_fast_state_leaves_rk4s_region_is_denied(tmp_path):
    """The command line checks the step at the default speed; a reset asks again at its own (the vane lag's
    eigenvalue is -V / d). A vane whose distance constant is 0.5 m (its range's shortest): |lambda dt| = 2.0 at
    200 m/s and 5 ms, inside RK4's 2.785; 3.0 at 300 m/s, outside. (The shipped 1.67 m vane leaves it near 930 m/s,
    beyond the airframe's trims.)"""
    text = (REPO / "flight_model/data/full-scale.toml").read_text()
    assert "distance_constant_m = 1.67" in text
    vehicle = tmp_path / "fast-vane.toml"
    vehicle.write_text(text.replace("distance_constant_m = 1.67", "distance_constant_m = 0.5"))
    plant = PlantProcess(tmp_path, "--vehicle", str(vehicle), "--speed", "max")
    fake = FakeAutopilot(plant.port)
    try:
        tick = fake.fresh_start()
        fake.answer(tick)
        tick = fake.next_tick()
        ack = fake.acknowledged_reset(300.0, 3000.0)
        assert ack.result == mavlink.MAV_RESULT_DENIED
        text = fake.wait_for("STATUSTEXT")
        assert text.severity == mavlink.MAV_SEVERITY_ERROR and "reset denied" in text.text  # chunked: see the log
        fake.answer(tick)  # the flight goes on at its own step
        assert fake.next_tick().time_usec == 2 * PERIOD_US
    finally:
        fake.close()
        assert plant.stop() == 0, plant.stderr()
    assert "outside RK4's stability region for the vane lag at 300 m/s" in plant.stderr()


def test_reset_for_another_component_is_ignored(autopilot):
    tick = autopilot.fresh_start()
    autopilot.reset(180.0, 2000.0, component=1)
    assert autopilot.wait_for("COMMAND_ACK", timeout=0.3) is None
    autopilot.answer(tick)
    assert autopilot.next_tick().time_usec == PERIOD_US


def test_disconnect_pauses_and_a_new_client_resumes(perfect_plant, autopilot):
    tick = autopilot.fresh_start()
    for _ in range(3):
        autopilot.answer(tick)
        tick = autopilot.next_tick()
    autopilot.close()
    deadline = time.monotonic() + 5.0
    while "disconnected" not in perfect_plant.stderr() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert "disconnected" in perfect_plant.stderr() and "paused" in perfect_plant.stderr()
    second = FakeAutopilot(perfect_plant.port)
    try:
        again = second.next_tick()
        assert again.time_usec == 3 * PERIOD_US  # the pending tick, re-sent, unchanged
        assert again.sensor.ygyro == tick.sensor.ygyro
        second.answer(again)
        assert second.next_tick().time_usec == 4 * PERIOD_US
    finally:
        second.close()


def test_speed_max_throughput(autopilot):
    """Not a benchmark gate (machines differ): the exchange must sustain well over real time."""
    tick = autopilot.fresh_start()
    n = 2000
    start = time.perf_counter()
    for _ in range(n):
        autopilot.answer(tick)
        tick = autopilot.next_tick()
    rate = n / (time.perf_counter() - start)
    print(f"lockstep --speed max against the fake autopilot: {rate:.0f} ticks/s")
    assert tick.time_usec == n * PERIOD_US
    assert rate > 500.0  # 5x real time even on a loaded CI machine


# --- sensors, logs, exit on disconnect ---------------------------------------------------------------


def test_realistic_sensors_follow_the_seeded_stream_and_restart_on_reset(tmp_path):
    logs = tmp_path / "logs"
    plant = PlantProcess(tmp_path, "--seed", "7", "--speed", "max", "--exit-on-disconnect", "--log-dir", str(logs))
    fake = FakeAutopilot(plant.port)
    try:
        ref = Reference(TRIM_STATE, SensorSpec().as_array(), draw_sensor_noise(10, 7), draw_turn_on_bias(7))
        tick = fake.next_tick()
        first = tick
        for _ in range(5):
            assert_sensor_matches(tick, ref.sensors())
            fake.answer(tick)
            ref.advance(TRIM_CONTROLS)
            tick = fake.next_tick()
        assert fake.acknowledged_reset().result == mavlink.MAV_RESULT_ACCEPTED
        tick = fake.next_tick()
        assert tick.time_usec == 0 and tick.sensor.xgyro == first.sensor.xgyro  # same seed, same stream
        assert tick.vane.alpha == first.vane.alpha
    finally:
        fake.close()
    assert plant.proc.wait(10) == plant_server.EXIT_DISCONNECTED
    assert "--exit-on-disconnect" in plant.stderr()
    plant.kill()
    text = (logs / "plant.log").read_text()
    for word in ("start:", "autopilot connected", "reset (", "disconnected", "stop ("):
        assert word in text
    from mavlink_bridge.binding import register_dialect

    register_dialect()
    from pymavlink import mavutil

    tlog = mavutil.mavlink_connection(str(logs / "plant.tlog"), dialect="ndido")
    kinds = set()
    while (msg := tlog.recv_msg()) is not None:
        kinds.add(msg.get_type())
    assert {"HIL_SENSOR", "HIL_STATE_QUATERNION", "NDIDO_VANE_ANGLES", "HIL_ACTUATOR_CONTROLS"} <= kinds
    assert {"COMMAND_LONG", "COMMAND_ACK"} <= kinds


def test_rig_ticks_and_resets_to_an_alpha(tmp_path):
    plant = PlantProcess(tmp_path, "--vehicle", "scale-model", "--rig", "--sensors", "perfect", "--speed", "max")
    fake = FakeAutopilot(plant.port)
    try:
        tick = fake.next_tick()
        rig = PlantModel.load("scale-model", rig=True)
        assert tick.vane.alpha == pytest.approx(trim_rig(rig.airframe, 0.0).alpha_rad, abs=1e-7)
        assert (tick.state.vx, tick.state.vy, tick.state.vz) == (0, 0, 0)  # the rig does not translate
        # The tunnel speed, give or take the truth rig's free-stream unsteadiness (5 sigma of its intensity).
        sigma = rig.truth.figure("tunnel_unsteadiness", "turbulence_intensity") * rig.airframe.rig.tunnel_speed_m_s
        assert abs(tick.state.true_airspeed / 100 - rig.airframe.rig.tunnel_speed_m_s) < 5 * sigma + 0.01
        assert fake.acknowledged_reset(0.0, 0.0, 20.0).result == mavlink.MAV_RESULT_ACCEPTED
        tick = fake.next_tick()
        assert tick.time_usec == 0 and tick.vane.alpha == pytest.approx(math.radians(20.0), abs=1e-6)
    finally:
        fake.close()
    assert plant.stop() == 0


# --- clocks -------------------------------------------------------------------------------------------


def test_realtime_ticks_at_100_hz_without_answers(tmp_path):
    plant = PlantProcess(tmp_path, "--clock", "realtime", "--sensors", "perfect")
    fake = FakeAutopilot(plant.port)
    try:
        first = fake.next_tick()
        times = [first.time_usec]
        start = time.monotonic()
        while time.monotonic() - start < 1.0:
            tick = fake.next_tick(0.5)
            assert tick is not None, "realtime must not wait for answers"
            times.append(tick.time_usec)
        elapsed = time.monotonic() - start
        assert np.all(np.diff(times) == PERIOD_US)
        rate = (len(times) - 1) / elapsed
        assert 90.0 < rate < 110.0, rate
    finally:
        fake.close()
    assert plant.stop() == 0


def test_speed_one_paces_to_the_wall_clock(tmp_path):
    plant = PlantProcess(tmp_path, "--speed", "1", "--sensors", "perfect")
    fake = FakeAutopilot(plant.port)
    try:
        tick = fake.next_tick()
        start = time.monotonic()
        for _ in range(100):  # 1 s of sim time, answered at once
            fake.answer(tick)
            tick = fake.next_tick()
        elapsed = time.monotonic() - start
        assert tick.time_usec == 100 * PERIOD_US
        assert elapsed == pytest.approx(1.0, rel=0.1)
    finally:
        fake.close()
    assert plant.stop(signal.SIGINT) == 0
    assert "stop (signal SIGINT)" in plant.stderr()


def test_sigterm_while_connected_exits_zero(tmp_path):
    plant = PlantProcess(tmp_path, "--sensors", "perfect")
    fake = FakeAutopilot(plant.port)
    try:
        assert fake.next_tick() is not None
        start = time.monotonic()
        assert plant.stop(signal.SIGTERM) == 0
        assert time.monotonic() - start < 2.0
        assert "stop (signal SIGTERM)" in plant.stderr()
    finally:
        fake.close()


# --- options ------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--speed", "fast"], "positive number or 'max'"),
        (["--speed", "0"], "positive number or 'max'"),
        (["--vehicle", "glider"], "unknown vehicle"),
        (["--rig"], "no wind-tunnel rig"),
        (["--step-ms", "3"], "does not divide"),
        (["--clock", "realtime", "--speed", "max"], "finite --speed"),
        (["--clock", "sometimes"], "invalid choice"),
        (["--port", "70000"], "0-65535"),
        (["--seed", "-1"], "non-negative"),
        (["--bind", "192.168.1.10"], "--allow-remote"),
        (["--frobnicate"], "unrecognized arguments"),
    ],
)
def test_bad_options_exit_2(args, message, capsys):
    with pytest.raises(SystemExit) as exit_info:
        plant_cli.main(args)
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


def test_non_loopback_bind_is_refused_by_the_process():
    result = subprocess.run(
        [sys.executable, "-m", "sitl_plant.server", "--bind", "0.0.0.0", "--port", "0"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert result.returncode == 2
    assert "refusing non-loopback address" in result.stderr and "--allow-remote" in result.stderr
    assert "listening" not in result.stdout


def test_help_explains_the_protocol():
    result = subprocess.run(
        [sys.executable, "-m", "sitl_plant.server", "--help"], capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 0
    for word in ("HIL_SENSOR", "lockstep", "realtime", "--exit-on-disconnect", "exit codes"):
        assert word in result.stdout


def test_port_in_use_is_a_runtime_error(perfect_plant):
    result = subprocess.run(
        [sys.executable, "-m", "sitl_plant.server", "--port", str(perfect_plant.port)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert result.returncode == 1 and "cannot listen" in result.stderr


# --- in process: the same numbers as ndido-sim ---------------------------------------------------------


@pytest.mark.parametrize("sensors", ["perfect", "realistic"])
def test_plant_reproduces_the_in_process_closed_loop_bit_for_bit(sensors):
    """Fed the commands `ndido-sim run cobra` computed, the SITL plant's sensors and states are ndido-sim's:
    a lockstep SITL run can differ from it only through float32 on the wire."""
    from autopilot.scenario import load_scenario
    from ndido_sim.run import prepare_flight

    result = prepare_flight(load_scenario("cobra"), "ndi-do", sensors=sensors, seed=3).fly()
    plant = Plant(TRUTH_PLANT, sensors == "realistic", 3, DEFAULT_STEPS)  # ndido-sim's default step
    for k in range(result.periods):
        np.testing.assert_array_equal(plant.sensors, result.sensors[k], err_msg=f"period {k}")
        plant.cmd[:] = result.commands[k]
        plant.advance()
    np.testing.assert_array_equal(plant.x, result.states[-1])


# --- pure helpers -------------------------------------------------------------------------------------


def test_reset_defaults_are_the_vehicles_own():
    """A reset with 0 / NaN parameters trims where the vehicle file says (its [default_condition])."""
    plant = Plant(TRUTH_PLANT, False, 0, 10)
    trim = plant.trim_at(0.0, math.nan, 0.0)
    assert (trim.speed_m_s, trim.altitude_m) == FULL_SCALE.default_condition == (200.0, 3000.0)
