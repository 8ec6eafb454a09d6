"""Driver for ROBOTIS RX-64 servos (Dynamixel Protocol 1.0) on top of ``dynamixel_sdk``.

The RX-64 pulls the beam's tendons. This module speaks its control table through the
SDK's :class:`~dynamixel_sdk.PortHandler` and ``PacketHandler(1.0)``; everything above it
(:mod:`robomat.hardware.tendon`, ``robomat servo``) only sees :class:`Rx64Bus` and plain numbers
whose names carry their units.

Units of the RX-64 (from the ROBOTIS e-manual):

* position: ``position_ticks`` 0..1023 over 300 degrees (512 = centre);
* moving speed: ``speed_raw`` 1..1023 in steps of about 0.111 rpm, 0 = as fast as the
  motor can go (no speed control); present speed 0..1023 CCW, bit 10 set = CW;
* load and torque limit: 0..1023 of the maximum torque (``load_raw``); present load has
  its magnitude in bits 0..9 and the direction in bit 10 (set = CW). We report the load
  signed (CCW positive) and as ``load_permille`` of the maximum torque (1023 -> 1000);
* voltage in 0.1 V, temperature in degrees C.

What the SDK does that shapes this module (measured on dynamixel-sdk 4.1):

* it opens its port with ``serial.Serial(port=...)``: pyserial URLs do not reach it,
  a device path or a pseudo-terminal does (see :mod:`robomat.sim.servo`);
* it polls the port with a zero read timeout (a busy loop) and gives a status packet
  only ``2 * 16 ms + 2 ms`` to arrive. :class:`_Port` waits in ``select`` instead and
  lets the caller choose the reply timeout, so a slow USB adapter or a loaded host does
  not look like a dead servo, and a dead servo costs one bounded timeout;
* its ``ping`` sends PING and then reads address 0 (model number); protocol 1.0 has no
  broadcast ping, so :meth:`Rx64Bus.scan` asks the ids one by one.

A servo that does not answer raises :class:`~robomat.errors.LinkError` naming the port,
the id and what was asked. A servo that answers with error bits set in its status packet
raises :class:`ServoError` when the bits mean "the command was refused" (instruction,
range, checksum, angle limit); the alarm bits (overload, overheating, voltage) describe
the servo's condition and are reported by :meth:`Rx64Bus.status` instead, so an
overloaded servo can still be read and recovered.
"""

from __future__ import annotations

import select
import threading
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from enum import IntEnum, IntFlag
from types import TracebackType

import serial
from dynamixel_sdk import COMM_SUCCESS, GroupSyncWrite, PacketHandler, PortHandler

from ..errors import InputError, LinkError, RobomatError

try:
    from termios import error as _TermiosError
except ImportError:  # not POSIX: pyserial raises SerialException/OSError only
    class _TermiosError(Exception):  # type: ignore[no-redef]
        pass

#: What a vanished port raises from inside the SDK (tcflush raises termios.error).
_PORT_ERRORS = (serial.SerialException, OSError, _TermiosError)

__all__ = [
    "RX64_MODEL_NUMBER", "Rx64", "ErrorBit", "ServoError", "Rx64Status", "Rx64Bus",
    "decode_error", "baud_register_value", "baud_from_register",
    "ticks_to_deg", "deg_to_ticks", "load_raw_to_permille", "speed_raw_to_rpm",
    "rpm_to_speed_raw", "decode_signed10", "encode_signed10",
    "DEFAULT_BAUD_RATE", "POSITION_MAX_TICKS", "LOAD_MAX_RAW", "SPEED_RPM_PER_RAW",
]

RX64_MODEL_NUMBER = 64
DEFAULT_BAUD_RATE = 57600
POSITION_MAX_TICKS = 1023
POSITION_RANGE_DEG = 300.0
LOAD_MAX_RAW = 1023
SPEED_MAX_RAW = 1023
SPEED_RPM_PER_RAW = 0.111
BROADCAST_ID = 0xFE
MAX_ID = 253


class Rx64(IntEnum):
    """RX-64 control table addresses (EEPROM 0..23, RAM 24..49)."""

    MODEL_NUMBER = 0        # 2 bytes, read-only: 64
    FIRMWARE_VERSION = 2
    ID = 3
    BAUD_RATE = 4           # baud = 2_000_000 / (value + 1)
    RETURN_DELAY = 5        # 2 us per unit
    CW_ANGLE_LIMIT = 6      # 2 bytes
    CCW_ANGLE_LIMIT = 8     # 2 bytes
    HIGHEST_LIMIT_TEMP = 11
    LOWEST_LIMIT_VOLTAGE = 12
    HIGHEST_LIMIT_VOLTAGE = 13
    MAX_TORQUE = 14         # 2 bytes, copied to TORQUE_LIMIT at power-on
    STATUS_RETURN_LEVEL = 16
    ALARM_LED = 17
    ALARM_SHUTDOWN = 18
    TORQUE_ENABLE = 24
    LED = 25
    CW_COMPLIANCE_MARGIN = 26
    CCW_COMPLIANCE_MARGIN = 27
    CW_COMPLIANCE_SLOPE = 28
    CCW_COMPLIANCE_SLOPE = 29
    GOAL_POSITION = 30      # 2 bytes
    MOVING_SPEED = 32       # 2 bytes
    TORQUE_LIMIT = 34       # 2 bytes
    PRESENT_POSITION = 36   # 2 bytes, read-only
    PRESENT_SPEED = 38      # 2 bytes, read-only
    PRESENT_LOAD = 40       # 2 bytes, read-only
    PRESENT_VOLTAGE = 42    # read-only, 0.1 V
    PRESENT_TEMPERATURE = 43  # read-only, degrees C
    REGISTERED = 44         # read-only
    MOVING = 46             # read-only
    LOCK = 47
    PUNCH = 48              # 2 bytes


#: Size in bytes of each address that starts a register (the rest are 1 byte).
WORD_ADDRESSES = frozenset({Rx64.MODEL_NUMBER, Rx64.CW_ANGLE_LIMIT, Rx64.CCW_ANGLE_LIMIT,
                            Rx64.MAX_TORQUE, Rx64.GOAL_POSITION, Rx64.MOVING_SPEED,
                            Rx64.TORQUE_LIMIT, Rx64.PRESENT_POSITION, Rx64.PRESENT_SPEED,
                            Rx64.PRESENT_LOAD, Rx64.PUNCH})


class ErrorBit(IntFlag):
    """Bits of the error byte of a Protocol 1.0 status packet."""

    VOLTAGE = 0x01
    ANGLE_LIMIT = 0x02
    OVERHEATING = 0x04
    RANGE = 0x08
    CHECKSUM = 0x10
    OVERLOAD = 0x20
    INSTRUCTION = 0x40


_ERROR_TEXT = {
    ErrorBit.VOLTAGE: "input voltage outside the voltage limits",
    ErrorBit.ANGLE_LIMIT: "goal position outside the angle limits",
    ErrorBit.OVERHEATING: "overheating (temperature above the limit)",
    ErrorBit.RANGE: "value out of range",
    ErrorBit.CHECKSUM: "instruction checksum wrong",
    ErrorBit.OVERLOAD: "overload (the load exceeds the torque it may use)",
    ErrorBit.INSTRUCTION: "undefined instruction or ACTION without REG_WRITE",
}

#: Bits that describe the servo's condition rather than a refused command.
ALARM_BITS = ErrorBit.VOLTAGE | ErrorBit.OVERHEATING | ErrorBit.OVERLOAD


def decode_error(error_byte: int) -> list[str]:
    """Readable names of the bits set in a status packet's error byte (empty if none)."""
    return [text for bit, text in _ERROR_TEXT.items() if error_byte & bit]


class ServoError(RobomatError):
    """An RX-64 answered with error bits set; ``bits`` is the raw error byte."""

    def __init__(self, message: str, bits: int) -> None:
        super().__init__(message)
        self.bits = bits


def ticks_to_deg(position_ticks: float) -> float:
    return position_ticks * POSITION_RANGE_DEG / POSITION_MAX_TICKS


def deg_to_ticks(position_deg: float) -> int:
    return round(position_deg * POSITION_MAX_TICKS / POSITION_RANGE_DEG)


def load_raw_to_permille(load_raw: float) -> float:
    """Signed load (-1023..1023 of the maximum torque) to permille of the maximum torque."""
    return load_raw * 1000.0 / LOAD_MAX_RAW


def speed_raw_to_rpm(speed_raw: float) -> float:
    return speed_raw * SPEED_RPM_PER_RAW


def rpm_to_speed_raw(speed_rpm: float) -> int:
    """Moving speed register value for ``speed_rpm`` (at least 1: 0 would mean "no limit")."""
    if speed_rpm <= 0:
        raise InputError(f"speed {speed_rpm} rpm must be > 0")
    return max(1, min(SPEED_MAX_RAW, round(speed_rpm / SPEED_RPM_PER_RAW)))


def decode_signed10(word: int) -> int:
    """Present speed/load word (magnitude bits 0..9, bit 10 = CW) to a signed value, CCW > 0."""
    magnitude = word & 0x3FF
    return -magnitude if word & 0x400 else magnitude


def encode_signed10(value: float) -> int:
    """Inverse of :func:`decode_signed10` (the magnitude saturates at 1023)."""
    magnitude = min(0x3FF, round(abs(value)))
    return magnitude | (0x400 if value < 0 and magnitude else 0)


def baud_from_register(value: int) -> float:
    """Baud rate the RX-64 runs at for baud register ``value``: 2 Mbaud / (value + 1)."""
    return 2_000_000.0 / (value + 1)


def baud_register_value(baud_rate: int) -> int:
    """Baud register value for ``baud_rate`` (within the servo's 3 % tolerance)."""
    value = round(2_000_000 / baud_rate) - 1
    if not 0 <= value <= 254 or abs(baud_from_register(value) - baud_rate) > 0.03 * baud_rate:
        raise InputError(f"baud rate {baud_rate} is not reachable by an RX-64 "
                         f"(2000000/(n+1) within 3 %, n = 0..254)")
    return value


@dataclass(frozen=True)
class Rx64Status:
    """One servo's state as read by :meth:`Rx64Bus.status` (units in the names)."""

    servo_id: int
    model_number: int
    firmware_version: int
    torque_enabled: bool
    goal_position_ticks: int
    moving_speed_raw: int
    torque_limit_raw: int
    max_torque_raw: int
    position_ticks: int
    speed_raw: int          # signed, CCW > 0
    load_raw: int           # signed, CCW > 0
    voltage_v: float
    temperature_c: int
    moving: bool
    error_bits: int
    errors: list[str] = field(default_factory=list)

    @property
    def position_deg(self) -> float:
        return ticks_to_deg(self.position_ticks)

    @property
    def load_permille(self) -> float:
        return load_raw_to_permille(self.load_raw)

    @property
    def speed_rpm(self) -> float:
        return speed_raw_to_rpm(self.speed_raw)

    def as_dict(self) -> dict[str, object]:
        return {
            "id": self.servo_id, "model_number": self.model_number,
            "firmware_version": self.firmware_version, "torque_enabled": self.torque_enabled,
            "goal_position_ticks": self.goal_position_ticks,
            "moving_speed_raw": self.moving_speed_raw, "torque_limit_raw": self.torque_limit_raw,
            "max_torque_raw": self.max_torque_raw, "position_ticks": self.position_ticks,
            "position_deg": round(self.position_deg, 2), "speed_raw": self.speed_raw,
            "speed_rpm": round(self.speed_rpm, 2), "load_raw": self.load_raw,
            "load_permille": round(self.load_permille, 1), "voltage_v": self.voltage_v,
            "temperature_c": self.temperature_c, "moving": self.moving,
            "error_bits": self.error_bits, "errors": list(self.errors),
        }


class _Port(PortHandler):
    """The SDK's port handler with a caller-chosen reply timeout and a blocking read.

    The SDK polls with ``timeout=0``; here a read waits in ``select`` for at most
    ``poll_s`` so a waiting host does not spin a core (and, in tests, does not starve
    the simulated servo's thread of the GIL).
    """

    def __init__(self, port_name: str, timeout_ms: float, poll_s: float = 0.002) -> None:
        super().__init__(port_name)
        self.timeout_ms = timeout_ms
        self.poll_s = poll_s

    def setPacketTimeout(self, packet_length: int) -> None:  # noqa: N802 (SDK name)
        super().setPacketTimeout(packet_length)
        self.packet_timeout = max(self.packet_timeout, self.timeout_ms)

    def readPort(self, length: int) -> bytes:  # noqa: N802 (SDK name)
        data = self.ser.read(length)
        if data or length <= 0:
            return data
        try:
            select.select([self.ser.fileno()], [], [], self.poll_s)
        except (OSError, ValueError) as exc:
            raise LinkError(f"{self.port_name}: port lost while waiting ({exc})") from exc
        return self.ser.read(length)


class Rx64Bus:
    """RX-64 servos on one half-duplex Dynamixel bus (a USB2Dynamixel, U2D2 or a pty).

    ``port`` is a device path (``/dev/ttyUSB0``) or a pseudo-terminal; ``baud_rate`` is
    the bus speed (RX-64 factory default 57600; 1000000 is common once configured).
    ``timeout_s`` bounds the wait for one status packet; a transaction that gets no reply
    is retried ``retries`` times before :class:`LinkError`. One lock serialises callers,
    so a status poller and a controller may share the bus.
    """

    def __init__(self, port: str, baud_rate: int = DEFAULT_BAUD_RATE,
                 timeout_s: float = 0.05, retries: int = 1) -> None:
        if timeout_s <= 0:
            raise InputError(f"timeout {timeout_s} s must be > 0")
        if retries < 0:
            raise InputError(f"retries {retries} must be >= 0")
        baud_register_value(baud_rate)
        self.port = port
        self.baud_rate = baud_rate
        self.timeout_s = timeout_s
        self.retries = retries
        self._port = _Port(port, timeout_ms=timeout_s * 1000.0)
        self._packet = PacketHandler(1.0)
        self._lock = threading.Lock()
        self._open = False
        #: Last error byte each servo returned (alarm bits stay visible here).
        self.last_error_bits: dict[int, int] = {}

    # -- port ---------------------------------------------------------------------------

    def open(self) -> Rx64Bus:
        if self._open:
            return self
        try:
            ok = self._port.setBaudRate(self.baud_rate)
        except (serial.SerialException, OSError) as exc:
            raise LinkError(f"cannot open servo port {self.port}: {exc}") from exc
        if not ok:
            raise LinkError(f"{self.port}: baud rate {self.baud_rate} not supported by the SDK")
        self._open = True
        return self

    def close(self) -> None:
        if self._open:
            self._open = False
            try:
                self._port.closePort()
            except _PORT_ERRORS:
                pass  # the port is gone already: closing it has nothing left to do

    def __enter__(self) -> Rx64Bus:
        return self.open()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    # -- transactions -------------------------------------------------------------------

    def _check_id(self, servo_id: int) -> None:
        if not 0 <= servo_id <= MAX_ID:
            raise InputError(f"servo id {servo_id} out of range 0..{MAX_ID}")

    def _transact(self, servo_id: int, what: str, call):  # noqa: ANN001, ANN202
        """Run one SDK call that returns ``(..., result, error)``; retry on silence."""
        self._check_id(servo_id)
        if not self._open:
            raise LinkError(f"{self.port}: port is not open (asked id {servo_id} {what})")
        last_text = ""
        for _attempt in range(self.retries + 1):
            with self._lock:
                try:
                    out = call()
                except _PORT_ERRORS as exc:
                    raise LinkError(f"{self.port}: port lost while asking id {servo_id} "
                                    f"{what}: {exc}") from exc
                finally:
                    # The SDK marks the port busy for a transaction and forgets to clear
                    # the mark when a read raises: every later call would be "port busy".
                    self._port.is_using = False
            *values, result, error = out
            if result == COMM_SUCCESS:
                self._check_error(servo_id, what, error)
                return values[0] if values else None
            last_text = self._packet.getTxRxResult(result).replace("[TxRxResult] ", "")
        raise LinkError(f"{self.port}: RX-64 id {servo_id} did not answer {what} "
                        f"({last_text.rstrip('!').lower()}; {self.baud_rate} baud, "
                        f"timeout {self.timeout_s:g} s, {self.retries + 1} tries)")

    def _check_error(self, servo_id: int, what: str, error: int) -> None:
        self.last_error_bits[servo_id] = error
        refused = error & ~ALARM_BITS & 0x7F
        if refused:
            raise ServoError(f"{self.port}: RX-64 id {servo_id} refused {what}: "
                             f"{'; '.join(decode_error(error))}", error)

    def read(self, servo_id: int, address: int, size: int) -> int:
        """Read a 1- or 2-byte register (little-endian) of one servo."""
        what = f"read of {_name(address)}"
        if size == 1:
            return self._transact(servo_id, what, lambda: self._packet.read1ByteTxRx(
                self._port, servo_id, address))
        if size == 2:
            return self._transact(servo_id, what, lambda: self._packet.read2ByteTxRx(
                self._port, servo_id, address))
        raise InputError(f"register size {size} must be 1 or 2")

    def read_block(self, servo_id: int, address: int, length: int) -> bytes:
        """Read ``length`` consecutive control table bytes in one transaction."""
        if not 1 <= length <= 143:  # the SDK's 250-byte packet limit, with margin
            raise InputError(f"block length {length} out of range 1..143")
        what = f"read of {length} bytes from {_name(address)}"
        data = self._transact(servo_id, what, lambda: self._packet.readTxRx(
            self._port, servo_id, address, length))
        if len(data) != length:
            raise LinkError(f"{self.port}: RX-64 id {servo_id} answered {what} with "
                            f"{len(data)} bytes")
        return bytes(data)

    def write(self, servo_id: int, address: int, size: int, value: int) -> None:
        """Write a 1- or 2-byte register and wait for the servo's status packet."""
        limit = 0xFF if size == 1 else 0xFFFF
        if not 0 <= value <= limit:
            raise InputError(f"value {value} for address {address} out of range 0..{limit}")
        what = f"write of {value} to {_name(address)}"
        if size == 1:
            self._transact(servo_id, what, lambda: self._packet.write1ByteTxRx(
                self._port, servo_id, address, value))
        elif size == 2:
            self._transact(servo_id, what, lambda: self._packet.write2ByteTxRx(
                self._port, servo_id, address, value))
        else:
            raise InputError(f"register size {size} must be 1 or 2")

    def sync_write(self, address: int, size: int, values: Mapping[int, int]) -> None:
        """One SYNC_WRITE to several servos (no status packets: nothing is confirmed)."""
        if not values:
            return
        group = GroupSyncWrite(self._port, self._packet, address, size)
        for servo_id, value in values.items():
            self._check_id(servo_id)
            data = [value & 0xFF] if size == 1 else [value & 0xFF, (value >> 8) & 0xFF]
            group.addParam(servo_id, data)
        with self._lock:
            try:
                result = group.txPacket()
            except _PORT_ERRORS as exc:
                raise LinkError(f"{self.port}: port lost during sync write: {exc}") from exc
            finally:
                self._port.is_using = False
        if result != COMM_SUCCESS:
            raise LinkError(f"{self.port}: sync write to address {address} failed "
                            f"({self._packet.getTxRxResult(result)})")

    # -- servo functions ----------------------------------------------------------------

    def ping(self, servo_id: int) -> int:
        """PING one id; return its model number (64 for an RX-64) or raise LinkError."""
        self._check_id(servo_id)
        return self._transact(servo_id, "ping", lambda: self._packet.ping(self._port, servo_id))

    def scan(self, ids: Iterable[int] = range(MAX_ID + 1)) -> dict[int, int]:
        """Ping each id in turn (protocol 1.0 has no broadcast ping): {id: model number}."""
        found: dict[int, int] = {}
        for servo_id in ids:
            try:
                found[servo_id] = self.ping(servo_id)
            except LinkError:
                continue
        return found

    def set_torque_enabled(self, servo_id: int, enabled: bool) -> None:
        self.write(servo_id, Rx64.TORQUE_ENABLE, 1, 1 if enabled else 0)

    def torque_enabled(self, servo_id: int) -> bool:
        return bool(self.read(servo_id, Rx64.TORQUE_ENABLE, 1))

    def set_goal_position(self, servo_id: int, position_ticks: int) -> None:
        _check_range("goal position", position_ticks, 0, POSITION_MAX_TICKS, "ticks")
        self.write(servo_id, Rx64.GOAL_POSITION, 2, position_ticks)

    def goal_position(self, servo_id: int) -> int:
        return self.read(servo_id, Rx64.GOAL_POSITION, 2)

    def set_moving_speed(self, servo_id: int, speed_raw: int) -> None:
        """Moving speed 1..1023 (about 0.111 rpm each); 0 = no speed control (full speed)."""
        _check_range("moving speed", speed_raw, 0, SPEED_MAX_RAW, "raw")
        self.write(servo_id, Rx64.MOVING_SPEED, 2, speed_raw)

    def moving_speed(self, servo_id: int) -> int:
        return self.read(servo_id, Rx64.MOVING_SPEED, 2)

    def present_position(self, servo_id: int) -> int:
        return self.read(servo_id, Rx64.PRESENT_POSITION, 2)

    def present_speed(self, servo_id: int) -> int:
        """Signed present speed (raw units, CCW > 0)."""
        return decode_signed10(self.read(servo_id, Rx64.PRESENT_SPEED, 2))

    def present_load(self, servo_id: int) -> int:
        """Signed present load, -1023..1023 of the maximum torque (CCW > 0)."""
        return decode_signed10(self.read(servo_id, Rx64.PRESENT_LOAD, 2))

    def present_load_permille(self, servo_id: int) -> float:
        return load_raw_to_permille(self.present_load(servo_id))

    def set_torque_limit(self, servo_id: int, limit_raw: int) -> None:
        """RAM torque limit 0..1023 (of the maximum torque); the motor stalls at it."""
        _check_range("torque limit", limit_raw, 0, LOAD_MAX_RAW, "raw")
        self.write(servo_id, Rx64.TORQUE_LIMIT, 2, limit_raw)

    def torque_limit(self, servo_id: int) -> int:
        return self.read(servo_id, Rx64.TORQUE_LIMIT, 2)

    def set_max_torque(self, servo_id: int, limit_raw: int) -> None:
        """EEPROM maximum torque 0..1023 (the power-on torque limit; wears the EEPROM)."""
        _check_range("max torque", limit_raw, 0, LOAD_MAX_RAW, "raw")
        self.write(servo_id, Rx64.MAX_TORQUE, 2, limit_raw)

    def max_torque(self, servo_id: int) -> int:
        return self.read(servo_id, Rx64.MAX_TORQUE, 2)

    def moving(self, servo_id: int) -> bool:
        return bool(self.read(servo_id, Rx64.MOVING, 1))

    def set_status_return_level(self, servo_id: int, level: int) -> None:
        """0: answer PING only, 1: also READ, 2: every instruction (the default).

        This driver waits for a status packet after every write, so it needs level 2.
        """
        _check_range("status return level", level, 0, 2, "")
        self.write(servo_id, Rx64.STATUS_RETURN_LEVEL, 1, level)

    def status_return_level(self, servo_id: int) -> int:
        return self.read(servo_id, Rx64.STATUS_RETURN_LEVEL, 1)

    def set_led(self, servo_id: int, on: bool) -> None:
        self.write(servo_id, Rx64.LED, 1, 1 if on else 0)

    def sync_write_goal_positions(self, positions_ticks: Mapping[int, int]) -> None:
        """Goal positions of several servos in one SYNC_WRITE (they start together)."""
        for servo_id, ticks in positions_ticks.items():
            _check_range(f"goal position of id {servo_id}", ticks, 0, POSITION_MAX_TICKS,
                         "ticks")
        self.sync_write(Rx64.GOAL_POSITION, 2, positions_ticks)

    def status(self, servo_id: int) -> Rx64Status:
        """Read the whole state of one servo (two block reads: EEPROM and RAM)."""
        rom = self.read_block(servo_id, Rx64.MODEL_NUMBER, Rx64.MAX_TORQUE + 2)
        ram = self.read_block(servo_id, Rx64.TORQUE_ENABLE, Rx64.MOVING + 1 - Rx64.TORQUE_ENABLE)

        def byte(address: int) -> int:
            return ram[address - Rx64.TORQUE_ENABLE]

        def ram_word(address: int) -> int:
            return byte(address) | byte(address + 1) << 8

        def word(block: bytes, base: int, address: int) -> int:
            return block[address - base] | block[address - base + 1] << 8
        bits = self.last_error_bits.get(servo_id, 0)
        return Rx64Status(
            servo_id=servo_id, model_number=word(rom, 0, Rx64.MODEL_NUMBER),
            firmware_version=rom[Rx64.FIRMWARE_VERSION],
            max_torque_raw=word(rom, 0, Rx64.MAX_TORQUE),
            torque_enabled=bool(byte(Rx64.TORQUE_ENABLE)),
            goal_position_ticks=ram_word(Rx64.GOAL_POSITION),
            moving_speed_raw=ram_word(Rx64.MOVING_SPEED),
            torque_limit_raw=ram_word(Rx64.TORQUE_LIMIT),
            position_ticks=ram_word(Rx64.PRESENT_POSITION),
            speed_raw=decode_signed10(ram_word(Rx64.PRESENT_SPEED)),
            load_raw=decode_signed10(ram_word(Rx64.PRESENT_LOAD)),
            voltage_v=byte(Rx64.PRESENT_VOLTAGE) / 10.0,
            temperature_c=byte(Rx64.PRESENT_TEMPERATURE),
            moving=bool(byte(Rx64.MOVING)), error_bits=bits, errors=decode_error(bits))


def _name(address: int) -> str:
    try:
        return f"{Rx64(address).name.lower()} (address {address})"
    except ValueError:
        return f"address {address}"


def _check_range(what: str, value: int, low: int, high: int, unit: str) -> None:
    if not isinstance(value, int) or not low <= value <= high:
        raise InputError(f"{what} {value} out of range {low}..{high} {unit}".rstrip())
