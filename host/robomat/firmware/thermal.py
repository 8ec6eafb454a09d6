"""Python face of the element's thermal firmware: NTC, heater PID, heater safety, calibration.

Thin wrappers over the C in ``firmware/core/rm_{ntc,pid,heater,calib}.c`` (built by
:mod:`robomat._native`): each object owns one C context struct, numbers cross the boundary
in the firmware's fixed-point formats (temperatures Q8 C, duties Q1.15, curvatures Q5.10
1/m, times uint32 microseconds) and come back as floats. The conversions saturate into the
C types, so an out-of-range float reaches the firmware's own validation instead of wrapping.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntEnum
from typing import Any, NamedTuple

from .. import _native
from ..errors import InputError
from ..facts import HeaterFault  # enum rm_heater_fault: one declaration, shared/facts.json

__all__ = [
    "CalibrationError",
    "CalibrationTable",
    "CalibStatus",
    "HeaterFault",
    "HeaterSafety",
    "Pid",
    "PidGains",
    "ntc_adc_limits",
    "ntc_temperature_c",
]

TEMP_Q = 256  # Q8 C
DUTY_Q = 32768  # Q1.15
KAPPA_Q = 1024  # Q5.10 1/m
GAIN_Q = 1 << 24  # Q8.24


class CalibStatus(IntEnum):
    """``enum rm_calib_status``: where a lookup landed."""

    EXACT = 0
    CLAMPED_LOW = 1
    CLAMPED_HIGH = 2


def _lib() -> tuple[Any, Any]:
    module = _native.load()
    return module.ffi, module.lib


def _sat(value: float, scale: int, lo: int, hi: int) -> int:
    return min(max(round(value * scale), lo), hi)


def _temp_q8(temp_c: float) -> int:
    return _sat(temp_c, TEMP_Q, -(1 << 15), (1 << 15) - 1)


def _duty_q15(duty: float) -> int:
    return _sat(duty, DUTY_Q, -(1 << 15), (1 << 15) - 1)


def _kappa_q10(kappa_per_m: float) -> int:
    return _sat(kappa_per_m, KAPPA_Q, -(1 << 15), (1 << 15) - 1)


def _us(time_us: int) -> int:
    return int(time_us) & 0xFFFFFFFF


def _err_name(code: int) -> str:
    ffi, _ = _lib()
    try:
        return ffi.string(ffi.cast("enum rm_err", code))
    except Exception:  # cffi returns the number itself for unknown values
        return str(code)


# -- NTC ----------------------------------------------------------------------------------

def ntc_temperature_c(adc_counts: int) -> float:
    """Temperature [C] the firmware reads from a 12-bit ADC code (0..4095)."""
    if not 0 <= int(adc_counts) <= 4095:
        raise InputError(f"ADC counts {adc_counts} outside 0..4095")
    _, lib = _lib()
    return lib.rm_ntc_temp_c_q8(int(adc_counts)) / TEMP_Q


def ntc_adc_limits() -> tuple[int, int]:
    """(lowest, highest) valid ADC code; below means shorted, above means open."""
    _, lib = _lib()
    return int(lib.rm_ntc_adc_valid_min()), int(lib.rm_ntc_adc_valid_max())


# -- PID ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class PidGains:
    """Continuous-time tuning; :meth:`Pid.from_gains` turns it into per-sample Q8.24 gains.

    ``kp`` in duty fraction per C, ``ti_s``/``td_s`` integral and derivative times, ``tf_s``
    the derivative low-pass time constant, ``dt_s`` the sample period, ``duty_max`` the
    power limit as a duty fraction, ``band_c`` the bang-bang band half-width (0: none).
    """

    kp: float = 0.1
    ti_s: float = 240.0
    td_s: float = 20.0
    tf_s: float = 10.0
    dt_s: float = 0.5
    duty_max: float = 13653 / DUTY_Q
    band_c: float = 8.0


class Pid:
    """One ``rm_pid_t``: ``update(target_c, temp_c) -> duty`` (0..duty_max)."""

    def __init__(self, config: Any = None) -> None:
        self._ffi, self._lib = _lib()
        self._pid = self._ffi.new("rm_pid_t *")
        cfg = self._ffi.new("rm_pid_config_t *")
        if config is None:
            self._lib.rm_pid_config_default(cfg)
        else:
            cfg[0] = config
        err = self._lib.rm_pid_init(self._pid, cfg)
        if err:
            raise InputError(f"PID config rejected by the firmware ({_err_name(err)}): "
                             f"kp_q24={cfg.kp_q24} ki_q24={cfg.ki_q24} kd_q24={cfg.kd_q24} "
                             f"alpha_q15={cfg.d_alpha_q15} duty_max_q15={cfg.duty_max_q15}")

    @classmethod
    def from_gains(cls, gains: PidGains) -> Pid:
        """A controller with per-sample gains computed from ``gains``."""
        for name in ("kp", "ti_s", "td_s", "tf_s", "dt_s"):
            value = getattr(gains, name)
            if value < 0 or (name in ("ti_s", "dt_s") and value <= 0):
                raise InputError(f"PID {name}={value} must be > 0" if name in ("ti_s", "dt_s")
                                 else f"PID {name}={value} must be >= 0")
        if not 0.0 <= gains.duty_max < 1.0:
            raise InputError(f"duty_max={gains.duty_max} must be in [0, 1)")
        ffi, _ = _lib()
        cfg = ffi.new("rm_pid_config_t *")
        cfg.kp_q24 = _sat(gains.kp, GAIN_Q, 0, (1 << 31) - 1)
        cfg.ki_q24 = _sat(gains.kp * gains.dt_s / gains.ti_s, GAIN_Q, 0, (1 << 31) - 1)
        cfg.kd_q24 = _sat(gains.kp * gains.td_s / gains.dt_s, GAIN_Q, 0, (1 << 31) - 1)
        cfg.d_alpha_q15 = _sat(gains.dt_s / (gains.tf_s + gains.dt_s), DUTY_Q, 1, DUTY_Q - 1)
        cfg.duty_max_q15 = _duty_q15(gains.duty_max)
        cfg.band_c_q8 = _temp_q8(gains.band_c)
        return cls(cfg[0])

    @property
    def struct(self) -> Any:
        """The underlying ``rm_pid_t *`` (for tests and the simulator)."""
        return self._pid

    @property
    def integral(self) -> float:
        """The integral term as a duty fraction."""
        return self._pid.i_duty_q24 / GAIN_Q

    def reset(self) -> None:
        self._lib.rm_pid_reset(self._pid)

    def update_q(self, target_c_q8: int, temp_c_q8: int) -> int:
        """One sample in the firmware's own formats: Q8 C in, Q1.15 duty out."""
        return int(self._lib.rm_pid_update(self._pid, target_c_q8, temp_c_q8))

    def update(self, target_c: float, temp_c: float) -> float:
        """One sample: target and measured temperature [C] -> duty fraction."""
        return self.update_q(_temp_q8(target_c), _temp_q8(temp_c)) / DUTY_Q


# -- heater safety ------------------------------------------------------------------------

class HeaterSafety:
    """One ``rm_heater_t``. Times are microseconds (wrapped to uint32 like the MCU's timer)."""

    def __init__(self, now_us: int = 0, config: Any = None) -> None:
        self._ffi, self._lib = _lib()
        self._h = self._ffi.new("rm_heater_t *")
        cfg = self._ffi.new("rm_heater_config_t *")
        self._lib.rm_heater_config_default(cfg)
        if config is not None:
            cfg[0] = config
        err = self._lib.rm_heater_init(self._h, cfg, _us(now_us))
        if err:
            raise InputError(f"heater config rejected by the firmware ({_err_name(err)})")

    @staticmethod
    def default_config() -> Any:
        """A fresh ``rm_heater_config_t`` with the firmware's defaults (edit, then pass)."""
        ffi, lib = _lib()
        cfg = ffi.new("rm_heater_config_t *")
        lib.rm_heater_config_default(cfg)
        return cfg[0]

    @property
    def struct(self) -> Any:
        """The underlying ``rm_heater_t *``."""
        return self._h

    @property
    def config(self) -> Any:
        return self._h.cfg

    @property
    def fault(self) -> HeaterFault:
        return HeaterFault(self._lib.rm_heater_fault(self._h))

    @property
    def temperature_c(self) -> float:
        return self._lib.rm_heater_temp_c_q8(self._h) / TEMP_Q

    @property
    def target_c(self) -> float:
        return self._lib.rm_heater_target_c_q8(self._h) / TEMP_Q

    def set_target(self, target_c: float, now_us: int) -> int:
        """Request a setpoint [C] (0 = off). Returns RM_OK (0) or a negative RM_ERR_* code."""
        return int(self._lib.rm_heater_set_target(self._h, _temp_q8(target_c), _us(now_us)))

    def sample(self, adc_counts: int, now_us: int) -> HeaterFault:
        """Hand the heater a raw ADC sample; returns the latched fault."""
        if not 0 <= int(adc_counts) <= 0xFFFF:
            raise InputError(f"ADC counts {adc_counts} outside 0..65535")
        return HeaterFault(self._lib.rm_heater_sample(self._h, int(adc_counts), _us(now_us)))

    def update_q(self, duty_request_q15: int, now_us: int) -> int:
        return int(self._lib.rm_heater_update(self._h, duty_request_q15, _us(now_us)))

    def update(self, duty_request: float, now_us: int) -> float:
        """The control loop's step: the allowed duty fraction for the requested one."""
        return self.update_q(_duty_q15(duty_request), now_us) / DUTY_Q

    def pwm_tick(self, now_us: int) -> float:
        """The PWM timer's view: the duty fraction to apply now (0 past the deadline)."""
        return int(self._lib.rm_heater_pwm_tick(self._h, _us(now_us))) / DUTY_Q

    def clear(self, now_us: int) -> bool:
        """Try to clear a latched fault; True if cleared (or none was latched)."""
        return int(self._lib.rm_heater_clear(self._h, _us(now_us))) == 0


# -- calibration --------------------------------------------------------------------------

class CalibrationError(InputError):
    """The firmware rejected an uploaded calibration table (``code`` is the RM_ERR_*)."""

    def __init__(self, message: str, code: int) -> None:
        super().__init__(message)
        self.code = code


class Lookup(NamedTuple):
    value: float
    status: CalibStatus


DIRECTIONS = {"pos": 0, "neg": 1, 0: 0, 1: 1, "+": 0, "-": 1}


def _direction(direction: str | int) -> int:
    try:
        return DIRECTIONS[direction]
    except (KeyError, TypeError):
        raise InputError(f"direction {direction!r} must be 'pos'/'+'/0 or 'neg'/'-'/1") from None


class CalibrationTable:
    """One element's ``rm_calib_t``: a curvature-vs-temperature curve per bending direction."""

    def __init__(self) -> None:
        self._ffi, self._lib = _lib()
        self._c = self._ffi.new("rm_calib_t *")
        self._lib.rm_calib_init(self._c)

    @property
    def struct(self) -> Any:
        return self._c

    @property
    def max_points(self) -> int:
        return int(self._lib.RM_CALIB_MAX_POINTS)

    def _arrays(self, temps_c: Sequence[float], kappas_per_m: Sequence[float]
                ) -> tuple[Any, Any, int]:
        if len(temps_c) != len(kappas_per_m):
            raise InputError(f"{len(temps_c)} temperatures but {len(kappas_per_m)} curvatures")
        temps = self._ffi.new("int16_t[]", [_temp_q8(t) for t in temps_c] or [0])
        kappas = self._ffi.new("int16_t[]", [_kappa_q10(k) for k in kappas_per_m] or [0])
        return temps, kappas, min(len(temps_c), 255)  # 255 points is rejected by count

    def validate(self, direction: str | int, temps_c: Sequence[float],
                 kappas_per_m: Sequence[float]) -> int:
        """The firmware's verdict on a curve without loading it: 0 or a negative RM_ERR_*."""
        temps, kappas, count = self._arrays(temps_c, kappas_per_m)
        return int(self._lib.rm_calib_validate(_direction(direction), temps, kappas, count))

    def load(self, direction: str | int, temps_c: Sequence[float],
             kappas_per_m: Sequence[float]) -> None:
        """Upload a curve; raises :class:`CalibrationError` (previous curve kept) if invalid."""
        d = _direction(direction)
        temps, kappas, count = self._arrays(temps_c, kappas_per_m)
        err = int(self._lib.rm_calib_load(self._c, d, temps, kappas, count))
        if err:
            raise CalibrationError(
                f"calibration table rejected ({_err_name(err)}): needs 2..{self.max_points} "
                f"points, temperatures strictly increasing within "
                f"{self._lib.RM_CALIB_TEMP_MIN_C}..{self._lib.RM_CALIB_TEMP_MAX_C} C, |kappa| "
                f"non-decreasing and <= {self._lib.RM_CALIB_KAPPA_MAX_PER_M} 1/m with the "
                f"direction's sign; got temps {list(temps_c)}, kappas {list(kappas_per_m)}",
                err)

    def points(self, direction: str | int) -> list[tuple[float, float]]:
        """The loaded curve as (temperature C, curvature 1/m) pairs."""
        curve = self._c.dir[_direction(direction)]
        return [(curve.temp_c_q8[i] / TEMP_Q, curve.kappa_q10[i] / KAPPA_Q)
                for i in range(curve.count)]

    def kappa_at(self, direction: str | int, temp_c: float) -> Lookup:
        """Curvature [1/m] of ``direction`` at ``temp_c`` (saturating at the table's ends)."""
        out = self._ffi.new("int16_t *")
        status = int(self._lib.rm_calib_kappa_at(self._c, _direction(direction),
                                                 _temp_q8(temp_c), out))
        if status < 0:
            raise InputError(f"no calibration table loaded for direction {direction!r}")
        return Lookup(out[0] / KAPPA_Q, CalibStatus(status))

    def temp_for(self, kappa_per_m: float) -> Lookup:
        """Temperature setpoint [C] for a target curvature (its sign picks the direction)."""
        out = self._ffi.new("int16_t *")
        status = int(self._lib.rm_calib_temp_for(self._c, _kappa_q10(kappa_per_m), out))
        if status < 0:
            raise InputError(f"no calibration table loaded for the direction of "
                             f"kappa={kappa_per_m} 1/m")
        return Lookup(out[0] / TEMP_Q, CalibStatus(status))
