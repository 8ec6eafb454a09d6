"""The element firmware (firmware/core/rm_node.c) through the simulated UART chain:
enumeration, routing, version, setpoints and shape phases, calibration upload, heater
faults. The chain harness itself (robomat.sim) is exercised further in test_chain.py."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from robomat import _native
from robomat.firmware import timing
from robomat.sim import Chain

DUTY_MAX = 13653 / 32768  # RM_PID_DUTY_MAX_1W_Q15: the 1 W cap
RM_ERR_INVAL, RM_ERR_RANGE, RM_ERR_NOT_MONOTONE, RM_ERR_FAULT = -1, -2, -8, -9
SENSOR_OPEN = 2
TABLE_POS = [(25.0, 0.5), (40.0, 5.0), (55.0, 10.0)]
TABLE_NEG = [(25.0, -0.5), (45.0, -8.0)]


@pytest.fixture(scope="module")
def fw():
    return _native.load()


@pytest.mark.parametrize("n", [1, 2, 10])
def test_enumeration_gives_every_node_its_index_and_n(n):
    chain = Chain(n)
    assert chain.enumerate() == n
    assert [chain.nodes[i].index for i in range(n)] == list(range(n))
    assert [chain.nodes[i].n for i in range(n)] == [n] * n
    # the tip knows it is the tip once its handshake timed out RM_NODE_TIP_TRIES times
    # (0.1 + 0.2 + 0.4 + 0.8 s after boot), and not a tick before
    down_s = timing.tip_down_us() / 1e6
    assert down_s == 1.5
    assert down_s <= chain.now_s < down_s + 0.05


def test_reenumeration_after_a_reset_restores_the_chain():
    chain = Chain(5)
    assert chain.enumerate() == 5
    chain.reset(3)
    chain.run(0.1)
    assert chain.nodes[3].index == 0xFFFF
    assert chain.enumerate() == 5
    assert chain.nodes[3].index == 3 and chain.nodes[3].n == 5


def test_thousand_node_contexts_do_not_interfere():
    chain = Chain(1000)
    assert chain.enumerate() == 1000
    assert [chain.nodes[i].index for i in range(1000)] == list(range(1000))
    assert all(chain.nodes[i].n == 1000 for i in range(1000))
    assert chain.ping(999, token=0xDEADBEEF)["token"] == 0xDEADBEEF
    assert chain.faults() == []


def test_version_report_carries_the_generated_version(fw):
    chain = Chain(4)
    chain.enumerate()
    for i in (0, 3):
        v = chain.version(i)
        assert (v["major"], v["minor"], v["patch"]) == (fw.lib.RM_FW_VERSION_MAJOR,
                                                        fw.lib.RM_FW_VERSION_MINOR,
                                                        fw.lib.RM_FW_VERSION_PATCH)
        assert v["build_id"] == fw.lib.RM_FW_BUILD_ID
        assert v["protocol"] == 2
        assert v["hops"] == i  # forwarded by every node between it and the host


def test_broadcast_reaches_every_node_once():
    chain = Chain(6)
    chain.enumerate()
    start = len(chain.inbox)
    chain.send("VERSION_REQUEST", dst=0xFFFF)
    chain.run(0.5)
    got = sorted(m["node"] for m in chain.inbox[start:] if m.name == "VERSION_REPORT")
    assert got == list(range(6))


def test_routed_setpoint_and_telemetry_and_shape_phases():
    chain = Chain(5)
    chain.enumerate()
    assert chain.upload_calibration(2, 0, TABLE_POS) == 0
    assert chain.set_setpoint(2, "kappa", 5.0) == 0
    t = chain.telemetry(2)
    assert t["kind"] == 1 and t["kappa_target"] == 5 << 16 and t["temp_target_c"] == 0
    chain.set_phase("positive")
    chain.run(1.0)
    t = chain.telemetry(2)
    assert abs(t["temp_target_c"] / 256 - 40.0) < 0.01  # 5 1/m is the 40 C point
    assert t["state"] >> 4 & 3 == 1  # phase positive
    duties = chain.duties()
    assert duties[2] == pytest.approx(DUTY_MAX, abs=1e-4)  # far below target: full power
    assert [d for i, d in enumerate(duties) if i != 2] == [0.0] * 4
    assert chain.status_summary()["heating"] == 1
    chain.set_phase("negative")  # node 2 bends positive: it must not heat now
    chain.run(1.0)
    assert chain.duties()[2] == 0.0
    chain.set_phase("hold")
    chain.run(1.0)
    assert chain.telemetry(2)["temp_target_c"] == 0 and chain.duties()[2] == 0.0


def test_direct_temperature_mode_for_calibration():
    chain = Chain(3)
    chain.enumerate()
    assert chain.set_setpoint(1, "temp", 30.0) == 0
    assert chain.set_setpoint(1, "temp", 80.0) == RM_ERR_RANGE  # above max_target
    assert chain.set_setpoint(1, "temp", -1.0) == RM_ERR_RANGE
    chain.set_phase("direct")
    chain.run(1.0)
    assert chain.telemetry(1)["temp_target_c"] == 30 * 256
    assert chain.duties()[1] > 0.0 and chain.duties()[0] == 0.0
    # reaching the target is reported in the chain summary
    chain.set_adc(1, chain.adc_for_temp(30.0))
    chain.run(1.0)
    s = chain.status_summary()
    assert (s["nodes"], s["heating"], s["reached"], s["faulted"]) == (3, 1, 1, 0)
    assert s["temp_max"] == pytest.approx(30.0, abs=0.1)


def test_calibration_upload_is_validated_and_read_back():
    chain = Chain(3)
    chain.enumerate()
    assert chain.upload_calibration(1, 0, TABLE_POS) == 0
    assert chain.upload_calibration(1, 1, TABLE_NEG) == 0
    got = chain.read_calibration(1, 0)
    assert got == [(t, pytest.approx(k, abs=1e-3)) for t, k in TABLE_POS]
    # rejected tables leave the accepted one in use
    assert chain.upload_calibration(1, 0, [(25.0, 5.0), (40.0, 1.0)]) == RM_ERR_NOT_MONOTONE
    assert chain.upload_calibration(1, 0, [(25.0, -1.0), (40.0, -2.0)]) == RM_ERR_RANGE
    assert chain.upload_calibration(1, 0, [(25.0, 1.0)]) == RM_ERR_INVAL  # one point
    assert chain.read_calibration(1, 0) == [(t, pytest.approx(k, abs=1e-3))
                                            for t, k in TABLE_POS]
    # a commit that does not match what was begun is rejected too
    chain.send("CALIB_BEGIN", dst=1, direction=0, points=3)
    chain.send("CALIB_POINTS", dst=1, direction=0, start=0,
               points=[{"temp_c": 25 * 256, "kappa": 1 << 16}])
    assert int(chain._request("CALIB_COMMIT", "ERROR", 1, direction=0,
                              points=3)["code"]) == RM_ERR_INVAL
    assert chain.read_calibration(2, 0) == []  # node 2 never got a table


def test_heater_fault_latches_is_reported_and_clears():
    chain = Chain(4)
    chain.enumerate()
    chain.set_adc(2, 4095)  # open thermistor
    chain.run(1.0)
    reports = chain.faults()
    assert [(m["node"], m["code"], m["value"]) for m in reports] == [(2, SENSOR_OPEN, 4095)]
    assert chain.telemetry(2)["faults"] == 1 << SENSOR_OPEN
    assert chain.status_summary()["faulted"] == 1
    # a latched fault blocks heating
    assert chain.set_setpoint(2, "temp", 30.0) == 0
    chain.set_phase("direct")
    chain.run(1.0)
    assert chain.duties()[2] == 0.0
    assert chain.clear_faults(2) == RM_ERR_FAULT  # cause still there
    chain.set_adc(2, chain.adc_for_temp(22.0))
    chain.run(1.0)
    assert chain.clear_faults(2) == 0
    assert chain.telemetry(2)["faults"] == 0
    assert len(chain.faults()) == 1  # reported once
    chain.run(1.0)
    assert chain.duties()[2] > 0.0  # heats again on its setpoint after the clear


def test_ik_goal_without_enumeration_is_refused():
    chain = Chain(2)
    chain.configure_ik(0.05)
    chain.send("IK_GOAL", quat=[1 << 30, 0, 0, 0], pos=[0, 0, 6554], flags=0)
    chain.run(0.5)
    assert not [m for m in chain.inbox if m.name == "IK_STATUS"]
    assert chain.nodes[0].index == 0xFFFF


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.binary(min_size=1, max_size=59), min_size=1, max_size=12))
def test_garbage_payloads_are_survived(payloads):
    """Any payload the link delivers (unknown ids, wrong lengths, random dst) is dropped
    or handled; the chain keeps answering."""
    chain = Chain(3)
    chain.enumerate()
    for p in payloads:
        if p[0] in (4, 8):  # a stray ENUM_ASSIGN / IK_GOAL is legal and changes state
            p = bytes([0xEE]) + p[1:]
        chain._host_out.append(p)
    chain.run(0.5)
    assert chain.ping(2, token=7)["token"] == 7
    assert chain.nodes[2].index == 2
