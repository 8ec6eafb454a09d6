"""Python face of the fixed-point C firmware core, run through cffi.

Each submodule (kinematics, thermal, codec, hostlink, timing) lists its public names in ``__all__``;
this package re-exports them by name, so ``from robomat.firmware import tip_pose`` works
and grep finds where each comes from. The shared library is built on first use (see
:mod:`robomat._native`).
"""

from __future__ import annotations

from .codec import (
    CFrameParser,
    CLink,
    c_crc16,
    c_decode_frames,
    c_decode_message,
    c_encode_frame,
    c_encode_message,
    c_is_routed,
    c_message_size,
)
from .hostlink import HostLink
from .kinematics import (
    FIRMWARE_WINDOW_MAX,
    element_transform,
    quantize_kinematics,
    solve_distributed,
    solve_distributed_stepwise,
    tip_pose,
)
from .thermal import (
    CalibrationError,
    CalibrationTable,
    CalibStatus,
    HeaterFault,
    HeaterSafety,
    Pid,
    PidGains,
    ntc_adc_limits,
    ntc_temperature_c,
)
from .timing import (
    enumeration_limit_us,
    ik_watchdog_us,
    lost_after_us,
    rto_schedule_us,
    tip_down_us,
)

__all__ = [
    "CFrameParser", "CLink", "c_crc16", "c_decode_frames", "c_decode_message", "c_encode_frame",
    "c_encode_message", "c_is_routed", "c_message_size", "HostLink", "element_transform",
    "tip_pose",
    "solve_distributed", "solve_distributed_stepwise", "quantize_kinematics",
    "FIRMWARE_WINDOW_MAX", "CalibrationError", "CalibrationTable", "CalibStatus", "HeaterFault",
    "HeaterSafety", "Pid", "PidGains", "ntc_adc_limits", "ntc_temperature_c", "rto_schedule_us",
    "tip_down_us", "lost_after_us", "ik_watchdog_us", "enumeration_limit_us",
]
