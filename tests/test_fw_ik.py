"""The fixed-point distributed IK (rm_ik through robomat.firmware.kinematics) against the
float distributed IK (robomat.reference.ik), and the C node contract."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from robomat import _native
from robomat.firmware import kinematics as fk
from robomat.reference import configurations, ik
from robomat.reference import kinematics as kin

LENGTH = 0.05


def _random_goal(seed: int) -> tuple[np.ndarray, int, bool, bool]:
    rng = np.random.default_rng(1000 + seed)
    n = int(rng.integers(5, 31))
    planar = seed % 2 == 1
    position_only = (seed // 2) % 2 == 1
    kappa = rng.uniform(-0.9, 0.9, n) * 0.5 / LENGTH
    tau = np.zeros(n) if planar else rng.uniform(-math.pi, math.pi, n)
    return kin.tip_pose(kappa, tau, LENGTH), n, planar, position_only


@pytest.mark.parametrize("method", ["distributed", "symmetric"])
def test_converges_where_float_converges(method: str):
    """>= 95 % of the random reachable goals the float distributed IK solves (either
    schedule), solved by the C's same schedule to at most twice the float tolerances (true
    errors, float kinematics)."""
    solved_by_float = 0
    solved_by_both = 0
    sweeps = []
    for seed in range(40):
        goal, n, planar, position_only = _random_goal(seed)
        ref = ik.solve(goal, n, LENGTH, planar=planar, position_only=position_only,
                       method=method)
        if not ref.converged:
            continue
        solved_by_float += 1
        got = fk.solve_distributed(goal, n, LENGTH, planar=planar, position_only=position_only,
                                   symmetric=method == "symmetric")
        assert got.method == "firmware" and got.nodes == n
        pos_tol = 1e-3 * n * LENGTH
        ok = (got.converged and got.position_error_m <= 2 * pos_tol
              and (position_only or got.orientation_error_rad <= 2 * 1e-3))
        solved_by_both += ok
        sweeps.append((ref.iterations, got.iterations))
    assert solved_by_float >= 30  # the comparison is about something
    assert solved_by_both >= 0.95 * solved_by_float, (solved_by_both, solved_by_float, sweeps)


@pytest.mark.parametrize("symmetric", [True, False])
def test_stepwise_python_driver_equals_c_driver(symmetric: bool):
    goal = configurations.get("c").goal(12, LENGTH)
    for planar, position_only, window in [(False, False, 3), (True, False, 2), (False, True, 1)]:
        a = fk.solve_distributed(goal, 12, LENGTH, window=window, planar=planar,
                                 position_only=position_only, symmetric=symmetric)
        b = fk.solve_distributed_stepwise(goal, 12, LENGTH, window=window, planar=planar,
                                          position_only=position_only, symmetric=symmetric)
        assert np.array_equal(a.kappa, b.kappa) and np.array_equal(a.tau, b.tau)
        assert a.history == b.history
        assert (a.iterations, a.local_solves, a.messages, a.bytes, a.status) == (
            b.iterations, b.local_solves, b.messages, b.bytes, b.status)
    # a bent start (the carrying first pass) and a stall escape (d at n = 10)
    for pose, n, k0 in ((goal, 12, np.full(12, 1.5)),
                        (configurations.get("d").goal(10, LENGTH), 10, None)):
        a = fk.solve_distributed(pose, n, LENGTH, kappa0=k0, symmetric=symmetric)
        b = fk.solve_distributed_stepwise(pose, n, LENGTH, kappa0=k0, symmetric=symmetric)
        assert np.array_equal(a.kappa, b.kappa) and a.history == b.history
        assert (a.iterations, a.escapes, a.messages, a.bytes) == (
            b.iterations, b.escapes, b.messages, b.bytes)


@pytest.mark.parametrize("method", ["distributed", "symmetric"])
def test_counts_follow_the_float_method(method: str):
    """Same message and byte accounting as the float schedule (ik._solve_distributed, or
    ik_symmetric.solve_symmetric): on a goal both solve in the same number of sweeps the
    counts are identical."""
    n = 10
    goal = configurations.get("c").goal(n, LENGTH)
    ref = ik.solve(goal, n, LENGTH, method=method)
    got = fk.solve_distributed(goal, n, LENGTH, symmetric=method == "symmetric")
    # a straight start: the goal, then the sweeps (no first backward pass)
    assert got.messages == (n - 1) * (1 + 2 * got.iterations)
    # a window per node that has a whole one, in each solving pass: the forward ones, or
    # those of the symmetric schedule's pass roles (the first sweep both ways, one a sweep
    # after it)
    windows = n - 3 + 1
    if method == "distributed":
        assert got.local_solves == got.iterations * windows
    else:
        assert got.local_solves % windows == 0
        assert got.iterations * windows <= got.local_solves <= (got.iterations + 1) * windows
    assert got.iterations == ref.iterations
    if got.iterations == ref.iterations:
        assert (got.messages, got.bytes, got.local_solves) == (
            ref.messages, ref.bytes, ref.local_solves)
    assert len(got.history) == got.iterations + 1
    assert got.history[-1] == pytest.approx(ref.history[-1], rel=0.5)


def test_a_straight_start_is_the_first_backward_pass_bit_for_bit():
    """From straight every node sets the suffix and values ahead the first backward pass
    would carry (rm_ik's straight_suffix): the solve is the same to the last bit. kappa0 =
    1e-9 rounds to 0 in Q16.16, so the chain starts straight but does not claim it, and
    measures with the first backward pass."""
    for name, n in (("c", 10), ("g", 57), ("d", 3), ("a", 2)):
        goal = configurations.get(name).goal(n, LENGTH)
        w = min(3, n)
        claimed = fk.solve_distributed(goal, n, LENGTH, window=w)
        measured = fk.solve_distributed(goal, n, LENGTH, window=w, kappa0=np.full(n, 1e-9))
        np.testing.assert_array_equal(claimed.kappa, measured.kappa)
        np.testing.assert_array_equal(claimed.tau, measured.tau)
        assert claimed.history == measured.history
        assert measured.messages - claimed.messages == n - 1  # the pass saved
        ref = ik.solve(goal, n, LENGTH, window=w)
        ref_measured = ik.solve(goal, n, LENGTH, window=w, kappa0=np.full(n, 1e-300))
        assert ref.iterations == ref_measured.iterations
        np.testing.assert_allclose(ref.kappa, ref_measured.kappa, rtol=0, atol=1e-6)


def test_same_first_sweep_as_float():
    """One sweep of one LM step per window from the same start: the C's values equal the
    float's to the wire's resolution (positions Q16.16 over a 1.5 m beam, weighted by
    ik.POSITION_WEIGHT: a 1.5e-5 m rounding of a prefix moves the next window's target by
    1e-4 of the weighted scale; over 20 windows the twists near the tip differ by ~1e-3)."""
    n = 30
    goal = configurations.get("c").goal(n, LENGTH)
    a = ik.solve(goal, n, LENGTH, max_iterations=1, local_iterations=1)
    b = fk.solve_distributed(goal, n, LENGTH, max_iterations=1, local_iterations=1,
                             symmetric=False)
    assert np.max(np.abs(a.kappa - b.kappa)) * LENGTH < 1e-3
    assert np.max(np.abs(a.tau - b.tau)) < 2e-3
    assert b.history[0] == pytest.approx(a.history[0], rel=1e-5)  # the same weighted error
    assert b.history[-1] == pytest.approx(a.history[-1], rel=1e-3)


def test_same_first_symmetric_sweep_error_as_float():
    """The same sweep in the symmetric schedule ends at the float's error to 1 %. Its
    values are not comparable one by one: the backward pass re-solves every window from
    the forward pass's result, and on a 30-element beam (60 unknowns for 6 rows) the
    wire's roundings (Q2.22 pose grid, 16-bit hints) pick other, equally good, values."""
    n = 30
    goal = configurations.get("c").goal(n, LENGTH)
    a = ik.solve(goal, n, LENGTH, method="symmetric", max_iterations=1, local_iterations=1)
    b = fk.solve_distributed(goal, n, LENGTH, max_iterations=1, local_iterations=1)
    assert b.history[0] == pytest.approx(a.history[0], rel=1e-5)
    assert len(a.history) == 3 and len(b.history) == 2  # per pass, per sweep
    assert b.history[-1] == pytest.approx(a.history[-1], rel=1e-2)
    assert b.history[-1] < 0.3 * b.history[0]


def test_position_weight_is_the_float_references():
    assert _native.load().lib.RM_IK_POSITION_WEIGHT == ik.POSITION_WEIGHT


def test_bend_limit_respected():
    n = 8
    goal = kin.pose([0.15, 0.0, 0.2])  # needs strong bending
    got = fk.solve_distributed(goal, n, LENGTH, planar=True, position_only=True,
                               theta_max=0.3)
    assert np.max(np.abs(got.kappa)) * LENGTH <= 0.3 + 1e-4


def test_unreachable_goal_reports_unreachable():
    n = 6
    goal = kin.pose([0.0, 0.0, 2.0 * n * LENGTH])
    got = fk.solve_distributed(goal, n, LENGTH, position_only=True)
    assert not got.converged
    assert got.status == "unreachable"
    assert got.position_error_m == pytest.approx(n * LENGTH, rel=1e-3)  # straight is best


def test_bad_arguments_raise_clear_errors():
    goal = configurations.get("c").goal(5, LENGTH)
    with pytest.raises(ValueError, match="window must be <= 3"):
        fk.solve_distributed(goal, 5, LENGTH, window=4)
    with pytest.raises(ValueError, match="unknown IK option"):
        fk.solve_distributed(goal, 5, LENGTH, dampnig=0.1)
    with pytest.raises(ValueError, match="length"):
        fk.solve_distributed(goal, 5, 3.0)
    with pytest.raises(ValueError, match="goal"):
        fk.solve_distributed(np.eye(3), 5, LENGTH)


@pytest.mark.parametrize("method", ["distributed", "symmetric"])
def test_every_configuration_converges_from_the_straight_start(method: str):
    """The firmware (C chain driver) from the default straight start, configurations a-j at
    n = 3, 5, 10, 30 (n = 100 .. 1,000: robomat bench quality), in both schedules; d at
    n = 10 needs the stall escape, taken on the same sweep as the float method's."""
    symmetric = method == "symmetric"
    for n in (3, 5, 10, 30):
        for name in "abcdefghij":
            goal = configurations.get(name).goal(n, LENGTH)
            got = fk.solve_distributed(goal, n, LENGTH, symmetric=symmetric)
            assert got.status == "converged", (n, name, got.status, got.iterations)
            assert got.escapes == (1 if (n, name) == (10, "d") else 0), (n, name)
    goal = configurations.get("d").goal(10, LENGTH)
    ref = ik.solve(goal, 10, LENGTH, method=method)
    got = fk.solve_distributed(goal, 10, LENGTH, symmetric=symmetric)
    assert (got.iterations, got.escapes) == (ref.iterations, ref.escapes) \
        == ((12, 1) if symmetric else (13, 1))


def test_simulated_mcus_escape_the_stall_bit_for_bit():
    """The escape lives in the C node step, so the simulated chain of MCUs (rm_node over
    the wire) takes it on the same sweep and ends in the same values as solve_distributed;
    the Python stepwise driver too."""
    from robomat.sim import Chain, solve

    n = 10
    goal = configurations.get("d").goal(n, LENGTH)
    chain = Chain(n)
    assert chain.beam.enumerate() == n
    res = solve(chain, goal, LENGTH)
    ref = fk.solve_distributed(goal, n, LENGTH)
    step = fk.solve_distributed_stepwise(goal, n, LENGTH)
    assert res.status == ref.status == step.status == "converged"
    assert res.sweeps == ref.iterations == step.iterations
    np.testing.assert_array_equal(res.kappa, ref.kappa)
    np.testing.assert_array_equal(res.tau, ref.tau)
    assert np.array_equal(step.kappa, ref.kappa) and step.history == ref.history


def test_unreachable_goals_escape_like_the_float_method():
    goal = kin.pose([0.2, 0.1, 0.6])  # beyond the 0.5 m beam: no escape
    got = fk.solve_distributed(goal, 10, LENGTH)
    assert (got.status, got.escapes) == ("unreachable", 0)
    goal = kin.pose([0.05, 0.0, 0.15])  # within reach, orientation not (test_ik)
    goal[:3, :3] = [[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]]
    got = fk.solve_distributed(goal, 5, LENGTH)
    ref = ik.solve(goal, 5, LENGTH)
    assert (got.status, got.escapes) == (ref.status, ref.escapes) == ("local_minimum", 2)


def test_stall_rule_ignores_late_and_repeated_suffixes(fw):
    """Every node keeps the stall rule from the suffixes it sees; one from an older sweep
    (late or repeated on a lossy link) is no progress information: it neither arms an
    escape nor (by a wrapped sweep difference) a local minimum."""
    ffi, lib = fw
    buf = ffi.new("uint8_t[]", lib.rm_ik_node_size())
    node = ffi.cast("rm_ik_node_t *", buf)
    opts = ffi.new("rm_ik_options_t *")
    lib.rm_ik_options_default(opts)
    opts.stall_sweeps = 2
    pair = ffi.new("rm_ik_pair_t *")
    assert lib.rm_ik_node_init(node, 1, 5, 3, int(LENGTH * 2**30), pair[0], opts) == 0
    goal = ffi.new("rm_ik_goal_msg_t *")
    goal.quat_q30[0] = 1 << 30
    goal.position_q16[0] = int(0.1 * 2**16)  # within the 0.25 m reach
    assert lib.rm_ik_set_goal(node, goal) == 0
    smsg = ffi.new("rm_ik_suffix_msg_t *")
    smsg.quat_q30[0] = 1 << 30

    def suffix(sweep: int) -> None:
        smsg.sweep, smsg.error_q24 = sweep, 1 << 24
        assert lib.rm_ik_on_suffix(node, smsg) == 0

    for sweep in (1, 2, 3):  # no progress after sweep 1: a stall at 3, the first escape
        suffix(sweep)
    assert (lib.rm_ik_node_escapes(node), lib.rm_ik_node_stalled(node)) == (1, 0)
    for sweep in (3, 1, 2):  # repeated, then late
        suffix(sweep)
    assert (lib.rm_ik_node_escapes(node), lib.rm_ik_node_stalled(node)) == (1, 0)
    # after an escape the next sweep's error is the first best: the second escape at 6,
    # then stalled at 9
    for sweep in (4, 5, 6, 7, 8):
        suffix(sweep)
    assert (lib.rm_ik_node_escapes(node), lib.rm_ik_node_stalled(node)) == (2, 0)
    suffix(9)
    assert (lib.rm_ik_node_escapes(node), lib.rm_ik_node_stalled(node)) == (2, 1)


@pytest.fixture(scope="module")
def fw():
    mod = _native.load()
    return mod.ffi, mod.lib


def test_node_handlers_reject_bad_input(fw):
    ffi, lib = fw
    buf = ffi.new("uint8_t[]", lib.rm_ik_node_size())
    node = ffi.cast("rm_ik_node_t *", buf)
    pair = ffi.new("rm_ik_pair_t *")
    length_q30 = int(LENGTH * 2**30)
    assert lib.rm_ik_node_init(node, 5, 5, 3, length_q30, pair[0], ffi.NULL) == lib.RM_ERR_INVAL
    assert lib.rm_ik_node_init(node, 0, 2, 3, length_q30, pair[0], ffi.NULL) == lib.RM_ERR_INVAL
    assert lib.rm_ik_node_init(node, 0, 5, 3, 0, pair[0], ffi.NULL) == lib.RM_ERR_RANGE
    # A beam beyond 2^30 m does not fit the Q32.32 positions.
    assert lib.rm_ik_node_init(node, 0, 2**30, 3, 2**30, pair[0], ffi.NULL) == lib.RM_ERR_RANGE
    opts = ffi.new("rm_ik_options_t *")
    lib.rm_ik_options_default(opts)
    opts.theta_max_rad_q28 = 4 << 28  # beyond pi
    assert lib.rm_ik_node_init(node, 0, 5, 3, length_q30, pair[0], opts) == lib.RM_ERR_RANGE
    assert lib.rm_ik_node_init(node, 0, 5, 3, length_q30, pair[0], ffi.NULL) == 0
    out = ffi.new("rm_ik_prefix_msg_t *")
    e = ffi.new("uint32_t *")
    d = ffi.new("uint8_t *")
    # No goal yet.
    assert lib.rm_ik_on_prefix(node, ffi.NULL, out, e, d) == lib.RM_ERR_INVAL
    goal = ffi.new("rm_ik_goal_msg_t *")
    goal.quat_q30[0] = 1 << 30
    goal.flags = 16  # bits 0-3: planar, position-only, straight start, symmetric
    assert lib.rm_ik_set_goal(node, goal) == lib.RM_ERR_INVAL
    goal.flags = lib.RM_IK_FLAG_PLANAR
    assert lib.rm_ik_set_goal(node, goal) == 0
    smsg = ffi.new("rm_ik_suffix_msg_t *")
    smsg.quat_q30[0] = 1 << 30
    smsg.ahead_count = 3
    assert lib.rm_ik_on_suffix(node, smsg) == lib.RM_ERR_INVAL
    pmsg = ffi.new("rm_ik_prefix_msg_t *")
    pmsg.window_count = 3
    assert lib.rm_ik_on_prefix(node, pmsg, out, e, d) == lib.RM_ERR_INVAL


def test_make_suffix_carries_the_values_ahead(fw):
    """Node j sends q_j .. q_{j+m-2} and T_{j+m-1} @ suffix (ik.Node.make_suffix)."""
    ffi, lib = fw
    n, m = 6, 3
    size = lib.rm_ik_node_size()
    buf = ffi.new("uint8_t[]", size * n)
    nodes = ffi.cast("rm_ik_node_t *", buf)
    pair = ffi.new("rm_ik_pair_t *")
    kappa = [2.0, -3.0, 4.0, 1.0, -1.0, 5.0]
    tau = [0.1, 0.2, -0.3, 0.4, 0.5, -0.6]
    for i in range(n):
        pair.kappa_q16 = int(round(kappa[i] * 2**16))
        pair.tau_q16 = int(round(tau[i] * 2**16))
        assert lib.rm_ik_node_init(lib.rm_ik_node_at(nodes, i), i, n, m,
                                   int(round(LENGTH * 2**30)), pair[0], ffi.NULL) == 0
    smsg = ffi.new("rm_ik_suffix_msg_t *")
    for j in range(n - 1, 0, -1):
        lib.rm_ik_make_suffix(lib.rm_ik_node_at(nodes, j), 123, 1, 7, smsg)
        assert smsg.ahead_count == min(n - j, m - 1)
        assert [smsg.ahead[i].kappa_q16 / 2**16 for i in range(smsg.ahead_count)] == \
            pytest.approx(kappa[j:j + smsg.ahead_count], abs=1e-5)
        assert (smsg.error_q24, smsg.done, smsg.sweep) == (123, 1, 7)
        # The suffix pose: elements j+m-1 .. n-1.
        first = j + m - 1
        want = kin.tip_pose(kappa[first:], tau[first:], LENGTH) if first < n else np.eye(4)
        quat = np.array([smsg.quat_q30[i] for i in range(4)]) / 2**30
        pos = np.array([smsg.position_q16[i] for i in range(3)]) / 2**16
        got = ik.pose_from_wire(quat, pos)
        assert np.max(np.abs(got - want)) < 3e-5
        assert lib.rm_ik_on_suffix(lib.rm_ik_node_at(nodes, j - 1), smsg) == 0


def _chain_steps(ffi, lib, nodes, n, goal_msg, sweeps, record):
    """ik._solve_distributed as a generator: yields after every handler call, so several
    chains can be interleaved call by call."""
    for i in range(n):
        assert lib.rm_ik_set_goal(lib.rm_ik_node_at(nodes, i), goal_msg) == 0
        yield
    smsg = ffi.new("rm_ik_suffix_msg_t *")
    pin = ffi.new("rm_ik_prefix_msg_t *")
    pout = ffi.new("rm_ik_prefix_msg_t *")
    e = ffi.new("uint32_t *")
    d = ffi.new("uint8_t *")

    def backward(err, done, sweep):
        for j in range(n - 1, 0, -1):
            lib.rm_ik_make_suffix(lib.rm_ik_node_at(nodes, j), err, done, sweep, smsg)
            yield
            assert lib.rm_ik_on_suffix(lib.rm_ik_node_at(nodes, j - 1), smsg) == 0
            yield

    yield from backward(lib.RM_IK_ERROR_UNMEASURED, 0, 0)
    for sweep in range(1, sweeps + 1):
        for i in range(n):
            msg = ffi.NULL if i == 0 else pin
            if i:
                pin.sweep = sweep
            rc = lib.rm_ik_on_prefix(lib.rm_ik_node_at(nodes, i), msg, pout, e, d)
            assert rc >= 0
            ffi.memmove(pin, pout, ffi.sizeof("rm_ik_prefix_msg_t"))
            yield
        record.append(int(e[0]))
        yield from backward(int(e[0]), int(d[0]), sweep)


def test_thousand_contexts_do_not_interfere(fw):
    """1,000 node contexts (100 chains of 10) in one process: running the chains
    interleaved, one handler call at a time, gives exactly the sequential result."""
    ffi, lib = fw
    chains, n, sweeps = 100, 10, 3
    size = lib.rm_ik_node_size()
    rng = np.random.default_rng(5)
    goals = []
    for _ in range(chains):
        k = rng.uniform(-8, 8, n)
        t = rng.uniform(-math.pi, math.pi, n)
        g = ffi.new("rm_ik_goal_msg_t *")
        quat, pos = ik.pose_to_wire(kin.tip_pose(k, t, LENGTH))
        for i in range(4):
            g.quat_q30[i] = int(round(quat[i] * 2**30))
        for i in range(3):
            g.position_q16[i] = int(round(pos[i] * 2**16))
        goals.append(g)

    def fresh():
        buf = ffi.new("uint8_t[]", size * n * chains)
        base = ffi.cast("rm_ik_node_t *", buf)
        pair = ffi.new("rm_ik_pair_t *")
        for c in range(chains):
            for i in range(n):
                node = lib.rm_ik_node_at(base, c * n + i)
                assert lib.rm_ik_node_init(node, i, n, 3, int(LENGTH * 2**30), pair[0],
                                           ffi.NULL) == 0
        return buf, base

    def values(base):
        return [(lib.rm_ik_node_value(lib.rm_ik_node_at(base, j)).kappa_q16,
                 lib.rm_ik_node_value(lib.rm_ik_node_at(base, j)).tau_q16)
                for j in range(n * chains)]

    buf_a, base_a = fresh()
    seq_errors = []
    for c in range(chains):
        rec: list[int] = []
        for _ in _chain_steps(ffi, lib, lib.rm_ik_node_at(base_a, c * n), n, goals[c],
                              sweeps, rec):
            pass
        seq_errors.append(rec)
    buf_b, base_b = fresh()
    inter_errors = [[] for _ in range(chains)]
    running = [_chain_steps(ffi, lib, lib.rm_ik_node_at(base_b, c * n), n, goals[c], sweeps,
                            inter_errors[c]) for c in range(chains)]
    while running:
        running = [g for g in running if next(g, StopIteration) is not StopIteration]
    assert values(base_a) == values(base_b)
    assert seq_errors == inter_errors
    assert len({tuple(e) for e in seq_errors}) > chains // 2  # the chains really differ


def test_runs_clean_under_asan_and_ubsan():
    """The kinematics and a whole distributed solve, in a subprocess that loads the
    -fsanitize=address,undefined build of the core."""
    script = (
        "import numpy as np\n"
        "from robomat.reference import configurations\n"
        "from robomat.firmware import kinematics as fk\n"
        "g = configurations.get('c').goal(12, 0.05)\n"
        "for planar in (False, True):\n"
        "    r = fk.solve_distributed(g, 12, 0.05, planar=planar)\n"
        "    s = fk.solve_distributed_stepwise(g, 12, 0.05, window=2, position_only=True)\n"
        "fk.tip_pose(np.linspace(-9, 9, 300), np.linspace(-30, 30, 300), 0.05)\n"
        "fk.element_transform(79.0, -3.0, 0.05)\n"
        "print('ok', r.status)\n")
    result = subprocess.run([sys.executable, "-c", script], env=_native.sanitizer_env(),
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    assert result.stdout.startswith("ok")


def test_a_carrying_pass_moves_no_value(fw):
    """After the first sweep the symmetric schedule's forward passes only carry (node 0's
    pass roles): every node keeps its committed value bit for bit (the hints, 16-bit codes,
    are not taken), and only the backward pass after it solves."""
    ffi, lib = fw
    n = 12
    goal = configurations.get("a").goal(n, LENGTH)
    chain = fk._Chain(goal, n, LENGTH, 3, None, None, True, False, {})
    for i in range(n):
        assert lib.rm_ik_set_goal(chain.node(i), chain.goal_msg) == 0
    err, done = ffi.new("uint32_t *"), ffi.new("uint8_t *")
    msgs = [ffi.new("rm_ik_pass_msg_t *"), ffi.new("rm_ik_pass_msg_t *")]

    def forward() -> None:
        msg = ffi.NULL
        for i in range(n):
            assert lib.rm_ik_on_forward(chain.node(i), msg, msgs[i % 2], err, done) >= 0
            msg = msgs[i % 2]

    def backward() -> None:
        msg = ffi.NULL
        for j in range(n - 1, -1, -1):
            assert lib.rm_ik_on_backward(chain.node(j), msg, msgs[j % 2], err, done) >= 0
            msg = msgs[j % 2]

    forward()
    backward()
    before = chain.values()
    solves = chain.local_solves()
    forward()  # sweep 2: carries
    assert msgs[(n - 2) % 2].flags & lib.RM_IK_PASS_CARRY_FORWARD
    after = chain.values()
    np.testing.assert_array_equal(after[0], before[0])
    np.testing.assert_array_equal(after[1], before[1])
    assert chain.local_solves() == solves
    backward()  # and the backward pass solves
    assert chain.local_solves() == solves + (n - 3 + 1)
