"""``robomat sim``'s beam (plant, tendons, sequencing) on the image engine."""

from __future__ import annotations

import functools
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


def serve_image_pty(n: int, firmware: Path | str | None = None, **kwargs: Any) -> int:
    """``robomat sim --pty --engine image``: robomat.sim.serve.serve_pty (the same bridge,
    pacing, rig and drills) serving the image's chain."""
    from ..serve import RigSim, serve_pty

    return serve_pty(n, make_sim=functools.partial(image_beam_sim, firmware=firmware,
                                                   cls=RigSim), **kwargs)
