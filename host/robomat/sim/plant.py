"""The physical beam: a vectorised plant model of n variable-stiffness elements.

Every parameter, its value and its source or reasoning is in ``docs/plant.md``; this
docstring only states the model.

**Thermal** (one lumped node per element, temperature ``T_i`` [C])::

    C dT_i/dt = P_i - G_a (T_i - T_amb) - G_r sum_{j in nb(i)} (T_i - T_j)
    P_i = duty_i * V^2 / R

Element 0's base-side neighbour is the base mount, held at ambient; the tip element has
one neighbour. The update is exponential in each element's own temperature with the
neighbours' temperatures frozen over the step: ``T <- T_inf + (T - T_inf) exp(-dt G_i / C)``
with ``T_inf`` the element's steady state for the current inputs. Each new temperature
is a convex combination of old temperatures and inputs, so the step is stable and
bounded for any dt (accuracy: the rib coupling is 10 % of the loss, so even dt = 10 s is
close).

**Modulus** (a sigmoid in log space, fitted so that ``E(22 C) = 200 MPa`` and
``E(60 C) = 2 MPa``, held at 2 MPa above the melt where only casing and foam carry)::

    ln E(T) = max(ln E_lo + (ln E_hi - ln E_lo) * s(T_eff - dT_i), ln E(60 C))
    s(x) = 1 / (1 + exp((x - T_mid) / w))

``dT_i`` is the element's softening-temperature offset (manufacturing variation).
``T_eff`` follows T at once on heating (melting) but only once T has fallen
``crystallisation_lag_k`` below it on cooling (``T_eff = clip(T_eff, T, T + lag)``): PCL
needs undercooling to crystallise, and without the lag a PID's small ripple would
ratchet the frozen shape (below).

**Curvature**. Split the element's stiffness (per unit second moment) into the melt value
``E_c = E(60 C)`` (casing, foam, molten PCL: remembers straight) and the crystalline PCL
``E_p = E - E_c``, whose natural curvature ``kf_i`` is frozen in::

    M_i = (F_pos - F_neg) * d * g_i                           [N m]
    kappa_raw = (M_i / (I f_i,dir) + E_p kf_i) / E             (moment balance)
    kappa_qs = kappa_lim * tanh(kappa_raw / kappa_lim)        (smooth geometric limit)
    d kappa / dt = (kappa_qs - kappa) / tau(E),  tau(E) = tau_hot * (E / E(60 C))^p

When ``E_p`` grows (cooling) the new crystals form stress-free in the current shape:
``kf <- (E_p_old kf + dE_p * raw(kappa)) / E_p_new`` with ``raw = kappa_lim atanh(kappa /
kappa_lim)``, which leaves the moment balance, hence the curvature, unchanged: **a
cooling element locks its shape**, under load or not. Melting (``E_p`` falls) keeps the
remaining crystals' ``kf``; above 60 C nothing is left and the element forgets its shape.
From a straight start (``kf = 0``) the element settles at ``kappa_eq = kappa_lim tanh(M /
(E I f) / kappa_lim)``, the curve a calibration measures.

``d`` is the tendon's offset from the neutral axis, ``g_i`` the friction factor (the
paper's tabletop friction makes base elements bend less than tip elements for the same
load: ``g`` rises linearly from ``g_base`` at element 0 to 1 at the tip), ``f_i,dir`` the
element's stiffness factor for that bending direction. With p = 2.5 a cold element
(200 MPa) has tau ~ 2e5 s; at 60 C tau is 2 s. Every update is exponential (exact for
constant inputs) and stable for any dt.

**Sensing**: the NTC divider of ``shared/thermistor.json`` seen by the 12-bit ADC, with
Gaussian noise of ``adc_noise_counts`` (seeded) added before quantisation, using the
truncating ADC convention of :mod:`robomat.reference.thermistor`. The thermistor reads
``T_s = T_amb + c_i (T_i - T_amb)``: a massless sensor between the element and the air,
whose share ``c_i`` of the element (its thermal coupling, 1 when glued in) is what
:meth:`BeamPlant.lose_contact` ramps down.

**Sensor failures** (injected, for the heater's plausibility checks): contact loss (the
coupling ramps linearly from 1 to ``final_coupling`` over ``ramp_s``) and a frozen ADC
(from ``at_s`` on, the code read then, with no noise). Neither touches the noise stream.

**The C path**. :meth:`BeamPlant.step`, :meth:`BeamPlant.adc_counts` (without injected sensor
failures) and the fused coupling step :meth:`BeamPlant.couple` run ``host/csrc/rm_plant.c``
(bound in :mod:`robomat.sim.plant_native`) where it builds; ``native=False`` keeps the numpy
code, which stays the reference. The same operations in the same order, on the plant's own
arrays in place, differing only where libm's ``exp``/``tanh``/``atanh`` differ from numpy's
in the last bit (tests/test_plant_c.py; docs/sim.md has the run-level comparison).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cache

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import InputError
from ..reference import kinematics as kin
from ..reference import thermistor
from ..reference.kinematics import FloatArray
from .plant_native import BoardIO, CPlant, kernel

GRAVITY_M_PER_S2 = 9.80665
KELVIN = thermistor.KELVIN
#: Q15 full scale of a duty command (an integer duty of 32768 is 100 %).
DUTY_Q15_ONE = 32768
_TANH_MAX = 1.0 - 1e-12
_TINY_PA = 1e-300
#: ADC noise is drawn for this many readings at once (one row per reading, in order: the
#: generator's stream is the same as one draw per reading).
NOISE_BLOCK_READINGS = 256
@dataclass(frozen=True)
class PlantParams:
    """Physical parameters of one element and the beam (sources: docs/plant.md)."""

    element_length_m: float = 0.05
    ambient_c: float = 22.0
    # thermal
    heat_capacity_j_per_k: float = 5.0
    ambient_conductance_w_per_k: float = 0.02
    rib_conductance_w_per_k: float = 0.002
    supply_v: float = 12.0
    heater_ohm: float = 60.0
    # sensing
    adc_noise_counts: float = 2.0
    # modulus: E(modulus_cold_c) = modulus_cold_mpa, E(modulus_hot_c) = modulus_hot_mpa
    modulus_cold_mpa: float = 200.0
    modulus_cold_c: float = 22.0
    modulus_hot_mpa: float = 2.0
    modulus_hot_c: float = 60.0
    softening_mid_c: float = 44.0
    softening_width_k: float = 5.0
    # mechanics
    tendon_offset_m: float = 0.012
    second_moment_m4: float = 8.9e-10
    bend_limit_per_m: float = 12.0
    relax_tau_hot_s: float = 2.0
    relax_exponent: float = 2.5
    crystallisation_lag_k: float = 3.0
    friction_factor_base: float = 0.6
    # manufacturing variation (log-normal stiffness factors, normal softening offsets)
    stiffness_sigma_common: float = 0.25
    stiffness_sigma_direction: float = 0.35
    softening_sigma_c: float = 2.0
    # element-to-element thermal spread (log-normal factors on C and on the loss to the air;
    # 0 by default, so that a beam's temperatures do not depend on them; the heater bench
    # sets them, docs/plant.md)
    heat_capacity_sigma: float = 0.0
    ambient_conductance_sigma: float = 0.0

    def __post_init__(self) -> None:
        positive = ("element_length_m", "heat_capacity_j_per_k", "ambient_conductance_w_per_k",
                    "supply_v", "heater_ohm", "modulus_cold_mpa", "modulus_hot_mpa",
                    "softening_width_k", "tendon_offset_m", "second_moment_m4",
                    "bend_limit_per_m", "relax_tau_hot_s")
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise InputError(f"PlantParams.{name} must be finite and > 0, got {value}")
        non_negative = ("rib_conductance_w_per_k", "crystallisation_lag_k", "adc_noise_counts",
                        "relax_exponent", "stiffness_sigma_common", "stiffness_sigma_direction",
                        "softening_sigma_c", "heat_capacity_sigma",
                        "ambient_conductance_sigma")
        for name in non_negative:
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise InputError(f"PlantParams.{name} must be finite and >= 0, got {value}")
        if not self.modulus_hot_c > self.modulus_cold_c:
            raise InputError(f"modulus_hot_c {self.modulus_hot_c} must exceed modulus_cold_c "
                             f"{self.modulus_cold_c}")
        if not self.modulus_hot_mpa < self.modulus_cold_mpa:
            raise InputError(f"modulus_hot_mpa {self.modulus_hot_mpa} must be below "
                             f"modulus_cold_mpa {self.modulus_cold_mpa}")
        if not 0.0 < self.friction_factor_base <= 1.0:
            raise InputError(f"friction_factor_base {self.friction_factor_base} must be in "
                             "(0, 1]")

    @property
    def full_power_w(self) -> float:
        """Heater power at 100 % duty: V^2 / R (2.4 W for 12 V into 60 ohm)."""
        return self.supply_v ** 2 / self.heater_ohm

    @property
    def one_watt_duty(self) -> float:
        """The duty fraction that gives 1 W average (the firmware's power limit)."""
        return min(1.0, 1.0 / self.full_power_w)

    def log_modulus_plateaus(self) -> tuple[float, float]:
        """(ln E_hot_plateau, ln E_cold_plateau) [ln Pa] of the sigmoid fitted to the two
        anchor points (the sigmoid's plateaus lie slightly beyond the anchors)."""
        s_cold = _sigmoid_down(self.modulus_cold_c, self.softening_mid_c, self.softening_width_k)
        s_hot = _sigmoid_down(self.modulus_hot_c, self.softening_mid_c, self.softening_width_k)
        ln_cold = math.log(self.modulus_cold_mpa * 1e6)
        ln_hot = math.log(self.modulus_hot_mpa * 1e6)
        span = (ln_cold - ln_hot) / (s_cold - s_hot)
        return ln_hot - span * s_hot, ln_hot - span * s_hot + span

    def modulus_mpa(self, temp_c: ArrayLike, offset_c: ArrayLike = 0.0) -> FloatArray:
        """Nominal modulus [MPa] at ``temp_c`` (shifted by a softening offset)."""
        lo, hi = self.log_modulus_plateaus()
        t = np.asarray(temp_c, dtype=float) - np.asarray(offset_c, dtype=float)
        s = 1.0 / (1.0 + np.exp((t - self.softening_mid_c) / self.softening_width_k))
        return np.maximum(np.exp(lo + (hi - lo) * s) / 1e6, self.modulus_hot_mpa)


def _sigmoid_down(temp_c: float, mid_c: float, width_k: float) -> float:
    return 1.0 / (1.0 + math.exp((temp_c - mid_c) / width_k))


def weight_tension_n(mass_kg: float) -> float:
    """Tendon tension [N] of a hanging weight of ``mass_kg`` (the paper's 500 g: 4.9 N)."""
    if not (math.isfinite(mass_kg) and mass_kg >= 0.0):
        raise InputError(f"hanging mass must be finite and >= 0 kg, got {mass_kg}")
    return mass_kg * GRAVITY_M_PER_S2


# -- the NTC divider, vectorised -------------------------------------------------------------

@dataclass(frozen=True)
class _Ntc:
    r25_ohm: float
    beta_k: float
    t25_c: float
    pullup_ohm: float
    full_scale: int


@cache
def _ntc() -> _Ntc:
    """The part and divider of :mod:`robomat.reference.thermistor`
    (``shared/thermistor.json``), whose scalar conventions (truncating ADC, full scale 2^bits,
    read back at the code centre) the vectorised functions below follow; a test checks them
    code for code."""
    part = thermistor.load()
    return _Ntc(part.r25_ohm, part.beta_k, part.t25_c, part.pullup_ohm, part.adc_full_scale)


def adc_ratio_from_temperature(temp_c: ArrayLike) -> FloatArray:
    """Unquantised divider ratio V_node / V_ref at ``temp_c`` (Beta model), vectorised."""
    p = _ntc()
    t = np.asarray(temp_c, dtype=float)
    if t.ndim == 0:
        r_ntc = p.r25_ohm * np.exp(p.beta_k * (1.0 / (t + KELVIN) - 1.0 / (p.t25_c + KELVIN)))
        return r_ntc / (r_ntc + p.pullup_ohm)
    # The same operations in the same order, in place in one fresh array (the plant reads
    # its 100 or 1,000 thermistors at every coupling step).
    x = np.add(t, KELVIN)
    np.divide(1.0, x, out=x)
    x -= 1.0 / (p.t25_c + KELVIN)
    x *= p.beta_k
    np.exp(x, out=x)
    x *= p.r25_ohm
    return x / (x + p.pullup_ohm)


def temperature_from_adc(counts: ArrayLike) -> FloatArray:
    """Temperature [C] of ADC codes (read at the code centre, Beta model), vectorised.

    Codes outside 1..full_scale-2 (open or shorted sensor) raise :class:`InputError`.
    """
    p = _ntc()
    c = np.asarray(counts, dtype=float)
    if c.size and (c.min() < 0 or c.max() > p.full_scale - 1):
        raise InputError(f"ADC counts must be within 0..{p.full_scale - 1}, got "
                         f"{c.min()}..{c.max()}")
    ratio = (c + 0.5) / p.full_scale
    r_ntc = p.pullup_ohm * ratio / (1.0 - ratio)
    inv = 1.0 / (p.t25_c + KELVIN) + np.log(r_ntc / p.r25_ohm) / p.beta_k
    return 1.0 / inv - KELVIN


# -- the beam --------------------------------------------------------------------------------

@dataclass(frozen=True)
class Manufacturing:
    """The seeded per-element build variation (all arrays of shape (n,))."""

    stiffness_pos: FloatArray   # factor on E*I when bending toward +x (positive kappa)
    stiffness_neg: FloatArray   # factor on E*I when bending toward -x
    softening_offset_c: FloatArray
    friction_factor: FloatArray  # g_i: share of the tendon moment that bends element i
    heat_capacity_factor: FloatArray  # on heat_capacity_j_per_k
    ambient_conductance_factor: FloatArray  # on ambient_conductance_w_per_k

    @classmethod
    def draw(cls, n: int, params: PlantParams, rng: np.random.Generator) -> Manufacturing:
        common = rng.normal(0.0, params.stiffness_sigma_common, n)
        pos = np.exp(common + rng.normal(0.0, params.stiffness_sigma_direction, n))
        neg = np.exp(common + rng.normal(0.0, params.stiffness_sigma_direction, n))
        offset = rng.normal(0.0, params.softening_sigma_c, n)
        pos_along = np.arange(n) / (n - 1) if n > 1 else np.ones(1)
        g = params.friction_factor_base + (1.0 - params.friction_factor_base) * pos_along
        # drawn last, so the mechanical build of a seed does not depend on them
        c_factor = np.exp(rng.normal(0.0, params.heat_capacity_sigma, n))
        g_factor = np.exp(rng.normal(0.0, params.ambient_conductance_sigma, n))
        return cls(pos, neg, offset, g, c_factor, g_factor)


@dataclass
class _Cache:
    dt_s: float = -1.0
    thermal_decay: FloatArray = field(default_factory=lambda: np.zeros(0))
    ambient_w: FloatArray | None = None  # G_ambient T_ambient, the same every step
    relax_offset: float = 0.0  # p ln E_ref + ln(dt / tau_hot) of the relaxation rate


class BeamPlant:
    """n elements of the physical beam, advanced together by :meth:`step`.

    ``seed`` fixes the manufacturing variation and the ADC noise (separate streams, so
    the number of ADC reads does not change the build). ``twist_rad`` is the fixed twist
    of each element set by the build (planar tabletop beam: zeros). ``native=False`` keeps
    the numpy reference for every step and reading (see the module docstring).
    """

    def __init__(self, n: int, seed: int = 0, params: PlantParams | None = None,
                 twist_rad: ArrayLike | None = None, native: bool = True) -> None:
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
            raise InputError(f"n must be an integer >= 1 element, got {n!r}")
        self.n = int(n)
        self.seed = int(seed)
        self.params = params if params is not None else PlantParams()
        p = self.params
        build_seq, adc_seq = np.random.SeedSequence(self.seed).spawn(2)
        self.build = Manufacturing.draw(self.n, p, np.random.default_rng(build_seq))
        self._adc_rng = np.random.default_rng(adc_seq)
        self._noise_block = np.zeros((0, self.n))
        self._noise_row = 0
        #: Run the C mirror of step and adc_counts (host/csrc/rm_plant.c) where it builds.
        self.native = bool(native)
        self._c: CPlant | None = None
        if twist_rad is None:
            self.twist_rad = np.zeros(self.n)
        else:
            tw = np.asarray(twist_rad, dtype=float)
            if tw.shape != (self.n,) or not np.all(np.isfinite(tw)):
                raise InputError(f"twist_rad must be {self.n} finite values, got shape "
                                 f"{tw.shape}")
            self.twist_rad = tw.copy()
        self._temp_c = np.full(self.n, p.ambient_c)
        self._kappa = np.zeros(self.n)
        self._power_w = np.zeros(self.n)
        self.energy_j = 0.0
        self.time_s = 0.0
        self.tension_pos_n = 0.0
        self.tension_neg_n = 0.0
        # Constants of the update, once.
        neighbours = np.full(self.n, 2.0)
        neighbours[-1] -= 1.0  # the tip has no tip-side neighbour
        self._g_ambient = p.ambient_conductance_w_per_k * self.build.ambient_conductance_factor
        self._g_total = self._g_ambient + p.rib_conductance_w_per_k * neighbours
        self._heat_capacity = p.heat_capacity_j_per_k * self.build.heat_capacity_factor
        # sensor failures: coupling ramps (element -> (start_s, ramp_s, final)), frozen codes
        self._contact_loss: dict[int, tuple[float, float, float]] = {}
        self._freeze_at_s: dict[int, float] = {}
        self._frozen_code: dict[int, int] = {}
        self._ln_e_lo, self._ln_e_hi = p.log_modulus_plateaus()
        self._ln_e_span = self._ln_e_hi - self._ln_e_lo
        self._ln_e_ref = math.log(p.modulus_hot_mpa * 1e6)
        self._mid_c = p.softening_mid_c + self.build.softening_offset_c
        self._inv_width = 1.0 / p.softening_width_k
        arm = p.tendon_offset_m * self.build.friction_factor / p.second_moment_m4
        self._gain_pos = arm / self.build.stiffness_pos  # kappa_lin * E per newton
        self._gain_neg = arm / self.build.stiffness_neg
        self._e_c = p.modulus_hot_mpa * 1e6  # at and above the melt: casing, foam, liquid PCL
        self._temp_eff_c = self._temp_c.copy()  # the temperature the modulus follows
        self._e_p = np.maximum(np.exp(self._ln_modulus(self._temp_c)) - self._e_c, 0.0)
        self._frozen = np.zeros(self.n)  # natural curvature of the crystalline PCL (uncapped)
        self._cache = _Cache()
        self._nb = np.empty(self.n)

    # -- state ----------------------------------------------------------------------------

    @property
    def element_length_m(self) -> float:
        return self.params.element_length_m

    @property
    def temperatures_c(self) -> FloatArray:
        """True element temperatures [C] (a copy)."""
        return self._temp_c.copy()

    @property
    def kappa_per_m(self) -> FloatArray:
        """True element curvatures [1/m] (a copy)."""
        return self._kappa.copy()

    @property
    def power_w(self) -> FloatArray:
        """Heater power of the last step [W] (a copy)."""
        return self._power_w.copy()

    def set_state(self, temperatures_c: ArrayLike | None = None,
                  kappa_per_m: ArrayLike | None = None) -> None:
        """Overwrite temperatures and/or curvatures (test benches, initial shapes).

        A curvature set here is frozen into the PCL, as if it had been set under load and
        cooled: the element holds it while cold, with or without load.
        """
        if temperatures_c is not None:
            self._temp_c = self._vector("temperatures_c", temperatures_c)
            self._temp_eff_c = self._temp_c.copy()
            self._e_p = np.maximum(np.exp(self._ln_modulus(self._temp_c)) - self._e_c, 0.0)
        if kappa_per_m is not None:
            k = self._vector("kappa_per_m", kappa_per_m)
            lim = self.params.bend_limit_per_m
            if np.any(np.abs(k) >= lim):
                raise InputError(f"|kappa_per_m| must stay below the bend limit {lim} 1/m, "
                                 f"got {np.abs(k).max()}")
            self._kappa = k
            self._frozen = lim * np.arctanh(k / lim)

    def hang_weights(self, pos_kg: float = 0.0, neg_kg: float = 0.0) -> None:
        """Constant-load mode: hang weights on the tendons; :meth:`step` uses their tension
        when called without explicit tensions."""
        self.tension_pos_n = weight_tension_n(pos_kg)
        self.tension_neg_n = weight_tension_n(neg_kg)

    def modulus_mpa(self) -> FloatArray:
        """Current modulus of each element's PCL [MPa] (before its stiffness factor)."""
        return self.params.modulus_mpa(self._temp_eff_c, self.build.softening_offset_c)

    def equilibrium_kappa_per_m(self, temperatures_c: ArrayLike, tension_pos_n: float,
                                tension_neg_n: float = 0.0) -> FloatArray:
        """The curvature each element settles at [1/m] from a straight, stress-free start,
        held at ``temperatures_c`` under these tensions (what a calibration from straight
        measures; no dynamics)."""
        t = self._vector("temperatures_c", temperatures_c)
        lim = self.params.bend_limit_per_m
        moment = self._moment_term(float(tension_pos_n) - float(tension_neg_n))
        return lim * np.tanh(moment * np.exp(-self._ln_modulus(t)) / lim)

    def tip_pose(self) -> FloatArray:
        """Tip pose F_n (4x4) of the current shape, by
        :func:`robomat.reference.kinematics.tip_pose`."""
        return kin.tip_pose(self._kappa, self.twist_rad, self.params.element_length_m)

    def frames(self) -> FloatArray:
        """Frames F_0..F_n of the current shape, shape (n+1, 4, 4)."""
        return kin.frames(self._kappa, self.twist_rad, self.params.element_length_m)

    # -- sensing --------------------------------------------------------------------------

    def _element(self, element: int) -> int:
        if isinstance(element, bool) or not isinstance(element, int | np.integer) \
                or not 0 <= element < self.n:
            raise InputError(f"element must be an index in 0..{self.n - 1}, got {element!r}")
        return int(element)

    def lose_contact(self, element: int, start_s: float, ramp_s: float,
                     final_coupling: float = 0.0) -> None:
        """From ``start_s`` (plant time) the thermistor of ``element`` loses thermal contact:
        its coupling ramps linearly from 1 to ``final_coupling`` over ``ramp_s`` seconds (it
        then reads ``T_amb + c (T - T_amb)``: low, so a controller heats harder)."""
        i = self._element(element)
        if not (math.isfinite(start_s) and math.isfinite(ramp_s) and ramp_s >= 0.0):
            raise InputError(f"contact loss needs finite start_s and ramp_s >= 0 s, got "
                             f"{start_s} and {ramp_s}")
        if not 0.0 <= final_coupling <= 1.0:
            raise InputError(f"final_coupling must be within 0..1, got {final_coupling}")
        self._contact_loss[i] = (float(start_s), float(ramp_s), float(final_coupling))

    def freeze_adc(self, element: int, at_s: float) -> None:
        """From ``at_s`` (plant time) the ADC of ``element`` returns the code it read then,
        unchanged and without noise (a frozen converter or a stuck DMA buffer)."""
        i = self._element(element)
        if not math.isfinite(at_s):
            raise InputError(f"at_s must be finite, got {at_s}")
        self._freeze_at_s[i] = float(at_s)
        self._frozen_code.pop(i, None)

    def sensor_coupling(self) -> FloatArray:
        """Each thermistor's thermal coupling to its element now (1: in full contact)."""
        c = np.ones(self.n)
        for i, (start, ramp, final) in self._contact_loss.items():
            done = 1.0 if ramp == 0.0 else min(max((self.time_s - start) / ramp, 0.0), 1.0)
            c[i] = 1.0 - (1.0 - final) * done if self.time_s >= start else 1.0
        return c

    @property
    def sensor_temperatures_c(self) -> FloatArray:
        """What each thermistor is at [C]: the element's temperature, unless it lost contact."""
        if not self._contact_loss:
            return self._temp_c.copy()
        amb = self.params.ambient_c
        return amb + self.sensor_coupling() * (self._temp_c - amb)

    def _adc_noise(self) -> FloatArray | None:
        """The ADC noise of the next reading [counts] (n draws; None without noise), for
        every path that reads: one row of a block of NOISE_BLOCK_READINGS readings drawn
        at once, in the order one draw per reading would consume the stream."""
        sigma = self.params.adc_noise_counts
        if not sigma > 0.0:
            return None
        row = self._noise_row
        if row >= self._noise_block.shape[0]:
            self._noise_block = self._adc_rng.normal(0.0, sigma, (NOISE_BLOCK_READINGS, self.n))
            row = 0
        self._noise_row = row + 1
        return self._noise_block[row]

    def _sensors_faulty(self) -> bool:
        return bool(self._contact_loss or self._freeze_at_s)

    def adc_counts(self) -> NDArray[np.int64]:
        """One noisy 12-bit reading of each element's NTC divider (codes 0..4095)."""
        c = None if self._sensors_faulty() else self._c_plant()
        if c is not None:
            return c.adc_counts(self._adc_noise())
        full = _ntc().full_scale
        sensed = self._temp_c if not self._contact_loss else self.sensor_temperatures_c
        analog = adc_ratio_from_temperature(sensed)
        analog *= full
        noise = self._adc_noise()
        if noise is not None:
            analog += noise
        # minimum/maximum: np.clip's Python wrapper costs more than the 100 values do; in
        # place, as the operations above (the same ones, in the same order)
        np.floor(analog, out=analog)
        np.maximum(analog, 0.0, out=analog)
        counts = np.minimum(analog, full - 1, out=analog).astype(np.int64)
        for i, at_s in self._freeze_at_s.items():
            if self.time_s >= at_s:
                counts[i] = self._frozen_code.setdefault(i, int(counts[i]))
        return counts

    # -- dynamics -------------------------------------------------------------------------

    def step(self, dt_s: float, duty: ArrayLike, tension_pos_n: float | None = None,
             tension_neg_n: float | None = None) -> None:
        """Advance the beam by ``dt_s`` seconds with constant inputs.

        ``duty``: per element (or one value for all). A float array is a fraction 0..1; an
        integer array is Q1.15, 0..32768 (32768 = 100 %). Power = duty * V^2 / R.
        Tensions [N] default to the hanging weights (:meth:`hang_weights`).
        """
        f_pos, f_neg = self._step_inputs(dt_s, tension_pos_n, tension_neg_n)
        fraction = self._duty_fraction(duty)
        p = self.params
        cache = self._cache
        c = self._c_plant()
        if c is not None:
            np.multiply(fraction, p.full_power_w, out=self._power_w)
            c.step(f_pos - f_neg, cache.relax_offset)
            self.energy_j += float(self._power_w.sum()) * dt_s
            self.time_s += dt_s
            return
        power = fraction * p.full_power_w
        # Thermal: exponential step with the neighbours frozen (convex: stable for any dt).
        temp = self._temp_c
        nb = self._nb
        # nb[i] = (0 + T[i-1]) + T[i+1] as before; 0 + x is x for every temperature.
        nb[0] = 0.0
        nb[1:] = temp[:-1]
        nb[:-1] += temp[1:]
        nb[0] += p.ambient_c  # the base mount
        if cache.ambient_w is None:
            cache.ambient_w = self._g_ambient * p.ambient_c
        # The same operations in the same order as (power + G_a T_a + g_r nb) / G and
        # steady + (T - steady) d, into fewer fresh arrays.
        steady = np.multiply(nb, p.rib_conductance_w_per_k, out=nb)
        steady = np.add(power + cache.ambient_w, steady, out=steady)
        steady = np.divide(steady, self._g_total, out=np.empty_like(steady))
        delta = np.subtract(temp, steady)
        temp = np.add(steady, np.multiply(delta, cache.thermal_decay, out=delta), out=delta)
        self._temp_c = temp
        # Mechanics. The crystalline PCL (modulus above the hot plateau, e_p) freezes in the
        # current shape as it grows, so cooling under load keeps the curvature; melting it
        # leaves the frozen shape of the rest; the hot plateau (e_c) has a straight memory.
        eff = np.maximum(self._temp_eff_c, temp)
        self._temp_eff_c = np.minimum(eff, temp + p.crystallisation_lag_k, out=eff)
        ln_e = self._ln_modulus(self._temp_eff_c)
        e_total = np.exp(ln_e)
        e_p = np.maximum(e_total - self._e_c, 0.0)
        lim = p.bend_limit_per_m
        grow = e_p > self._e_p
        if grow.any():
            unit = np.minimum(np.maximum(self._kappa * (1.0 / lim), -_TANH_MAX), _TANH_MAX)
            raw_now = lim * np.arctanh(unit)
            mixed = (self._e_p * self._frozen + (e_p - self._e_p) * raw_now) / np.maximum(
                e_p, _TINY_PA)
            np.copyto(self._frozen, mixed, where=grow)
        self._e_p = e_p
        k_qs = self._kappa_quasi_static(f_pos - f_neg, e_p, e_total)
        # exp(-dt / tau) with tau = tau_hot (E / E_ref)^p, as one exp of ln E.
        rate = np.exp(ln_e * -p.relax_exponent + (p.relax_exponent * self._ln_e_ref
                                                  + math.log(dt_s / p.relax_tau_hot_s)))
        self._kappa = k_qs + (self._kappa - k_qs) * np.exp(-rate)
        self._power_w = power
        self.energy_j += float(power.sum()) * dt_s
        self.time_s += dt_s

    def couple(self, dt_s: float, boards: BoardIO, tension_pos_n: float | None = None,
               tension_neg_n: float | None = None) -> bool:
        """One coupling step in one C call: every board's duty (0 where it is not running:
        ``Chain.duties``) as :meth:`step`'s duty, the step, then :meth:`adc_counts` into every
        board's ADC (clamped to 0..4095: ``Chain.set_adc_all``). False, having done
        nothing, where that path does not apply (no kernel, ``native=False``, sensor
        failures injected): the caller then steps and reads through the arrays."""
        if self._sensors_faulty() or boards.pwm_q15.shape != (self.n,):
            return False
        f_pos, f_neg = self._step_inputs(dt_s, tension_pos_n, tension_neg_n)
        c = self._c_plant()
        if c is None:
            return False
        if not c.couple(boards, f_pos - f_neg, self._cache.relax_offset, self._adc_noise()):
            duty = np.where(boards.running != 0, boards.pwm_q15, 0)
            raise InputError(f"duty fraction must be within 0..1, got "
                             f"{duty.min() / DUTY_Q15_ONE}..{duty.max() / DUTY_Q15_ONE}")
        self.energy_j += float(self._power_w.sum()) * dt_s
        self.time_s += dt_s
        return True

    def _step_inputs(self, dt_s: float, tension_pos_n: float | None,
                     tension_neg_n: float | None) -> tuple[float, float]:
        """Check dt and the tensions (defaults: the hanging weights), and make the per-dt
        constants current; (F_pos, F_neg) [N]."""
        if not (dt_s > 0.0 and math.isfinite(dt_s)):
            raise InputError(f"dt_s must be finite and > 0 s, got {dt_s}")
        f_pos = self.tension_pos_n if tension_pos_n is None else float(tension_pos_n)
        f_neg = self.tension_neg_n if tension_neg_n is None else float(tension_neg_n)
        if not (f_pos >= 0.0 and f_neg >= 0.0 and math.isfinite(f_pos + f_neg)):
            raise InputError(f"tendon tensions must be finite and >= 0 N, got {f_pos} and "
                             f"{f_neg}")
        cache = self._cache
        if cache.dt_s != dt_s:
            p = self.params
            cache.dt_s = dt_s
            cache.thermal_decay = np.exp(-dt_s * self._g_total / self._heat_capacity)
            cache.relax_offset = (p.relax_exponent * self._ln_e_ref
                                  + math.log(dt_s / p.relax_tau_hot_s))
        if cache.ambient_w is None:
            cache.ambient_w = self._g_ambient * self.params.ambient_c
        return f_pos, f_neg

    def _c_plant(self) -> CPlant | None:
        """The kernel's view of the current arrays, or None for the numpy code (rebuilt when
        an array was replaced: set_state, a new dt's decay factors)."""
        if not self.native:
            return None
        c = self._c
        if c is not None and c.holds(self._temp_c, self._temp_eff_c, self._kappa, self._e_p,
                                     self._frozen, self._power_w, self._cache.thermal_decay):
            return c
        mod = kernel()
        if mod is None:
            self.native = False
            return None
        if self._cache.ambient_w is None or self._cache.thermal_decay.shape != (self.n,):
            return None  # no step yet: adc_counts before the first step reads through numpy
        arrays = (self._temp_c, self._temp_eff_c, self._kappa, self._e_p, self._frozen,
                  self._power_w, self._cache.thermal_decay, self._cache.ambient_w,
                  self._g_total, self._mid_c, self._gain_pos, self._gain_neg)
        self._c = CPlant(mod, self, arrays, _ntc(), _TANH_MAX, _TINY_PA)
        return self._c

    def _ln_modulus(self, temp_c: FloatArray) -> FloatArray:
        # The sigmoid 1 / (1 + exp(x)) as 0.5 - 0.5 tanh(x / 2): one call fewer per step.
        # Each operation into one fresh array (same operations, same order; x * y is y * x
        # and x + y is y + x in IEEE arithmetic): fewer temporaries at every step.
        s = np.subtract(temp_c, self._mid_c)
        s *= 0.5 * self._inv_width
        np.tanh(s, out=s)
        s *= 0.5
        np.subtract(0.5, s, out=s)
        s *= self._ln_e_span
        s += self._ln_e_lo
        # Above the melting point the PCL is liquid: the modulus stays at the melt value
        # (casing and foam), and no crystalline PCL is left to remember a shape.
        return np.maximum(s, self._ln_e_ref, out=s)

    def _moment_term(self, tension_net_n: float) -> FloatArray | float:
        """M_i / (I f_i,dir) [Pa/m]: the tendon moment as a curvature times a modulus."""
        if tension_net_n == 0.0:
            return 0.0
        gain = self._gain_pos if tension_net_n > 0.0 else self._gain_neg
        return tension_net_n * gain

    def _kappa_quasi_static(self, tension_net_n: float, e_p: FloatArray,
                            e_total: FloatArray) -> FloatArray:
        """Moment balance M = K_c kappa + K_p (kappa - frozen) in the uncapped measure, then
        the smooth geometric limit."""
        lim = self.params.bend_limit_per_m
        raw = (self._moment_term(tension_net_n) + e_p * self._frozen) / e_total
        return lim * np.tanh(raw * (1.0 / lim))

    def _duty_fraction(self, duty: ArrayLike) -> FloatArray:
        d = np.asarray(duty)
        if d.shape not in ((), (self.n,)):
            raise InputError(f"duty must be one value or {self.n} values, got shape {d.shape}")
        if d.dtype.kind in "iu":
            if d.size and (d.min() < 0 or d.max() > DUTY_Q15_ONE):
                raise InputError(f"Q15 duty must be within 0..{DUTY_Q15_ONE}, got "
                                 f"{d.min()}..{d.max()}")
            frac = d.astype(float) * (1.0 / DUTY_Q15_ONE)
        elif d.dtype.kind == "f":
            if not (d.min() >= 0.0 and d.max() <= 1.0):  # also rejects NaN
                raise InputError(f"duty fraction must be within 0..1, got {d.min()}..{d.max()}")
            frac = d.astype(float, copy=False)
        else:
            raise InputError(f"duty must be floats (0..1) or Q15 integers, got dtype {d.dtype}")
        return np.full(self.n, float(frac)) if frac.shape == () else frac

    def _vector(self, name: str, values: ArrayLike) -> FloatArray:
        v = np.asarray(values, dtype=float)
        if v.shape == ():
            v = np.full(self.n, float(v))
        if v.shape != (self.n,) or not np.all(np.isfinite(v)):
            raise InputError(f"{name} must be {self.n} finite values, got shape {v.shape}")
        return v.copy()
