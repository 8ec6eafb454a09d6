"""A simulated RX-64 bus on a pseudo-terminal: Protocol 1.0 responders with a motor model.

:class:`SimulatedBus` opens a pty, sets both ends raw and answers Dynamixel Protocol 1.0
instruction packets on the master side from a background thread, so
:class:`robomat.hardware.dynamixel.Rx64Bus` (through ``dynamixel_sdk`` and ``serial.Serial``) is
tested through real serial I/O with no special code path. ``loop://`` cannot do this:
it echoes the instruction, which the SDK would take for a status packet.

Each servo is an :class:`Rx64Model`: the RX-64 control table (model number 64 at address
0, EEPROM 0..23, RAM 24..49), the error byte, and a motor that moves toward its goal at
its moving speed. A :class:`TendonSpring` attached to it makes the load rise with tendon
stretch; the motor stalls where the spring's load equals its torque limit, and a spring
that pulls harder than the limit backdrives it. The model is independent of the
transport: :class:`robomat.hardware.tendon.SimulatedTendon` steps the same model in-process.

What the simulation does like the servo (ROBOTIS e-manual, RX-64):

* PING, READ_DATA, WRITE_DATA, REG_WRITE + ACTION, RESET (factory defaults, id 1) and
  SYNC_WRITE; broadcast id 254 gets no status packet; status return level 0/1/2;
* the return delay time (address 5, 2 us per unit) before each status packet;
* error bits: angle limit (goal outside CW/CCW limits: not applied), range (value out of
  range or a read-only address: not applied), instruction (unknown, or ACTION with
  nothing registered), overload, overheating and voltage from the model's condition;
  alarm shutdown (address 18) turns torque off and the torque limit to 0 on those;
* a packet with a wrong checksum is dropped (``reply_to_bad_checksum=True`` answers it
  with the checksum bit instead), and the parser resynchronises on the next header;
* the bus speed: a servo answers only if the pty's baud rate (set by the client with
  tcsetattr, visible from the master side) is within 3 % of its baud register.

Simplifications (documented, deliberate): overload is raised only when the motor stalls
at its EEPROM maximum torque (a stall at a lower RAM torque limit is the tendon
controller's normal way of holding a tension); compliance margins/slopes and punch are
stored but ignored; the load is exact (a real RX-64 estimates it from the motor drive).
"""

from __future__ import annotations

import argparse
import os
import select
import sys
import termios
import threading
import time
import tty
from collections.abc import Iterable
from dataclasses import dataclass
from types import TracebackType
from typing import Any, Protocol

from ..hardware.dynamixel import (
    BROADCAST_ID,
    POSITION_MAX_TICKS,
    RX64_MODEL_NUMBER,
    SPEED_RPM_PER_RAW,
    ErrorBit,
    Rx64,
    baud_from_register,
    baud_register_value,
)

__all__ = ["TendonLoad", "TendonSpring", "Rx64Model", "SimulatedBus", "NO_LOAD_SPEED_RPM",
           "TICKS_PER_S_PER_RPM"]

INST_PING, INST_READ, INST_WRITE, INST_REG_WRITE, INST_ACTION, INST_RESET = 1, 2, 3, 4, 5, 6
INST_SYNC_WRITE = 0x83

#: RX-64 no-load speed at 18 V (0.157 s / 60 deg): the speed of "moving speed 0".
NO_LOAD_SPEED_RPM = 63.7
#: position ticks per second at 1 rpm: 360 deg/min = 6 deg/s, 1023 ticks per 300 deg.
TICKS_PER_S_PER_RPM = 6.0 * POSITION_MAX_TICKS / 300.0
TABLE_SIZE = 50
#: Addresses the host may not write (read-only in the control table).
_READ_ONLY = frozenset(range(0, 3)) | frozenset(range(20, 24)) | frozenset(range(36, 47))

# The registers the per-coupling step and poll touch, as plain ints: indexing the table
# with the IntEnum costs an __index__ call each time.
_PRESENT_POSITION = int(Rx64.PRESENT_POSITION)
_PRESENT_SPEED = int(Rx64.PRESENT_SPEED)
_PRESENT_LOAD = int(Rx64.PRESENT_LOAD)
_PRESENT_VOLTAGE = int(Rx64.PRESENT_VOLTAGE)
_PRESENT_TEMPERATURE = int(Rx64.PRESENT_TEMPERATURE)
_CW_COMPLIANCE_MARGIN = int(Rx64.CW_COMPLIANCE_MARGIN)
_CCW_COMPLIANCE_MARGIN = int(Rx64.CCW_COMPLIANCE_MARGIN)
_GOAL_POSITION = int(Rx64.GOAL_POSITION)
_TORQUE_ENABLE = int(Rx64.TORQUE_ENABLE)
_MOVING = int(Rx64.MOVING)
_TORQUE_LIMIT = int(Rx64.TORQUE_LIMIT)
_MAX_TORQUE = int(Rx64.MAX_TORQUE)
_MOVING_SPEED = int(Rx64.MOVING_SPEED)
_ALARM_SHUTDOWN = int(Rx64.ALARM_SHUTDOWN)
_LOWEST_LIMIT_VOLTAGE = int(Rx64.LOWEST_LIMIT_VOLTAGE)
_HIGHEST_LIMIT_VOLTAGE = int(Rx64.HIGHEST_LIMIT_VOLTAGE)
_HIGHEST_LIMIT_TEMP = int(Rx64.HIGHEST_LIMIT_TEMP)



class TendonLoad(Protocol):
    """What the motor model needs from whatever the tendon pulls (duck-typed).

    ``load_raw`` must not decrease as the spool winds in the ``pull_sign`` direction, and
    ``position_at_load`` is its inverse on the stretched side.
    """

    pull_sign: int

    def load_raw(self, position_ticks: float) -> float: ...

    def position_at_load(self, load_raw: float) -> float: ...


@dataclass
class TendonSpring:
    """A tendon as a linear spring on the servo's spool.

    Stretch starts at ``slack_position_ticks``; pulling means moving the spool in the
    direction ``pull_sign`` (+1: increasing position, CCW). The load the tendon puts on the
    motor is ``stiffness_load_per_tick`` (raw load units, 1023 = maximum torque) per tick
    of stretch. The beam simulator may change the stiffness while elements soften.
    """

    slack_position_ticks: float = 512.0
    stiffness_load_per_tick: float = 4.0
    pull_sign: int = 1

    def __post_init__(self) -> None:
        if self.pull_sign not in (1, -1):
            raise ValueError(f"pull_sign {self.pull_sign} must be +1 or -1")
        if self.stiffness_load_per_tick <= 0:
            raise ValueError(f"stiffness {self.stiffness_load_per_tick} must be > 0")

    def stretch_ticks(self, position_ticks: float) -> float:
        return max(0.0, self.pull_sign * (position_ticks - self.slack_position_ticks))

    def load_raw(self, position_ticks: float) -> float:
        """Magnitude of the load the tendon puts on the motor at this position (>= 0)."""
        return self.stiffness_load_per_tick * self.stretch_ticks(position_ticks)

    def position_at_load(self, load_raw: float) -> float:
        """The position where the tendon's load equals ``load_raw`` (>= 0)."""
        return self.slack_position_ticks + self.pull_sign * load_raw / self.stiffness_load_per_tick


def _defaults(servo_id: int, baud_register: int) -> bytearray:
    t = bytearray(TABLE_SIZE)
    t[Rx64.MODEL_NUMBER] = RX64_MODEL_NUMBER & 0xFF
    t[Rx64.MODEL_NUMBER + 1] = RX64_MODEL_NUMBER >> 8
    t[Rx64.FIRMWARE_VERSION] = 0x1C
    t[Rx64.ID] = servo_id
    t[Rx64.BAUD_RATE] = baud_register
    t[Rx64.RETURN_DELAY] = 250
    _put16(t, Rx64.CW_ANGLE_LIMIT, 0)
    _put16(t, Rx64.CCW_ANGLE_LIMIT, POSITION_MAX_TICKS)
    t[Rx64.HIGHEST_LIMIT_TEMP] = 80
    t[Rx64.LOWEST_LIMIT_VOLTAGE] = 60
    t[Rx64.HIGHEST_LIMIT_VOLTAGE] = 240
    _put16(t, Rx64.MAX_TORQUE, 1023)
    t[Rx64.STATUS_RETURN_LEVEL] = 2
    t[Rx64.ALARM_LED] = 36
    t[Rx64.ALARM_SHUTDOWN] = 36          # overheating | overload
    t[Rx64.CW_COMPLIANCE_MARGIN] = 1
    t[Rx64.CCW_COMPLIANCE_MARGIN] = 1
    t[Rx64.CW_COMPLIANCE_SLOPE] = 32
    t[Rx64.CCW_COMPLIANCE_SLOPE] = 32
    _put16(t, Rx64.TORQUE_LIMIT, 1023)   # copied from MAX_TORQUE at power-on
    _put16(t, Rx64.PUNCH, 32)
    return t


def _put16(table: bytearray, address: int, value: int) -> None:
    table[address] = value & 0xFF
    table[address + 1] = (value >> 8) & 0xFF


def _get16(table: bytearray, address: int) -> int:
    return table[address] | (table[address + 1] << 8)


class Rx64Model:
    """One simulated RX-64: control table, error byte and motor model (not thread-safe).

    ``position_ticks`` is the true (float) spool position. ``spring`` is the tendon, or
    ``None`` for a free shaft. ``voltage_v`` and ``temperature_c`` are the conditions the
    servo reports (set them to provoke the voltage and overheating alarms). ``lost``
    makes the servo stop answering (a cut cable, a brown-out).
    """

    def __init__(self, servo_id: int = 1, baud_rate: int = 57600, position_ticks: float = 512.0,
                 spring: TendonLoad | None = None, voltage_v: float = 15.0,
                 temperature_c: int = 35, friction_load_raw: float = 20.0) -> None:
        if not 0 <= servo_id <= 253:
            raise ValueError(f"servo id {servo_id} out of range 0..253")
        self._baud_register_default = baud_register_value(baud_rate)
        self._power_on(servo_id, self._baud_register_default)
        self.position_ticks = float(position_ticks)
        _put16(self.table, Rx64.GOAL_POSITION, round(position_ticks))
        self.spring = spring
        self.voltage_v = voltage_v
        self.temperature_c = temperature_c
        self.friction_load_raw = friction_load_raw
        self.lost = False
        self.speed_ticks_s = 0.0
        self.stalled = False
        # step's inputs and result when the last step changed none of them (at rest)
        self._rest: tuple[Any, ...] | None = None
        self._rest_present: tuple[int, int, int, int] | None = None
        self._update_present()

    def _power_on(self, servo_id: int, baud_register: int) -> None:
        self.table = _defaults(servo_id, baud_register)
        self._registered: tuple[int, bytes] | None = None
        self._overload = False

    # -- control table ------------------------------------------------------------------

    @property
    def servo_id(self) -> int:
        return self.table[Rx64.ID]

    @property
    def baud_rate(self) -> float:
        return baud_from_register(self.table[Rx64.BAUD_RATE])

    def reg(self, address: int, size: int = 1) -> int:
        return self.table[address] if size == 1 else _get16(self.table, address)

    def condition_bits(self) -> int:
        """The alarm part of the error byte, from the model's present condition."""
        bits = 0
        volts_dv = round(self.voltage_v * 10)
        t = self.table
        if not t[_LOWEST_LIMIT_VOLTAGE] <= volts_dv <= t[_HIGHEST_LIMIT_VOLTAGE]:
            bits |= ErrorBit.VOLTAGE
        if self.temperature_c > t[_HIGHEST_LIMIT_TEMP]:
            bits |= ErrorBit.OVERHEATING
        if self._overload:
            bits |= ErrorBit.OVERLOAD
        return int(bits)

    def read(self, address: int, length: int) -> tuple[bytes, int]:
        """READ_DATA: the bytes and the command error bits."""
        if length < 1 or address + length > TABLE_SIZE:
            return b"", int(ErrorBit.RANGE)
        self._update_present()
        return bytes(self.table[address:address + length]), 0

    def write(self, address: int, data: bytes) -> int:
        """WRITE_DATA: apply the bytes unless a value is refused; return the error bits."""
        if not data or address + len(data) > TABLE_SIZE:
            return int(ErrorBit.RANGE)
        new = bytearray(self.table)
        new[address:address + len(data)] = data
        written = range(address, address + len(data))
        if any(a in _READ_ONLY for a in written):
            return int(ErrorBit.RANGE)
        checks = (
            (Rx64.ID, 1, 253), (Rx64.BAUD_RATE, 1, 254), (Rx64.TORQUE_ENABLE, 1, 1),
            (Rx64.LED, 1, 1), (Rx64.STATUS_RETURN_LEVEL, 1, 2), (Rx64.LOCK, 1, 1),
            (Rx64.CW_ANGLE_LIMIT, 2, 1023), (Rx64.CCW_ANGLE_LIMIT, 2, 1023),
            (Rx64.MAX_TORQUE, 2, 1023), (Rx64.GOAL_POSITION, 2, 1023),
            (Rx64.MOVING_SPEED, 2, 1023), (Rx64.TORQUE_LIMIT, 2, 1023), (Rx64.PUNCH, 2, 1023),
        )
        for reg, size, high in checks:
            if any(a in written for a in range(reg, reg + size)):
                value = new[reg] if size == 1 else _get16(new, reg)
                if value > high:
                    return int(ErrorBit.RANGE)
        if any(a in written for a in (Rx64.GOAL_POSITION, Rx64.GOAL_POSITION + 1)):
            goal = _get16(new, Rx64.GOAL_POSITION)
            if not _get16(new, Rx64.CW_ANGLE_LIMIT) <= goal <= _get16(new, Rx64.CCW_ANGLE_LIMIT):
                return int(ErrorBit.ANGLE_LIMIT)
        self.table[:] = new
        # Writing the torque limit or enabling torque is how a host recovers from an alarm.
        if Rx64.TORQUE_ENABLE in written or Rx64.TORQUE_LIMIT in written:
            self._overload = False
        return 0

    def reg_write(self, address: int, data: bytes) -> int:
        if not data or address + len(data) > TABLE_SIZE:
            return int(ErrorBit.RANGE)
        self._registered = (address, bytes(data))
        self.table[Rx64.REGISTERED] = 1
        return 0

    def action(self) -> int:
        if self._registered is None:
            return int(ErrorBit.INSTRUCTION)
        address, data = self._registered
        self._registered = None
        self.table[Rx64.REGISTERED] = 0
        return self.write(address, data)

    def reset(self) -> None:
        """Factory defaults, id 1 (like the RX-64's RESET instruction); the shaft stays put."""
        self._power_on(1, self._baud_register_default)
        _put16(self.table, Rx64.GOAL_POSITION, round(self.position_ticks))
        self._update_present()

    # -- motor --------------------------------------------------------------------------

    def step(self, dt_s: float) -> tuple[int, int, int, int] | None:
        """Advance the motor by ``dt_s`` seconds of simulated time; return the present
        values it leaves in the table (as :meth:`_update_present`), None for no step.

        A step whose inputs (position, every register, the tendon, the conditions, dt)
        are those of the last step, which changed none of them, returns that step's
        present values at once: it would compute the same numbers (tests/test_servo*)."""
        if dt_s <= 0:
            return None
        before = self._rest_key(dt_s)
        if before is not None and before == self._rest:
            # At rest with the inputs of the last step, which changed nothing: this one
            # would compute the same numbers again (speed 0, the same table).
            return self._rest_present
        present = self._step(dt_s)
        after = self._rest_key(dt_s)
        self._rest, self._rest_present = (after, present) if after == before else (None, None)
        return present

    def _rest_key(self, dt_s: float) -> tuple[Any, ...] | None:
        """Everything :meth:`_step` reads, or None when that cannot be said (a tendon model
        other than :class:`TendonSpring`, whose state this does not know)."""
        spring = self.spring
        if spring is None:
            load = None
        elif type(spring) is TendonSpring:
            load = (spring.slack_position_ticks, spring.stiffness_load_per_tick,
                    spring.pull_sign)
        else:
            return None
        return (dt_s, self.position_ticks, bytes(self.table), self._overload, load,
                self.voltage_v, self.temperature_c, self.friction_load_raw)

    def _step(self, dt_s: float) -> tuple[int, int, int, int]:
        t = self.table
        torque_on = bool(t[_TORQUE_ENABLE])
        max_torque = t[_MAX_TORQUE] | (t[_MAX_TORQUE + 1] << 8)
        limit = min(t[_TORQUE_LIMIT] | (t[_TORQUE_LIMIT + 1] << 8), max_torque) \
            if torque_on else 0
        speed_raw = t[_MOVING_SPEED] | (t[_MOVING_SPEED + 1] << 8)
        v_max = NO_LOAD_SPEED_RPM * TICKS_PER_S_PER_RPM
        v = v_max if speed_raw == 0 else min(v_max, speed_raw * SPEED_RPM_PER_RAW
                                             * TICKS_PER_S_PER_RPM)
        start = self.position_ticks
        pos = start
        spring = self.spring
        stalled = False
        if spring is not None and spring.load_raw(pos) > limit + 1e-6:
            # The tendon pulls harder than the motor may push: it backdrives the spool
            # (at the no-load speed) to where the two balance (the slack point if off).
            hold = spring.position_at_load(limit)
            pos -= spring.pull_sign * min(abs(pos - hold), v_max * dt_s)
        elif torque_on:
            goal = t[_GOAL_POSITION] | (t[_GOAL_POSITION + 1] << 8)
            delta = max(-v * dt_s, min(v * dt_s, goal - pos))
            cand = pos + delta
            if spring is not None and spring.load_raw(cand) > limit + 1e-6:
                cand = spring.position_at_load(limit)
                stalled = True
            pos = cand
        self.stalled = stalled
        self.position_ticks = max(0.0, min(float(POSITION_MAX_TICKS), pos))
        self.speed_ticks_s = (self.position_ticks - start) / dt_s
        if stalled and limit >= max_torque and limit > 0:
            self._overload = True
        shutdown = t[_ALARM_SHUTDOWN] & self.condition_bits()
        if shutdown and t[_TORQUE_ENABLE]:
            t[_TORQUE_ENABLE] = 0
            _put16(t, _TORQUE_LIMIT, 0)
        return self._update_present()

    def load_raw(self) -> float:
        """Signed load the motor is producing (CCW > 0), raw units."""
        if not self.table[Rx64.TORQUE_ENABLE]:
            return 0.0
        load = 0.0
        if self.spring is not None:
            load = self.spring.pull_sign * self.spring.load_raw(self.position_ticks)
        if abs(self.speed_ticks_s) > 1e-9 and abs(load) < self.friction_load_raw:
            load = self.friction_load_raw if self.speed_ticks_s > 0 else -self.friction_load_raw
        return load

    def _update_present(self) -> tuple[int, int, int, int]:
        """Write the present values into the table; return them as (position ticks,
        signed speed, signed load, moving), the numbers the registers then decode to.

        Called twice per coupling step of a beam simulation (its step, then its read):
        written out without helper calls, with the arithmetic of ``encode_signed10`` and
        ``_put16``.
        """
        t = self.table
        position = round(self.position_ticks)
        t[_PRESENT_POSITION] = position & 0xFF
        t[_PRESENT_POSITION + 1] = (position >> 8) & 0xFF
        speed_ticks_s = self.speed_ticks_s
        speed_raw = speed_ticks_s / (SPEED_RPM_PER_RAW * TICKS_PER_S_PER_RPM)
        speed = min(0x3FF, round(abs(speed_raw)))
        word = speed | (0x400 if speed_raw < 0 and speed else 0)
        t[_PRESENT_SPEED] = word & 0xFF
        t[_PRESENT_SPEED + 1] = word >> 8
        load_raw = self.load_raw()
        load = min(0x3FF, round(abs(load_raw)))
        word = load | (0x400 if load_raw < 0 and load else 0)
        t[_PRESENT_LOAD] = word & 0xFF
        t[_PRESENT_LOAD + 1] = word >> 8
        t[_PRESENT_VOLTAGE] = max(0, min(255, round(self.voltage_v * 10)))
        t[_PRESENT_TEMPERATURE] = max(0, min(255, self.temperature_c))
        # MOVING means "goal position command in progress": a stall short of the goal keeps
        # it at 1 although the shaft stands still (only the present speed shows the stall).
        margin = max(t[_CW_COMPLIANCE_MARGIN], t[_CCW_COMPLIANCE_MARGIN], 1)
        goal = t[_GOAL_POSITION] | (t[_GOAL_POSITION + 1] << 8)
        short = abs(goal - self.position_ticks) > margin
        turning = abs(speed_ticks_s) > 1e-9
        moving = 1 if turning or (t[_TORQUE_ENABLE] and short) else 0
        t[_MOVING] = moving
        return (position, -speed if speed_raw < 0 else speed,
                -load if load_raw < 0 else load, moving)

    def present(self) -> tuple[int, int, int, bool, bool, int]:
        """READ_DATA of the present values without the byte round trip: (position ticks,
        signed speed and load raw CCW > 0, moving, torque on, alarm bits), the numbers a
        read of PRESENT_POSITION..MOVING decodes to (and the table is refreshed as by
        :meth:`read`). The fast path of a beam simulation's per-coupling poll."""
        position, speed, load, moving = self._update_present()
        return (position, speed, load, bool(moving), bool(self.table[_TORQUE_ENABLE]),
                self.condition_bits())


def _checksum(body: bytes) -> int:
    return (~sum(body)) & 0xFF


def status_packet(servo_id: int, error: int, params: bytes = b"") -> bytes:
    body = bytes([servo_id, len(params) + 2, error]) + params
    return b"\xff\xff" + body + bytes([_checksum(body)])


def instruction_packet(servo_id: int, instruction: int, params: bytes = b"") -> bytes:
    """An instruction packet (for tests that write raw bytes to the bus)."""
    body = bytes([servo_id, len(params) + 2, instruction]) + params
    return b"\xff\xff" + body + bytes([_checksum(body)])


def _termios_speeds() -> dict[int, int]:
    speeds = {}
    for name in dir(termios):
        if name.startswith("B") and name[1:].isdigit():
            speeds[getattr(termios, name)] = int(name[1:])
    return speeds


_SPEEDS = _termios_speeds()


class SimulatedBus:
    """RX-64 servos answering on a pseudo-terminal; ``port`` is the path to open.

    Use as a context manager (starts and stops the responder thread). ``speed`` runs the
    motor models faster than real time (the protocol timing stays real). ``lock`` guards
    the models: hold it to change several things atomically from a test.
    """

    def __init__(self, servos: Iterable[Rx64Model] | None = None, speed: float = 1.0,
                 reply_to_bad_checksum: bool = False, tick_s: float = 0.002) -> None:
        self.servos = list(servos) if servos is not None else [Rx64Model(1)]
        if speed <= 0:
            raise ValueError(f"speed factor {speed} must be > 0")
        self.speed = speed
        self.reply_to_bad_checksum = reply_to_bad_checksum
        self.tick_s = tick_s
        self.lock = threading.RLock()
        self.dropped_packets = 0
        self.thread_error: BaseException | None = None
        self.handled_packets = 0
        self._buffer = bytearray()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._master = -1
        self._slave = -1
        self.port = ""

    def servo(self, servo_id: int) -> Rx64Model:
        for model in self.servos:
            if model.servo_id == servo_id:
                return model
        raise KeyError(f"no simulated servo with id {servo_id}")

    # -- lifecycle ----------------------------------------------------------------------

    def start(self) -> SimulatedBus:
        self._master, self._slave = os.openpty()
        # Raw on both ends: no echo, no line discipline, no CR/LF translation. The slave
        # stays open here so the master does not see a hang-up between client sessions.
        tty.setraw(self._master)
        tty.setraw(self._slave)
        self.port = os.ttyname(self._slave)
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="rx64-sim", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        for fd in (self._master, self._slave):
            if fd >= 0:
                os.close(fd)
        self._master = self._slave = -1
        if self.thread_error is not None:
            error, self.thread_error = self.thread_error, None
            raise RuntimeError("the simulated RX-64 bus thread died") from error

    def __enter__(self) -> SimulatedBus:
        return self.start()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()

    # -- responder ----------------------------------------------------------------------

    def _line_baud(self) -> int | None:
        try:
            return _SPEEDS.get(termios.tcgetattr(self._slave)[4])
        except (termios.error, ValueError):  # no pty (stopped, or a parser-only test)
            return None

    def _run(self) -> None:
        try:
            self._serve()
        except BaseException as exc:  # surfaced by stop(): a dead responder is a sim bug
            self.thread_error = exc

    def _serve(self) -> None:
        last = time.monotonic()
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._master], [], [], self.tick_s)
            except (OSError, ValueError):
                return
            now = time.monotonic()
            with self.lock:
                for model in self.servos:
                    model.step((now - last) * self.speed)
            last = now
            if not ready:
                continue
            try:
                data = os.read(self._master, 4096)
            except OSError:
                time.sleep(self.tick_s)
                continue
            self._buffer.extend(data)
            self._parse()

    def _parse(self) -> None:
        buf = self._buffer
        while True:
            start = buf.find(b"\xff\xff")
            if start < 0:
                del buf[:max(0, len(buf) - 1)]
                return
            del buf[:start]
            if len(buf) < 4:
                return
            servo_id, length = buf[2], buf[3]
            if servo_id == 0xFF or length < 2:
                del buf[:1]  # a third 0xFF or a nonsense length: resync one byte later
                continue
            if len(buf) < length + 4:
                return
            packet = bytes(buf[:length + 4])
            if _checksum(packet[2:-1]) != packet[-1]:
                self.dropped_packets += 1
                if self.reply_to_bad_checksum and servo_id != BROADCAST_ID:
                    self._reply_checksum_error(servo_id)
                del buf[:2]
                continue
            del buf[:length + 4]
            self.handled_packets += 1
            self._handle(servo_id, packet[4], packet[5:-1])

    def _listening(self, model: Rx64Model) -> bool:
        if model.lost:
            return False
        line = self._line_baud()
        return line is None or abs(line - model.baud_rate) <= 0.03 * model.baud_rate

    def _reply_checksum_error(self, servo_id: int) -> None:
        with self.lock:
            targets = [m for m in self.servos if m.servo_id == servo_id and self._listening(m)]
            for model in targets:
                self._send(model, status_packet(servo_id, model.condition_bits()
                                                | ErrorBit.CHECKSUM))

    def _handle(self, servo_id: int, instruction: int, params: bytes) -> None:
        with self.lock:
            targets = [m for m in self.servos
                       if (servo_id == BROADCAST_ID or m.servo_id == servo_id)
                       and self._listening(m)]
            for model in targets:
                reply = self._execute(model, servo_id, instruction, params)
                if reply is not None and servo_id != BROADCAST_ID:
                    self._send(model, reply)

    def _execute(self, model: Rx64Model, servo_id: int, instruction: int,
                 params: bytes) -> bytes | None:
        level = model.table[Rx64.STATUS_RETURN_LEVEL]
        own_id = model.servo_id
        data = b""
        if instruction == INST_PING:
            return status_packet(own_id, model.condition_bits())
        if instruction == INST_READ:
            if len(params) != 2:
                error = int(ErrorBit.INSTRUCTION)
            else:
                data, error = model.read(params[0], params[1])
            return status_packet(own_id, model.condition_bits() | error, data) \
                if level >= 1 else None
        if instruction == INST_WRITE:
            error = model.write(params[0], params[1:]) if len(params) >= 2 \
                else int(ErrorBit.INSTRUCTION)
        elif instruction == INST_REG_WRITE:
            error = model.reg_write(params[0], params[1:]) if len(params) >= 2 \
                else int(ErrorBit.INSTRUCTION)
        elif instruction == INST_ACTION:
            error = model.action()
        elif instruction == INST_RESET:
            reply = status_packet(own_id, model.condition_bits())
            model.reset()
            return reply if level >= 2 else None
        elif instruction == INST_SYNC_WRITE:
            self._sync_write(model, params)
            return None
        else:
            error = int(ErrorBit.INSTRUCTION)
        return status_packet(own_id, model.condition_bits() | error) if level >= 2 else None

    @staticmethod
    def _sync_write(model: Rx64Model, params: bytes) -> None:
        if len(params) < 2 or params[1] == 0:
            return
        address, size = params[0], params[1]
        block = size + 1
        for i in range(2, len(params) - block + 1, block):
            if params[i] == model.servo_id:
                model.write(address, params[i + 1:i + block])
                return

    def _send(self, model: Rx64Model, packet: bytes) -> None:
        delay_s = model.table[Rx64.RETURN_DELAY] * 2e-6
        if delay_s > 0:
            time.sleep(delay_s)
        try:
            os.write(self._master, packet)
        except OSError:
            pass  # nobody listens on the slave side: a real bus would lose the reply too


def main(argv: list[str] | None = None) -> int:
    """``python -m robomat.sim.servo --ids 1 2``: serve simulated RX-64s until Ctrl-C."""
    parser = argparse.ArgumentParser(prog="python -m robomat.sim.servo",
                                     description="Simulated RX-64 servos on a pseudo-terminal")
    parser.add_argument("--ids", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--baud", type=int, default=57600)
    parser.add_argument("--speed", type=float, default=1.0, help="motor model speed factor")
    parser.add_argument("--stiffness", type=float, default=4.0,
                        help="tendon stiffness, raw load per tick (0: no tendon)")
    args = parser.parse_args(argv)
    servos = [Rx64Model(i, baud_rate=args.baud,
                        spring=TendonSpring(512, args.stiffness) if args.stiffness > 0 else None)
              for i in args.ids]
    with SimulatedBus(servos, speed=args.speed) as bus:
        print(bus.port, flush=True)
        try:
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            return 0


if __name__ == "__main__":
    sys.exit(main())
