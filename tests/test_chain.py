"""N simulated MCUs on the UART chain (robomat.sim): the distributed IK agrees exactly with
robomat.firmware.solve_distributed, its traffic per node and sweep does not grow with n,
it survives lossy links, a dead or restarting node is detected and nothing hangs, and
the same seed gives the same bytes."""

from __future__ import annotations

import numpy as np
import pytest

from robomat import protocol as P
from robomat.errors import LinkError
from robomat.firmware import solve_distributed, timing
from robomat.reference import configurations
from robomat.reference import kinematics as kin
from robomat.sim import Chain, LinkFaults, solve

LENGTH = 0.05
NEIGHBOUR_LOST, NEIGHBOUR_RESET = 8, 9
TABLE_POS = [(25.0, 0.5), (40.0, 5.0), (55.0, 12.0)]


def random_goal(n: int, seed: int, planar: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A reachable goal: the tip pose of a random configuration inside the bend limit."""
    rng = np.random.default_rng(seed)
    kappa = rng.uniform(-0.4, 0.4, n) / LENGTH
    tau = np.zeros(n) if planar else rng.uniform(-0.5, 0.5, n)
    return kin.tip_pose(kappa, tau, LENGTH), kappa, tau


def solved_chain(n: int, **kw) -> Chain:
    chain = Chain(n, **kw)
    assert chain.beam.enumerate() == n
    return chain


def assert_agrees(res, ref) -> None:
    assert res.status == ref.status or (res.status, ref.status) == ("local_minimum",
                                                                    "unreachable")
    assert res.sweeps == ref.iterations
    np.testing.assert_array_equal(res.kappa, ref.kappa)
    np.testing.assert_array_equal(res.tau, ref.tau)


# ------------------------------------------------------------------ agreement


def test_configuration_c_agrees_exactly_with_solve_distributed():
    n = 10
    goal = configurations.get("c").goal(n, LENGTH)
    res = solve(solved_chain(n), goal, LENGTH, window=3)
    ref = solve_distributed(goal, n, LENGTH, window=3)
    assert res.converged and ref.converged
    assert_agrees(res, ref)
    assert res.faults == []


@pytest.mark.parametrize("planar", [True, False])
def test_random_goal_agrees_exactly_from_a_bent_start(planar):
    n = 10
    goal, _, _ = random_goal(n, seed=7 if planar else 11, planar=planar)
    _, k0, t0 = random_goal(n, seed=99, planar=planar)
    chain = solved_chain(n)
    chain.set_state(k0 * 0.5, t0 * 0.5)
    res = solve(chain, goal, LENGTH, window=3, planar=planar)
    ref = solve_distributed(goal, n, LENGTH, window=3, planar=planar,
                            kappa0=chain_start(k0 * 0.5), tau0=chain_start(t0 * 0.5))
    assert_agrees(res, ref)
    assert res.converged


def chain_start(values: np.ndarray) -> np.ndarray:
    """The start values as the nodes hold them (Q16.16)."""
    return np.round(values * 65536) / 65536


def test_second_solve_starts_from_the_committed_shape():
    n = 8
    goal_a = configurations.get("a").goal(n, LENGTH)
    goal_c = configurations.get("c").goal(n, LENGTH)
    chain = solved_chain(n)
    first = solve(chain, goal_a, LENGTH)
    second = solve(chain, goal_c, LENGTH, window=2)
    ref = solve_distributed(goal_c, n, LENGTH, window=2, kappa0=first.kappa, tau0=first.tau)
    assert_agrees(second, ref)


@pytest.mark.parametrize("position_only", [False, True])
def test_unreachable_goal_stalls_on_the_same_sweep(position_only):
    n = 10
    goal = np.eye(4)
    goal[:3, 3] = [0.2, 0.1, 0.6]  # beyond the 0.5 m beam
    res = solve(solved_chain(n), goal, LENGTH, position_only=position_only)
    ref = solve_distributed(goal, n, LENGTH, position_only=position_only)
    # the nodes only know they stalled; the float check calls it unreachable
    assert (res.status, ref.status) == ("local_minimum", "unreachable")
    assert_agrees(res, ref)


# ------------------------------------------------------------------ traffic


def per_sweep(res, node: int, sweeps: int, goal: str = "IK_GOAL") -> tuple[float, float]:
    """IK frames and bytes of one node per sweep, less the one-off goal (a straight start
    has no first backward pass)."""
    msgs = (res.messages_per_node[node] - 1) / sweeps
    nbytes = (res.bytes_per_node[node] - P.frame_size(goal)) / sweeps
    return msgs, nbytes


def symmetric_bytes(sweeps: int, done: bool, planar: bool, goal: str = "IK_GOAL") -> int:
    """An interior node's IK bytes in a symmetric solve from straight: the goal, then per
    sweep a forward and a backward frame, the last backward one IK_DONE if the tip met the
    goal."""
    form = "_PLANAR" if planar else ""
    fwd, bwd = P.frame_size("IK_FORWARD" + form), P.frame_size("IK_BACKWARD" + form)
    return (P.frame_size(goal) + sweeps * (fwd + bwd)
            - (bwd - P.frame_size("IK_DONE") if done else 0))


@pytest.mark.parametrize("symmetric", [True, False])
def test_messages_and_bytes_per_node_per_sweep_do_not_depend_on_n(symmetric: bool):
    rows = {}
    for n in (10, 200):
        goal = configurations.get("c").goal(n, LENGTH)
        chain = solved_chain(n)
        res = solve(chain, goal, LENGTH, window=3, symmetric=symmetric)
        assert res.converged
        assert chain.link_totals()["retransmits"] == 0  # clean links: every frame once
        interior = range(1, n - 3)  # the last nodes hand on shorter windows
        if symmetric:
            rows[n] = {(res.messages_per_node[i], res.bytes_per_node[i]) for i in interior}
            assert rows[n] in ({(1 + 2 * res.sweeps, symmetric_bytes(res.sweeps, done, False))}
                               for done in (False, True))
        else:
            rows[n] = {per_sweep(res, i, res.sweeps) for i in interior}
        # nobody sends more than an interior node: no node's traffic grows with n
        assert res.messages_per_node.max() == res.messages_per_node[1]
        assert res.bytes_per_node.max() == res.bytes_per_node[1]
        # the payloads the links accepted are the frames that went out
        np.testing.assert_array_equal(res.payload_messages_per_node, res.messages_per_node)
    if not symmetric:
        expected = (2.0, float(P.frame_size("IK_PREFIX", 2) + P.frame_size("IK_SUFFIX", 2)))
        assert rows[10] == rows[200] == {expected}


def test_a_planar_solve_sends_the_planar_forms():
    """A planar solve's passes are turns about y, positions in x-z and zero twists, so the
    nodes send IK_PREFIX_PLANAR / IK_SUFFIX_PLANAR (33 and 38 bytes instead of 53 and 58):
    the same values, so the same curvatures as robomat.firmware.solve_distributed."""
    n = 20
    goal, _, _ = random_goal(n, seed=5, planar=True)
    chain = solved_chain(n)
    res = solve(chain, goal, LENGTH, window=3, planar=True, symmetric=False)
    ref = solve_distributed(goal, n, LENGTH, window=3, planar=True, symmetric=False)
    assert res.converged
    assert_agrees(res, ref)
    expected = (2.0, float(P.frame_size("IK_PREFIX_PLANAR", 2)
                           + P.frame_size("IK_SUFFIX_PLANAR", 2)))
    assert {per_sweep(res, i, res.sweeps, "IK_GOAL_PLANAR") for i in range(1, n - 3)} \
        == {expected}
    assert expected[1] == 33 + 38


def test_a_planar_symmetric_solve_sends_the_planar_forms():
    """The symmetric schedule's planar forms: 24-bit pose fields and bends, 16-bit hints
    (30 and 29 bytes instead of 60 and 59), and the goal in its planar form (23 instead of
    35): exact, so the same curvatures as robomat.firmware.solve_distributed."""
    n = 20
    goal, _, _ = random_goal(n, seed=5, planar=True)
    chain = solved_chain(n)
    res = solve(chain, goal, LENGTH, window=3, planar=True)
    ref = solve_distributed(goal, n, LENGTH, window=3, planar=True)
    assert res.converged
    assert_agrees(res, ref)
    got = {(res.messages_per_node[i], res.bytes_per_node[i]) for i in range(1, n - 3)}
    assert got in ({(1 + 2 * res.sweeps, symmetric_bytes(res.sweeps, done, True,
                                                         "IK_GOAL_PLANAR"))}
                   for done in (False, True))
    assert (P.frame_size("IK_FORWARD_PLANAR"), P.frame_size("IK_BACKWARD_PLANAR"),
            P.frame_size("IK_GOAL_PLANAR"), P.frame_size("IK_DONE")) == (30, 29, 23, 11)
    assert (P.frame_size("IK_FORWARD"), P.frame_size("IK_BACKWARD")) == (60, 59)


def test_short_chains_and_long_bends_agree_exactly():
    """The symmetric schedule's ends: one node (node 0 is the tip and decides alone), two
    and three (windows cut by the ends); and 3 mm elements, whose bends (up to 167 1/m) do
    not fit the planar forms' 24 bits (128 1/m): the nodes fall back to the full forms,
    with the same values."""
    for n in (1, 2, 3):
        goal = configurations.get("c").goal(n, LENGTH)
        res = solve(solved_chain(n), goal, LENGTH, window=min(3, n))
        assert_agrees(res, solve_distributed(goal, n, LENGTH, window=min(3, n)))
    n, length = 12, 0.003
    goal = configurations.get("d").goal(n, length)
    chain = solved_chain(n, length_m=length)
    res = solve(chain, goal, length, window=3, planar=True)
    ref = solve_distributed(goal, n, length, window=3, planar=True)
    assert_agrees(res, ref)
    assert np.max(np.abs(res.kappa)) > 128  # beyond the 24-bit bends
    # node 1's pass frames average more than a planar form's: full forms went out
    mean = ((res.bytes_per_node[1] - P.frame_size("IK_GOAL_PLANAR"))
            / (res.messages_per_node[1] - 1))
    assert mean > P.frame_size("IK_FORWARD_PLANAR")


def test_the_nodes_pass_frames_are_the_protocols_layouts():
    """Every IK frame the simulated nodes put on their wires in a planar symmetric solve
    decodes with robomat.protocol (shared/protocol.json) to what its fields say: the planar
    forms' quaternions (w, y in Q2.22) are unit, positions (Q16.16 >> the beam's shift,
    0 here) within the beam, bends within the limit, hints (Q3.13 rad) too."""
    from robomat.protocol.framing import Frame
    from robomat.sim.links import split_frames

    n = 12
    chain = solved_chain(n, native=False, length_m=LENGTH)
    seen: list[bytes] = []
    count = chain._count_frames

    def record(i: int, data: bytes) -> None:
        seen.extend(Frame.from_raw(f).payload for f in split_frames(data)
                    if len(f) > 5 and f[1] & 0xF0 == P.DATA)
        count(i, data)

    chain._count_frames = record  # type: ignore[method-assign]
    goal, _, _ = random_goal(n, seed=3, planar=True)
    res = solve(chain, goal, LENGTH, window=3, planar=True)
    assert res.converged
    names = [P.decode_message(p).name for p in seen if p[0] in (32, 33, 34, 35, 36, 37)]
    assert {"IK_GOAL_PLANAR", "IK_FORWARD_PLANAR"} <= set(names)
    assert {"IK_BACKWARD_PLANAR", "IK_DONE"} & set(names)
    limit = 0.5 / LENGTH
    for payload in seen:
        msg = P.decode_message(payload)
        if msg.name in ("IK_FORWARD_PLANAR", "IK_BACKWARD_PLANAR"):
            w, y = (v / 2**22 for v in msg["quat"])
            assert abs(w * w + y * y - 1.0) < 2e-6 and w >= 0
            assert np.hypot(*msg["pos"]) / 2**16 <= n * LENGTH
            assert all(abs(k) / 2**16 <= limit + 2**-16 for k in msg["near"])
            assert all(abs(h) / 2**13 <= 0.5 + 2**-13 for h in msg["hints"])
        if msg.name == "IK_DONE":
            assert msg["error"] / 2**24 < 1.0
    # a 3-D solve: the full forms, their quaternions on the pass grid (multiples of 256)
    seen.clear()
    goal, _, _ = random_goal(n, seed=3, planar=False)
    assert solve(chain, goal, LENGTH, window=3).converged
    full = [P.decode_message(p) for p in seen if p[0] in (32, 33)]
    assert {m.name for m in full} == {"IK_FORWARD", "IK_BACKWARD"}
    for msg in full:
        q = np.array(msg["quat"])
        assert np.all(q % 256 == 0) and abs(np.sum((q / 2**30) ** 2) - 1.0) < 2e-6
        assert all(abs(t) / 2**16 <= np.pi for t in msg["near"][1::2])


def test_a_straight_start_solves_behind_the_goal():
    """From straight the nodes know the first backward pass's suffixes (IK_GOAL's
    straight-start flag), so node 0's first IK_PREFIX follows the goal down the chain: the
    solve takes the sweeps' frames per hop and nothing more (the goal, a smaller frame,
    keeps ahead), and a bent start still pays the first backward pass."""
    n = 30
    goal = configurations.get("c").goal(n, LENGTH)
    straight = solve(solved_chain(n), goal, LENGTH, window=3, symmetric=False)
    bent = solved_chain(n)
    bent.set_state(np.full(n, 1 / 65536), np.zeros(n))  # one LSB of curvature
    measured = solve(bent, goal, LENGTH, window=3, symmetric=False)
    assert straight.converged and measured.converged
    assert straight.messages_per_node[1] == 1 + 2 * straight.sweeps
    assert measured.messages_per_node[1] == 2 + 2 * measured.sweeps
    byte_s = 10 / 115200
    pass_pair_s = (n - 1) * (P.frame_size("IK_PREFIX", 2) + P.frame_size("IK_SUFFIX", 2)) * byte_s
    # per hop: the frame times, the 50 us wire latency and the nodes' turnaround
    sweeps_s = pass_pair_s * straight.sweeps
    assert sweeps_s < straight.sim_time_s < 1.06 * sweeps_s
    suffix_pass_s = (n - 1) * P.frame_size("IK_SUFFIX", 2) * byte_s
    assert measured.sim_time_s > pass_pair_s * measured.sweeps + suffix_pass_s


def test_a_symmetric_solve_takes_its_passes_and_nothing_more():
    """Issue 13's 1,000-node figure in small: a planar symmetric solve from straight on a
    configured beam is a forward pass right behind the goal (the goal's frame is the
    smaller) and a backward one, (n - 1) frames in series each, plus 2 % (the 50 us wire
    latency per hop and the nodes' turnaround); a bent start pays its carrying pass too."""
    n = 100
    goal = configurations.get("g").goal(n, LENGTH)
    chain = solved_chain(n, length_m=LENGTH)
    chain.beam.configure_ik(LENGTH, 3, sync=True)
    res = solve(chain, goal, LENGTH, window=3, planar=True)
    assert res.converged and res.sweeps == 1  # one forward and one backward pass
    byte_s = 10 / 115200
    passes_s = (n - 1) * (P.frame_size("IK_FORWARD_PLANAR")
                          + P.frame_size("IK_BACKWARD_PLANAR")) * byte_s
    assert passes_s < res.sim_time_s < 1.05 * passes_s
    bent = solved_chain(n, length_m=LENGTH)
    bent.set_state(np.full(n, 1 / 65536), np.zeros(n))
    bent.beam.configure_ik(LENGTH, 3, sync=True)
    measured = solve(bent, goal, LENGTH, window=3, planar=True)
    assert measured.converged
    carry_s = (n - 1) * P.frame_size("IK_SUFFIX_PLANAR", 2) * byte_s
    assert measured.sim_time_s > passes_s * measured.sweeps + carry_s


# ------------------------------------------------------------------ faults


@pytest.mark.parametrize("faults", [LinkFaults(corrupt=0.01), LinkFaults(drop=0.01),
                                    LinkFaults(corrupt=0.01, drop=0.01, duplicate=0.01,
                                               delay=0.01, byte_corrupt=1e-4)])
def test_lossy_links_converge_to_the_clean_answer(faults):
    n = 10
    goal = configurations.get("c").goal(n, LENGTH)
    clean = solve(solved_chain(n), goal, LENGTH)
    chain = solved_chain(n, seed=3, link_faults=faults)
    res = solve(chain, goal, LENGTH)
    assert res.converged and res.sweeps == clean.sweeps
    np.testing.assert_array_equal(res.kappa, clean.kappa)
    np.testing.assert_array_equal(res.tau, clean.tau)
    injected = chain.injected_totals()
    totals = chain.link_totals()
    assert sum(injected.values()) > 0
    assert totals["retransmits"] > 0
    if faults.corrupt or faults.byte_corrupt:
        assert totals["crc_errors"] + totals["length_errors"] + totals["sync_errors"] > 0
    assert res.faults == []


def heating_chain(n: int) -> Chain:
    """A chain whose every element heats: calibrated, curvature target 5 1/m, positive
    phase."""
    chain = solved_chain(n)
    for i in range(n):
        chain.beam.calib_upload(i, "positive", TABLE_POS)
    chain.beam.set_setpoint(0xFFFF, "kappa", 5.0)
    chain.beam.shape_phase("positive")
    chain.run(1.0)
    assert np.all(chain.duties() > 0)
    return chain


def test_a_node_that_stops_is_reported_and_every_heater_ends_off():
    chain = heating_chain(10)
    chain.stop(5)
    silence_s = timing.lost_after_us() / 1e6
    chain.run(silence_s - 0.1)
    assert list(chain.beam.fault_reports) == []  # not a moment before the silence is up
    chain.run(0.2)
    lost = {(f.node, f.code, f.value) for f in chain.beam.fault_reports}
    assert (4, NEIGHBOUR_LOST, 5) in lost  # the base side names the dead node
    chain.run(1.0)  # the next control step (0.5 s) of every node that heard the hold
    assert np.all(chain.duties() == 0.0)
    assert all(chain.nodes[i].phase == 0 for i in range(10) if i != 5)


def test_a_node_that_stops_mid_sweep_aborts_the_solve_in_bounded_time():
    n = 10
    goal = configurations.get("c").goal(n, LENGTH)
    chain = solved_chain(n)
    chain.stop(6, at_s=chain.now_s + 0.2)
    res = solve(chain, goal, LENGTH)
    assert res.status == "aborted"
    assert res.reason == ("node 6 stopped answering (noticed by node 5, waiting for "
                          "IK_STATUS at the host)")
    assert [(m["node"], m["code"], m["value"]) for m in res.faults] == [(5, NEIGHBOUR_LOST, 6)]
    # liveness, not the pass watchdog (22 s here), ends it
    assert res.sim_time_s < timing.lost_after_us() / 1e6 + 1.0


def test_a_node_reset_while_heating_is_reported_and_every_heater_ends_off():
    n = 10
    chain = heating_chain(n)
    chain.reset(4)
    chain.run(2.0)
    resets = {(f.node, f.code, f.value) for f in chain.beam.fault_reports}
    assert (3, NEIGHBOUR_RESET, 4) in resets
    assert np.all(chain.duties() == 0.0)
    assert chain.nodes[4].index == 0xFFFF  # it forgot everything
    assert chain.beam.enumerate() == n  # and the chain recovers by enumerating again


def test_reset_during_ik_aborts():
    n = 10
    goal = configurations.get("f").goal(n, LENGTH)
    chain = solved_chain(n)
    chain.reset(4, at_s=chain.now_s + 0.15)
    res = solve(chain, goal, LENGTH, timeout_s=10.0)
    assert res.status == "aborted"
    assert {(m["node"], m["code"], m["value"]) for m in res.faults} >= {(3, NEIGHBOUR_RESET, 4)}


def test_waiting_for_a_missing_answer_raises_in_simulated_time():
    chain = solved_chain(3)
    chain.stop(2)
    t0_s = chain.now_s
    with pytest.raises(LinkError, match="timeout after 0.5 s waiting for PONG from node 2"):
        chain.beam.ping(2, timeout_s=0.5)
    assert 0.5 <= chain.now_s - t0_s < 0.6


# ------------------------------------------------------------------ determinism


def run_digest(seed: int) -> tuple[str, np.ndarray]:
    faults = LinkFaults(corrupt=0.02, drop=0.02, duplicate=0.01, delay=0.01)
    chain = solved_chain(6, seed=seed, link_faults=faults)
    res = solve(chain, configurations.get("b").goal(6, LENGTH), LENGTH)
    return chain.digest(), res.kappa


def test_same_seed_same_bytes_other_seed_other_bytes():
    a, ka = run_digest(5)
    b, kb = run_digest(5)
    c, kc = run_digest(6)
    assert a == b
    assert a != c
    np.testing.assert_array_equal(ka, kb)
    np.testing.assert_array_equal(ka, kc)  # the faults differ, the answer does not


def test_bad_arguments_are_clear():
    with pytest.raises(ValueError, match="n must be"):
        Chain(0)
    with pytest.raises(ValueError, match="fault rate drop"):
        LinkFaults(drop=1.5)
    chain = Chain(2)
    with pytest.raises(ValueError, match="shape phase 'sideways' must be one of"):
        chain.beam.shape_phase("sideways")
    with pytest.raises(ValueError, match="goal must be"):
        solve(chain, np.eye(3), LENGTH)


# ------------------------------------------------------------------ plant hooks


def test_plant_hooks_read_and_write_every_node_per_tick():
    n = 5
    chain = solved_chain(n)
    ticks = []
    counts = np.array([chain.adc_for_temp(t) for t in (25.0, 28.0, 31.0, 34.0, 37.0)])

    def plant(ch: Chain) -> None:
        ticks.append(ch.now_us)
        ch.set_adc_all(counts)

    chain.on_tick = plant
    chain.run(1.0)
    assert len(ticks) == 100 and np.all(np.diff(ticks) == chain.tick_us)
    np.testing.assert_allclose(chain.temps_c(), [25, 28, 31, 34, 37], atol=0.1)
    chain.beam.set_setpoint(0xFFFF, "temp", 50.0)
    chain.beam.shape_phase("direct")
    chain.run(1.0)
    # all below target - 8 C (the PID band): full allowed power everywhere
    np.testing.assert_allclose(chain.duties(), 13653 / 32768)
    chain.stop(2)
    assert chain.duties()[2] == 0.0 and chain.duties()[1] > 0


def test_raw_host_mode_hands_the_byte_stream_out():
    chain = Chain(2, host="raw")
    host = P.Link(chain.host_stream, clock_us=lambda: chain.now_us)
    host.send_message("ENUM_ASSIGN", index=0)
    got = []
    for _ in range(200):  # 2 s: the tip knows it is the tip 1.5 s after boot
        chain.run(0.01)
        host.poll(chain.now_us)
        while (m := host.recv_message()) is not None:
            got.append(m)
    assert [m["count"] for m in got if m.name == "ENUM_COUNT"] == [2]
    assert chain.beam is None  # no client of the chain's own took any of it


def test_a_second_goal_while_solving_is_refused_and_the_first_completes():
    n = 10
    goal = configurations.get("c").goal(n, LENGTH)
    chain = solved_chain(n)
    start = len(chain.beam.journal)
    chain.beam.configure_ik(LENGTH)
    goal_msg = {"quat": [1 << 30, 0, 0, 0], "pos": [0, 0, int(0.4 * 65536)], "flags": 0}
    sent = []

    def interfere(ch: Chain) -> None:
        if not sent and ch.nodes[0].state == 3:  # RM_NODE_IK: node 0 is solving
            ch.beam.send("IK_GOAL", **goal_msg)
            sent.append(ch.now_us)

    chain.on_tick = interfere
    res = solve(chain, goal, LENGTH)
    chain.on_tick = None
    refused = [m for m in chain.beam.journal[start:]
               if m.name == "ERROR" and m["request"] == 8]
    assert [m["code"] for m in refused] == [-6]  # RM_ERR_FULL: one solve at a time
    assert_agrees(res, solve_distributed(goal, n, LENGTH))
