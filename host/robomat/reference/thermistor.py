"""Float reference for the element's NTC thermistor, its divider and a lumped thermal model.

Everything here is plain float math on the one description in ``shared/thermistor.json``;
the firmware's build-time table generator (``tools/gen_ntc.py``), the plant model of the
simulator and the tests all use it, so the C table and the host model can never disagree
about the part.

Divider (ratiometric, see the JSON): ``3.3 V -- R_pullup -- node -- NTC -- GND``, the node
sampled by a 12-bit ADC referenced to the same rail. ADC convention (STM32/most M0 parts):
``counts = floor(4096 * V_node / V_ref)`` clipped to 0..4095, so the ideal code *boundary*
``n`` sits at the ratio ``n / 4096``. :func:`adc_from_resistance` returns the truncated
code; :func:`resistance_from_adc` reads a code back at its centre (``n + 0.5``), which is
what an unbiased converter from counts to temperature should do.

Two temperature models of the same part:

- Beta: ``1/T = 1/T25 + ln(R/R25)/B`` (the data sheet value, the primary data);
- Steinhart-Hart ``1/T = A + B ln R + C ln^3 R`` fitted exactly through the Beta curve at
  0, 50 and 100 C (:func:`steinhart_hart_coefficients`). The Beta equation *is* the
  Steinhart-Hart equation with C = 0, so the fit returns C ~ 1e-21 and the two agree to
  ~1e-12 C; the firmware accuracy test checks against both anyway, so that a future
  thermistor.json with measured SH data (or a different fit) is still covered.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from functools import cache

from ..errors import InputError
from ..paths import SHARED

KELVIN = 273.15


@dataclass(frozen=True)
class Thermistor:
    """The NTC and its divider, as described by ``shared/thermistor.json``."""

    r25_ohm: float
    beta_k: float
    t25_c: float
    pullup_ohm: float
    adc_bits: int
    supply_v: float
    valid_range_c: tuple[float, float]

    @property
    def adc_full_scale(self) -> int:
        """Counts per reference voltage (4096 for 12 bits); the largest code is one less."""
        return 1 << self.adc_bits

    # -- resistance <-> temperature -------------------------------------------------------

    def resistance_beta(self, temp_c: float) -> float:
        """NTC resistance [ohm] at ``temp_c`` by the Beta equation."""
        inv = 1.0 / (temp_c + KELVIN) - 1.0 / (self.t25_c + KELVIN)
        return self.r25_ohm * math.exp(self.beta_k * inv)

    def temperature_beta(self, resistance_ohm: float) -> float:
        """Temperature [C] of the NTC at ``resistance_ohm`` by the Beta equation."""
        if resistance_ohm <= 0.0:
            raise InputError(f"resistance {resistance_ohm} ohm must be > 0")
        inv = 1.0 / (self.t25_c + KELVIN) + math.log(resistance_ohm / self.r25_ohm) / self.beta_k
        return 1.0 / inv - KELVIN

    def temperature_sh(self, resistance_ohm: float) -> float:
        """Temperature [C] by the Steinhart-Hart fit of the Beta curve (0/50/100 C)."""
        if resistance_ohm <= 0.0:
            raise InputError(f"resistance {resistance_ohm} ohm must be > 0")
        a, b, c = steinhart_hart_coefficients(self)
        ln_r = math.log(resistance_ohm)
        return 1.0 / (a + b * ln_r + c * ln_r**3) - KELVIN

    # -- divider ----------------------------------------------------------------------------

    def ratio_from_resistance(self, resistance_ohm: float) -> float:
        """V_node / V_ref of the divider for an NTC of ``resistance_ohm`` (0..1)."""
        return resistance_ohm / (resistance_ohm + self.pullup_ohm)

    def adc_from_resistance(self, resistance_ohm: float) -> int:
        """The (truncating) ADC code the divider produces: 0..full_scale-1."""
        code = math.floor(self.ratio_from_resistance(resistance_ohm) * self.adc_full_scale)
        return min(max(code, 0), self.adc_full_scale - 1)

    def resistance_from_ratio(self, ratio: float) -> float:
        """NTC resistance [ohm] for a divider ratio strictly between 0 and 1."""
        if not 0.0 < ratio < 1.0:
            raise InputError(f"divider ratio {ratio} must be strictly between 0 and 1")
        return self.pullup_ohm * ratio / (1.0 - ratio)

    def resistance_from_adc(self, adc_counts: float) -> float:
        """NTC resistance [ohm] at the centre of ADC code ``adc_counts`` (0..full_scale-1)."""
        if not 0 <= adc_counts <= self.adc_full_scale - 1:
            raise InputError(
                f"ADC counts {adc_counts} outside 0..{self.adc_full_scale - 1}")
        return self.resistance_from_ratio((adc_counts + 0.5) / self.adc_full_scale)

    # -- temperature <-> ADC ----------------------------------------------------------------

    def adc_from_temperature(self, temp_c: float) -> int:
        """ADC code at ``temp_c`` (Beta model, truncating converter)."""
        return self.adc_from_resistance(self.resistance_beta(temp_c))

    def ratio_from_temperature(self, temp_c: float) -> float:
        """Exact (unquantised) divider ratio at ``temp_c`` (Beta model)."""
        return self.ratio_from_resistance(self.resistance_beta(temp_c))

    def temperature_from_adc(self, adc_counts: float, model: str = "beta") -> float:
        """Temperature [C] read from ADC code ``adc_counts`` (at the code's centre).

        ``model`` is ``"beta"`` or ``"sh"`` (Steinhart-Hart fit).
        """
        resistance = self.resistance_from_adc(adc_counts)
        if model == "beta":
            return self.temperature_beta(resistance)
        if model == "sh":
            return self.temperature_sh(resistance)
        raise InputError(f"model {model!r} must be 'beta' or 'sh'")


@cache
def load() -> Thermistor:
    """The element's thermistor from ``shared/thermistor.json``."""
    data = json.loads((SHARED / "thermistor.json").read_text())
    low, high = data["valid_range_c"]
    return Thermistor(r25_ohm=float(data["r25_ohm"]), beta_k=float(data["beta_k"]),
                      t25_c=float(data["t25_c"]), pullup_ohm=float(data["pullup_ohm"]),
                      adc_bits=int(data["adc_bits"]), supply_v=float(data["supply_v"]),
                      valid_range_c=(float(low), float(high)))


@cache
def steinhart_hart_coefficients(thermistor: Thermistor,
                                fit_c: tuple[float, float, float] = (0.0, 50.0, 100.0)
                                ) -> tuple[float, float, float]:
    """Steinhart-Hart A, B, C through the Beta curve at the three ``fit_c`` temperatures.

    Solves the 3x3 linear system ``1/T_i = A + B L_i + C L_i^3`` (``L_i = ln R_i``) by
    Cramer's rule (well conditioned for temperatures tens of degrees apart).
    """
    rows = []
    for temp_c in fit_c:
        ln_r = math.log(thermistor.resistance_beta(temp_c))
        rows.append((1.0, ln_r, ln_r**3, 1.0 / (temp_c + KELVIN)))

    def det(m: list[list[float]]) -> float:
        return (m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
                - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
                + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]))

    base = [list(r[:3]) for r in rows]
    d = det(base)
    coeffs = []
    for col in range(3):
        m = [list(r[:3]) for r in rows]
        for i in range(3):
            m[i][col] = rows[i][3]
        coeffs.append(det(m) / d)
    return coeffs[0], coeffs[1], coeffs[2]


@dataclass
class LumpedElement:
    """One element as a lumped thermal mass: ``C dT/dt = P_heater - (T - T_amb) / R_th``.

    Defaults: 15 J/K (a few grams of PCL, silicone and nichrome) and 50 K/W (free
    convection from the casing), so 1 W holds the element 50 K above ambient and the time
    constant is R_th*C = 750 s: heat-up to 60 C takes minutes, as in the paper's Figure 7.
    ``supply_v`` and ``heater_ohm`` turn a PWM duty into power (12 V into 60 ohm = 2.4 W at
    100 %). ``step`` integrates exactly over ``dt_s`` for a constant duty (no Euler error,
    any step length is stable).
    """

    heat_capacity_j_per_k: float = 15.0
    r_th_k_per_w: float = 50.0
    ambient_c: float = 25.0
    supply_v: float = 12.0
    heater_ohm: float = 60.0
    temp_c: float | None = None

    def __post_init__(self) -> None:
        if self.heat_capacity_j_per_k <= 0 or self.r_th_k_per_w <= 0:
            raise InputError("heat capacity and thermal resistance must be > 0, got "
                             f"{self.heat_capacity_j_per_k} J/K and {self.r_th_k_per_w} K/W")
        if self.temp_c is None:
            self.temp_c = self.ambient_c

    @property
    def full_power_w(self) -> float:
        """Heater power at 100 % duty."""
        return self.supply_v**2 / self.heater_ohm

    def step(self, duty: float, dt_s: float) -> float:
        """Advance ``dt_s`` seconds at PWM ``duty`` (0..1, clipped) and return the new T [C]."""
        assert self.temp_c is not None
        power = min(max(duty, 0.0), 1.0) * self.full_power_w
        steady = self.ambient_c + power * self.r_th_k_per_w
        tau = self.r_th_k_per_w * self.heat_capacity_j_per_k
        self.temp_c = steady + (self.temp_c - steady) * math.exp(-dt_s / tau)
        return self.temp_c
