"""``robomat sim --engine image|host [--firmware PATH]``: the few hooks commands/sim.py calls,
so the command itself changes by a handful of lines."""

from __future__ import annotations

import argparse
import functools
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ...errors import InputError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--engine", choices=("host", "image"), default="host",
                   help="host: the core compiled for this PC (default); image: "
                        "build/fw/robomat.elf on emulated STM32F042s (docs/sim.md)")
    p.add_argument("--firmware", type=Path, default=None, metavar="PATH",
                   help="the ELF the image engine runs (default build/fw/robomat.elf, built "
                        "by make firmware if missing)")


def validate(args: argparse.Namespace) -> None:
    """One line naming the conflict, before anything runs."""
    engine = getattr(args, "engine", "host")
    if engine == "host" and getattr(args, "firmware", None) is not None:
        raise InputError("--firmware needs --engine image")
    if engine == "image" and getattr(args, "bus", "uart") != "uart":
        raise InputError("--engine image: the STM32F042 board has no CAN driver; use "
                         "--bus uart")


def beam_sim_factory(args: argparse.Namespace, host_factory: Callable[..., Any]
                     ) -> Callable[..., Any]:
    """BeamSim for ``--engine host``; for ``image`` a BeamSim whose chain is the image's."""
    validate(args)
    if getattr(args, "engine", "host") == "host":
        return host_factory
    from . import ensure_firmware
    from .beam import image_beam_sim

    return functools.partial(image_beam_sim, firmware=ensure_firmware(args.firmware))


def json_fields(sim: Any) -> dict[str, Any]:
    """``engine`` and, for the image, its build id and path, for the run's JSON."""
    chain = sim.chain
    if getattr(chain, "engine", "host") != "image":
        return {"engine": "host"}
    return {"engine": "image", "build_id": f"{chain.build_id:08x}",
            "firmware": str(chain.image.path)}


def pty_server(args: argparse.Namespace, host_server: Callable[..., int]) -> Callable[..., int]:
    """serve_pty for ``--engine host``; the image engine's twin for ``image``."""
    validate(args)
    if getattr(args, "engine", "host") == "host":
        return host_server
    from . import ensure_firmware
    from .beam import serve_image_pty

    return functools.partial(serve_image_pty, firmware=ensure_firmware(args.firmware))
