"""The element firmware (firmware/core/rm_node.c) through the simulated UART chain:
enumeration, routing, version, setpoints and shape phases, calibration upload, heater
faults. The chain harness itself (robomat.sim) is exercised further in test_chain.py."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from robomat import _native
from robomat.firmware import timing
from robomat.hardware.beam import NodeRefused, ik_config_fields
from robomat.sim import Chain

DUTY_MAX = 13653 / 32768  # RM_PID_DUTY_MAX_1W_Q15: the 1 W cap
RM_ERR_INVAL, RM_ERR_RANGE, RM_ERR_NOT_MONOTONE, RM_ERR_FAULT = -1, -2, -8, -9
SENSOR_OPEN = 2
TABLE_POS = [(25.0, 0.5), (40.0, 5.0), (55.0, 10.0)]
TABLE_NEG = [(25.0, -0.5), (45.0, -8.0)]


def code_of(call, *args, **kwargs) -> int:
    """The node's RM_ERR_* answer to a request: 0 if accepted."""
    try:
        call(*args, **kwargs)
    except NodeRefused as exc:
        return exc.code
    return 0


@pytest.fixture(scope="module")
def fw():
    return _native.load()


@pytest.mark.parametrize("n", [1, 2, 10])
def test_enumeration_gives_every_node_its_index_and_n(n):
    chain = Chain(n)
    assert chain.beam.enumerate() == n
    assert [chain.nodes[i].index for i in range(n)] == list(range(n))
    assert [chain.nodes[i].n for i in range(n)] == [n] * n
    # the tip knows it is the tip once its handshake timed out RM_NODE_TIP_TRIES times
    # (0.1 + 0.2 + 0.4 + 0.8 s after boot), and not a tick before
    down_s = timing.tip_down_us() / 1e6
    assert down_s == 1.5
    assert down_s <= chain.now_s < down_s + 0.05


def test_reenumeration_after_a_reset_restores_the_chain():
    chain = Chain(5)
    assert chain.beam.enumerate() == 5
    chain.reset(3)
    chain.run(0.1)
    assert chain.nodes[3].index == 0xFFFF
    assert chain.beam.enumerate() == 5
    assert chain.nodes[3].index == 3 and chain.nodes[3].n == 5


def test_thousand_node_contexts_do_not_interfere():
    chain = Chain(1000)
    assert chain.beam.enumerate() == 1000
    assert [chain.nodes[i].index for i in range(1000)] == list(range(1000))
    assert all(chain.nodes[i].n == 1000 for i in range(1000))
    chain.beam.ping(999, token=0xDEADBEEF)  # the PONG must echo the token
    assert list(chain.beam.fault_reports) == []


def test_version_report_carries_the_generated_version(fw):
    chain = Chain(4)
    chain.beam.enumerate()
    for i in (0, 3):
        chain.beam.send("VERSION_REQUEST", dst=i)
        v = chain.beam.wait_for(lambda m, i=i: m.name == "VERSION_REPORT" and m["node"] == i,
                                "VERSION_REPORT")
        assert (v["major"], v["minor"], v["patch"]) == (fw.lib.RM_FW_VERSION_MAJOR,
                                                        fw.lib.RM_FW_VERSION_MINOR,
                                                        fw.lib.RM_FW_VERSION_PATCH)
        assert v["build_id"] == fw.lib.RM_FW_BUILD_ID
        assert v["protocol"] == 5  # protocol.json version 5: the symmetric IK passes
        assert v["hops"] == i  # forwarded by every node between it and the host


def test_broadcast_reaches_every_node_once():
    chain = Chain(6)
    chain.beam.enumerate()
    start = len(chain.beam.journal)
    chain.beam.send("VERSION_REQUEST", dst=0xFFFF)
    chain.run(0.5)
    got = sorted(m["node"] for m in chain.beam.journal[start:] if m.name == "VERSION_REPORT")
    assert got == list(range(6))


def test_routed_setpoint_and_telemetry_and_shape_phases():
    chain = Chain(5)
    chain.beam.enumerate()
    beam = chain.beam
    beam.calib_upload(2, "positive", TABLE_POS)
    beam.set_setpoint(2, "kappa", 5.0)
    t = beam.telemetry([2])[2]
    assert t.kind == "kappa" and t.kappa_target == 5.0 and t.temp_target_c == 0
    beam.shape_phase("positive")
    chain.run(1.0)
    t = beam.telemetry([2])[2]
    assert abs(t.temp_target_c - 40.0) < 0.01  # 5 1/m is the 40 C point
    assert t.state >> 4 & 3 == 1  # phase positive
    duties = chain.duties()
    assert duties[2] == pytest.approx(DUTY_MAX, abs=1e-4)  # far below target: full power
    assert [d for i, d in enumerate(duties) if i != 2] == [0.0] * 4
    assert beam.status_summary()["heating"] == 1
    beam.shape_phase("negative")  # node 2 bends positive: it must not heat now
    chain.run(1.0)
    assert chain.duties()[2] == 0.0
    beam.shape_phase("hold")
    chain.run(1.0)
    assert beam.telemetry([2])[2].temp_target_c == 0 and chain.duties()[2] == 0.0


def test_direct_temperature_mode_for_calibration():
    chain = Chain(3)
    chain.beam.enumerate()
    beam = chain.beam
    assert code_of(beam.set_setpoint, 1, "temp", 30.0) == 0
    assert code_of(beam.set_setpoint, 1, "temp", 80.0) == RM_ERR_RANGE  # above max_target
    assert code_of(beam.set_setpoint, 1, "temp", -1.0) == RM_ERR_RANGE
    beam.shape_phase("direct")
    chain.run(1.0)
    assert beam.telemetry([1])[1].temp_target_c == 30.0
    assert chain.duties()[1] > 0.0 and chain.duties()[0] == 0.0
    # reaching the target is reported in the chain summary
    chain.set_adc(1, chain.adc_for_temp(30.0))
    chain.run(1.0)
    s = beam.status_summary()
    assert (s["nodes"], s["heating"], s["reached"], s["faulted"]) == (3, 1, 1, 0)
    assert s["temp_max"] == pytest.approx(30.0, abs=0.1)


def test_calibration_upload_is_validated_and_read_back():
    chain = Chain(3)
    chain.beam.enumerate()
    beam = chain.beam
    beam.calib_upload(1, "positive", TABLE_POS)
    beam.calib_upload(1, "negative", TABLE_NEG)
    got = beam.calib_download(1, "positive")
    assert got == [(t, pytest.approx(k, abs=1e-3)) for t, k in TABLE_POS]
    # rejected tables leave the accepted one in use
    assert code_of(beam.calib_upload, 1, "positive",
                   [(25.0, 5.0), (40.0, 1.0)]) == RM_ERR_NOT_MONOTONE
    assert code_of(beam.calib_upload, 1, "positive",
                   [(25.0, -1.0), (40.0, -2.0)]) == RM_ERR_RANGE
    assert code_of(beam.calib_upload, 1, "positive", [(25.0, 1.0)]) == RM_ERR_INVAL
    assert beam.calib_download(1, "positive") == [(t, pytest.approx(k, abs=1e-3))
                                                  for t, k in TABLE_POS]
    # a commit that does not match what was begun is rejected too
    beam.send("CALIB_BEGIN", dst=1, direction=0, points=3)
    beam.send("CALIB_POINTS", dst=1, direction=0, start=0,
              points=[{"temp_c": 25 * 256, "kappa": 1 << 16}])
    beam.send("CALIB_COMMIT", dst=1, direction=0, points=3)
    assert code_of(beam._expect_ok, 1, "CALIB_COMMIT") == RM_ERR_INVAL
    assert beam.calib_download(2, "positive") == []  # node 2 never got a table


def test_heater_fault_latches_is_reported_and_clears():
    chain = Chain(4)
    chain.beam.enumerate()
    chain.set_adc(2, 4095)  # open thermistor
    chain.run(1.0)
    beam = chain.beam
    reports = list(beam.fault_reports)
    assert [(f.node, f.code, f.value) for f in reports] == [(2, SENSOR_OPEN, 4095)]
    assert beam.telemetry([2])[2].faults == 1 << SENSOR_OPEN
    assert beam.status_summary()["faulted"] == 1
    # a latched fault blocks heating
    beam.set_setpoint(2, "temp", 30.0)
    beam.shape_phase("direct")
    chain.run(1.0)
    assert chain.duties()[2] == 0.0
    assert code_of(beam.clear_fault, 2) == RM_ERR_FAULT  # cause still there
    chain.set_adc(2, chain.adc_for_temp(22.0))
    chain.run(1.0)
    beam.clear_fault(2)
    assert beam.telemetry([2])[2].faults == 0
    assert beam.fault_total == 1  # reported once
    chain.run(1.0)
    assert chain.duties()[2] > 0.0  # heats again on its setpoint after the clear


def test_ik_goal_without_enumeration_is_refused():
    chain = Chain(2)
    chain.beam.send("IK_CONFIG", dst=0xFFFF, **ik_config_fields(0.05, 2))
    chain.beam.send("IK_GOAL", quat=[1 << 30, 0, 0, 0], pos=[0, 0, 6554], flags=0)
    chain.run(0.5)
    assert not [m for m in chain.beam.journal if m.name == "IK_STATUS"]
    assert chain.nodes[0].index == 0xFFFF


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.binary(min_size=1, max_size=59), min_size=1, max_size=12))
def test_garbage_payloads_are_survived(payloads):
    """Any payload the link delivers (unknown ids, wrong lengths, random dst) is dropped
    or handled; the chain keeps answering."""
    chain = Chain(3)
    chain.beam.enumerate()
    for p in payloads:
        if p[0] in (4, 8):  # a stray ENUM_ASSIGN / IK_GOAL is legal and changes state
            p = bytes([0xEE]) + p[1:]
        chain.beam.send_payload(p)
    chain.run(0.5)
    chain.beam.ping(2, token=7)
    assert chain.nodes[2].index == 2
