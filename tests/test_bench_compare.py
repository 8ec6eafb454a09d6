"""``robomat bench compare``: a quick run without the optional solvers (they are notes, not
failures), the equivalent revolute chain of Pinocchio and ikpy where they are installed."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from robomat import cli
from robomat.bench import compare
from robomat.reference import kinematics as kin


def test_quick_run_without_pinocchio_and_ikpy_says_so(
        tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    real = compare._import

    def missing(name: str) -> tuple[object, str]:
        if name.startswith(("pinocchio", "ikpy")):
            return None, f"ModuleNotFoundError: No module named '{name}'"
        return real(name)

    monkeypatch.setattr(compare, "_import", missing)
    status = cli.main(["bench", "compare", "--quick", "--out", str(tmp_path), "--sizes", "10",
                       "--solvers", "pinocchio", "numpy", "ikpy"])
    assert status == 0
    out = capsys.readouterr()
    assert "pinocchio: skipped (not installed" in out.out
    assert "ikpy: skipped (not installed" in out.out
    assert "no pinocchio column" in out.err
    data = json.loads((tmp_path / "compare.json").read_text())
    assert set(data["skipped"]) == {"pinocchio", "ikpy"}
    rows = {(r["mode"], r["solver"]): r for r in data["summary"]}
    assert set(rows) == {("position", "numpy"), ("pose", "numpy")}
    assert all(r["converged"] == r["trials"] == 1 for r in rows.values())
    assert (tmp_path / "compare.png").stat().st_size > 10_000
    assert (tmp_path / "compare.md").read_text().startswith("position-only goals")


def test_pinocchio_memory_estimate_is_cubic_in_the_dof() -> None:
    # Measured RSS of model.createData(): 0.51 GB at n = 100, 4.0 GB at 200, 13.4 GB at 300.
    assert compare.pinocchio_bytes(100) == pytest.approx(0.512e9)
    assert compare.pinocchio_bytes(300) == pytest.approx(13.8e9, rel=0.01)


def _bent(n: int, theta_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """(beam kappa [1/m] for l = 0.05, joint vector [tau_0, theta_0, ...]) of a beam bent
    by theta in every element with a twist of 0.3 rad at every second element."""
    tau = np.where(np.arange(n) % 2 == 0, 0.3, 0.0)
    theta = np.full(n, theta_rad)
    q = np.empty(2 * n)
    q[0::2], q[1::2] = tau, theta
    return theta / 0.05, q


def test_pinocchio_chain_matches_the_beam_to_second_order() -> None:
    pin = pytest.importorskip("pinocchio")
    n, length = 8, 0.05
    model, tip = compare.pinocchio_model(pin, n, length)
    data = model.createData()
    for theta in (0.0, 0.01, 0.1):
        kappa, q = _bent(n, theta)
        pin.framesForwardKinematics(model, data, q)
        pose = data.oMf[tip]
        beam = kin.tip_pose(kappa, q[0::2], length)
        # Same rotation exactly (both turn by theta about the twisted y axis); lever arms of
        # the point joint and the arc differ by about theta^2 / 24 of an element each.
        np.testing.assert_allclose(pose.rotation, beam[:3, :3], atol=1e-12)
        gap_m = float(np.linalg.norm(pose.translation - beam[:3, 3]))
        assert gap_m <= n * length * (theta * theta / 12.0) + 1e-12
    assert math.isclose(float(pose.translation[2]), float(beam[2, 3]), rel_tol=1e-2)


def test_pinocchio_dls_meets_the_shared_tolerances() -> None:
    pin = pytest.importorskip("pinocchio")
    n, length = 10, 0.05
    kappa, q = _bent(n, 0.15)
    goal = kin.tip_pose(kappa, q[0::2], length)
    solve = compare._pinocchio(pin, n, length, dt=1.0, damping=1e-12)
    for position_only in (True, False):
        res = solve(goal, position_only)
        assert res.converged and 1 <= res.iterations <= 20
        assert res.position_error_m <= 1e-3 * n * length
        assert position_only or res.orientation_error_rad <= 1e-3


def test_ikpy_chain_is_the_same_chain() -> None:
    pytest.importorskip("ikpy")
    pin = pytest.importorskip("pinocchio")
    n, length = 6, 0.05
    chain = compare.ikpy_chain(n, length)
    model, tip = compare.pinocchio_model(pin, n, length)
    data = model.createData()
    _, q = _bent(n, 0.2)
    pin.framesForwardKinematics(model, data, q)
    full = np.concatenate([[0.0], q, [0.0]])
    np.testing.assert_allclose(chain.forward_kinematics(full)[:3, 3],
                               data.oMf[tip].translation, atol=1e-12)


def test_quick_run_times_the_c_path_against_its_reference(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["bench", "compare", "--quick", "--out", str(tmp_path), "--sizes", "10",
                     "--modes", "pose", "--solvers", "robomat", "numpy"]) == 0
    capsys.readouterr()
    data = json.loads((tmp_path / "compare.json").read_text())
    trials = {t["solver"]: t for t in data["trials"]}
    assert (trials["robomat"]["backend"], trials["numpy"]["backend"]) == ("c", "numpy")
    assert trials["robomat"]["converged"] and trials["numpy"]["converged"]
    assert trials["robomat"]["iterations"] == trials["numpy"]["iterations"]
