"""The RX-64 driver through real serial I/O against the simulated RX-64 bus on a pty."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from collections.abc import Iterator

import pytest
import serial
from hypothesis import given, settings
from hypothesis import strategies as st

from robomat.errors import InputError, LinkError
from robomat.hardware.dynamixel import (
    ErrorBit,
    Rx64,
    Rx64Bus,
    ServoError,
    baud_register_value,
    decode_error,
    decode_signed10,
    encode_signed10,
    load_raw_to_permille,
)
from robomat.sim.servo import (
    INST_ACTION,
    INST_READ,
    INST_REG_WRITE,
    INST_RESET,
    INST_WRITE,
    Rx64Model,
    SimulatedBus,
    TendonSpring,
    instruction_packet,
)

# Generous: the host is shared; a lost servo costs (retries + 1) of these.
TIMEOUT_S = 0.2
SPEED = 10.0  # the motor models run 10x faster than real time


@pytest.fixture
def sim() -> Iterator[SimulatedBus]:
    servos = [Rx64Model(1, spring=TendonSpring(512, 4.0)), Rx64Model(2, position_ticks=300)]
    with SimulatedBus(servos, speed=SPEED) as bus:
        yield bus


@pytest.fixture
def bus(sim: SimulatedBus) -> Iterator[Rx64Bus]:
    with Rx64Bus(sim.port, timeout_s=TIMEOUT_S) as b:
        yield b


def wait_until(predicate, polls: int = 2000) -> None:  # noqa: ANN001
    """Poll (each poll is a serial transaction or a 1 ms sleep) until predicate holds."""
    for _ in range(polls):
        if predicate():
            return
        time.sleep(0.001)
    raise AssertionError("condition not reached")


def test_control_table_addresses_are_the_e_manuals() -> None:
    # Literal numbers from the ROBOTIS RX-64 control table, so a typo in Rx64 (shared by the
    # driver and the simulation, which would then agree with each other) cannot hide.
    expected = {"MODEL_NUMBER": 0, "ID": 3, "BAUD_RATE": 4, "RETURN_DELAY": 5,
                "CW_ANGLE_LIMIT": 6, "CCW_ANGLE_LIMIT": 8, "MAX_TORQUE": 14,
                "STATUS_RETURN_LEVEL": 16, "ALARM_SHUTDOWN": 18, "TORQUE_ENABLE": 24,
                "LED": 25, "GOAL_POSITION": 30, "MOVING_SPEED": 32, "TORQUE_LIMIT": 34,
                "PRESENT_POSITION": 36, "PRESENT_SPEED": 38, "PRESENT_LOAD": 40,
                "PRESENT_VOLTAGE": 42, "PRESENT_TEMPERATURE": 43, "MOVING": 46}
    assert {name: int(Rx64[name]) for name in expected} == expected


def test_signed10_and_error_decoding() -> None:
    assert decode_signed10(0x3FF) == 1023
    assert decode_signed10(0x400 | 300) == -300
    assert decode_signed10(0) == 0
    for value in (-1023, -1, 0, 1, 512, 1023):
        assert decode_signed10(encode_signed10(value)) == value
    assert encode_signed10(-5000) == 0x7FF
    assert decode_error(0) == []
    assert decode_error(ErrorBit.OVERLOAD | ErrorBit.VOLTAGE) == [
        "input voltage outside the voltage limits",
        "overload (the load exceeds the torque it may use)"]
    assert load_raw_to_permille(1023) == pytest.approx(1000.0)
    assert baud_register_value(57600) == 34
    assert baud_register_value(1_000_000) == 1
    with pytest.raises(InputError, match="1500000"):
        baud_register_value(1_500_000)  # between 2 M (n = 0) and 1 M (n = 1)


def test_ping_found_and_not_found(sim: SimulatedBus, bus: Rx64Bus) -> None:
    assert bus.ping(1) == 64
    assert bus.ping(2) == 64
    with pytest.raises(LinkError) as info:
        bus.ping(3)
    message = str(info.value)
    assert sim.port in message and "id 3" in message and "ping" in message
    bus.retries = 0
    assert bus.scan([0, 1, 2, 3]) == {1: 64, 2: 64}


def test_wrong_baud_rate_finds_nothing() -> None:
    with SimulatedBus([Rx64Model(1, baud_rate=1_000_000)]) as sim:
        with Rx64Bus(sim.port, baud_rate=57600, timeout_s=0.05, retries=0) as slow:
            assert slow.scan([1]) == {}
        with Rx64Bus(sim.port, baud_rate=1_000_000, timeout_s=TIMEOUT_S) as fast:
            assert fast.ping(1) == 64


def test_torque_enable_reads_back(sim: SimulatedBus, bus: Rx64Bus) -> None:
    assert bus.torque_enabled(2) is False
    bus.set_torque_enabled(2, True)
    assert bus.torque_enabled(2) is True
    assert sim.servo(2).reg(Rx64.TORQUE_ENABLE) == 1
    bus.set_torque_enabled(2, False)
    assert sim.servo(2).reg(Rx64.TORQUE_ENABLE) == 0


def test_move_reaches_goal_at_the_moving_speed(sim: SimulatedBus, bus: Rx64Bus) -> None:
    bus.set_torque_enabled(2, True)
    bus.set_moving_speed(2, 100)
    assert bus.moving_speed(2) == 100
    bus.set_goal_position(2, 700)
    speeds: list[int] = []

    def arrived() -> bool:
        speeds.append(bus.present_speed(2))
        return not bus.moving(2) and bus.present_position(2) == 700
    wait_until(arrived)
    # While moving, the present speed is the set moving speed (CCW: positive); only the
    # last, partial step of the model before arrival reads slower.
    moving = sorted(s for s in speeds if s)
    assert len(moving) >= 3 and moving[len(moving) // 2] == 100 and moving[-1] <= 101
    assert bus.goal_position(2) == 700
    bus.set_goal_position(2, 200)
    wait_until(lambda: bus.present_speed(2) != 0)
    assert bus.present_speed(2) == pytest.approx(-100, abs=1)  # CW: bit 10 set
    wait_until(lambda: bus.present_position(2) == 200)


def test_load_rises_against_the_tendon(sim: SimulatedBus, bus: Rx64Bus) -> None:
    bus.set_torque_enabled(1, True)
    bus.set_moving_speed(1, 50)
    bus.set_goal_position(1, 400)   # away from the tendon: only friction
    wait_until(lambda: bus.present_speed(1) != 0)
    free = bus.present_load(1)
    assert free == -20             # the model's friction, against the (CW) motion
    wait_until(lambda: bus.present_position(1) == 400)
    bus.set_goal_position(1, 600)  # 88 ticks of stretch at 4 raw per tick
    wait_until(lambda: bus.present_position(1) == 600 and not bus.moving(1))
    assert bus.present_load(1) == 352
    assert bus.present_load_permille(1) == pytest.approx(344.1, abs=0.1)
    assert bus.status(1).load_raw == 352


def test_torque_limit_stalls_the_motor_at_the_limit(sim: SimulatedBus, bus: Rx64Bus) -> None:
    bus.set_torque_limit(1, 200)
    assert bus.torque_limit(1) == 200
    bus.set_torque_enabled(1, True)
    bus.set_goal_position(1, 800)
    wait_until(lambda: bus.present_load(1) == 200 and bus.present_speed(1) == 0)
    status = bus.status(1)
    assert status.position_ticks == 562          # 512 + 200 / 4
    assert status.goal_position_ticks == 800      # it still wants to go on
    assert status.moving and status.speed_raw == 0   # stalled: "moving", but standing
    assert status.error_bits == 0                 # stalling on a RAM limit is no overload
    bus.set_torque_limit(1, 100)                  # the tendon now backdrives the spool
    wait_until(lambda: bus.present_position(1) == 537)
    assert bus.present_load(1) == 100


def test_stall_at_max_torque_is_an_overload_and_shuts_down(sim: SimulatedBus,
                                                             bus: Rx64Bus) -> None:
    bus.set_max_torque(1, 300)
    assert bus.max_torque(1) == 300
    bus.set_torque_limit(1, 1023)                 # capped by max torque: 300
    bus.set_torque_enabled(1, True)
    bus.set_goal_position(1, 900)
    wait_until(lambda: not bus.torque_enabled(1))  # alarm shutdown turned torque off
    status = bus.status(1)
    assert status.error_bits & ErrorBit.OVERLOAD
    assert "overload (the load exceeds the torque it may use)" in status.errors
    assert status.torque_limit_raw == 0
    bus.set_torque_limit(1, 200)                  # the way out of the alarm
    bus.set_torque_enabled(1, True)
    bus.ping(1)
    assert not bus.last_error_bits[1] & ErrorBit.OVERLOAD


def test_refused_commands_raise_servo_error(sim: SimulatedBus, bus: Rx64Bus) -> None:
    bus.write(2, Rx64.CCW_ANGLE_LIMIT, 2, 800)
    with pytest.raises(ServoError, match="angle limits") as info:
        bus.set_goal_position(2, 900)
    assert info.value.bits == ErrorBit.ANGLE_LIMIT
    assert "id 2" in str(info.value)
    assert bus.goal_position(2) == 300            # not applied
    with pytest.raises(ServoError, match="out of range"):
        bus.write(2, Rx64.TORQUE_ENABLE, 1, 2)
    with pytest.raises(ServoError, match="out of range"):
        bus.write(2, Rx64.PRESENT_POSITION, 2, 5)  # read-only
    with pytest.raises(InputError, match="1024"):
        bus.set_goal_position(2, 1024)            # refused before it reaches the wire
    with pytest.raises(ServoError, match="out of range"):
        bus.read_block(2, Rx64.PRESENT_LOAD, 20)   # past the end of the control table
    assert bus.read_block(2, Rx64.GOAL_POSITION, 2) == bytes([300 & 0xFF, 300 >> 8])


def test_alarm_bits_are_reported_not_raised(sim: SimulatedBus, bus: Rx64Bus) -> None:
    with sim.lock:
        sim.servo(2).voltage_v = 5.0
        sim.servo(2).temperature_c = 85
    status = bus.status(2)
    assert status.voltage_v == 5.0 and status.temperature_c == 85
    assert status.error_bits == ErrorBit.VOLTAGE | ErrorBit.OVERHEATING


def test_lost_servo_gives_link_error_without_hanging(sim: SimulatedBus, bus: Rx64Bus) -> None:
    assert bus.present_position(2) == 300
    sim.servo(2).lost = True
    outcome: list[BaseException] = []

    def ask() -> None:
        try:
            bus.present_position(2)
        except LinkError as exc:
            outcome.append(exc)
    worker = threading.Thread(target=ask)
    worker.start()
    worker.join(timeout=10.0)  # a liveness guard, not a speed target: it must not hang
    assert not worker.is_alive()
    assert len(outcome) == 1
    message = str(outcome[0])
    assert "id 2" in message and "present_position" in message and sim.port in message
    assert bus.ping(1) == 64                       # the rest of the bus is fine
    sim.servo(2).lost = False
    assert bus.present_position(2) == 300


def test_port_lost_under_the_bus_is_a_link_error() -> None:
    sim = SimulatedBus([Rx64Model(1)]).start()
    with Rx64Bus(sim.port, timeout_s=TIMEOUT_S) as bus:
        assert bus.ping(1) == 64
        sim.stop()                                 # the adapter is unplugged
        for _ in range(2):                         # and stays a clear error, not "busy"
            with pytest.raises(LinkError, match="id 1") as info:
                bus.present_position(1)
            assert "busy" not in str(info.value)


def _raw_exchange(port: serial.Serial, packet: bytes, expect: int) -> bytes:
    port.reset_input_buffer()
    port.write(packet)
    data = b""
    for _ in range(1000):
        data += port.read(expect - len(data))
        if len(data) >= expect:
            break
    return data


def test_bad_checksum_is_dropped_and_the_parser_resyncs(sim: SimulatedBus) -> None:
    with serial.Serial(sim.port, 57600, timeout=0.002) as port:
        bad = bytearray(instruction_packet(2, INST_WRITE, bytes([Rx64.GOAL_POSITION, 0x58, 2])))
        bad[-1] ^= 0x5A
        read_goal = instruction_packet(2, INST_READ, bytes([Rx64.GOAL_POSITION, 2]))
        # garbage, a corrupt write, then a good read: only the read is answered
        reply = _raw_exchange(port, b"\x00\xff\x13" + bytes(bad) + read_goal, 8)
        assert reply == bytes([0xFF, 0xFF, 2, 4, 0, 300 & 0xFF, 300 >> 8,
                               (~(2 + 4 + 0 + 44 + 1)) & 0xFF])
        assert sim.dropped_packets == 1
        assert sim.servo(2).reg(Rx64.GOAL_POSITION, 2) == 300


def test_checksum_error_bit_when_configured() -> None:
    with SimulatedBus([Rx64Model(1)], reply_to_bad_checksum=True) as sim, \
            serial.Serial(sim.port, 57600, timeout=0.002) as port:
        bad = bytearray(instruction_packet(1, INST_READ, bytes([0, 2])))
        bad[-1] ^= 1
        reply = _raw_exchange(port, bytes(bad), 6)
        assert reply[:5] == bytes([0xFF, 0xFF, 1, 2, ErrorBit.CHECKSUM])


def test_reg_write_waits_for_action(sim: SimulatedBus) -> None:
    with serial.Serial(sim.port, 57600, timeout=0.002) as port:
        reply = _raw_exchange(port, instruction_packet(
            2, INST_REG_WRITE, bytes([Rx64.LED, 1])), 6)
        assert reply[4] == 0
        assert sim.servo(2).reg(Rx64.LED) == 0 and sim.servo(2).reg(Rx64.REGISTERED) == 1
        assert _raw_exchange(port, instruction_packet(2, INST_ACTION), 6)[4] == 0
        assert sim.servo(2).reg(Rx64.LED) == 1 and sim.servo(2).reg(Rx64.REGISTERED) == 0
        # ACTION with nothing registered is an instruction error
        assert _raw_exchange(port, instruction_packet(2, INST_ACTION), 6)[4] == \
            ErrorBit.INSTRUCTION


def test_sync_write_moves_both_servos(sim: SimulatedBus, bus: Rx64Bus) -> None:
    for i in (1, 2):
        bus.set_torque_enabled(i, True)
        bus.set_torque_limit(i, 1000)
    bus.sync_write_goal_positions({1: 500, 2: 350})
    wait_until(lambda: bus.present_position(1) == 500 and bus.present_position(2) == 350)
    assert bus.goal_position(1) == 500 and bus.goal_position(2) == 350


def test_status_return_level_one_answers_reads_only(sim: SimulatedBus, bus: Rx64Bus) -> None:
    bus.set_status_return_level(2, 1)              # acknowledged at the old level
    assert bus.status_return_level(2) == 1
    with pytest.raises(LinkError, match="id 2 did not answer write of 1 to led"):
        bus.set_led(2, True)
    assert sim.servo(2).reg(Rx64.LED) == 1         # applied, only unconfirmed


def test_reset_restores_factory_defaults_and_id_1() -> None:
    with SimulatedBus([Rx64Model(5)]) as sim, Rx64Bus(sim.port, timeout_s=TIMEOUT_S) as bus:
        bus.set_torque_limit(5, 100)
        with serial.Serial(sim.port, 57600, timeout=0.002) as port:
            assert _raw_exchange(port, instruction_packet(5, INST_RESET), 6)[2] == 5
        assert bus.ping(1) == 64 and bus.torque_limit(1) == 1023
        with pytest.raises(LinkError):
            bus.ping(5)


def test_port_that_does_not_exist_is_a_link_error() -> None:
    with pytest.raises(LinkError, match="/dev/robomat-no-such-port"):
        Rx64Bus("/dev/robomat-no-such-port").open()


# -- the command line against the pty ----------------------------------------------------

def robomat_servo(port: str, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "robomat", "servo", port, *args],
                          capture_output=True, text=True, timeout=60)


def test_cli_ping_json(sim: SimulatedBus) -> None:
    out = robomat_servo(sim.port, "ping", "--ids", "1-3", "--json", "--timeout", "0.2")
    assert out.returncode == 1                     # id 3 is missing
    report = json.loads(out.stdout)
    assert report["found"] == {"1": 64, "2": 64} and report["missing"] == [3]
    out = robomat_servo(sim.port, "--json", "--timeout", "0.5", "ping", "--ids", "2")
    assert out.returncode == 0 and json.loads(out.stdout)["found"] == {"2": 64}


def test_cli_pull_status_release(sim: SimulatedBus) -> None:
    out = robomat_servo(sim.port, "pull", "--id", "1", "--load", "200", "--json",
                        "--timeout", "0.5")
    assert out.returncode == 0, out.stderr
    state = json.loads(out.stdout)
    assert abs(state["load_raw"] - 200) <= 15 and state["torque_enabled"] is True
    assert state["tension_n"] == pytest.approx(state["load_raw"] / 1023 * 5.3 / 0.01, abs=0.01)
    out = robomat_servo(sim.port, "status", "--ids", "1", "--json", "--timeout", "0.5")
    assert out.returncode == 0
    (servo,) = json.loads(out.stdout)["servos"]
    assert servo["model_number"] == 64 and abs(servo["load_raw"] - 200) <= 15
    out = robomat_servo(sim.port, "release", "--id", "1", "--timeout", "0.5")
    assert out.returncode == 0 and "torque off" in out.stdout
    assert sim.servo(1).reg(Rx64.TORQUE_ENABLE) == 0


def test_cli_errors_are_one_line(sim: SimulatedBus) -> None:
    sim.servo(2).lost = True
    out = robomat_servo(sim.port, "status", "--ids", "2")
    assert out.returncode == 2 and out.stdout == ""
    assert out.stderr.count("\n") == 1 and "Traceback" not in out.stderr
    assert "id 2 did not answer" in out.stderr
    out = robomat_servo(sim.port, "pull", "--id", "1", "--position", "2000")
    assert out.returncode == 2 and "2000" in out.stderr and "Traceback" not in out.stderr


class _Recorder(SimulatedBus):
    """The bus's parser and responder without a pty: replies are collected."""

    def __init__(self) -> None:
        super().__init__([Rx64Model(1), Rx64Model(2)])
        self.replies: list[bytes] = []

    def _send(self, model: Rx64Model, packet: bytes) -> None:
        self.replies.append(packet)

    def feed(self, data: bytes) -> None:
        self._buffer.extend(data)
        self._parse()


@settings(max_examples=150, deadline=None)
@given(st.binary(max_size=200))
def test_parser_survives_any_bytes(data: bytes) -> None:
    bus = _Recorder()
    bus.feed(data)
    for reply in bus.replies:                      # whatever it answered is well formed
        assert reply[:2] == b"\xff\xff" and reply[2] in (1, 2)
        assert (~sum(reply[2:-1])) & 0xFF == reply[-1]


@settings(max_examples=150, deadline=None)
@given(st.binary(max_size=64).map(lambda b: b.replace(b"\xff", b"")),
       st.lists(st.integers(1, 8), min_size=1, max_size=4))
def test_parser_finds_packets_after_garbage(garbage: bytes, chunks: list[int]) -> None:
    bus = _Recorder()
    stream = garbage + instruction_packet(2, INST_READ, bytes([Rx64.MODEL_NUMBER, 2]))
    i = 0
    for size in chunks * 10:                       # split across reads at random points
        bus.feed(stream[i:i + size])
        i += size
    bus.feed(stream[i:])
    assert bus.replies == [bytes([0xFF, 0xFF, 2, 4, 0, 64, 0, (~(2 + 4 + 64)) & 0xFF])]
