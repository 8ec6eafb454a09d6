"""End to end on the simulated beam: firmware chain + physical plant + tendons.

:class:`BeamSim` couples three simulations that each stand in for a piece of hardware:

* the N C nodes on their links (:class:`robomat.sim.chain.Chain`: UART chain or CAN bus),
* the physical beam (:class:`robomat.sim.plant.BeamPlant`: heat, modulus, curvature, the NTC
  divider seen by each node's ADC),
* the two tendons on simulated RX-64 servos (:func:`robomat.sim.tendon.simulated_pair`), driven
  through the same :class:`~robomat.hardware.tendon.TendonController` interface as real servos.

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
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import facts
from ..errors import InputError, LinkError, NodeFault, RobomatError
from ..hardware import calibration as calib
from ..hardware import calibstore
from ..hardware.beam import NEIGHBOUR_RESET, Beam, NodeRefused
from ..reference import kinematics as kin
from . import calibration as sim_calib
from .chain import (
    HOST,
    NODE_FAULTS,
    Chain,
    ChainFault,
    SolveResult,
    solve,
)
from .plant import BeamPlant, weight_tension_n
from .tendon import simulated_pair

DIRECTIONS = (("positive", 1, 0), ("negative", -1, 1))   # (phase, sign, table index)
CALIB_DIRECTIONS = {index: name for name, _, index in DIRECTIONS}
#: FAULT_REPORT codes, keyed on the heater's and the node's enums (shared/facts.json).
FAULT_NAMES = {facts.HeaterFault.MAXTEMP: "over-temperature (MAXTEMP)",
               facts.HeaterFault.SENSOR_OPEN: "thermistor open",
               facts.HeaterFault.SENSOR_SHORT: "thermistor shorted",
               facts.HeaterFault.SENSOR_STALE: "stale temperature reading",
               facts.HeaterFault.WATCH: "no temperature rise after a setpoint",
               facts.HeaterFault.RUNAWAY: "thermal runaway",
               facts.HeaterFault.DEADLINE: "heater refresh deadline missed",
               facts.NodeFault.NEIGHBOUR_LOST: "neighbour stopped answering",
               facts.NodeFault.NEIGHBOUR_RESET: "neighbour reset",
               facts.HeaterFault.HEATER_POWER: "heater power implausible for the reading "
                                               "(sensor detached?)",
               facts.HeaterFault.SENSOR_STUCK: "thermistor reading stuck while heating"}


def describe_fault(fields: dict[str, Any], during: str = "") -> str:
    """One line for a FAULT_REPORT: which node, what, who noticed and when (``during``)."""
    code = int(fields.get("code", 0))
    what = FAULT_NAMES.get(code, f"fault code {code}")
    node = fields.get("node")
    when = f" during {during}" if during else ""
    if code in (facts.NodeFault.NEIGHBOUR_LOST, facts.NodeFault.NEIGHBOUR_RESET):
        return (f"{node_name(int(fields.get('value', 0)))} {what.replace('neighbour ', '')} "
                f"(noticed by {node_name(int(node or 0))}{when})")
    return f"node {node}: {what} (value {fields.get('value')}){when}"


def node_name(index: int) -> str:
    return "a node not yet numbered" if index == 0xFFFF else f"node {index}"


def link_loss(totals: dict[str, int]) -> float:
    """The fraction of frames the receivers measured as corrupt (drops they cannot see)."""
    bad = (totals.get("crc_errors", 0) + totals.get("length_errors", 0)
           + totals.get("sync_errors", 0) + totals.get("header_errors", 0))
    return bad / max(1, bad + totals.get("rx_frames", 0))


#: Measured corruption above which a lost neighbour may be the links' doing, not the
#: node's: at 5 % a 10-node run still converges every time (bench sim's loss sweep).
LOSSY_LINKS = 0.05


def describe_links(totals: dict[str, int], injected: dict[str, int]) -> str:
    """The links' measured loss and retransmission counters, for a run that failed."""
    bad = (totals.get("crc_errors", 0) + totals.get("length_errors", 0)
           + totals.get("sync_errors", 0) + totals.get("header_errors", 0))
    good = totals.get("rx_frames", 0)
    loss = link_loss(totals)
    inj = ", ".join(f"{k} {v}" for k, v in injected.items() if v)
    return (f"links: {good} frames received, {bad} corrupt ({loss:.1%}), "
            f"{totals.get('retransmits', 0)} retransmitted, {totals.get('timeouts', 0)} "
            f"timeouts, {totals.get('naks_sent', 0)} NAKs"
            + (f"; injected: {inj}" if inj else ""))


#: Attempts at one calibration table (see BeamSim._upload_table).
UPLOAD_TRIES = 3
#: The node's answer to an incomplete upload (read from rm_err.h, not typed again).
RM_ERR_INVAL = int(facts.Err.INVAL)
RM_ERR_UNSUPPORTED = int(facts.Err.UNSUPPORTED)


class RunFailure(NodeFault):
    """A step of the run failed; the message already names the node, who noticed, and
    the step (or, where no node was at fault, what was awaited and the links' counters)."""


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
                 chain_kwargs: dict[str, Any] | None = None,
                 on_step: Callable[[str], None] | None = None) -> None:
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
        self.tendons = simulated_pair(advance=self.advance, spool_radius_m=0.03,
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
        # (journal length when it began, step name): which step a fault report arrived in
        self._steps: list[tuple[int, str]] = [(0, "start-up")]
        self.on_step = on_step  # called as each step begins (fault drills hook in here)

    @property
    def beam(self) -> Beam:
        """The host's client on the chain's base node (the one request path)."""
        if self.chain.beam is None:
            raise InputError("this chain's host end belongs to an outside program (raw)")
        return self.chain.beam

    @property
    def journal(self) -> list[Any]:
        """Every message the host received, in order (empty while an outside program
        owns the host end)."""
        beam = self.chain.beam
        return [] if beam is None or beam.journal is None else beam.journal

    # ------------------------------------------------------------------ naming failures
    @contextmanager
    def during(self, step: str) -> Iterator[None]:
        """Run one step of the run; any failure in it becomes a :class:`NodeFault` whose
        one line names the node and who noticed it, from the reports the host received,
        or else what was awaited and the links' counters."""
        self._steps.append((len(self.journal), step))
        try:
            if self.on_step is not None:
                self.on_step(step)
            yield
        except RunFailure:
            raise
        except ChainFault as exc:
            self._hold()
            by = "the host" if exc.noticed_by == HOST else node_name(exc.noticed_by)
            what = "reset" if exc.code == NEIGHBOUR_RESET else "stopped answering"
            at = step if exc.report_index is None else self._step_at(exc.report_index)
            raise RunFailure(self._with_links(
                f"{node_name(exc.who)} {what} (noticed by {by} during {at})")) from exc
        except RobomatError as exc:
            self._hold()
            raise RunFailure(self.failure_line(f"{exc} during {step}")) from exc

    def _hold(self) -> None:
        """Ask every node still reachable to stop heating (a failed run ends cold)."""
        try:
            self.beam.shape_phase("hold")
        except RobomatError:
            pass  # the host link itself is gone: the nodes' own liveness turns them off

    def failure_line(self, otherwise: str) -> str:
        """The nodes the reports name, or else ``otherwise`` and the links' counters."""
        named = self.named_faults()
        if named:
            return self._with_links("; ".join(named))
        return f"{otherwise}; " + describe_links(self.chain.link_totals(),
                                                 self.chain.injected_totals())

    def _with_links(self, line: str) -> str:
        """A lost node over links that lose many frames may be the links' doing: then
        the line says so and gives their counters."""
        totals = self.chain.link_totals()
        if link_loss(totals) < LOSSY_LINKS:
            return line
        return (f"{line}; but the links corrupted {link_loss(totals):.0%} of the frames "
                f"they carried, which may be the cause: "
                + describe_links(totals, self.chain.injected_totals()))

    def _step_at(self, inbox_index: int) -> str:
        step = self._steps[0][1]
        for start, name in self._steps:
            if start <= inbox_index:
                step = name
        return step

    def named_faults(self) -> list[str]:
        """One phrase per fault so far, with the step it was noticed in; a node that both
        its neighbours report is named once, with both of them."""
        groups: dict[tuple[Any, ...], list[int]] = {}
        for k, m in enumerate(self.journal):
            if m.name != "FAULT_REPORT":
                continue
            f = dict(m.fields)
            step = self._step_at(k)
            if int(f["code"]) in NODE_FAULTS:
                groups.setdefault((int(f["value"]), int(f["code"]), step), []).append(
                    int(f["node"]))
            else:
                groups.setdefault((describe_fault(f, step),), [])
        out = []
        for key, reporters in groups.items():
            if len(key) == 1:
                out.append(key[0])
                continue
            who, code, step = key
            what = "reset" if code == NEIGHBOUR_RESET else "stopped answering"
            by = " and ".join(node_name(r) for r in dict.fromkeys(reporters))
            out.append(f"{node_name(who)} {what} (noticed by {by} during {step})")
        return out

    # ------------------------------------------------------------------ coupling
    def _say(self, text: str) -> None:
        if self.progress is not None:
            self.progress(f"[{self.chain.now_s:8.1f} s sim] {text}")

    def _on_tick(self, chain: Chain) -> None:
        if chain.now_us < self._next_couple_us:
            return
        self._next_couple_us += self._couple_us
        chain.on_tick_wake_us = self._next_couple_us  # the ticks between need no Python
        dt = self.options.couple_s
        # Each servo's step and then its poll, as step() of both then read() of both (the
        # two models are independent); tests/test_tendon.py checks the fast path's numbers.
        pos = max(0.0, self.tendons.positive.step_tension_n(dt))  # type: ignore[attr-defined]
        neg = max(0.0, self.tendons.negative.step_tension_n(dt))  # type: ignore[attr-defined]
        self._tensions = (pos, neg)
        # One C call reads the boards' duties, steps the plant and writes the ADC codes;
        # where it does not apply (the image chain's chips, injected sensor failures) the
        # same step through duties() and set_adc_all().
        boards = chain.board_io()
        if boards is None or not self.plant.couple(dt, boards, pos, neg):
            self.plant.step(dt, chain.duties(), pos, neg)
            chain.set_adc_all(self.plant.adc_counts())
        if self.plant.time_s >= self._next_sample_s:
            self._next_sample_s += 5.0
            self.history_t_s.append(self.plant.time_s)
            self.history_temp_c.append(self.plant.temperatures_c.copy())
            self.history_tension_n.append(self._tensions)

    def advance(self, dt_s: float) -> None:
        """Run everything for dt_s of simulated time (tendon pulls wait through this)."""
        self.chain.run(dt_s)

    # ------------------------------------------------------------------ steps
    def enumerate(self) -> int:
        """Number the chain and confirm the count with a second pass: each pass counts
        to the first node whose tip port is known down, so two passes that agree (and
        agree with the beam) are a count no late frame made up."""
        with self.during("enumeration"):
            first = self.beam.enumerate()
            second = self.beam.enumerate()
            if first != second or second != self.n:
                raise RunFailure(self.failure_line(
                    f"enumeration counted {first} then {second} nodes, expected {self.n}: "
                    f"the count is not confirmed"))
        self._say(f"enumerated {second} nodes (confirmed by a second pass)")
        return second

    def configure_ik(self, window: int = 3, **options: Any) -> None:
        """Broadcast the IK's configuration (the element length, the window, IKOptions
        fields) and wait until every node has it: set-up, as in the lab, so that a solve
        after it (with the same configuration) starts with its goal."""
        with self.during("the IK configuration"):
            self.beam.configure_ik(self.length_m, window, sync=True, **options)

    def calibrate(self) -> calib.Calibration:
        """Calibrate a twin of the plant (same seed: the same build), as done in the lab
        before the run; the beam itself stays straight and cold."""
        self._say("calibrating a twin of the beam (Figure 11 procedure, 500 g load)")
        return sim_calib.calibrate(BeamPlant(self.n, seed=self.seed),
                                   sim_calib.CalibrationOptions(load_kg=self.options.load_kg))

    def upload(self, cal: calib.Calibration, store: bool = True) -> dict[str, int]:
        """Upload every table; with ``store`` each node whose two tables were accepted
        then persists them in its flash with the calibration's id and date (a node
        without a store, RM_ERR_UNSUPPORTED, keeps them in RAM only and is counted)."""
        if cal.n != self.n:
            raise InputError(f"calibration has {cal.n} elements, the beam has {self.n}")
        accepted = rejected = stored = 0
        self.upload_retries = 0
        table_id, date = calibstore.table_id(cal), calibstore.calibration_date(cal)
        with self.during("the calibration upload"):
            for i in range(self.n):
                ok = 0
                for direction, _, table_index in DIRECTIONS:
                    if self._upload_table(i, table_index, cal.table(i, direction)) == 0:
                        accepted += 1
                        ok += 1
                    else:
                        rejected += 1
                if store and ok == len(DIRECTIONS):
                    stored += self._store(i, table_id, date)
        self._say(f"uploaded calibration tables: {accepted} accepted, {rejected} rejected"
                  + (f"; {stored} of {self.n} nodes stored them (id {table_id:08x})"
                     if store else ""))
        return {"nodes": self.n, "accepted": accepted, "rejected": rejected,
                "stored": stored}

    def _store(self, i: int, table_id: int, date: int) -> int:
        """CALIB_STORE on node i: 1 if stored, 0 if it has no store (RM_ERR_UNSUPPORTED);
        retried like a table when the answer is lost."""
        for attempt in range(UPLOAD_TRIES):
            try:
                self.beam.calib_store(i, table_id, date)
                return 1
            except ChainFault:
                raise
            except NodeRefused as exc:
                if exc.code == RM_ERR_UNSUPPORTED:
                    return 0
                raise
            except LinkError:
                if attempt == UPLOAD_TRIES - 1:
                    raise
                self.upload_retries += 1
        return 0  # not reached: the last attempt returns or raises

    def stored_calibration(self) -> calib.Calibration | None:
        """The tables every node holds in its flash (and loaded at boot), or None unless
        every node holds a valid record."""
        with self.during("reading the stored calibration"):
            infos = [self.beam.calib_info(i) for i in range(self.n)]
            if not all(info.valid and info.positive and info.negative for info in infos):
                return None
            tables = {name: [self.beam.calib_download(i, name, stored=True)
                             for i in range(self.n)] for name, _, _ in DIRECTIONS}
        ids = sorted({f"{info.id:08x}" for info in infos})
        self._say(f"every node holds a stored calibration (id {', '.join(ids)}): using it")
        return calib.Calibration(tables["positive"], tables["negative"],
                                 {"stored": [info.to_dict() for info in infos]})

    def _upload_table(self, i: int, table_index: int, points: Any) -> int:
        """One table, end to end: a node whose send queue is full drops a payload it cannot
        forward (counted in its stats), so an upload whose COMMIT never answers, or answers
        'incomplete', is sent again whole (CALIB_BEGIN starts it afresh) up to
        UPLOAD_TRIES times. A lost node ends the wait at once (ChainFault) instead."""
        for attempt in range(UPLOAD_TRIES):
            try:
                self.beam.calib_upload(i, CALIB_DIRECTIONS[table_index], points)
                code = 0
            except ChainFault:
                raise
            except NodeRefused as exc:
                code = exc.code
            except LinkError:
                if attempt == UPLOAD_TRIES - 1:
                    raise
                self.upload_retries += 1
                continue
            if code != RM_ERR_INVAL or attempt == UPLOAD_TRIES - 1:
                return code
            self.upload_retries += 1
        return RM_ERR_INVAL  # not reached: the last attempt returns or raises

    def solve(self, goal: np.ndarray, planar: bool = True, **options: Any) -> SolveResult:
        """IK on the MCUs; planar (the tabletop beam) unless asked otherwise."""
        self._say("goal sent; solving the IK on the simulated MCUs")
        with self.during("the IK"):
            result = solve(self.chain, goal, self.length_m, planar=planar, **options)
            if result.fault is not None:
                raise result.fault
            if result.status == "aborted":
                raise RunFailure(self.failure_line(f"IK aborted: {result.reason}"))
        self._say(f"IK {result.status} after {result.sweeps} sweeps "
                  f"({result.sim_time_s:.2f} s sim, {result.wall_time_s:.2f} s wall)")
        return result

    def _summary(self) -> dict[str, Any]:
        return self.beam.status_summary()

    def check_faults(self, what: str) -> None:
        """Raise NodeFault naming every node a FAULT_REPORT has named so far, or node 0
        if the host has not heard from it for the nodes' silence."""
        self.beam.check_silence(what)
        if self.fault_list():
            self._hold()
            raise RunFailure("; ".join(self.named_faults()))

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
        return [dict(m.fields) for m in self.journal if m.name == "FAULT_REPORT"]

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
            with self.during(f"heating ({phase})"):
                state = self.tendons.pull(sign, load_n, timeout_s=30.0)
                report.tension_n = state.tension_n
                self.beam.shape_phase(phase)
                # "heating" counts nodes with a temperature target, "reached" those of
                # them at it: a target below room temperature heats nothing and counts in
                # neither.
                heated = self._wait_phase(lambda s: s["reached"] == s["heating"],
                                          opts.phase_timeout_s, f"heating ({phase})")
            if heated:
                report.heated_s = self.chain.now_s
                self._say(f"{phase}: all {report.elements} at their setpoints; holding "
                          f"{opts.hold_s:.0f} s")
                with self.during(f"the hold ({phase})"):
                    self.advance(opts.hold_s)
                    self.check_faults(f"the hold ({phase})")
            with self.during(f"cooling ({phase})"):
                self.beam.shape_phase("hold")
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


def upload_and_verify(cal: calib.Calibration, seed: int = 0,
                      flash_dir: Path | None = None) -> dict[str, int]:
    """Upload a calibration to a fresh simulated chain, store it in every node's flash,
    power the whole beam off and on (every node restarts and loads its record) and read
    every active table back; ``flash_dir`` keeps the nodes' flash (robomat sim
    --flash-dir)."""
    from . import flashdir

    sim = BeamSim(cal.n, seed=seed)
    sim.enumerate()
    out = sim.upload(cal)
    for i in range(cal.n):
        sim.chain.reset(i)
    sim.chain.run(0.1)
    sim.enumerate()
    mismatched = 0
    for i in range(cal.n):
        for direction, _, table_index in DIRECTIONS:
            back = sim.beam.calib_download(i, CALIB_DIRECTIONS[table_index])
            sent = cal.table(i, direction)
            if len(back) != len(sent) or any(
                    abs(a[0] - b[0]) > 1 / 256 + 1e-9 or abs(a[1] - b[1]) > 2e-3
                    for a, b in zip(back, sent, strict=False)):
                mismatched += 1
    out["mismatched"] = mismatched
    if flash_dir is not None:
        flashdir.save(sim.chain, flash_dir)
    return out


def stderr_progress(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def wall_clock() -> float:
    return time.perf_counter()
