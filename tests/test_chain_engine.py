"""The host engine's event loop in C (rm_host_sim.c) against the Python wire model it
replaces where it can: the same chunks at the same times on the same wires (the run's
digest), the same counters, and the same choice of engine for what only Python models."""

from __future__ import annotations

import numpy as np
import pytest

from robomat.errors import InputError
from robomat.reference import configurations
from robomat.sim import Chain, LinkFaults, solve
from robomat.sim import can as simcan

LENGTH = 0.05


def fingerprint(chain: Chain) -> tuple:
    return (chain.digest(), chain.now_us, chain.host_deliveries, chain.wire_stats(),
            chain.node_stats(), chain.link_totals(), chain.wire_tx_bytes.tolist(),
            chain.wire_tx_frames.tolist(), chain.wire_ik_frames.tolist(),
            chain.wire_ik_bytes.tolist(), chain.unconnected_bytes,
            chain.kappa().tolist(), chain.duties().tolist())


def scenario(native: bool, n: int = 6) -> tuple:
    """Enumerate, solve, a node stopped and one reset at scheduled times, a plant-like
    on_tick that wakes every 0.1 s and writes the ADCs, and idle time with heartbeats."""
    chain = Chain(n, seed=5, native=native, length_m=LENGTH)
    woke = []

    def on_tick(c: Chain) -> None:
        woke.append(c.now_us)
        c.on_tick_wake_us = c.now_us + 100_000
        c.set_adc_all(np.full(c.n, 2000 + len(woke) % 7))

    chain.on_tick = on_tick
    assert chain.beam.enumerate() == n
    res = solve(chain, configurations.get("c").goal(n, LENGTH), window=3)
    assert res.converged
    chain.reset(2, at_s=chain.now_s + 0.7)
    chain.stop(n - 1, at_s=chain.now_s + 1.3)
    chain.run(14.0)
    chain.run_until(lambda: chain.host_deliveries > 0 and chain.now_us % 7 == 0, 5.0)
    for _ in range(50):
        chain.step()
    return (*fingerprint(chain), woke, res.sweeps, res.kappa.tolist())


def test_c_engine_runs_the_python_model_byte_for_byte():
    fast, slow = scenario(True), scenario(False)
    assert fast[0] == slow[0]          # the digest of every delivery
    assert fast == slow
    assert len(fast[-3]) > 100         # on_tick ran about every 0.1 s
    assert fast[-3][1] - fast[-3][0] == 100_000


def test_engine_choice():
    plain = Chain(3)
    plain.run(0.05)
    assert plain._sim is not None
    faulty = Chain(3, link_faults=LinkFaults(corrupt=0.1))
    faulty.run(0.05)
    assert faulty._sim is None        # fault draws come from Python's random
    assert sum(v["corrupt"] for v in faulty.wire_stats().values()) > 0
    on_can = Chain(3)
    bus = simcan.install(on_can)
    try:
        on_can.run(0.05)
        assert on_can._sim is None
    finally:
        bus.shutdown()
    with pytest.raises(InputError, match="before the chain runs"):
        simcan.install(plain)


def test_host_bytes_written_before_the_first_run_are_carried_over():
    chains = [Chain(2, host="raw", native=native) for native in (True, False)]
    for chain in chains:
        chain.host_stream.write(b"\x00\x07garbage")   # on the wire before the engine starts
        chain.run(0.2)
    assert chains[0].digest() == chains[1].digest()
    assert chains[0].wire_stats()["host>0"]["bytes"] == 9


def test_write_room_follows_the_line_rate():
    chain = Chain(1, host="raw")
    chain.run(0.01)
    assert chain.host_stream.write_room == 256
    chain.host_stream.write(bytes(100))
    assert chain.host_stream.write_room == 156
    chain.run(100 * 10e6 / 115200 / 1e6 + 0.001)
    assert chain.host_stream.write_room == 256


@pytest.mark.parametrize("n", [1, 4])
def test_idle_chains_agree(n):
    runs = []
    for native in (True, False):
        chain = Chain(n, host="raw", native=native, seed=n)
        chain.run(3.0)
        runs.append((chain.digest(), chain.wire_stats(), chain.unconnected_bytes))
    assert runs[0] == runs[1]
    assert runs[0][2] > 0              # the tip's tip port talks to nothing


def test_host_polls_skipped_when_nothing_is_due_change_nothing(monkeypatch):
    # After a tick the chain polls its host client only when HostLink.needs_poll says a
    # poll would act, and the C engine wakes for the client only at poll_due_us. A run
    # that polls at every tick on both engines must be the same run, byte for byte.
    from robomat.firmware import HostLink
    from robomat.hardware.beam import Beam

    polls = [0]
    real_poll = Beam.poll

    def counted(self: Beam) -> None:
        polls[0] += 1
        real_poll(self)

    monkeypatch.setattr(Beam, "poll", counted)
    runs = {}
    for mode in ("skip", "every tick"):
        if mode == "every tick":
            monkeypatch.setattr(HostLink, "needs_poll", lambda self, now_us=None: True)
            monkeypatch.setattr(HostLink, "poll_due_us",
                                lambda self, now_us=None: self.clock_us())
        for native in (True, False):
            polls[0] = 0
            runs[mode, native] = (scenario(native), polls[0])
    for native in (True, False):
        skip, every = runs["skip", native], runs["every tick", native]
        assert skip[0] == every[0]
        # every tick of the ~18 s run (10 ms ticks) polled, or about one in nine of them
        assert every[1] > 1500 and skip[1] < every[1] / 4
    assert runs["skip", True][0] == runs["skip", False][0]

