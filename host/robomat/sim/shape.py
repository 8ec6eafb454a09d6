"""End to end on the simulated beam: firmware chain + physical plant + tendons.

:class:`BeamSim` couples three simulations that each stand in for a piece of hardware:

* the N C nodes on their links (:class:`robomat.sim.chain.Chain`: UART chain or CAN bus),
* the physical beam (:class:`robomat.plant.BeamPlant`: heat, modulus, curvature, the NTC
  divider seen by each node's ADC),
* the two tendons on simulated RX-64 servos (:class:`robomat.tendon.TendonPair`), driven
  through the same :class:`~robomat.tendon.TendonController` interface as real servos.

Every ``couple_s`` of simulated time the plant advances with the duty each node's PWM
applies and the tension each tendon holds, and each node's ADC gets the plant's noisy
reading of its thermistor. The host talks to the base node only, in the protocol.

A shape change (:meth:`BeamSim.change_shape`) is the paper's sequence. The IK solution's
curvatures are committed on the nodes; then for each bending direction that some element
needs: pull that direction's tendon to the calibration load (the tables hold only under
the load they were measured with), broadcast the phase (each node whose target bends that
way heats to the temperature its own calibration table gives for its target curvature),
wait until every heating node has reached its setpoint and held it for ``hold_s``,
broadcast ``hold`` (heaters off), wait until the beam is below ``lock_c`` (the shape is
locked), release the tendon.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .. import calibration as calib
from .. import kinematics as kin
from ..errors import InputError, LinkError, NodeFault
from ..plant import BeamPlant, weight_tension_n
from ..tendon import TendonPair
from .chain import Chain, SolveResult

DIRECTIONS = (("positive", 1, 0), ("negative", -1, 1))   # (phase, sign, table index)
#: FAULT_REPORT codes: the heater's (rm_heater.h) and the node's (shared/protocol.json).
FAULT_NAMES = {1: "over-temperature (MAXTEMP)", 2: "thermistor open", 3: "thermistor shorted",
               4: "stale temperature reading", 5: "no temperature rise after a setpoint",
               6: "thermal runaway", 7: "heater refresh deadline missed",
               8: "neighbour stopped answering", 9: "neighbour reset",
               10: "heater power implausible for the reading (sensor detached?)",
               11: "thermistor reading stuck while heating"}


def describe_fault(fields: dict[str, Any]) -> str:
    """One line for a FAULT_REPORT: which node, what, and for link faults which neighbour."""
    code = int(fields.get("code", 0))
    what = FAULT_NAMES.get(code, f"fault code {code}")
    node = fields.get("node")
    if code in (8, 9):
        return f"node {fields.get('value')}: {what.replace('neighbour ', '')} " \
               f"(reported by node {node})"
    return f"node {node}: {what} (value {fields.get('value')})"


@dataclass(frozen=True)
class ShapeOptions:
    """Knobs of a shape change (defaults reasoned in docs/sim.md)."""

    load_kg: float = 0.5              # tendon load = the calibration's hanging weight
    couple_s: float = 0.1             # plant <-> nodes coupling period (thermal tau ~ min)
    hold_s: float = 600.0             # keep the setpoint after reaching it (curvature settles)
    lock_c: float = 30.0              # cool below this before releasing a tendon
    phase_timeout_s: float = 2400.0   # a phase that takes longer is reported as failed
    poll_s: float = 5.0               # how often the host asks the chain for a summary
    kappa_deadband_per_m: float = 0.25  # targets smaller than this stay cold (straight)


@dataclass
class PhaseReport:
    phase: str
    elements: int
    started_s: float
    heated_s: float = math.nan
    locked_s: float = math.nan
    tension_n: float = 0.0
    ok: bool = False


@dataclass
class ShapeReport:
    ik: SolveResult
    phases: list[PhaseReport]
    kappa_target: np.ndarray
    kappa_physical: np.ndarray
    position_error_m: float
    orientation_error_rad: float
    energy_j: float
    sim_time_s: float
    faults: list[dict[str, Any]] = field(default_factory=list)


class BeamSim:
    """See the module docstring. ``progress`` gets one line per event (None: silent)."""

    def __init__(self, n: int, seed: int = 0, bus: str = "uart", length_m: float = 0.05,
                 options: ShapeOptions | None = None,
                 progress: Callable[[str], None] | None = None,
                 chain_kwargs: dict[str, Any] | None = None) -> None:
        if bus not in ("uart", "can"):
            raise InputError(f"bus must be 'uart' or 'can', got {bus!r}")
        self.n = n
        self.seed = seed
        self.bus = bus
        self.options = options or ShapeOptions()
        self.progress = progress
        self.plant = BeamPlant(n, seed=seed)
        if abs(self.plant.element_length_m - length_m) > 1e-12:
            raise InputError(f"the simulated elements are {self.plant.element_length_m} m "
                             f"long, got length {length_m}")
        self.length_m = length_m
        self.chain = Chain(n, seed=seed, temp_c=self.plant.params.ambient_c,
                           **(chain_kwargs or {}))
        self.can_bus = None
        if bus == "can":
            from . import can

            self.can_bus = can.install(self.chain)
        # A 30 mm spool: 4.9 N is then 28 load units of the RX-64's 1023 (10 mm: 9), so the
        # servo can regulate the calibration load to a few per cent. The tendon control
        # loop polls at the coupling period: its servos advance with the plant.
        self.tendons = TendonPair.simulated(advance=self.advance, spool_radius_m=0.03,
                                            tolerance_raw=2, poll_s=self.options.couple_s)
        self._next_couple_us = 0
        self._couple_us = int(round(self.options.couple_s * 1e6))
        self.history_t_s: list[float] = []
        self.history_temp_c: list[np.ndarray] = []
        self.history_tension_n: list[tuple[float, float]] = []
        self._next_sample_s = 0.0
        self.chain.on_tick = self._on_tick
        self._tensions = (0.0, 0.0)
        self.chain.set_adc_all(self.plant.adc_counts())

    # ------------------------------------------------------------------ coupling
    def _say(self, text: str) -> None:
        if self.progress is not None:
            self.progress(f"[{self.chain.now_s:8.1f} s sim] {text}")

    def _on_tick(self, chain: Chain) -> None:
        if chain.now_us < self._next_couple_us:
            return
        self._next_couple_us += self._couple_us
        dt = self.options.couple_s
        for tendon in (self.tendons.positive, self.tendons.negative):
            tendon.step(dt)  # type: ignore[attr-defined]
        pos, neg = self._tension()
        self._tensions = (pos, neg)
        self.plant.step(dt, chain.duties(), pos, neg)
        chain.set_adc_all(self.plant.adc_counts())
        if self.plant.time_s >= self._next_sample_s:
            self._next_sample_s += 5.0
            self.history_t_s.append(self.plant.time_s)
            self.history_temp_c.append(self.plant.temperatures_c.copy())
            self.history_tension_n.append(self._tensions)

    def _tension(self) -> tuple[float, float]:
        """(positive, negative) tendon tension [N] the plant feels now."""
        return (max(0.0, self.tendons.positive.read().tension_n),
                max(0.0, self.tendons.negative.read().tension_n))

    def advance(self, dt_s: float) -> None:
        """Run everything for dt_s of simulated time (tendon pulls wait through this)."""
        self.chain.run(dt_s)

    # ------------------------------------------------------------------ steps
    def enumerate(self) -> int:
        count = self.chain.enumerate()
        if count != self.n:
            raise NodeFault(f"enumeration found {count} nodes, expected {self.n}")
        self._say(f"enumerated {count} nodes")
        return count

    def calibrate(self) -> calib.Calibration:
        """Calibrate a twin of the plant (same seed: the same build), as done in the lab
        before the run; the beam itself stays straight and cold."""
        self._say("calibrating a twin of the beam (Figure 11 procedure, 500 g load)")
        return calib.calibrate(BeamPlant(self.n, seed=self.seed),
                               calib.CalibrationOptions(load_kg=self.options.load_kg))

    def upload(self, cal: calib.Calibration) -> dict[str, int]:
        if cal.n != self.n:
            raise InputError(f"calibration has {cal.n} elements, the beam has {self.n}")
        accepted = rejected = 0
        for i in range(self.n):
            for direction, _, table_index in DIRECTIONS:
                code = self.chain.upload_calibration(i, table_index, cal.table(i, direction))
                if code == 0:
                    accepted += 1
                else:
                    rejected += 1
        self._say(f"uploaded calibration tables: {accepted} accepted, {rejected} rejected")
        return {"nodes": self.n, "accepted": accepted, "rejected": rejected}

    def solve(self, goal: np.ndarray, planar: bool = True, **options: Any) -> SolveResult:
        """IK on the MCUs; planar (the tabletop beam) unless asked otherwise."""
        self._say("goal sent; solving the IK on the simulated MCUs")
        result = self.chain.solve(goal, self.length_m, planar=planar, **options)
        if result.status == "aborted":
            self.check_faults("solving the IK")
        self._say(f"IK {result.status} after {result.sweeps} sweeps "
                  f"({result.sim_time_s:.2f} s sim, {result.wall_time_s:.2f} s wall)")
        return result

    def _summary(self) -> dict[str, Any]:
        return self.chain.status_summary()

    def check_faults(self, what: str) -> None:
        """Raise NodeFault naming every node a FAULT_REPORT has named so far."""
        faults = self.fault_list()
        if faults:
            self.chain.set_phase("hold")
            raise NodeFault(f"while {what}: " + "; ".join(describe_fault(f) for f in faults))

    def _wait_phase(self, predicate: Callable[[dict[str, Any]], bool], timeout_s: float,
                    what: str) -> bool:
        deadline = self.chain.now_s + timeout_s
        while self.chain.now_s < deadline:
            self.advance(self.options.poll_s)
            self.check_faults(what)
            try:
                summary = self._summary()
            except LinkError:
                self.check_faults(what)  # the chain broke: say where, if a node told us
                raise
            if summary.get("faulted", 0):
                raise NodeFault(f"{summary['faulted']} node(s) latched a heater fault "
                                f"while {what}: {self.fault_list()}")
            if predicate(summary):
                return True
        return False

    def fault_list(self) -> list[dict[str, Any]]:
        return [dict(m.fields) for m in self.chain.faults()]

    def change_shape(self, goal: np.ndarray, ik_result: SolveResult) -> ShapeReport:
        opts = self.options
        target = np.asarray(ik_result.kappa, dtype=float)
        phases: list[PhaseReport] = []
        load_n = weight_tension_n(opts.load_kg)
        for phase, sign, _ in DIRECTIONS:
            mask = sign * target > opts.kappa_deadband_per_m
            if not np.any(mask):
                continue
            report = PhaseReport(phase, int(mask.sum()), self.chain.now_s)
            phases.append(report)
            self._say(f"{phase} phase: {report.elements} elements; pulling the "
                      f"{phase} tendon to {load_n:.2f} N")
            state = self.tendons.pull(sign, load_n, timeout_s=30.0)
            report.tension_n = state.tension_n
            self.chain.set_phase(phase)
            # "heating" counts nodes with a temperature target, "reached" those of them at
            # it: a target below room temperature heats nothing and counts in neither.
            heated = self._wait_phase(lambda s: s["reached"] == s["heating"],
                                      opts.phase_timeout_s, f"heating ({phase})")
            if heated:
                report.heated_s = self.chain.now_s
                self._say(f"{phase}: all {report.elements} at their setpoints; holding "
                          f"{opts.hold_s:.0f} s")
                self.advance(opts.hold_s)
            self.chain.set_phase("hold")
            locked = self._wait_phase(lambda s: s["temp_max"] < opts.lock_c,
                                      opts.phase_timeout_s, f"cooling ({phase})")
            if locked:
                report.locked_s = self.chain.now_s
            self.tendons.release_all()
            report.ok = heated and locked
            self._say(f"{phase}: {'locked' if locked else 'NOT locked'} "
                      f"below {opts.lock_c:.0f} C; tendon released")
        tip = self.plant.tip_pose()
        dp, dw = kin.pose_error(tip, goal)
        return ShapeReport(ik=ik_result, phases=phases, kappa_target=target,
                           kappa_physical=self.plant.kappa_per_m.copy(),
                           position_error_m=dp, orientation_error_rad=dw,
                           energy_j=float(self.plant.energy_j), sim_time_s=self.chain.now_s,
                           faults=self.fault_list())

    def heaters_off(self, within_s: float = 5.0) -> bool:
        """True when every node's PWM duty is 0, waiting up to ``within_s`` of simulated
        time for the hold broadcast (or the nodes' own fault handling) to reach them."""
        deadline = self.chain.now_s + within_s
        while not np.all(self.chain.duties() == 0.0):
            if self.chain.now_s >= deadline:
                return False
            self.chain.run(0.05)
        return True


def upload_and_verify(cal: calib.Calibration, seed: int = 0) -> dict[str, int]:
    """Upload a calibration to a fresh simulated chain and read every table back."""
    sim = BeamSim(cal.n, seed=seed)
    sim.enumerate()
    out = sim.upload(cal)
    mismatched = 0
    for i in range(cal.n):
        for direction, _, table_index in DIRECTIONS:
            back = sim.chain.read_calibration(i, table_index)
            sent = cal.table(i, direction)
            if len(back) != len(sent) or any(
                    abs(a[0] - b[0]) > 1 / 256 + 1e-9 or abs(a[1] - b[1]) > 2e-3
                    for a, b in zip(back, sent, strict=False)):
                mismatched += 1
    out["mismatched"] = mismatched
    return out


def stderr_progress(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def wall_clock() -> float:
    return time.perf_counter()
