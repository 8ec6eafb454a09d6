"""``robomat sim --pty``: a simulated beam on a pseudo-terminal, for the host tools.

The chain runs with a raw host end (``Chain(host="raw")``): whatever a program writes to
the printed ``/dev/pts/N`` goes on the wire to node 0, whatever node 0 sends comes back,
paced against the wall clock (``speed`` simulated seconds per second). The plant is
coupled as in a normal run, and the test rig's two tendon servos follow the shape phase
the host broadcasts (the phase node 0 is in): the positive tendon holds the calibration
load during a positive phase, the negative one during a negative phase, both are slack
otherwise. The host program enumerates and uploads calibration tables itself
(``robomat console PORT``: ``calib upload FILE``), as it would on a real beam, so
``robomat sim --pty`` refuses ``--calibration``; the fault drills (``link_faults``,
``stop_node``, ``reset_node``, ``sensor_fault``) apply as in a normal run.
"""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Callable
from typing import Any

from ..facts import ShapePhase
from .plant import weight_tension_n
from .ptybridge import PtyBridge, StreamEndpoint
from .shape import BeamSim, ShapeOptions


class RigSim(BeamSim):
    """BeamSim whose tendons follow node 0's shape phase (no host-side sequencing).

    ``sensor_fault = (node, from_s, to_s)`` disconnects that node's thermistor (its ADC
    reads full scale, an open sensor) for that window of simulated time: a fault drill
    for the host tools.
    """

    sensor_fault: tuple[int, float, float] | None = None

    def _on_tick(self, chain) -> None:  # noqa: ANN001 - Chain
        if chain.now_us >= self._next_couple_us:
            phase = int(chain.nodes[0].phase)
            load = weight_tension_n(self.options.load_kg)
            self._rig_tension = (load if phase == ShapePhase.POSITIVE else 0.0,
                                 load if phase == ShapePhase.NEGATIVE else 0.0)
        super()._on_tick(chain)
        if self.sensor_fault is not None:
            node, start_s, end_s = self.sensor_fault
            if start_s <= chain.now_s < end_s:
                chain.set_adc(node, 4095)

    def _tension(self) -> tuple[float, float]:
        return getattr(self, "_rig_tension", (0.0, 0.0))


def serve_pty(n: int, seed: int = 0, bus: str = "uart", speed: float = 1.0,
              ready: threading.Event | None = None, stop: threading.Event | None = None,
              sensor_fault: tuple[int, float, float] | None = None,
              link_faults: Any = None, stop_node: tuple[int, float] | None = None,
              reset_node: tuple[int, float] | None = None,
              make_sim: Callable[..., RigSim] | None = None) -> int:
    """Serve until Ctrl-C (or ``stop`` is set); prints the pty path on stdout first.

    ``link_faults`` (a :class:`robomat.sim.links.LinkFaults`) applies to every link;
    ``stop_node`` / ``reset_node`` = (node, simulated seconds) schedule those drills.
    ``make_sim`` builds the served beam (default :class:`RigSim` on the host engine; the
    image engine passes its own, robomat.sim.image.beam.serve_image_pty)."""
    if not 0 < speed < float("inf"):
        raise ValueError(f"--speed must be > 0 and finite, got {speed}")
    chain_kwargs: dict[str, Any] = {"host": "raw"}
    if link_faults is not None:
        chain_kwargs["link_faults"] = link_faults
    sim = (make_sim or RigSim)(n, seed=seed, bus=bus, options=ShapeOptions(),
                               chain_kwargs=chain_kwargs)
    sim.sensor_fault = sensor_fault
    if stop_node is not None:
        sim.chain.stop(stop_node[0], at_s=stop_node[1])
    if reset_node is not None:
        sim.chain.reset(reset_node[0], at_s=reset_node[1])
    endpoint = StreamEndpoint(sim.chain.host_stream, sim.chain.run)
    bridge = PtyBridge(endpoint, speed=speed)
    path = bridge.start()
    print(path, flush=True)
    build_id = getattr(sim.chain, "build_id", None)  # the image engine's chain has one
    what = (f"{n} emulated STM32F042s (image build {build_id:08x})" if build_id is not None
            else f"{n} simulated nodes ({bus})")
    print(f"robomat sim: {what} on {path} at {speed:g}x real time; Ctrl-C stops",
          file=sys.stderr, flush=True)
    done = stop or threading.Event()
    if stop is None:
        signal.signal(signal.SIGTERM, lambda *_: done.set())
    if ready is not None:
        ready.set()
    try:
        while not done.wait(0.2):
            if not bridge.running:
                break
    except KeyboardInterrupt:
        pass
    finally:
        bridge.stop()
    return 0
