"""Tendon controllers: the simulated backend in-process, and the RX-64 one over the pty."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robomat.errors import InputError
from robomat.hardware.dynamixel import Rx64, Rx64Bus
from robomat.hardware.tendon import (
    DynamixelTendon,
    TendonConfig,
    TendonError,
    TendonPair,
    TendonTimeout,
)
from robomat.sim.servo import Rx64Model, SimulatedBus, TendonSpring
from robomat.sim.tendon import SimulatedTendon, simulated_pair, tendon_spring


def test_load_tension_conversion_uses_spool_and_stall_torque() -> None:
    c = TendonConfig(1, spool_radius_m=0.02, stall_torque_nm=5.3)
    assert c.load_to_tension_n(1023) == pytest.approx(265.0)     # 5.3 N*m / 0.02 m
    assert c.tension_to_load_raw(100.0) == pytest.approx(386.04, abs=0.01)
    assert c.max_tension_n == pytest.approx(700 / 1023 * 265.0)
    with pytest.raises(InputError, match="pull_sign 0"):
        TendonConfig(1, pull_sign=0)
    with pytest.raises(InputError, match="max load 2000"):
        TendonConfig(1, max_load_raw=2000)


def test_physical_stiffness_gives_the_wound_length() -> None:
    c = TendonConfig(1)
    assert c.length_per_tick_m == pytest.approx(5.118e-5, rel=1e-3)   # 10 mm spool
    stiffness_n_per_m = 5000.0
    t = SimulatedTendon(c, tendon_spring(c, stiffness_n_per_m))
    state = t.pull_to_tension(50.0)
    wound_m = c.wound_length_m(state.position_ticks)
    assert wound_m == pytest.approx(0.010, abs=0.0016)                 # 50 N / 5000 N/m
    assert abs(wound_m - state.tension_n / stiffness_n_per_m) <= 1.5 * c.length_per_tick_m


def test_pull_to_load_holds_the_target_on_the_spring() -> None:
    t = SimulatedTendon(TendonConfig(1), TendonSpring(512, 4.0))
    state = t.pull_to_load(300)
    assert state.load_raw == 300                # 75 ticks of stretch at 4 per tick
    assert state.position_ticks == 587
    assert state.torque_enabled and not state.moving
    assert t.model.reg(Rx64.GOAL_POSITION, 2) == 587   # holding where it stopped
    assert t.model.reg(Rx64.TORQUE_LIMIT, 2) == 300     # the hold cannot over-tension
    t.step(1.0)
    assert t.read().load_raw == 300


def test_pull_to_tension_lowers_a_tighter_tendon() -> None:
    t = SimulatedTendon(TendonConfig(1), TendonSpring(512, 4.0))
    t.pull_to_load(400)
    state = t.pull_to_tension(50.0)             # 50 N -> 96.5 raw on a 10 mm spool
    assert abs(state.load_raw - 96.5) <= t.config.tolerance_raw
    assert state.tension_n == pytest.approx(50.0, abs=8.0)
    assert state.position_ticks < 600           # the tendon backdrove the spool


def test_negative_pull_sign_winds_toward_lower_positions() -> None:
    c = TendonConfig(2, pull_sign=-1, slack_position_ticks=600)
    t = SimulatedTendon(c, TendonSpring(600, 2.0, pull_sign=-1))
    state = t.pull_to_load(200)
    assert state.position_ticks == 500 and state.load_raw == 200
    assert t.model.load_raw() == -200           # CW load on the servo itself


def test_pull_to_position_and_release() -> None:
    t = SimulatedTendon(TendonConfig(1), TendonSpring(512, 4.0))
    state = t.pull_to_position(560)
    assert state.position_ticks == 560 and state.load_raw == 192
    released = t.release()
    assert not released.torque_enabled
    t.step(0.5)
    slack = t.read()
    assert slack.position_ticks == 512 and slack.load_raw == 0


def test_slack_tendon_reaches_the_pull_limit() -> None:
    c = TendonConfig(1, pull_limit_ticks=700, speed_raw=1000)
    t = SimulatedTendon(c, TendonSpring(512, 0.1))     # nearly no tendon at all
    with pytest.raises(TendonError, match="pull limit 700 ticks at load 19"):
        t.pull_to_load(300)


def test_pull_that_cannot_finish_in_time_times_out_holding() -> None:
    c = TendonConfig(1, speed_raw=5)                    # 0.555 rpm: very slow
    t = SimulatedTendon(c, TendonSpring(512, 4.0))
    with pytest.raises(TendonTimeout, match="not reached in 0.5 s"):
        t.pull_to_load(600, timeout_s=0.5)
    assert t.time_s == pytest.approx(0.5, abs=0.02)
    assert t.read().torque_enabled


def test_position_pull_stalls_at_the_max_load() -> None:
    c = TendonConfig(1, max_load_raw=200)
    t = SimulatedTendon(c, TendonSpring(512, 4.0))
    with pytest.raises(TendonError, match="stalled at 562 ticks"):
        t.pull_to_position(700)


def test_bad_targets_are_refused() -> None:
    t = SimulatedTendon(TendonConfig(1))
    with pytest.raises(InputError, match="load 800"):
        t.pull_to_load(800)
    with pytest.raises(InputError, match="tension -1"):
        t.pull_to_tension(-1.0)
    with pytest.raises(InputError, match="position 1024"):
        t.pull_to_position(1024)


def test_advance_hook_is_the_world_clock() -> None:
    calls: list[float] = []
    tendons: list[SimulatedTendon] = []

    def world_step(dt_s: float) -> None:
        calls.append(dt_s)
        for tendon in tendons:
            tendon.step(dt_s)
    pair = simulated_pair(advance=world_step)
    tendons += [pair.positive, pair.negative]           # type: ignore[list-item]
    pair.negative.pull_to_load(100)
    state = pair.pull(+1, 40.0)                         # releases the negative tendon
    assert abs(state.tension_n - 40.0) <= 8.0
    assert not pair.negative.read().torque_enabled
    assert calls and all(dt == pair.positive.config.poll_s for dt in calls)

    frozen = SimulatedTendon(TendonConfig(1), advance=lambda dt: None)
    with pytest.raises(TendonError, match="did not step"):
        frozen.pull_to_load(100)


@settings(max_examples=40, deadline=None)
@given(stiffness=st.floats(1.0, 10.0), target=st.integers(20, 600),
       speed=st.integers(50, 1023))
def test_pull_to_load_lands_in_the_tolerance_or_says_why(stiffness: float, target: int,
                                                     speed: int) -> None:
    c = TendonConfig(1, speed_raw=speed)
    t = SimulatedTendon(c, TendonSpring(512, stiffness))
    reachable_raw = stiffness * (1023 - 512)      # the load at the end of travel
    if target > reachable_raw + c.tolerance_raw:
        with pytest.raises(TendonError, match="pull limit 1023 ticks"):
            t.pull_to_load(target, timeout_s=20.0)
        return
    state = t.pull_to_load(target, timeout_s=20.0)
    assert abs(state.load_raw - target) <= c.tolerance_raw
    assert abs(t.model.spring.load_raw(t.model.position_ticks) - target) <= c.tolerance_raw


def test_dynamixel_tendon_matches_the_simulated_one() -> None:
    servos = [Rx64Model(1, spring=TendonSpring(512, 4.0)), Rx64Model(2, spring=TendonSpring(512,
                                                                                            4.0))]
    with SimulatedBus(servos, speed=10.0) as sim, \
            Rx64Bus(sim.port, timeout_s=0.2) as bus:
        pair = TendonPair.on_bus(bus, 1, 2, poll_s=0.002)
        state = pair.pull(+1, 60.0)
        assert abs(state.load_raw - 60.0 / 265.0 * 0.5 * 1023) <= 15   # 60 N on 10 mm
        reference = SimulatedTendon(TendonConfig(1), TendonSpring(512, 4.0)).pull_to_tension(
            60.0)
        assert abs(state.position_ticks - reference.position_ticks) <= 4
        assert sim.servo(1).reg(Rx64.TORQUE_ENABLE) == 1
        pair.release_all()
        assert sim.servo(1).reg(Rx64.TORQUE_ENABLE) == 0
        held = DynamixelTendon(bus, TendonConfig(2, poll_s=0.002)).pull_to_position(540)
        assert held.position_ticks == 540 and held.load_raw == 112


@pytest.mark.parametrize("pull_sign", [1, -1])
def test_fast_poll_equals_the_register_read(pull_sign: int) -> None:
    # SimulatedTendon's per-coupling poll (Rx64Model.present, tension_n) skips the control
    # table's bytes; through a pull, a hold, a release and an overload it must give what a
    # READ_DATA of the present registers decodes to.
    c = TendonConfig(1, spool_radius_m=0.03, pull_sign=pull_sign)
    t = SimulatedTendon(c, tendon_spring(c, 3000.0))
    seen = []

    def poll() -> None:
        fast, slow = t.model.present(), t.read_registers()
        assert fast == slow
        assert t.tension_n() == t.read().tension_n
        seen.append(slow)

    t._start(400, c.pull_end_ticks)
    for _ in range(40):
        t.step(0.01)
        poll()
    t.hold()
    t.step(0.01)
    poll()
    t.release()
    for _ in range(40):
        t.step(0.01)
        poll()
    t.model.voltage_v = 30.0  # the voltage alarm in the condition bits
    t.step(0.01)
    poll()
    speeds = {s[1] for s in seen}
    loads = {s[2] for s in seen}
    assert min(speeds) < 0 < max(speeds)           # wound and unwound
    assert any(abs(v) > 20 for v in loads)         # the tendon's load, beyond friction
    assert {s[3] for s in seen} == {True, False}   # moving and settled
    assert seen[-1][5] != 0                        # the alarm reaches the fast path too


def test_step_tension_equals_step_then_read() -> None:
    # BeamSim's coupling uses step_tension_n; a twin stepped and read the ordinary way
    # must carry the same tension, bit for bit, through a pull and a release.
    c = TendonConfig(2, spool_radius_m=0.03, pull_sign=-1)
    fast, slow = (SimulatedTendon(c, tendon_spring(c, 3000.0)) for _ in range(2))
    for t in (fast, slow):
        t._start(300, c.pull_end_ticks)
    tensions = []
    for k in range(80):
        if k == 50:
            fast.release()
            slow.release()
        slow.step(0.01)
        tensions.append(fast.step_tension_n(0.01))
        assert tensions[-1] == slow.read().tension_n
        assert fast.time_s == slow.time_s
    assert max(tensions) > 5.0 and tensions[-1] < max(tensions)
    assert fast.step_tension_n(0.0) == slow.read().tension_n   # no step: a plain poll


def test_a_step_at_rest_returns_the_last_present_values_exactly() -> None:
    # Rx64Model.step skips its arithmetic when the inputs are those of the last step,
    # which changed nothing; a twin that always computes must see the same servo, number
    # for number, through moves, rests, register writes, a new spring, an alarm and a new dt.
    def make() -> Rx64Model:
        return Rx64Model(1, position_ticks=512.0, spring=TendonSpring(512.0, 6.0, 1))

    fast, slow = make(), make()
    computed = []
    real_step = fast._step

    def counting(dt_s: float) -> tuple[int, int, int, int]:
        computed.append(dt_s)
        return real_step(dt_s)

    fast._step = counting  # type: ignore[method-assign]
    script = {0: (Rx64.TORQUE_ENABLE, b"\x01"), 40: (Rx64.GOAL_POSITION, bytes([0x60, 2])),
              160: (Rx64.TORQUE_LIMIT, bytes([200, 0])), 260: (Rx64.GOAL_POSITION, b"\x00\x02"),
              330: (Rx64.MOVING_SPEED, bytes([50, 0]))}
    seen = []
    for k in range(420):
        if k in script:
            for m in (fast, slow):
                assert m.write(*script[k]) == 0
        if k == 200:
            for m in (fast, slow):
                m.spring = TendonSpring(512.0, 9.0, 1)   # the elements stiffened
        if k == 300:
            for m in (fast, slow):
                m.temperature_c = 90                     # overheating: the alarm shuts down
        dt = 0.05 if 350 <= k < 380 else 0.1
        slow._rest = None                                 # the twin always computes
        got, want = fast.step(dt), slow.step(dt)
        assert got == want, k
        assert (fast.position_ticks, fast.speed_ticks_s, fast.stalled, fast._overload,
                bytes(fast.table)) == (slow.position_ticks, slow.speed_ticks_s, slow.stalled,
                                       slow._overload, bytes(slow.table)), k
        assert fast.present() == slow.present()
        seen.append(got)
    assert len({s[0] for s in seen}) >= 4          # it moved, to several positions
    # and rested: of 420 steps only those that saw a change (9 of them) and the ones that
    # found the servo at rest after it were computed
    assert 18 <= len(computed) <= 40
    assert slow.table[Rx64.TORQUE_ENABLE] == 0     # the alarm ran its course on both
