"""The image engine's native wake (uc_clock.c) against its Python rules (the fallback).

Both must give every chip the same executed cycles, exceptions taken, clock and bytes on
the wires: the native code is only faster. A heating beam (SysTick, the TIM2 wake-up, UART
interrupts, PWM, the watchdog refreshes) and a hung node (the heater deadline, the IWDG
reset, the neighbour's report) cover the whole wake.
"""

from __future__ import annotations

import pytest

from robomat.sim.image import ImageChain, clock, ensure_firmware
from robomat.sim.image.bench import start_heating


def scenario(firmware) -> list:
    chain = start_heating(ImageChain(3, length_m=0.05, firmware=firmware), settle_s=0.0)
    out = []
    for step in ("heat", "hang"):
        if step == "hang":
            chain.hang(1)
        chain.run(0.8)
        out.append(([(m.executed_cycles, m.exceptions_taken, m.cycles, m.runs,
                      m.watchdog_resets) for m in chain.mcus], chain.now_us, chain.digest(),
                    chain.duties().tolist()))
    return out


def test_the_native_wake_equals_the_python_rules(monkeypatch):
    if not clock.native_available():
        pytest.skip("no C compiler for the native wake")
    firmware = ensure_firmware()
    native = scenario(firmware)
    monkeypatch.setattr(clock, "native_available", lambda: False)
    python = scenario(firmware)
    assert native == python
    # the scenario did what it is for: interrupts taken, node 1 reset by its watchdog
    assert all(e > 200 for _, e, *_ in native[0][0])
    assert native[1][0][1][4] == 1 and native[1][0][0][4] == 0
