"""``robomat sim``'s beam (plant, tendons, sequencing) on the image engine."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from ...errors import InputError
from ..shape import BeamSim, ShapeOptions
from .chain import ImageChain


def image_beam_sim(n: int, seed: int = 0, bus: str = "uart", length_m: float = 0.05,
                   options: ShapeOptions | None = None,
                   progress: Callable[[str], None] | None = None,
                   chain_kwargs: dict[str, Any] | None = None,
                   firmware: Path | str | None = None,
                   cls: type[BeamSim] = BeamSim) -> BeamSim:
    """A :class:`BeamSim` whose chain is an :class:`ImageChain`: the same plant, tendons and
    shape-change sequence, coupled through the same ``on_tick``, ``duties()`` and
    ``set_adc_all()``; only the nodes are the emulated image. ``cls``: BeamSim or a
    subclass (``robomat.sim.serve.RigSim`` for ``--pty``)."""
    if bus != "uart":
        raise InputError("--engine image: the STM32F042 board has no CAN driver; use "
                         "--bus uart")
    sim = cls(n, seed=seed, bus=bus, length_m=length_m, options=options,
              progress=progress, chain_kwargs=chain_kwargs)
    chain = ImageChain(n, seed=seed, temp_c=sim.plant.params.ambient_c, firmware=firmware,
                       **(chain_kwargs or {}))
    sim.chain = chain
    chain.on_tick = sim._on_tick
    chain.set_adc_all(sim.plant.adc_counts())
    return sim


def serve_image_pty(n: int, seed: int = 0, bus: str = "uart", speed: float = 1.0,
                    calibration: Path | None = None, ready: Any = None, stop: Any = None,
                    sensor_fault: tuple[int, float, float] | None = None,
                    firmware: Path | str | None = None) -> int:
    """``robomat sim --pty --engine image``: robomat.sim.serve.serve_pty with the image's
    chain (raw host end) in its RigSim; the same bridge, pacing and rig."""
    import signal
    import sys
    import threading

    from ...ptybridge import PtyBridge, StreamEndpoint
    from ..serve import RigSim

    if not speed > 0:
        raise InputError(f"--speed must be > 0, got {speed}")
    del calibration  # the host program uploads tables over the link, as on hardware
    sim = image_beam_sim(n, seed=seed, bus=bus, options=ShapeOptions(),
                         chain_kwargs={"host": "raw"}, firmware=firmware, cls=RigSim)
    sim.sensor_fault = sensor_fault  # type: ignore[attr-defined]
    bridge = PtyBridge(StreamEndpoint(sim.chain.host_stream, sim.chain.run), speed=speed)
    path = bridge.start()
    print(path, flush=True)
    print(f"robomat sim: {n} emulated STM32F042s (image build {sim.chain.build_id:08x}) on "
          f"{path} at {speed:g}x real time; Ctrl-C stops", file=sys.stderr, flush=True)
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
