"""Lossy links give the same answer (issue 10, requirement 2): the whole run before the
beam moves (enumeration confirmed by a second pass, every calibration table uploaded,
the IK on the MCUs) with every link corrupting and dropping frames at the same rate.
The loss sweep of `robomat bench sim` carries this on to p = 0.3 and to CAN at 0.2."""

from __future__ import annotations

import pytest

from robomat.bench.link_loss import calibration_for, lossy_run

N = 10
SEEDS = range(5)


@pytest.fixture(scope="module")
def cal():
    return calibration_for(N)


@pytest.fixture(scope="module")
def clean_kappa(cal) -> list[float]:
    ref = lossy_run(N, 0.0, 0, cal)
    assert ref["status"] == "converged" and ref["link"]["retransmits"] == 0
    return ref["kappa"]


@pytest.mark.parametrize("bus", ["uart", "can"])
def test_ten_percent_loss_on_every_link_gives_the_clean_curvatures_bit_for_bit(
        cal, clean_kappa, bus: str) -> None:
    runs = [lossy_run(N, 0.1, seed, cal, bus=bus) for seed in SEEDS]
    for seed, run in zip(SEEDS, runs, strict=True):
        assert run["error"] == "" and run["status"] == "converged", (seed, run["error"])
        assert run["kappa"] == clean_kappa, seed
        assert run["injected"]["corrupt"] > 0 and run["injected"]["drop"] > 0
        assert run["link"]["retransmits"] > 0
        # a payload a full send queue dropped is made good by sending the table again
        assert run["upload_retries"] >= (run["dropped"] > 0)
    if bus == "uart":  # seed 1 drops two payloads at node 0: the retry path really runs
        assert runs[1]["dropped"] == 2 and runs[1]["upload_retries"] >= 1


def test_twenty_percent_loss_converges_on_at_least_four_of_five_seeds(cal, clean_kappa):
    runs = [lossy_run(N, 0.2, seed, cal) for seed in SEEDS]
    good = [r for r in runs if r["status"] == "converged" and r["kappa"] == clean_kappa]
    assert len(good) >= 4, [r["error"] for r in runs]


def test_beyond_what_the_links_carry_the_line_gives_their_loss_and_counters(cal):
    run = lossy_run(N, 0.4, 0, cal)
    assert run["status"] == "failed"
    assert "the links corrupted 4" in run["error"]  # 40-odd per cent, measured
    for counter in ("frames received", "corrupt", "retransmitted", "timeouts", "NAKs",
                    "injected: corrupt"):
        assert counter in run["error"]
    assert "\n" not in run["error"]
