"""Both IK methods on random reachable goals; bad input; unreachable goals; the CLI's JSON."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from robomat.reference import configurations, ik
from robomat.reference import kinematics as kin

L = 0.05


def random_reachable(rng: np.random.Generator, n: int, planar: bool) -> np.ndarray:
    """Tip pose of a random configuration within 60 % of the bend limit."""
    kappa = rng.uniform(-0.6, 0.6, n) * 0.5 / L
    tau = np.zeros(n) if planar else rng.uniform(-0.6, 0.6, n)
    return kin.tip_pose(kappa, tau, L)


@pytest.mark.parametrize("method", ["distributed", "centralized"])
@pytest.mark.parametrize("planar", [False, True])
@pytest.mark.parametrize("position_only", [False, True])
def test_converges_on_random_reachable_goals(method: str, planar: bool,
                                             position_only: bool) -> None:
    rng = np.random.default_rng(11)
    solved = 0
    trials = 8
    for trial in range(trials):
        n = 6 + 3 * trial
        goal = random_reachable(rng, n, planar)
        res = ik.solve(goal, n, L, method=method, planar=planar, position_only=position_only)
        # The reported errors are the true errors of the returned configuration.
        dp, dw = kin.pose_error(kin.tip_pose(res.kappa, res.tau, L), goal)
        assert res.position_error_m == pytest.approx(dp, abs=1e-12)
        assert res.orientation_error_rad == pytest.approx(dw, abs=1e-12)
        assert np.all(np.abs(res.kappa * L) <= 0.5 + 1e-12)
        if planar:
            assert np.all(res.tau == 0.0)
        if res.converged:
            solved += 1
            assert res.status == "converged"
            assert dp <= 1e-3 * n * L
            if not position_only:
                assert dw <= 1e-3
    assert solved == trials


def test_distributed_counts_messages_per_sweep() -> None:
    goal = configurations.get("c").goal(10, L)
    res = ik.solve(goal, 10, L, method="distributed")
    assert res.converged
    # from straight: goal broadcast + 2 passes per sweep, each n - 1 messages
    assert res.messages == (10 - 1) * (1 + 2 * res.iterations)
    per_sweep = (ik.prefix_message_bytes(3) + ik.suffix_message_bytes(3)) * 9
    assert res.bytes == ik.goal_message_bytes() * 9 + per_sweep * res.iterations
    # from a bent start the first backward pass distributes the start's suffixes
    bent = ik.solve(goal, 10, L, method="distributed", kappa0=np.full(10, 0.1))
    assert bent.messages == (10 - 1) * (2 + 2 * bent.iterations)
    fixed = (ik.goal_message_bytes() + ik.suffix_message_bytes(3)) * 9
    assert bent.bytes == fixed + per_sweep * bent.iterations
    # at most one window solve per window owner per sweep
    assert res.local_solves <= (10 - 3 + 1) * res.iterations


def test_local_solves_per_node_per_sweep_do_not_depend_on_n() -> None:
    ratios = []
    for n in (10, 40):
        goal = configurations.get("a").goal(n, L * 10 / n)
        res = ik.solve(goal, n, L * 10 / n, method="distributed", max_iterations=2,
                       stall_iterations=10)
        ratios.append(res.local_solves / (n * res.iterations))
    assert ratios[0] == pytest.approx((10 - 2) / 10)
    assert ratios[1] == pytest.approx((40 - 2) / 40)


def test_window_equal_to_n_is_one_solve_per_sweep() -> None:
    goal = configurations.get("a").goal(3, L)
    res = ik.solve(goal, 3, L, window=3)
    assert res.converged
    assert res.local_solves == res.iterations


def test_unreachable_goal_returns_best_with_status() -> None:
    n = 5
    res = ik.solve(kin.pose([0.0, 0.0, 2 * n * L]), n, L, position_only=True)
    assert not res.converged
    assert res.status == "unreachable"
    # the best it can do is stretch straight toward the goal
    assert res.position_error_m == pytest.approx(n * L, rel=1e-6)


def test_planar_goal_out_of_plane_is_unreachable() -> None:
    goal = random_reachable(np.random.default_rng(2), 8, planar=False)
    res = ik.solve(goal, 8, L, planar=True)
    assert res.status == "unreachable"
    assert np.all(res.tau == 0.0)


def test_already_at_goal_converges_without_moving() -> None:
    goal = kin.tip_pose(np.zeros(6), np.zeros(6), L)
    for method in ("distributed", "centralized"):
        res = ik.solve(goal, 6, L, method=method)
        assert res.converged
        np.testing.assert_allclose(res.kappa, 0.0, atol=1e-12)


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"n": 0}, "n must be >= 1"),
    ({"n": 2.5}, "n must be an integer"),
    ({"length": 0.0}, "length must be > 0"),
    ({"length": math.nan}, "length must be finite"),
    ({"window": 0}, "window must be in 1..n"),
    ({"window": 7}, "window must be in 1..n = 1..6"),
    ({"kappa0": np.zeros(5)}, r"kappa0 must have shape \(6,\)"),
    ({"tau0": np.full(6, np.nan)}, "tau0 contains NaN"),
    ({"goal": np.eye(3)}, "4x4"),
    ({"goal": np.full((4, 4), np.nan)}, "NaN"),
    ({"goal": np.diag([1.0, 1.0, 2.0, 1.0])}, "not orthonormal"),
    ({"goal": np.diag([1.0, 1.0, -1.0, 1.0])}, "reflection"),
    ({"method": "magic"}, "method must be one of"),
    ({"theta_max": 4.0}, r"theta_max must be in \(0, pi\]"),
    ({"bogus_option": 1}, "unknown IK option"),
])
def test_bad_input_names_value_and_limit(kwargs: dict, message: str) -> None:
    args = {"goal": kin.pose([0.0, 0.05, 0.25]), "n": 6, "length": L}
    args.update(kwargs)
    with pytest.raises(ValueError, match=message):
        ik.solve(args.pop("goal"), args.pop("n"), args.pop("length"), **args)


def test_configurations_cover_a_to_j_with_d_and_e_at_the_bend_limit() -> None:
    configs = configurations.load()
    assert sorted(configs) == list("abcdefghij")
    for name, cfg in configs.items():
        for n in (7, 50):
            kappa, tau = cfg.profile(n, L)
            assert kappa.shape == tau.shape == (n,)
            assert np.all(np.abs(kappa * L) <= 0.5 + 1e-12), name
    for name in "de":
        kappa, _ = configs[name].profile(20, L)
        np.testing.assert_allclose(np.abs(kappa * L), 0.5)
    # g-j are discontinuous: some jump between neighbours is much larger than in a-f.
    for name in "ghij":
        kappa, tau = configs[name].profile(200, L)
        assert max(np.max(np.abs(np.diff(kappa * L))), np.max(np.abs(np.diff(tau)))) > 0.1
    for name in "abcdef":
        kappa, tau = configs[name].profile(200, L)
        assert max(np.max(np.abs(np.diff(kappa * L))), np.max(np.abs(np.diff(tau)))) < 0.05


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "robomat", *args], capture_output=True,
                          text=True, timeout=120)


def test_cli_json_has_the_result_fields(tmp_path) -> None:  # noqa: ANN001
    plot = tmp_path / "ik.png"
    out = run_cli("ik", "--nodes", "8", "--config", "g", "--json", "--plot", str(plot))
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    for key in ("kappa", "tau", "converged", "status", "iterations", "local_solves",
                "position_error_m", "orientation_error_rad", "elapsed_s", "messages", "bytes"):
        assert key in data
    assert data["converged"] is True and data["status"] == "converged"
    assert len(data["kappa"]) == 8
    assert plot.stat().st_size > 10_000


def test_cli_centralized_explicit_goal() -> None:
    out = run_cli("ik", "--nodes", "10", "--method", "centralized", "--goal", "0.1", "0",
                  "0.45", "--json")
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert data["position_only"] is True
    assert data["position_error_m"] <= 1e-3 * 10 * L


@pytest.mark.parametrize(("args", "message"), [
    (["--nodes", "0", "--config", "a"], "--nodes/-n: must be in 1..100000, got 0"),
    (["--nodes", "5", "--config", "z"], "invalid choice: 'z'"),
    (["--nodes", "5", "--goal", "nan", "0", "0"], "--goal: must be in -32767..32767 m, got 'nan'"),
    (["--nodes", "5", "--config", "a", "--rotvec", "0", "0", "1"], "--rotvec goes with --goal"),
])
def test_cli_bad_input_is_one_clear_line(args: list[str], message: str) -> None:
    out = run_cli("ik", *args)
    assert out.returncode == 2
    assert message in out.stderr
    assert len(out.stderr.splitlines()) == 1
    assert "Traceback" not in out.stderr


def test_cli_unreachable_exits_non_zero() -> None:
    out = run_cli("ik", "--nodes", "4", "--goal", "0", "0", "1.0", "--json")
    assert out.returncode == 1
    assert json.loads(out.stdout)["status"] == "unreachable"


@pytest.mark.parametrize("name", ["d", "e"])
def test_goals_at_the_bend_limit_are_reached_from_random_starts(name: str) -> None:
    # d and e put every element at the limit: the goal is an extreme point of the
    # workspace, reached only if the active set frees the elements one after another.
    n = 10
    goal = configurations.get(name).goal(n, L)
    rng = np.random.default_rng(0)
    solved = 0
    for _ in range(6):
        kappa0 = rng.uniform(-10, 10, n)
        tau0 = rng.uniform(-math.pi, math.pi, n)
        res = ik.solve(goal, n, L, method="distributed", kappa0=kappa0, tau0=tau0)
        solved += res.converged
    assert solved >= 5


# ------------------------------------------------------- the straight start (issue 14)

STRAIGHT_START_NODES = (3, 5, 10, 30)  # n = 100 .. 1,000: robomat bench quality


@pytest.mark.parametrize("method", ["distributed", "centralized"])
def test_every_configuration_converges_from_the_straight_start(method: str) -> None:
    """The default start (straight) reaches every configuration's tip a-j: d at n = 10
    needs the stall escape (ik.MAX_ESCAPES), the others do not."""
    escaped = []
    for n in STRAIGHT_START_NODES:
        for name in "abcdefghij":
            goal = configurations.get(name).goal(n, L)
            res = ik.solve(goal, n, L, method=method)
            assert res.status == "converged", (n, name, res.status, res.iterations)
            if res.escapes:
                escaped.append((n, name))
    assert escaped == [(10, "d")]


@pytest.mark.parametrize("method", ["distributed", "centralized"])
def test_stall_escape_is_what_rescues_configuration_d(method: str,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    """d at n = 10 curls 5 rad: the rotation log pulls a straight beam the short way round
    into the bend limit on the wrong side. One mirror of the bends gets out of it; without
    escapes the same solve ends in a local minimum 0.25 m from the goal."""
    goal = configurations.get("d").goal(10, L)
    res = ik.solve(goal, 10, L, method=method)
    assert (res.status, res.escapes) == ("converged", 1)
    monkeypatch.setattr(ik, "MAX_ESCAPES", 0)
    stuck = ik.solve(goal, 10, L, method=method)
    assert (stuck.status, stuck.escapes) == ("local_minimum", 0)
    assert stuck.position_error_m > 0.2


def test_goal_beyond_reach_takes_no_escape() -> None:
    goal = kin.pose([0.2, 0.1, 0.6])  # beyond the 0.5 m beam
    for method in ("distributed", "centralized"):
        res = ik.solve(goal, 10, L, method=method)
        assert (res.status, res.escapes) == ("unreachable", 0)


@pytest.mark.parametrize("method", ["distributed", "centralized"])
def test_unreachable_within_reach_escapes_twice_then_stops(method: str) -> None:
    """A goal within reach whose orientation needs more bending than the limit allows
    (pointing back at the base: pi of bending, 2.5 rad possible): both escapes are spent,
    then a local minimum; the centralized method returns the best pose of all of them."""
    n = 5
    goal = kin.pose([0.05, 0.0, 0.15])
    goal[:3, :3] = [[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]]
    res = ik.solve(goal, n, L, method=method)
    assert (res.status, res.escapes) == ("local_minimum", ik.MAX_ESCAPES)
    if method == "centralized":
        prob = ik._problem(goal, n, L, ik.IKOptions())
        final = math.sqrt(prob.cost(kin.tip_pose(res.kappa, res.tau, L)))
        assert final == pytest.approx(min(res.history), rel=1e-12)


# ------------------------------------------------------------------ the symmetric schedule


@pytest.mark.parametrize("name", ["a", "c", "g", "j"])
def test_symmetric_converges_in_no_more_passes_than_the_forward_method(name: str) -> None:
    """Every pass solves, so at n = 100 the symmetric schedule needs at most the sweeps of
    the forward one (each sweep two passes either way), and its measured errors never rise
    from one pass to the next (exact block-coordinate steps; a done pass repeats the last)."""
    n = 100
    goal = configurations.get(name).goal(n, L)
    fwd = ik.solve(goal, n, L)
    sym = ik.solve(goal, n, L, method="symmetric")
    assert fwd.converged and sym.converged and sym.method == "symmetric"
    assert sym.iterations <= fwd.iterations
    assert sym.position_error_m <= 1e-3 * n * L and sym.orientation_error_rad <= 1e-3
    steps = np.diff(sym.history)
    assert np.all(steps <= 1e-12 * np.array(sym.history[:-1]))
    assert sym.messages == (n - 1) * (1 + 2 * sym.iterations)


def test_symmetric_from_a_bent_start_and_with_an_escape() -> None:
    """From a bent start a carrying pass distributes the start's suffixes first; d at n = 10
    needs a stall escape (as with the forward method) and still converges."""
    n = 10
    goal = configurations.get("c").goal(n, L)
    bent = ik.solve(goal, n, L, method="symmetric", kappa0=np.full(n, 0.5))
    assert bent.converged
    assert bent.messages == (n - 1) * (2 + 2 * bent.iterations)
    d = ik.solve(configurations.get("d").goal(n, L), n, L, method="symmetric")
    assert d.converged and d.escapes == 1


def test_symmetric_stops_at_a_stall() -> None:
    """A goal out of reach stalls: node 0 ends the solve there (status unreachable), not
    after max_sweeps, no later than the forward method does."""
    n = 10
    goal = configurations.get("c").goal(n, L)
    goal[:3, 3] *= 3.0  # three times farther than the beam reaches
    sym = ik.solve(goal, n, L, method="symmetric")
    fwd = ik.solve(goal, n, L)
    assert sym.status == fwd.status == "unreachable"
    assert sym.iterations <= fwd.iterations < 100
