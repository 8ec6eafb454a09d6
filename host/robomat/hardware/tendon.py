"""Tendon controllers: pull a tendon to a tension or a position, hold it, release it.

The beam has two tendons, one per bending direction (positive and negative curvature of
the planar beam), each wound on the spool of one RX-64 servo. Everything that sequences
a shape change talks to :class:`TendonController`; two implementations share one
control law (:class:`ServoTendon`):

* :class:`DynamixelTendon` drives a real servo through
  :class:`robomat.hardware.dynamixel.Rx64Bus` (and, in tests, the simulated servo of
  :mod:`robomat.sim.servo` on a pty);
* :class:`robomat.sim.tendon.SimulatedTendon` steps the same control law on an in-process
  :class:`~robomat.sim.servo.Rx64Model`, in simulated time, for the N-node beam simulator
  (production code never imports the simulator).

Pulling to a tension uses the servo's own torque limit as the regulator: the limit is
set to the target load, the goal to the end of travel in the pull
direction, and the motor winds until the tendon's load stalls it; a tendon that is
already tighter backdrives the spool until it is not. The controller polls the present
load until it is within the tolerance of the target and settled, then holds the present
position
(the limit stays, so the hold cannot over-tension the tendon).

Load to tension (an assumption, configurable in :class:`TendonConfig`): the RX-64's present
load is a fraction of its maximum torque (raw 1023 = 100 %), taken as the stall torque
``stall_torque_nm`` = 5.3 N*m (the figure issue 5 quotes at 18 V; ROBOTIS' sheets give
different figures per supply voltage and revision), applied on a spool of radius
``spool_radius_m`` (10 mm by default):

    tension_n = load_raw / 1023 * stall_torque_nm / spool_radius_m

The RX-64 estimates its load from the motor drive, not from a torque sensor: calibrate
against a spring balance before trusting absolute newtons.
"""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass

from ..errors import InputError, RobomatError
from .dynamixel import LOAD_MAX_RAW, POSITION_MAX_TICKS, Rx64, Rx64Bus, decode_signed10

__all__ = ["TendonError", "TendonTimeout", "TendonConfig", "TendonState", "TendonController",
           "ServoTendon", "DynamixelTendon", "TendonPair", "DEFAULT_STALL_TORQUE_NM",
           "DEFAULT_SPOOL_RADIUS_M"]

DEFAULT_STALL_TORQUE_NM = 5.3
DEFAULT_SPOOL_RADIUS_M = 0.010
ALARM_MASK = 0x01 | 0x04 | 0x20  # voltage | overheating | overload


class TendonError(RobomatError):
    """A tendon could not do what was asked (travel end, stall, servo alarm)."""


class TendonTimeout(TendonError):
    """A pull did not reach its target within its timeout (the servo is left holding)."""


@dataclass(frozen=True)
class TendonConfig:
    """One tendon on one servo.

    ``pull_sign`` +1 if winding the tendon increases the position (CCW), -1 otherwise.
    ``slack_position_ticks`` is where the tendon is just slack; ``pull_limit_ticks`` the
    farthest the spool may wind (defaults to the end of travel in the pull direction).
    ``max_load_raw`` caps every torque limit the controller sets (the tendon's safe
    load); ``speed_raw`` is the moving speed of pulls (0.111 rpm per unit);
    ``tolerance_raw`` is how close a load must come to its target; ``poll_s`` the period
    of the control loop.
    """

    servo_id: int
    pull_sign: int = 1
    slack_position_ticks: int = 512
    pull_limit_ticks: int | None = None
    spool_radius_m: float = DEFAULT_SPOOL_RADIUS_M
    stall_torque_nm: float = DEFAULT_STALL_TORQUE_NM
    max_load_raw: int = 700
    speed_raw: int = 200
    tolerance_raw: int = 15
    position_tolerance_ticks: int = 2
    poll_s: float = 0.01

    def __post_init__(self) -> None:
        if self.pull_sign not in (1, -1):
            raise InputError(f"pull_sign {self.pull_sign} must be +1 or -1")
        for name, value, high in (("slack position", self.slack_position_ticks,
                                   POSITION_MAX_TICKS),
                                  ("max load", self.max_load_raw, LOAD_MAX_RAW),
                                  ("speed", self.speed_raw, 1023)):
            if not 0 <= value <= high:
                raise InputError(f"{name} {value} out of range 0..{high}")
        if self.pull_limit_ticks is not None and not 0 <= self.pull_limit_ticks <= 1023:
            raise InputError(f"pull limit {self.pull_limit_ticks} out of range 0..1023 ticks")
        if self.spool_radius_m <= 0 or self.stall_torque_nm <= 0:
            raise InputError(f"spool radius {self.spool_radius_m} m and stall torque "
                             f"{self.stall_torque_nm} N*m must be > 0")
        if self.tolerance_raw < 1 or self.poll_s <= 0:
            raise InputError(f"tolerance {self.tolerance_raw} must be >= 1 and poll period "
                             f"{self.poll_s} s > 0")

    @property
    def pull_end_ticks(self) -> int:
        if self.pull_limit_ticks is not None:
            return self.pull_limit_ticks
        return POSITION_MAX_TICKS if self.pull_sign > 0 else 0

    def load_to_tension_n(self, load_raw: float) -> float:
        return load_raw / LOAD_MAX_RAW * self.stall_torque_nm / self.spool_radius_m

    def tension_to_load_raw(self, tension_n: float) -> float:
        return tension_n * self.spool_radius_m / self.stall_torque_nm * LOAD_MAX_RAW

    @property
    def max_tension_n(self) -> float:
        return self.load_to_tension_n(self.max_load_raw)

    @property
    def length_per_tick_m(self) -> float:
        """Tendon wound per position tick: (300 deg / 1023) in radians times the radius."""
        return math.radians(300.0 / POSITION_MAX_TICKS) * self.spool_radius_m

    def wound_length_m(self, position_ticks: float) -> float:
        """Tendon wound onto the spool beyond the slack point (negative: paid out)."""
        return (self.pull_sign * (position_ticks - self.slack_position_ticks)
                * self.length_per_tick_m)


@dataclass(frozen=True)
class TendonState:
    """A tendon as read now. ``load_raw`` is along the pull (> 0 = the tendon is pulled)."""

    position_ticks: float
    load_raw: float
    tension_n: float
    moving: bool
    torque_enabled: bool
    alarm_bits: int = 0
    speed_raw: int = 0  # signed, along the pull

    @property
    def stopped(self) -> bool:
        """Not turning. The RX-64's MOVING flag stays 1 while a stall keeps it short of
        its goal, so the present speed is what tells a stall."""
        return not self.moving or self.speed_raw == 0

    def as_dict(self) -> dict[str, object]:
        return {"position_ticks": self.position_ticks, "load_raw": self.load_raw,
                "speed_raw": self.speed_raw,
                "tension_n": round(self.tension_n, 3), "moving": self.moving,
                "torque_enabled": self.torque_enabled, "alarm_bits": self.alarm_bits}


class TendonController(ABC):
    """What shape-change sequencing needs from a tendon (real or simulated)."""

    config: TendonConfig

    @abstractmethod
    def read(self) -> TendonState:
        """The tendon's present position, load, tension and motion."""

    @abstractmethod
    def pull_to_load(self, load_raw: float, timeout_s: float = 5.0) -> TendonState:
        """Wind until the present load is ``load_raw`` (+- tolerance), then hold."""

    def pull_to_tension(self, tension_n: float, timeout_s: float = 5.0) -> TendonState:
        """Wind until the tendon carries ``tension_n`` newtons, then hold."""
        if tension_n <= 0 or tension_n > self.config.max_tension_n:
            raise InputError(f"tension {tension_n} N out of range (0, "
                             f"{self.config.max_tension_n:.1f}] N for servo "
                             f"{self.config.servo_id}")
        return self.pull_to_load(self.config.tension_to_load_raw(tension_n), timeout_s)

    @abstractmethod
    def pull_to_position(self, position_ticks: int, timeout_s: float = 5.0) -> TendonState:
        """Move the spool to ``position_ticks`` (load capped at the tendon's max load)."""

    @abstractmethod
    def hold(self) -> TendonState:
        """Stop where the spool is now and keep it there (torque on)."""

    @abstractmethod
    def release(self) -> TendonState:
        """Torque off: the tendon unwinds the spool and goes slack."""


class ServoTendon(TendonController):
    """The control law over five servo primitives and a clock (real or simulated)."""

    def __init__(self, config: TendonConfig) -> None:
        self.config = config

    # primitives ------------------------------------------------------------------------
    @abstractmethod
    def _write(self, address: int, size: int, value: int) -> None: ...

    @abstractmethod
    def _read_raw(self) -> tuple[int, int, int, bool, bool, int]:
        """(position ticks, signed speed and load raw CCW > 0, moving, torque on, alarm)."""

    @abstractmethod
    def _now(self) -> float: ...

    @abstractmethod
    def _wait(self, dt_s: float) -> None: ...

    # law -------------------------------------------------------------------------------
    def read(self) -> TendonState:
        position, speed, load, moving, torque, alarm = self._read_raw()
        along = self.config.pull_sign * load
        return TendonState(position_ticks=position, load_raw=along,
                           tension_n=self.config.load_to_tension_n(max(0, along)),
                           moving=moving, torque_enabled=torque, alarm_bits=alarm & ALARM_MASK,
                           speed_raw=self.config.pull_sign * speed)

    def _check_alarm(self, state: TendonState, what: str) -> None:
        if state.alarm_bits:
            from .dynamixel import decode_error
            raise TendonError(f"servo {self.config.servo_id} alarm during {what}: "
                              f"{'; '.join(decode_error(state.alarm_bits))}")

    def _start(self, limit_raw: int, goal_ticks: int) -> None:
        c = self.config
        self._write(Rx64.TORQUE_LIMIT, 2, limit_raw)
        self._write(Rx64.MOVING_SPEED, 2, c.speed_raw)
        self._write(Rx64.TORQUE_ENABLE, 1, 1)
        self._write(Rx64.GOAL_POSITION, 2, goal_ticks)

    def pull_to_load(self, load_raw: float, timeout_s: float = 5.0) -> TendonState:
        c = self.config
        if not 0 < load_raw <= c.max_load_raw:
            raise InputError(f"load {load_raw:.0f} out of range (0, {c.max_load_raw}] raw for "
                             f"servo {c.servo_id}")
        what = f"pull to load {load_raw:.0f}"
        self._start(max(1, round(load_raw)), c.pull_end_ticks)
        deadline = self._now() + timeout_s
        settled = 0
        while True:
            state = self.read()
            self._check_alarm(state, what)
            # Done once the spool has stopped with the load in the window on two polls in
            # a row: stalled on the limit. A load in the window while turning is friction
            # or a passing value, not the tendon's tension.
            in_window = abs(state.load_raw - load_raw) <= c.tolerance_raw
            settled = settled + 1 if in_window and state.stopped else 0
            if settled >= 2:
                return self.hold()
            at_end = abs(state.position_ticks - c.pull_end_ticks) <= c.position_tolerance_ticks
            if at_end and state.stopped and not in_window:
                self.hold()
                raise TendonError(f"servo {c.servo_id} reached its pull limit "
                                  f"{c.pull_end_ticks} ticks at load {state.load_raw:.0f}, "
                                  f"short of {load_raw:.0f}: the tendon is slack or broken")
            if self._now() >= deadline:
                self.hold()
                raise TendonTimeout(f"servo {c.servo_id}: {what} not reached in "
                                    f"{timeout_s:g} s (load {state.load_raw:.0f}, position "
                                    f"{state.position_ticks} ticks)")
            self._wait(c.poll_s)

    def pull_to_position(self, position_ticks: int, timeout_s: float = 5.0) -> TendonState:
        c = self.config
        if not isinstance(position_ticks, int) or not 0 <= position_ticks <= POSITION_MAX_TICKS:
            raise InputError(f"position {position_ticks} out of range 0..{POSITION_MAX_TICKS} "
                             f"ticks")
        what = f"move to position {position_ticks}"
        self._start(c.max_load_raw, position_ticks)
        deadline = self._now() + timeout_s
        still = 0
        while True:
            state = self.read()
            self._check_alarm(state, what)
            near = abs(state.position_ticks - position_ticks) <= c.position_tolerance_ticks
            still = still + 1 if state.stopped else 0
            if near and state.stopped:
                return state
            if still >= 3 and state.load_raw >= c.max_load_raw - c.tolerance_raw:
                self.hold()
                raise TendonError(f"servo {c.servo_id} stalled at {state.position_ticks} "
                                  f"ticks (load {state.load_raw:.0f} = its max load "
                                  f"{c.max_load_raw}) before position {position_ticks}")
            if self._now() >= deadline:
                self.hold()
                raise TendonTimeout(f"servo {c.servo_id}: {what} not reached in "
                                    f"{timeout_s:g} s (at {state.position_ticks} ticks)")
            self._wait(c.poll_s)

    def hold(self) -> TendonState:
        state = self.read()
        self._write(Rx64.TORQUE_ENABLE, 1, 1)
        self._write(Rx64.GOAL_POSITION, 2, int(round(state.position_ticks)))
        return self.read()

    def release(self) -> TendonState:
        self._write(Rx64.TORQUE_ENABLE, 1, 0)
        return self.read()


class DynamixelTendon(ServoTendon):
    """A tendon on an RX-64 reached through :class:`Rx64Bus` (real time)."""

    def __init__(self, bus: Rx64Bus, config: TendonConfig) -> None:
        super().__init__(config)
        self.bus = bus

    def _write(self, address: int, size: int, value: int) -> None:
        self.bus.write(self.config.servo_id, address, size, value)

    def _read_raw(self) -> tuple[int, int, int, bool, bool, int]:
        i = self.config.servo_id
        base = Rx64.TORQUE_ENABLE  # one READ of 24..46 instead of five round trips
        ram = self.bus.read_block(i, base, Rx64.MOVING + 1 - base)

        def word(address: int) -> int:
            return ram[address - base] | ram[address - base + 1] << 8
        return (word(Rx64.PRESENT_POSITION), decode_signed10(word(Rx64.PRESENT_SPEED)),
                decode_signed10(word(Rx64.PRESENT_LOAD)), bool(ram[Rx64.MOVING - base]),
                bool(ram[0]), self.bus.last_error_bits.get(i, 0))

    def _now(self) -> float:
        return time.monotonic()

    def _wait(self, dt_s: float) -> None:
        time.sleep(dt_s)


@dataclass
class TendonPair:
    """The beam's two antagonistic tendons: ``positive`` bends toward positive curvature."""

    positive: TendonController
    negative: TendonController

    def for_direction(self, sign: int) -> TendonController:
        if sign not in (1, -1):
            raise InputError(f"bending direction {sign} must be +1 or -1")
        return self.positive if sign > 0 else self.negative

    def pull(self, sign: int, tension_n: float, timeout_s: float = 5.0) -> TendonState:
        """Release the antagonist, then pull the tendon of direction ``sign``."""
        self.for_direction(-sign).release()
        return self.for_direction(sign).pull_to_tension(tension_n, timeout_s)

    def release_all(self) -> None:
        self.positive.release()
        self.negative.release()

    @classmethod
    def on_bus(cls, bus: Rx64Bus, positive_id: int = 1, negative_id: int = 2,
               **config: object) -> TendonPair:
        """Two :class:`DynamixelTendon` sharing one bus (same config apart from the id)."""
        return cls(DynamixelTendon(bus, TendonConfig(positive_id, **config)),  # type: ignore[arg-type]
                   DynamixelTendon(bus, TendonConfig(negative_id, **config)))  # type: ignore[arg-type]
