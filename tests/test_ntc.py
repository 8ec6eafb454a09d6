"""The firmware's NTC conversion against the float Beta / Steinhart-Hart reference."""

from __future__ import annotations

import subprocess
import sys

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robomat.firmware import thermal
from robomat.paths import TOOLS
from robomat.reference import thermistor

TH = thermistor.load()


def codes_reading(low_c: float, high_c: float) -> range:
    """Every ADC code whose float reading lies in [low_c, high_c] (codes fall as T rises)."""
    codes = [n for n in range(TH.adc_full_scale) if low_c <= TH.temperature_from_adc(n) <= high_c]
    assert codes == list(range(codes[0], codes[-1] + 1))
    return range(codes[0], codes[-1] + 1)


def test_every_code_from_0_to_100_c_within_half_a_degree() -> None:
    codes = codes_reading(0.0, 100.0)
    assert len(codes) > 2800  # the whole 0..100 C window, not a sample
    worst = {"beta": 0.0, "sh": 0.0}
    for n in codes:
        fixed = thermal.ntc_temperature_c(n)
        for model in worst:
            worst[model] = max(worst[model], abs(fixed - TH.temperature_from_adc(n, model)))
    print(f"NTC max |fixed - float| over {len(codes)} codes: {worst}")
    assert worst["beta"] < 0.5 and worst["sh"] < 0.5
    # the bound rm_ntc.h documents (interpolation 0.075 C + Q8 rounding)
    assert worst["beta"] < 0.08 and worst["sh"] < 0.08


def test_conversion_is_monotone_over_all_codes() -> None:
    values = [thermal.ntc_temperature_c(n) for n in range(4096)]
    assert all(a >= b for a, b in zip(values, values[1:], strict=False))
    assert values[0] > 127.0 and values[-1] < -90.0  # saturated / far outside the window


def test_steinhart_hart_fit_reproduces_beta_at_its_points() -> None:
    for temp_c in (0.0, 25.0, 50.0, 100.0):
        r = TH.resistance_beta(temp_c)
        assert TH.temperature_sh(r) == pytest.approx(temp_c, abs=1e-9)
        assert TH.temperature_beta(r) == pytest.approx(temp_c, abs=1e-9)


@given(st.floats(min_value=-20.0, max_value=120.0))
@settings(max_examples=200, deadline=None)
def test_divider_model_round_trips(temp_c: float) -> None:
    code = TH.adc_from_temperature(temp_c)
    # truncating converter: the code's span contains the exact ratio
    ratio = TH.ratio_from_temperature(temp_c)
    assert code / 4096 <= ratio < (code + 1) / 4096
    # reading the code back lands within the code's temperature span
    hot, cold = TH.temperature_from_adc(max(code - 0.5, 0)), TH.temperature_from_adc(code + 0.5)
    assert cold - 1e-9 <= temp_c <= hot + 1e-9


def test_raw_limits_are_the_valid_range_of_thermistor_json() -> None:
    low_code, high_code = thermal.ntc_adc_limits()
    low_c, high_c = TH.valid_range_c
    window = codes_reading(low_c, high_c)
    assert (low_code, high_code) == (window[0], window[-1])
    assert TH.temperature_from_adc(low_code - 1) > high_c
    assert TH.temperature_from_adc(high_code + 1) < low_c


@given(st.integers(min_value=0, max_value=4095))
@settings(max_examples=200, deadline=None)
def test_open_and_shorted_codes_detected(code: int) -> None:
    _, lib = thermal._lib()
    low_code, high_code = thermal.ntc_adc_limits()
    status = lib.rm_ntc_check(code)
    if code < low_code:
        assert status == lib.RM_NTC_SHORTED
    elif code > high_code:
        assert status == lib.RM_NTC_OPEN
    else:
        assert status == lib.RM_NTC_OK


def test_real_open_and_short_codes() -> None:
    _, lib = thermal._lib()
    # open sensor: the node floats to the rail; short: the node sits at ground
    assert lib.rm_ntc_check(TH.adc_from_resistance(1e9)) == lib.RM_NTC_OPEN
    assert lib.rm_ntc_check(4095) == lib.RM_NTC_OPEN
    assert lib.rm_ntc_check(TH.adc_from_resistance(1.0)) == lib.RM_NTC_SHORTED
    assert lib.rm_ntc_check(0) == lib.RM_NTC_SHORTED
    # the element's whole working range (room temperature .. MAXTEMP) is inside
    for temp_c in (15.0, 25.0, 60.0, 75.0):
        assert lib.rm_ntc_check(TH.adc_from_temperature(temp_c)) == lib.RM_NTC_OK


def test_generator_is_deterministic_and_writes_only_on_change(tmp_path) -> None:
    cmd = [sys.executable, str(TOOLS / "gen_ntc.py"), "--out", str(tmp_path)]
    subprocess.run(cmd, check=True)
    header = tmp_path / "rm_ntc_table.h"
    text, mtime = header.read_text(), header.stat().st_mtime_ns
    subprocess.run(cmd, check=True)
    assert header.read_text() == text and header.stat().st_mtime_ns == mtime
    assert "#define RM_NTC_TABLE_LEN 129" in text
    assert "float" not in text and "double" not in text


def test_rejects_codes_outside_12_bits() -> None:
    with pytest.raises(ValueError, match="4096"):
        thermal.ntc_temperature_c(4096)
