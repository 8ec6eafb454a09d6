#!/usr/bin/env python3
"""Flash robomat boards: over the ROM UART bootloader (``robomat flash``) or over SWD (openocd).

Usage (``make flash-swd`` calls the second form; ``make flash`` / ``make flash-beam`` call
``robomat flash`` directly)::

    tools/flash_beam.py [robomat flash options] PORT [PORT ...]
    tools/flash_beam.py --tool openocd --image build/fw/robomat.bin [--dry-run] [SERIAL ...]

The first form is ``robomat flash`` itself (host/robomat/commands/flash.py, our AN3155
client), kept here so that existing scripts keep working. openocd programs over SWD
through an ST-Link instead; each SERIAL selects one adapter, and it runs per adapter::

    openocd -f interface/stlink.cfg [-c 'adapter serial S'] -f target/stm32f0x.cfg \\
        -c 'program build/fw/robomat.bin 0x08000000 verify reset exit'

Every adapter is attempted even if an earlier one failed; the summary names each failure
and the exit status is 1 if any failed. ``--dry-run`` prints the exact commands, one per
line, and runs nothing.
"""

from __future__ import annotations

import argparse
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path

FLASH_BASE = 0x08000000  # docs/board.md's flash map: the chain bootloader's slot first


def image_info(path: Path) -> str:
    """'robomat 0.1.0 build 0x1234abcd' from a .bin's version record (ValueError if it has
    none or is too large): robomat.hardware.flashing.load_image, kept for
    tests/test_firmware_build.py."""
    from robomat.hardware.flashing import load_image

    return load_image(path).version


def openocd_command(image: str, serial: str | None) -> list[str]:
    cmd = ["openocd", "-f", "interface/stlink.cfg"]
    if serial:
        cmd += ["-c", f"adapter serial {serial}"]
    # a raw .bin carries no address: the whole flash image (chain bootloader, then the
    # application at 0x08001000) starts at the flash base
    where = f" {FLASH_BASE:#010x}" if image.endswith(".bin") else ""
    return cmd + ["-f", "target/stm32f0x.cfg", "-c", f"program {image}{where} verify reset exit"]


def openocd_main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="flash_beam.py --tool openocd",
                                     description="flash over SWD (openocd + ST-Link)")
    parser.add_argument("serials", nargs="*", metavar="SERIAL", help="ST-Link serial numbers")
    parser.add_argument("--image", default="build/fw/robomat.bin")
    parser.add_argument("--dry-run", action="store_true", help="print the commands only")
    args = parser.parse_args(argv)
    targets: list[str | None] = list(args.serials) or [None]
    commands = [openocd_command(args.image, t) for t in targets]
    if args.dry_run:
        for cmd in commands:
            print(shlex.join(cmd))
        return 0
    if not Path(args.image).exists():
        print(f"flash: {args.image} does not exist; build it with `make firmware`",
              file=sys.stderr)
        return 2
    if shutil.which("openocd") is None:
        print("flash: openocd not found; install it: sudo apt-get install openocd",
              file=sys.stderr)
        return 2

    failures: list[str] = []
    for i, (target, cmd) in enumerate(zip(targets, commands, strict=True), start=1):
        label = target or "(default adapter)"
        print(f"[{i}/{len(commands)}] {label}: {shlex.join(cmd)}", flush=True)
        start = time.monotonic()
        result = subprocess.run(cmd, capture_output=True, text=True)
        took = time.monotonic() - start
        if result.returncode == 0:
            print(f"[{i}/{len(commands)}] {label}: ok ({took:.1f} s)", flush=True)
            continue
        lines = (result.stderr or result.stdout).strip().splitlines()
        reason = lines[-1] if lines else "no output"
        print(f"[{i}/{len(commands)}] {label}: FAILED (exit {result.returncode}): {reason}",
              flush=True)
        failures.append(f"{label} (exit {result.returncode}: {reason})")
    ok = len(commands) - len(failures)
    print(f"flash: {ok}/{len(commands)} boards flashed"
          + (f"; failed: {', '.join(failures)}" if failures else ""))
    return 1 if failures else 0


def main(argv: list[str] | None = None) -> int:
    pre = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    pre.add_argument("--tool", choices=("rom", "openocd"), default="rom")
    known, rest = pre.parse_known_args(argv)
    if known.tool == "openocd":
        return openocd_main(rest)
    from robomat.cli import main as robomat_main

    return robomat_main(["flash", *rest])


if __name__ == "__main__":
    sys.exit(main())
