"""The image engine: N emulated STM32F042s running the real firmware image.

``ImageChain`` (chain.py) offers :class:`robomat.sim.chain.Chain`'s interface over
:class:`Mcu` chips (mcu.py: Unicorn's Cortex-M0 plus the NVIC and the cycle clock) with the
peripheral models of peripherals.py, whose register map is ST's SVD (svd.py).
"""

from __future__ import annotations

import subprocess
from pathlib import Path

from ...errors import InputError
from ...paths import ROOT
from .chain import ImageChain, cached_image, default_firmware

__all__ = ["ImageChain", "cached_image", "default_firmware", "ensure_firmware"]


def ensure_firmware(path: Path | str | None = None) -> Path:
    """The ELF to run: ``path`` as given (it must exist), or the default
    ``build/fw/robomat.elf``, built by ``make firmware`` when missing."""
    if path is not None:
        p = Path(path)
        if not p.exists():
            raise InputError(f"--firmware {p}: no such file")
        return p
    p = default_firmware()
    if not p.exists():
        proc = subprocess.run(["make", "-C", str(ROOT), "firmware"], capture_output=True,
                              text=True, check=False)
        if proc.returncode != 0 or not p.exists():
            raise InputError(f"{p} is missing and make firmware failed:\n"
                             f"{proc.stdout[-2000:]}{proc.stderr[-2000:]}")
    return p
