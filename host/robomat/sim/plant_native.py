"""The plant's C kernel (``host/csrc/rm_plant.c``) as :class:`robomat.sim.plant.BeamPlant`
uses it: building it, the ``rm_plant_t`` over a plant's own arrays, and :class:`BoardIO`, the
boards' duty, running and ADC fields that the fused coupling call reads and writes.

The kernel mirrors the plant's numpy code operation for operation (see plant.py's module
docstring and tests/test_plant_c.py); this module holds no physics.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from functools import cache
from types import ModuleType
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from .._native import load_kernel
from ..errors import InputError
from ..reference import thermistor
from ..reference.kinematics import FloatArray

if TYPE_CHECKING:
    from .plant import BeamPlant

__all__ = ["BoardIO", "CPlant", "kernel"]

#: The C mirror of the step and the reading (host/csrc, built by robomat._native).
KERNEL_SOURCES = ("rm_plant.c",)
KERNEL_HEADERS = ("rm_plant.h",)
#: A fused multiply-add would round differently from numpy's separate operations.
KERNEL_FLAGS = ("-ffp-contract=off",)


@cache
def kernel() -> ModuleType | None:
    """The cffi module of ``host/csrc/rm_plant.c``, or None (with one warning) where it does
    not build: the plant then runs its numpy code."""
    try:
        return load_kernel("plant", KERNEL_SOURCES, KERNEL_HEADERS, KERNEL_FLAGS)
    except Exception as exc:  # no compiler, no cffi backend: the numpy code still works
        warnings.warn(f"host/csrc/rm_plant.c unavailable, the plant runs on numpy: "
                      f"{type(exc).__name__}: {exc}", RuntimeWarning, stacklevel=2)
        return None


@dataclass(frozen=True)
class BoardIO:
    """Where n boards keep their heater duty (int16 Q15), running flag (uint8) and ADC
    code (uint16): each as a strided numpy view of that field in every board (e.g.
    ``Chain``'s views into its cffi board array), read and written by :meth:`BeamPlant.couple`
    without a copy. The views keep the memory they point into alive."""

    pwm_q15: NDArray[np.int16]
    running: NDArray[np.uint8]
    adc_counts: NDArray[np.uint16]

    def __post_init__(self) -> None:
        for name, dtype in (("pwm_q15", np.int16), ("running", np.uint8),
                            ("adc_counts", np.uint16)):
            view = getattr(self, name)
            if view.dtype != dtype or view.ndim != 1:
                raise InputError(f"BoardIO.{name} must be a 1-D {np.dtype(dtype)} view, got "
                                 f"{view.ndim}-D {view.dtype}")
        if not self.pwm_q15.shape == self.running.shape == self.adc_counts.shape:
            raise InputError(f"BoardIO views of different lengths: {self.pwm_q15.shape}, "
                             f"{self.running.shape}, {self.adc_counts.shape}")
        if not self.adc_counts.flags.writeable:
            raise InputError("BoardIO.adc_counts must be writeable")

    @staticmethod
    def _address(view: NDArray[Any]) -> tuple[int, int]:
        return int(view.__array_interface__["data"][0]), int(view.strides[0])


class CPlant:
    """The ``rm_plant_t`` of a plant's current arrays (the plant rebuilds it when one of them
    is replaced), with the plant's constants and its thermistor's (``ntc``) as the
    reference computes them, and the clamps of its frozen-curvature mix."""

    def __init__(self, mod: ModuleType, plant: BeamPlant, arrays: tuple[FloatArray, ...],
                 ntc: Any, tanh_max: float, tiny_pa: float) -> None:
        ffi = mod.ffi
        self.mod, self.arrays = mod, arrays
        self.keep: list[Any] = []  # the cffi buffers the struct points into
        s = ffi.new("rm_plant_t *")
        self.struct = s
        names = ("temp_c", "temp_eff_c", "kappa_per_m", "e_p_pa", "frozen_per_m", "power_w",
                 "thermal_decay", "ambient_w", "g_total_w_per_k", "mid_c", "gain_pos",
                 "gain_neg")
        for name, array in zip(names, arrays, strict=True):
            if array.dtype != np.float64 or not array.flags.c_contiguous \
                    or array.shape != (plant.n,):
                raise AssertionError(f"plant array {name} is not {plant.n} contiguous doubles")
            buf = ffi.from_buffer("double[]", array, require_writable=name in names[:6])
            self.keep.append(buf)
            setattr(s, name, buf)
        p = plant.params
        s.n = plant.n
        s.rib_conductance_w_per_k = p.rib_conductance_w_per_k
        s.ambient_c = p.ambient_c
        s.crystallisation_lag_k = p.crystallisation_lag_k
        s.sigmoid_scale_per_k = 0.5 * plant._inv_width
        s.ln_e_span = plant._ln_e_span
        s.ln_e_lo = plant._ln_e_lo
        s.ln_e_ref = plant._ln_e_ref
        s.e_c_pa = plant._e_c
        s.bend_limit_per_m = p.bend_limit_per_m
        s.inv_bend_limit_m = 1.0 / p.bend_limit_per_m
        s.tanh_max = tanh_max
        s.tiny_pa = tiny_pa
        s.relax_exponent = p.relax_exponent
        s.full_power_w = p.full_power_w
        s.kelvin = thermistor.KELVIN
        s.inv_t25_per_k = 1.0 / (ntc.t25_c + thermistor.KELVIN)
        s.beta_k = ntc.beta_k
        s.r25_ohm = ntc.r25_ohm
        s.pullup_ohm = ntc.pullup_ohm
        s.adc_full_scale = float(ntc.full_scale)
        self.boards: tuple[BoardIO, Any] | None = None

    def holds(self, temp: FloatArray, temp_eff: FloatArray, kappa: FloatArray,
              e_p: FloatArray, frozen: FloatArray, power: FloatArray,
              decay: FloatArray) -> bool:
        """Whether the struct points into these arrays (those a plant replaces)."""
        a = self.arrays
        return (a[0] is temp and a[1] is temp_eff and a[2] is kappa and a[3] is e_p
                and a[4] is frozen and a[5] is power and a[6] is decay)

    def _noise(self, noise: FloatArray | None) -> Any:
        return self.mod.ffi.NULL if noise is None else self.mod.ffi.from_buffer("double[]", noise)

    def step(self, tension_net_n: float, relax_offset: float) -> None:
        self.mod.lib.rm_plant_step(self.struct, tension_net_n, relax_offset)

    def adc_counts(self, noise: FloatArray | None) -> NDArray[np.int64]:
        counts = np.empty(self.struct.n, dtype=np.int64)
        self.mod.lib.rm_plant_adc_counts(self.struct, self._noise(noise),
                                         self.mod.ffi.from_buffer("int64_t[]", counts))
        return counts

    def couple(self, boards: BoardIO, tension_net_n: float, relax_offset: float,
               noise: FloatArray | None) -> bool:
        """rm_plant_couple; False (nothing changed) when a running board's duty is negative."""
        lib = self.mod.lib
        return lib.rm_plant_couple(self.struct, self.boards_struct(boards), tension_net_n,
                                   relax_offset, self._noise(noise)) == lib.RM_PLANT_OK

    def boards_struct(self, io: BoardIO) -> Any:
        if self.boards is None or self.boards[0] is not io:
            b = self.mod.ffi.new("rm_plant_boards_t *")
            b.pwm_addr, b.pwm_stride = BoardIO._address(io.pwm_q15)
            b.running_addr, b.running_stride = BoardIO._address(io.running)
            b.adc_addr, b.adc_stride = BoardIO._address(io.adc_counts)
            self.boards = (io, b)
        return self.boards[1]
