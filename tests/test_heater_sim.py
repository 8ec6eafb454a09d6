"""The plausibility faults through the simulator: the plant's sensor failures on a 3-node
beam (robomat.sim.shape.BeamSim: the node firmware, its links, the plant), caught within
their documented times (docs/heater.md) and latched until the host clears them."""

from __future__ import annotations

from typing import Any

from test_heater_plausibility import POWER_US, STUCK_US, implausible

from robomat.firmware.thermal import HeaterFault
from robomat.sim.shape import BeamSim

NODE = 1  # the middle element: two neighbours, as in a beam
HALF_S_US = 500_000


class Recorder:
    """Watches node NODE's heater after every control update (the firmware's own state)."""

    def __init__(self, sim: BeamSim) -> None:
        self.sim = sim
        self.updates: list[dict[str, Any]] = []
        self.duty_after_fault: list[float] = []
        self._last_update = -1
        self._next_us = 0
        self._inner = sim.chain.on_tick
        sim.chain.on_tick = self

    def __call__(self, chain: Any) -> None:
        self._inner(chain)
        if chain.now_us < self._next_us:  # look at 10 Hz: every update (2 Hz) is seen
            return
        self._next_us = chain.now_us + 100_000
        h = chain.nodes[NODE].heater
        if h.fault:
            self.duty_after_fault.append(float(chain.duties()[NODE]))
        if h.last_update_us == self._last_update:
            return
        self._last_update = h.last_update_us
        self.updates.append({
            "t_us": int(h.last_update_us), "fault": int(h.fault), "code": int(h.adc_counts),
            "duty_q15": int(h.duty_q15), "true_c": float(self.sim.plant.temperatures_c[NODE]),
            "in_band": h.target_c_q8 > 0 and h.temp_c_q8 >= h.target_c_q8 - h.cfg.hysteresis_c_q8,
            "implausible": implausible(int(h.duty_avg_q23), int(h.temp_c_q8),
                                       int(h.temp_avg_c_q16), h.cfg)})

    def fault_update(self) -> dict[str, Any]:
        return next(u for u in self.updates if u["fault"])


def beam_holding(setpoint_c: float, seconds: float) -> tuple[BeamSim, Recorder]:
    sim = BeamSim(3, seed=1)
    assert sim.enumerate() == 3
    rec = Recorder(sim)
    sim.beam.set_setpoint(NODE, "temp", setpoint_c)
    sim.beam.shape_phase("direct")
    sim.advance(seconds)
    return sim, rec


def run_until_fault(sim: BeamSim, rec: Recorder, limit_s: float) -> dict[str, Any]:
    step_s = 5.0
    for _ in range(int(limit_s / step_s)):
        sim.advance(step_s)
        if any(u["fault"] for u in rec.updates[-20:]):
            return rec.fault_update()
    raise AssertionError(f"no fault within {limit_s} s")


def assert_latched_until_cleared(sim: BeamSim, rec: Recorder, code: int) -> None:
    reports = [m for m in sim.fault_list() if m["node"] == NODE]
    assert [m["code"] for m in reports] == [code]  # reported once
    sim.advance(120.0)  # two minutes later: still latched, the heater still off
    assert rec.duty_after_fault and max(rec.duty_after_fault) == 0.0
    assert sim.beam.telemetry([NODE])[NODE].faults & (1 << code)
    sim.beam.clear_fault(NODE)  # RM_OK (no NodeRefused): nothing observable persists
    assert sim.chain.nodes[NODE].heater.fault == 0


def test_contact_loss_is_caught_by_the_power_check() -> None:
    # 45 C held, then the thermistor's coupling ramps 1 -> 0 over 10 min. The PID keeps
    # the reading at 45 C and heats ever harder: without the check (a run before it
    # existed) the watch caught it once the reading had fallen 5 C below, 480 s, 60 C true.
    sim, rec = beam_holding(45.0, 300.0)
    assert rec.updates[-1]["in_band"] and not rec.updates[-1]["implausible"]
    start_s = sim.plant.time_s
    sim.plant.lose_contact(NODE, start_s=start_s, ramp_s=600.0)
    fault = run_until_fault(sim, rec, 400.0)
    assert fault["fault"] == HeaterFault.HEATER_POWER
    # documented time: power_us after the last update at which the power was plausible
    before = [u for u in rec.updates if u["t_us"] < fault["t_us"]]
    last_plausible = max(u["t_us"] for u in before if not (u["in_band"] and u["implausible"]))
    assert POWER_US <= fault["t_us"] - last_plausible <= POWER_US + HALF_S_US
    # measured: 152 s after the ramp began, at 50.8 C true
    assert fault["t_us"] / 1e6 - start_s < 240.0
    assert fault["true_c"] < 53.0
    assert_latched_until_cleared(sim, rec, HeaterFault.HEATER_POWER)


def test_frozen_adc_is_caught_by_the_stuck_check() -> None:
    # frozen during the heat-up (1 W): SENSOR_STUCK 30 s after the code last changed
    sim, rec = beam_holding(45.0, 60.0)
    assert rec.updates[-1]["duty_q15"] >= sim.chain.nodes[NODE].heater.cfg.stuck_duty_q15
    at_s = sim.plant.time_s
    sim.plant.freeze_adc(NODE, at_s=at_s)
    fault = run_until_fault(sim, rec, 60.0)
    assert fault["fault"] == HeaterFault.SENSOR_STUCK
    codes = [u for u in rec.updates if u["t_us"] < fault["t_us"]]
    last_change = max(b["t_us"] for a, b in zip(codes, codes[1:], strict=False)
                      if b["code"] != a["code"])
    assert STUCK_US <= fault["t_us"] - last_change <= STUCK_US + HALF_S_US
    assert fault["t_us"] / 1e6 - at_s <= STUCK_US / 1e6 + 0.5 + sim.options.couple_s
    assert fault["true_c"] < 40.0  # 1 W for 30 s more: a few kelvin
    assert_latched_until_cleared(sim, rec, HeaterFault.SENSOR_STUCK)


def test_above_51_c_the_power_check_cannot_see_it_and_the_watch_does() -> None:
    # (documented limit: above ambient_est + r_th * 1 W / margin = 51.3 C the model allows
    # the whole 1 W; the cap then bounds the element, and the reading falls out of band)
    sim, rec = beam_holding(55.0, 300.0)
    sim.plant.lose_contact(NODE, start_s=sim.plant.time_s, ramp_s=600.0)
    fault = run_until_fault(sim, rec, 900.0)
    assert fault["fault"] == HeaterFault.WATCH
    assert max(u["true_c"] for u in rec.updates) < 22.0 + 41.7 + 0.5  # 1 W, cold neighbours
