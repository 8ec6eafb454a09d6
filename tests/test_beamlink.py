"""The host's link to a beam: HostLink (rm_link.c) over loop:// and socket://, retransmission
through a lossy port, the Beam client against the simulated C nodes (raw host end: the test's
own Beam on simulated time), and the pty/TCP bridges."""

from __future__ import annotations

import os
import time
from typing import Any

import numpy as np
import pytest
import serial

from robomat import _native
from robomat import protocol as proto
from robomat.errors import InputError, LinkError, NodeFault
from robomat.firmware import HostLink, solve_distributed
from robomat.hardware.beam import Beam, NodeVersion, error_name, host_firmware_version, open_port
from robomat.sim import Chain, LinkFaults
from robomat.sim.chain import SimClock
from robomat.sim.ptybridge import PtyBridge, StreamEndpoint, TcpBridge


class LossyPort:
    """A pyserial port that drops the first ``count`` DATA frames on the way out (one write
    may carry several frames: they are split, and the rest passes)."""

    def __init__(self, port: Any, count: int) -> None:
        self.port = port
        self.count = count
        self.dropped: list[bytes] = []

    @property
    def in_waiting(self) -> int:
        return self.port.in_waiting

    def read(self, size: int = 1) -> bytes:
        return self.port.read(size)

    def write(self, data: bytes) -> int:
        for raw in proto.FrameParser().feed(data):
            if len(self.dropped) < self.count and raw[1] & 0xF0 == proto.DATA:
                self.dropped.append(raw)
            else:
                self.port.write(raw)
        return len(data)


class Tap:
    """The host's end of a simulated chain, keeping every message the host wrote (what
    node 0 received, before the wire's faults)."""

    def __init__(self, stream: Any) -> None:
        self.stream = stream
        self.name = "sim://chain"
        self.sent: list[proto.Message] = []
        self._parser = proto.FrameParser()

    @property
    def in_waiting(self) -> int:
        return self.stream.in_waiting

    def read(self, size: int = 1) -> bytes:
        return self.stream.read(size)

    def write(self, data: bytes) -> int:
        for raw in self._parser.feed(data):
            frame = proto.Frame.from_raw(raw)
            if frame.kind == proto.DATA and frame.payload:
                self.sent.append(proto.decode_message(frame.payload))
        return self.stream.write(data)

    def close(self) -> None:
        pass


def served(chain: Chain) -> StreamEndpoint:
    return StreamEndpoint(chain.host_stream, chain.run)


# --------------------------------------------------------------------------- link layer


def wait(link: HostLink, timeout_s: float) -> bytes:
    """Poll, until a payload has arrived (the timeout only guards against a hang)."""
    end = time.monotonic() + timeout_s
    while True:
        link.poll()
        if (payload := link.recv()) is not None:
            return payload
        assert time.monotonic() < end, f"nothing received in {timeout_s} s: {link.stats}"
        time.sleep(0.0005)


def test_loop_frame_comes_back_parsed() -> None:
    port = open_port("loop://")
    link = HostLink(port)
    link.send(proto.encode_message("PING", dst=3, token=0xDEADBEEF))
    # loop:// echoes: our SYN is acked by ourselves, then the DATA frame arrives back
    payload = wait(link, timeout_s=2.0)
    msg = proto.decode_message(payload)
    assert msg.name == "PING"
    assert msg.fields == {"dst": 3, "hops": 0, "token": 0xDEADBEEF}
    assert link.stats["rx_frames"] >= 3  # SYN, ACK of SYN, DATA (+ its ACK)
    assert link.stats["crc_errors"] == 0 and link.stats["retransmits"] == 0
    port.close()


def test_loop_retransmits_a_dropped_frame() -> None:
    lossy = LossyPort(open_port("loop://"), count=1)
    link = HostLink(lossy)
    payloads = [proto.encode_message("PING", dst=k, token=k) for k in range(3)]
    for p in payloads:
        link.send(p)
    got = [wait(link, timeout_s=3.0) for _ in payloads]
    assert got == payloads  # in order, exactly once, despite the loss
    assert len(lossy.dropped) == 1
    assert proto.decode_message(proto.Frame.from_raw(lossy.dropped[0]).payload)["token"] == 0
    assert link.stats["retransmits"] >= 1
    assert link.in_flight == 0


def test_modem_lines_set_as_the_port_opens() -> None:
    port = open_port("loop://", dtr=False, rts=True)
    assert (port.dtr, port.rts) == (False, True)
    assert port.is_open and port.timeout == 0
    port.close()


def test_open_port_failure_is_one_link_error(tmp_path: Any) -> None:
    missing = tmp_path / "ttyUSB9"
    with pytest.raises(LinkError, match=f"cannot open port {missing}"):
        open_port(str(missing))


def test_socket_url_against_a_served_chain() -> None:
    chain = Chain(3, host="raw")
    with TcpBridge(served(chain), speed=4.0) as bridge:
        assert bridge.url.startswith("socket://127.0.0.1:")
        with Beam(bridge.url, timeout_s=3.0) as beam:
            assert beam.enumerate() == 3
            assert beam.ping(2) >= 0.0
            versions = beam.versions()
        assert sorted(versions) == [0, 1, 2]
        assert bridge.bytes_in > 0 and bridge.bytes_out > 0
        # a second client after the first hung up: the beam keeps running, link restarts
        with Beam(bridge.url, timeout_s=3.0) as beam:
            assert beam.enumerate() == 3
            assert beam.ping(2) >= 0.0
    assert chain.nodes[2].index == 2


def test_spy_url_writes_a_hex_dump(tmp_path: Any) -> None:
    chain = Chain(2, host="raw")
    dump = tmp_path / "dump.txt"
    with PtyBridge(served(chain), speed=4.0) as bridge:
        with Beam(f"spy://{bridge.port}?file={dump}", timeout_s=3.0) as beam:
            assert beam.enumerate() == 2
    text = dump.read_text()
    # the ENUM_ASSIGN(0) frame among the bytes written: len 8, DATA seq 0, id 4, index 0
    # (pyserial's spy prints 16 bytes a line after a 22-character prefix; a frame may
    # straddle its middle gap or a line when the link writes an ACK and it together)
    tx = bytes.fromhex(" ".join(line[22:71] for line in text.splitlines() if " TX " in line))
    assert bytes([0x08, 0x10, 0x04, 0x00, 0x00]) in tx, text
    assert "TX" in text and "RX" in text


# --------------------------------------------------------------------------- Beam client


@pytest.fixture
def chain() -> Chain:
    return Chain(4, host="raw")


@pytest.fixture
def tap(chain: Chain) -> Tap:
    return Tap(chain.host_stream)


@pytest.fixture
def beam(chain: Chain, tap: Tap) -> Beam:
    return Beam(tap, timeout_s=2.0, clock=SimClock(chain))  # 2 s of simulated time


def test_enumerate_versions_ping(beam: Beam, tap: Tap) -> None:
    assert beam.enumerate() == 4
    versions = beam.versions()
    assert sorted(versions) == [0, 1, 2, 3]
    ours = host_firmware_version()
    build_id = _native.load().lib.RM_FW_BUILD_ID
    for v in versions.values():
        assert (v.major, v.minor, v.patch, v.build_id) == (*ours, build_id)
        assert not v.older_than(ours)
    assert NodeVersion(2, 0, 0, 9, build_id, proto.VERSION).older_than(ours)
    assert NodeVersion(2, *ours, build_id, proto.VERSION - 1).older_than(ours)
    assert beam.ping(3) > 0.0
    pings = [m for m in tap.sent if m.name == "PING"]
    assert pings[-1]["dst"] == 3


def test_telemetry_of_every_node(beam: Beam) -> None:
    tel = beam.telemetry()
    assert sorted(tel) == [0, 1, 2, 3]
    assert all(t.kind == "off" and t.faults == 0 for t in tel.values())
    assert all(abs(t.temp_c - 22.0) < 0.5 for t in tel.values())


def test_goal_converges_and_sets_targets(beam: Beam, chain: Chain, tap: Tap) -> None:
    from robomat.reference import configurations, ik

    pose = configurations.get("c").goal(4, 0.05)
    quat, pos = ik.pose_to_wire(pose)
    seen: list[str] = []
    beam.enumerate()
    status = beam.goal(list(quat), list(pos), length_m=0.05,
                       progress=lambda s: seen.append(s.status))
    ref = solve_distributed(pose, 4, 0.05)
    assert status.converged and status.sweeps == ref.iterations
    assert set(seen) <= {"running"}
    np.testing.assert_array_equal(chain.kappa(), ref.kappa)  # the MCUs, bit for bit
    tel = beam.telemetry()
    for i in range(4):
        assert tel[i].kappa_target == chain.kappa()[i]
    goal = [m for m in tap.sent if m.name == "IK_GOAL"][-1]
    assert goal["pos"] == [proto.to_fixed(float(v), "q16_16") for v in pos]


def test_goal_sends_ik_config_first(beam: Beam, tap: Tap, chain: Chain) -> None:
    status = beam.goal([1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.12], position_only=True,
                       length_m=0.03, window=2, theta_max=0.4)
    names = [m.name for m in tap.sent]
    # (a goal on the z axis with no turn is planar: the short form)
    assert names.index("IK_CONFIG") < names.index("IK_GOAL_PLANAR")
    config = tap.sent[names.index("IK_CONFIG")]
    assert config["dst"] == proto.BROADCAST and config["window"] == 2
    assert config["length"] == round(0.03 * (1 << 30))
    assert config["theta_max"] == round(0.4 * (1 << 28))
    assert status.converged  # a straight 4 x 0.03 m beam reaches z = 0.12 m
    assert np.all(chain.kappa() == 0.0)
    # The nodes still hold that configuration: the next goal goes without it; another
    # configuration, or one after a renumbering, goes out again.
    beam.goal([1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.12], position_only=True, length_m=0.03,
              window=2, theta_max=0.4)
    assert [m.name for m in tap.sent].count("IK_CONFIG") == 1
    beam.goal([1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.12], position_only=True, length_m=0.03,
              window=2, theta_max=0.3)
    assert [m.name for m in tap.sent].count("IK_CONFIG") == 2
    beam.enumerate()
    beam.configure_ik(0.03, 2, theta_max=0.3)
    assert [m.name for m in tap.sent].count("IK_CONFIG") == 3


def test_unreachable_goal_is_reported(beam: Beam) -> None:
    status = beam.goal([1.0, 0.0, 0.0, 0.0], [0.5, 0.0, 0.1], position_only=True,
                       length_m=0.05)
    assert status.status in ("unreachable", "local_minimum") and not status.converged


def test_setpoints_accepted_and_refused(beam: Beam) -> None:
    beam.enumerate()
    beam.set_kappa(1, 4.0)
    beam.set_temperature(3, 45.5)
    tel = beam.telemetry()
    assert (tel[1].kind, tel[1].setpoint) == ("kappa", 4.0)
    assert (tel[3].kind, tel[3].setpoint) == ("temp", 45.5)
    with pytest.raises(NodeFault, match=r"node 3 refused SETPOINT: RM_ERR_RANGE \(-2\)"):
        beam.set_temperature(3, 90.0)
    with pytest.raises(InputError, match="node 4 outside 0..3"):
        beam.set_kappa(4, 1.0)
    with pytest.raises(InputError, match="setpoint kind"):
        beam.set_setpoint(0, "pressure", 1.0)


def test_fault_report_and_clear(beam: Beam, chain: Chain) -> None:
    beam.enumerate()
    chain.set_adc(2, 4095)  # node 2's thermistor opens
    chain.run(1.0)
    tel = beam.telemetry()
    assert tel[2].faults == 1 << 2 and tel[1].faults == 0  # RM_HEATER_FAULT_SENSOR_OPEN
    assert [(f.node, f.code, f.value) for f in beam.fault_reports] == [(2, 2, 4095)]
    with pytest.raises(NodeFault, match="node 2 refused FAULT_CLEAR: RM_ERR_FAULT"):
        beam.clear_fault(2)  # the cause persists
    chain.set_adc(2, chain.adc_for_temp(22.0))
    chain.run(1.0)
    beam.clear_fault(2)
    assert beam.telemetry()[2].faults == 0


def test_calibration_round_trip_in_chunks(beam: Beam) -> None:
    beam.enumerate()
    # 11 points: two CALIB_POINTS chunks (8 + 3); values exact in the node's formats
    table = [(22.0 + 3.0 * k, -0.25 * k) for k in range(1, 12)]
    beam.calib_upload(1, "negative", table)
    assert beam.calib_download(1, "negative") == table
    assert beam.calib_download(0, "negative") == []  # other nodes untouched


def test_calibration_rejected(beam: Beam) -> None:
    beam.enumerate()
    with pytest.raises(NodeFault, match="RM_ERR_NOT_MONOTONE"):
        beam.calib_upload(0, "positive", [(30.0, 1.0), (25.0, 2.0), (40.0, 3.0)])
    with pytest.raises(NodeFault, match=r"node 0 refused CALIB_\w+: RM_ERR_INVAL"):
        beam.calib_upload(0, "positive", [(20.0 + k, 0.5 * k) for k in range(13)])  # > 12
    assert beam.calib_download(0, "positive") == []  # nothing half-taken


def test_timeout_names_what_and_whom(beam: Beam, chain: Chain) -> None:
    beam.enumerate()
    chain.stop(0)
    beam.timeout_s = 0.3
    with pytest.raises(LinkError, match="waiting for PONG from node 2"):
        beam.ping(2)
    with pytest.raises(LinkError, match=r"VERSION_REPORT from node\(s\) \[0, 1, 2, 3\]"):
        beam.versions()


@pytest.mark.parametrize(("call", "awaited"), [
    (lambda b: b.telemetry(), r"TELEMETRY from node\(s\) \[0, 1, 2, 3\]"),
    (lambda b: b.set_kappa(1, 2.0), "the answer to SETPOINT from node 1"),
    (lambda b: b.clear_fault(2), "the answer to FAULT_CLEAR from node 2"),
    (lambda b: b.calib_download(3, "positive"), r"CALIB_DATA \(positive, from point 0\) "
                                                "from node 3"),
    (lambda b: b.calib_upload(0, "negative", [(25.0, 0.0), (50.0, -4.0)]),
     "the answer to CALIB_COMMIT from node 0"),
    (lambda b: b.goal([1.0, 0, 0, 0], [0, 0, 0.2], timeout_s=0.2), "IK_STATUS from the base node"),
    (lambda b: b.enumerate(), "ENUM_COUNT from the tip node"),
])
def test_every_wait_times_out_naming_it(beam: Beam, chain: Chain, call: Any,
                                        awaited: str) -> None:
    beam.enumerate()
    chain.stop(0)  # node 0 stops answering: nothing comes back
    beam.timeout_s = 0.2
    with pytest.raises(LinkError, match=f"timeout after 0.2 s waiting for {awaited} on "
                                        "sim://chain"):
        call(beam)


def test_a_silent_node_0_is_a_chain_fault_named_by_the_host(beam: Beam, chain: Chain) -> None:
    from robomat.firmware import timing
    from robomat.hardware.beam import HOST, NEIGHBOUR_LOST, ChainFault

    beam.enumerate()
    chain.stop(0)
    beam.timeout_s = 60.0
    t0_s = chain.now_s
    with pytest.raises(ChainFault, match=r"node 0 stopped answering \(noticed by the host"):
        beam.ping(2)
    silence_s = timing.lost_after_us() / 1e6
    assert silence_s - 0.6 <= chain.now_s - t0_s <= silence_s + 0.1  # not the 60 s timeout
    try:
        beam.ping(1)
    except ChainFault as exc:
        assert (exc.who, exc.noticed_by, exc.code) == (0, HOST, NEIGHBOUR_LOST)


def test_client_survives_a_lossy_line() -> None:
    lossy = LinkFaults(drop=0.3, corrupt=0.1)
    chain = Chain(4, host="raw", link_faults={"host>0": lossy, "0>host": lossy})
    beam = Beam(chain.host_stream, timeout_s=5.0, clock=SimClock(chain))
    assert beam.enumerate() == 4
    assert len(beam.versions()) == 4
    beam.set_temperature(2, 30.0)
    assert chain.injected_totals()["drop"] >= 2
    assert beam.link.stats["retransmits"] >= 1
    assert beam.telemetry([2])[2].setpoint == 30.0


def test_error_names_come_from_rm_err_h() -> None:
    assert error_name(-9) == "RM_ERR_FAULT"
    assert error_name(0) == "RM_OK"
    assert error_name(-99) == "error -99"


# --------------------------------------------------------------------------- bridges


class Recorder:
    def __init__(self) -> None:
        self.steps: list[float] = []
        self.inbound = bytearray()

    def write(self, data: bytes) -> None:
        self.inbound += data

    def read_available(self) -> bytes:
        return b""

    def advance(self, dt_s: float) -> None:
        self.steps.append(dt_s)


def test_bridge_advances_by_scaled_clock() -> None:
    ticks = iter(range(10**9))
    rec = Recorder()
    bridge = PtyBridge(rec, speed=5.0, tick_s=0.001, clock=lambda: next(ticks) * 0.002)
    bridge.start()
    while len(rec.steps) < 20:
        time.sleep(0.005)
    bridge.stop()
    assert all(step == pytest.approx(0.010) for step in rec.steps)
    assert bridge.sim_time_s == pytest.approx(0.010 * len(rec.steps))


def test_pty_is_raw_both_ways() -> None:
    rec = Recorder()
    with PtyBridge(rec) as bridge:
        port = serial.Serial(bridge.port, timeout=0)
        data = bytes(range(256))  # CR, LF, ^C, ^D, XON/XOFF: all must pass untouched
        port.write(data)
        end = time.monotonic() + 5.0
        while len(rec.inbound) < len(data) and time.monotonic() < end:
            time.sleep(0.005)
        port.close()
    assert bytes(rec.inbound) == data


def test_simulated_chain_through_pty_with_pyserial() -> None:
    chain = Chain(5, host="raw")
    with PtyBridge(served(chain), speed=4.0) as bridge:
        assert bridge.port.startswith("/dev/")
        with Beam(bridge.port, timeout_s=3.0) as beam:
            assert beam.enumerate() == 5
            beam.set_temperature(4, 50.0)
            tel = beam.telemetry([4])[4]
            assert (tel.kind, tel.setpoint) == ("temp", 50.0)
    assert chain.now_s > 1.5  # the tip knew it was the tip (enumeration) in simulated time


def test_pty_closed_under_the_client_is_a_link_error() -> None:
    chain = Chain(2, host="raw")
    bridge = PtyBridge(served(chain), speed=4.0)
    path = bridge.start()
    beam = Beam(path, timeout_s=2.0)
    assert beam.enumerate() == 2
    bridge.stop()
    with pytest.raises(LinkError, match=f"port {path} lost"):
        beam.ping(1)
    assert beam.lost is not None
    with pytest.raises(LinkError, match="lost"):  # and it stays lost
        beam.ping(0)
    beam.close()


class Spewer:
    def write(self, data: bytes) -> None:
        pass

    def read_available(self) -> bytes:
        return b"\x7e" * 4096


def test_unread_output_is_dropped_not_blocking() -> None:
    bridge = PtyBridge(Spewer())
    bridge.start()
    end = time.monotonic() + 10.0
    while bridge.dropped == 0 and time.monotonic() < end:
        time.sleep(0.01)
    bridge.stop()  # returns: the pump never blocked on the full pty
    assert bridge.dropped > 0


class Broken(Recorder):
    def advance(self, dt_s: float) -> None:
        raise ZeroDivisionError("model blew up")


def test_endpoint_failure_surfaces_in_stop() -> None:
    bridge = PtyBridge(Broken())
    bridge.start()
    end = time.monotonic() + 5.0
    while bridge.running and time.monotonic() < end:
        time.sleep(0.005)
    with pytest.raises(RuntimeError, match="model blew up"):
        bridge.stop()


def test_bridge_rejects_bad_arguments() -> None:
    with pytest.raises(InputError, match="no write"):
        PtyBridge(object())
    with pytest.raises(InputError, match="speed factor 0"):
        PtyBridge(Recorder(), speed=0)


def test_fd_leak_free() -> None:
    before = len(os.listdir("/proc/self/fd"))
    for _ in range(3):
        with PtyBridge(Recorder()):
            pass
    assert len(os.listdir("/proc/self/fd")) == before
