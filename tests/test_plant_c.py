"""The plant's C path (host/csrc/rm_plant.c) against its numpy reference (robomat.sim.plant):
the step and the ADC reading operation for operation, the ADC noise drawn in blocks, and
the fused coupling call on a chain's boards."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from robomat.errors import InputError
from robomat.sim import Chain
from robomat.sim import plant as plant_mod
from robomat.sim.plant import NOISE_BLOCK_READINGS, BeamPlant, adc_ratio_from_temperature

STATE = ("_temp_c", "_temp_eff_c", "_kappa", "_frozen", "_e_p")

pytestmark = pytest.mark.skipif(plant_mod.kernel() is None, reason="rm_plant.c does not build")


def drive(plants: list[BeamPlant], steps: int,
          seed: int = 0) -> tuple[list[list[np.ndarray]], list[float]]:
    """The same random inputs into every plant: full heating through the melt under
    either tendon, cooling, partial duties, no tension, a second dt, a set_state midway.
    Returns each plant's ADC codes after every step, and the first plant's hottest
    element after every step [C]."""
    rng = np.random.default_rng(seed)
    n = plants[0].n
    codes: list[list[np.ndarray]] = [[] for _ in plants]
    hottest = []
    for k in range(steps):
        phase = (k // 400) % 4
        if phase == 0:
            duty = rng.uniform(0.6, 1.0, n)   # heats past 60 C: the PCL melts
        elif phase == 1:
            duty = np.zeros(n)                # cools: the crystals grow back, frozen shape
        elif phase == 2:
            duty = rng.uniform(0.0, 0.45, n)  # around the softening midpoint
        else:
            duty = rng.integers(0, 32768, n)  # Q15 integers
        tension = float(rng.uniform(0.0, 8.0))
        f_pos, f_neg = (tension, 0.0) if (k // 57) % 2 else (0.0, tension)
        if k % 13 == 0:
            f_pos = f_neg = 0.0
        if k % 29 == 0:
            f_pos, f_neg = 3.0, 3.0
        dt = 3.0 if k % 17 == 0 else 1.0
        if k == steps // 2:
            temps, kappa = rng.uniform(25.0, 70.0, n), rng.uniform(-5.0, 5.0, n)
            for p in plants:
                p.set_state(temperatures_c=temps, kappa_per_m=kappa)
        for p, out in zip(plants, codes, strict=True):
            p.step(dt, duty, f_pos, f_neg)
            out.append(p.adc_counts())
        hottest.append(float(plants[0].temperatures_c.max()))
    return codes, hottest


def assert_state_close(c: BeamPlant, ref: BeamPlant) -> None:
    # rtol 1e-12, and 1e-12 of the quantity's own scale near zero (the bend limit for
    # curvatures, the cold modulus for e_p): a small curvature is the difference of two
    # nearly equal terms, whose last bits carry libm's differences from numpy's
    lim = ref.params.bend_limit_per_m
    scales = {"_kappa": lim, "_frozen": lim, "_e_p": ref.params.modulus_cold_mpa * 1e6}
    for name in STATE:
        got, want = getattr(c, name), getattr(ref, name)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * scales.get(name, 0.0),
                                   err_msg=name)


def test_c_step_and_reading_follow_numpy_to_1e_12_and_code_for_code() -> None:
    c, ref = BeamPlant(40, seed=7), BeamPlant(40, seed=7, native=False)
    codes, hottest = drive([c, ref], 3200)
    assert c._c is not None and ref._c is None       # each ran the path it was meant to
    assert_state_close(c, ref)
    for got, want in zip(*codes, strict=True):
        np.testing.assert_array_equal(got, want)
    assert c.energy_j == ref.energy_j and c.time_s == ref.time_s
    # the run covered what it claims: melted and cooled again, shapes frozen both ways
    assert max(hottest[:400]) > 70.0 and min(hottest[400:800]) < 40.0
    assert np.any(ref._frozen > 0.5) and np.any(ref._frozen < -0.5)


class _LibmNumpy:
    """numpy, except that exp, tanh and arctanh are libm's (math's), element by element."""

    def __getattr__(self, name: str) -> Any:
        return getattr(np, name)

    @staticmethod
    def _apply(f: Any, x: Any, out: np.ndarray | None = None) -> Any:
        arr = np.asarray(x, dtype=float)
        res = np.array([f(v) for v in arr.ravel().tolist()]).reshape(arr.shape)
        if out is None:
            return res
        out[...] = res
        return out

    def exp(self, x: Any, out: np.ndarray | None = None) -> Any:
        return self._apply(math.exp, x, out)

    def tanh(self, x: Any, out: np.ndarray | None = None) -> Any:
        return self._apply(math.tanh, x, out)

    def arctanh(self, x: Any, out: np.ndarray | None = None) -> Any:
        return self._apply(math.atanh, x, out)


def test_with_libms_functions_numpy_and_c_agree_bit_for_bit(monkeypatch: Any) -> None:
    # The C is the numpy code operation for operation: all that separates them is libm's
    # exp/tanh/atanh against numpy's, so with libm's in numpy the two are equal exactly.
    c, ref = BeamPlant(12, seed=3), BeamPlant(12, seed=3, native=False)
    for p in (c, ref):  # the per-dt decay factors, computed once with numpy's exp by both
        p.step(1.0, 0.0)
        p.step(3.0, 0.0)
    monkeypatch.setattr(plant_mod, "np", _LibmNumpy())
    codes, hottest = drive([c, ref], 1200, seed=4)
    assert max(hottest) > 70.0
    for name in STATE:
        np.testing.assert_array_equal(getattr(c, name), getattr(ref, name), err_msg=name)
    for got, want in zip(*codes, strict=True):
        np.testing.assert_array_equal(got, want)
    assert c.energy_j == ref.energy_j


def test_noise_blocks_give_the_codes_of_one_draw_per_reading() -> None:
    n, seed = 9, 11
    fast, slow = BeamPlant(n, seed=seed), BeamPlant(n, seed=seed, native=False)
    # the reference: one normal(0, sigma, n) per reading from the plant's ADC stream
    rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(2)[1])
    sigma = fast.params.adc_noise_counts
    reads = NOISE_BLOCK_READINGS + 144  # across a block's end
    for k in range(reads):
        for p in (fast, slow):
            p.step(0.5, 0.8 if k < 200 else 0.0)
        analog = adc_ratio_from_temperature(slow.temperatures_c) * 4096
        want = np.clip(np.floor(analog + rng.normal(0.0, sigma, n)), 0, 4095).astype(np.int64)
        np.testing.assert_array_equal(fast.adc_counts(), want)
        np.testing.assert_array_equal(slow.adc_counts(), want)
    assert fast._noise_row == reads - NOISE_BLOCK_READINGS  # the second block in use


def test_couple_reads_the_boards_and_writes_their_adcs() -> None:
    n = 7
    chain = Chain(n, seed=2)
    boards = chain.board_io()
    assert boards is not None and chain.board_io() is boards
    fast, slow = BeamPlant(n, seed=5), BeamPlant(n, seed=5, native=False)
    rng = np.random.default_rng(1)
    for k in range(300):
        chain._pwm_view[:] = rng.integers(0, 32768, n) if k < 200 else 0
        chain.running[3] = 0 if 50 <= k < 120 else 1    # a stopped node heats nothing
        tension = (4.9, 0.0) if k < 150 else (0.0, 2.0)
        duties = chain.duties()
        assert fast.couple(1.0, boards, *tension)
        slow.step(1.0, duties, *tension)
        np.testing.assert_array_equal(chain._adc_view, slow.adc_counts())
    assert_state_close(fast, slow)
    assert fast.energy_j == slow.energy_j
    assert fast.temperatures_c.max() > 35.0                # it did heat
    chain._pwm_view[2] = -5
    with pytest.raises(InputError, match="duty fraction must be within 0..1"):
        fast.couple(0.1, boards)
    fast.freeze_adc(1, at_s=0.0)
    assert not fast.couple(0.1, boards)   # sensor failures: the caller's numpy path
    assert not slow.couple(0.1, boards)   # and so does a plant without the kernel


def test_a_chain_whose_duties_are_not_its_boards_has_no_board_io() -> None:
    class Elsewhere(Chain):
        def duties(self) -> np.ndarray:
            return np.zeros(self.n)

    assert Elsewhere(2).board_io() is None
