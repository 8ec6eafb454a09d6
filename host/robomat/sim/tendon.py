"""Tendons on simulated RX-64 servos, stepped in-process in simulated time.

The control law is production's (:class:`robomat.hardware.tendon.ServoTendon`); only the
servo primitives and the clock are simulated, on :class:`robomat.sim.servo.Rx64Model`.
"""

from __future__ import annotations

from collections.abc import Callable

from ..errors import InputError
from ..hardware.dynamixel import Rx64, decode_error, decode_signed10
from ..hardware.tendon import ServoTendon, TendonConfig, TendonError, TendonPair
from .servo import Rx64Model, TendonLoad, TendonSpring

__all__ = ["SimulatedTendon", "simulated_pair", "tendon_spring"]


def tendon_spring(config: TendonConfig, stiffness_n_per_m: float) -> TendonSpring:
    """The servo-side :class:`TendonSpring` of a tendon of ``stiffness_n_per_m`` on the
    servo and spool of ``config``.

    A beam simulator computes the tendon's stiffness from the elements (it falls as
    they soften) and hands it to the simulated servo in the servo's own units.
    """
    if stiffness_n_per_m <= 0:
        raise InputError(f"tendon stiffness {stiffness_n_per_m} N/m must be > 0")
    newton_per_tick = stiffness_n_per_m * config.length_per_tick_m
    return TendonSpring(config.slack_position_ticks,
                        config.tension_to_load_raw(newton_per_tick), config.pull_sign)


class SimulatedTendon(ServoTendon):
    """A tendon on a simulated RX-64 stepped in-process, in simulated time.

    Waiting inside a pull advances the world by calling ``advance(dt_s)``; by default
    that steps only this tendon's servo. A beam simulator passes its own step function
    (which must call :meth:`step` of every tendon) so heaters, elements and tendons move
    together while a pull waits. ``spring`` is what the tendon pulls, seen from the servo
    (a :class:`TendonSpring`, e.g. from :func:`tendon_spring`, or any
    :class:`~robomat.sim.servo.TendonLoad`); the beam simulator may replace
    ``self.model.spring`` as elements soften.
    """

    def __init__(self, config: TendonConfig, spring: TendonLoad | None = None,
                 advance: Callable[[float], None] | None = None,
                 model: Rx64Model | None = None) -> None:
        super().__init__(config)
        if spring is None:
            spring = TendonSpring(config.slack_position_ticks, 4.0, config.pull_sign)
        self.model = model if model is not None else Rx64Model(
            config.servo_id, position_ticks=config.slack_position_ticks, spring=spring)
        self.time_s = 0.0
        self._advance = advance

    def step(self, dt_s: float) -> None:
        """Advance this servo by ``dt_s`` seconds of simulated time."""
        self.model.step(dt_s)
        self.time_s += dt_s

    def step_tension_n(self, dt_s: float) -> float:
        """:meth:`step`, then ``read().tension_n``, from the present values the step has
        just written (a beam simulator's per-coupling step and poll: the refresh a read
        would do again gives the same numbers, nothing having changed in between)."""
        present = self.model.step(dt_s)
        self.time_s += dt_s
        load = self.model.present()[2] if present is None else present[2]
        return self.config.load_to_tension_n(max(0, self.config.pull_sign * load))

    def _write(self, address: int, size: int, value: int) -> None:
        data = bytes([value & 0xFF]) if size == 1 else bytes([value & 0xFF, value >> 8])
        error = self.model.write(address, data)
        if error:
            raise TendonError(f"simulated servo {self.config.servo_id} refused write of "
                              f"{value} to address {address}: {'; '.join(decode_error(error))}")

    def _read_raw(self) -> tuple[int, int, int, bool, bool, int]:
        # The same numbers as READ_DATA of PRESENT_POSITION..MOVING and their decoding
        # (``read_registers`` is that path; a test checks they agree), without the bytes.
        return self.model.present()

    def read_registers(self) -> tuple[int, int, int, bool, bool, int]:
        """:meth:`_read_raw` through the control table's bytes, as a bus client reads."""
        m = self.model
        m.read(Rx64.PRESENT_POSITION, 1)  # refreshes the present values
        return (m.reg(Rx64.PRESENT_POSITION, 2), decode_signed10(m.reg(Rx64.PRESENT_SPEED, 2)),
                decode_signed10(m.reg(Rx64.PRESENT_LOAD, 2)), bool(m.reg(Rx64.MOVING)),
                bool(m.reg(Rx64.TORQUE_ENABLE)), m.condition_bits())

    def tension_n(self) -> float:
        """``read().tension_n`` without building the :class:`TendonState` (a beam
        simulator asks for it at every coupling step)."""
        load = self.model.present()[2]
        return self.config.load_to_tension_n(max(0, self.config.pull_sign * load))

    def _now(self) -> float:
        return self.time_s

    def _wait(self, dt_s: float) -> None:
        if self._advance is not None:
            before = self.time_s
            self._advance(dt_s)
            if self.time_s <= before:
                raise TendonError(f"advance({dt_s}) did not step simulated tendon "
                                  f"{self.config.servo_id}: its clock would never move")
        else:
            self.step(dt_s)


def simulated_pair(advance: Callable[[float], None] | None = None,
                   stiffness_load_per_tick: float = 4.0, **config: object) -> TendonPair:
    """Two :class:`SimulatedTendon` (ids 1 and 2) with linear tendon springs."""
    tendons = []
    for servo_id in (1, 2):
        c = TendonConfig(servo_id, **config)  # type: ignore[arg-type]
        spring = TendonSpring(c.slack_position_ticks, stiffness_load_per_tick, c.pull_sign)
        tendons.append(SimulatedTendon(c, spring, advance))
    return TendonPair(tendons[0], tendons[1])
