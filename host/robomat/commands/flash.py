"""``robomat flash PORT [PORT ...]``: write the firmware through each board's ROM bootloader.

Examples::

    robomat flash /dev/ttyUSB0                       # build/fw/robomat.bin, 115200 Bd 8E1
    robomat flash /dev/ttyUSB0 /dev/ttyUSB1          # several boards, one after the other
    robomat flash /dev/ttyUSB0 --gpio '-dtr&rts,dtr:-dtr&-rts,dtr'   # BOOT0/NRST by RTS/DTR
    robomat flash /dev/pts/7 --dry-run               # say what would be done, touch nothing

Per board: autobaud, GET ID (must be 0x445, the STM32F04x), GET (must offer EXTENDED ERASE
0x44), erase the pages the image covers, write it in 256-byte blocks, read it all back,
GO 0x08000000. Every board is attempted even if an earlier one failed; a failure is one
line on stderr naming the board and what happened, and the exit status is 1. Bad input
(image missing, too large, not ours; a bad --baud) is one line and exit status 2 before
any port is opened. ``make flash`` / ``make flash-beam`` run this command;
``python -m robomat.sim.stm32_rom`` serves a simulated bootloader to try it on.

PORT is a device path or any pyserial URL; each PORT is one board. ``make flash``'s image
``build/fw/robomat.bin`` is the whole flash: the chain bootloader and the application.

``--chain``: update a whole assembled beam through its base node's port alone (the chain
bootloader on every element, docs/board.md "Update protocol")::

    robomat flash /dev/ttyUSB0 --chain                 # every node, build/fw/robomat-app.bin
    robomat flash /dev/ttyUSB0 --chain --nodes 0,3-5   # only those (the rest keep theirs)
    robomat flash /dev/ttyUSB0 --chain --json

A progress bar per node and overall on stderr, the per-node versions and build ids at the
end; an image for another board or protocol is refused with one line (exit status 2)
before anything is written. Nodes that already hold the image are skipped (``--force``
writes them too), so after a power cut running the same command again completes the
update. Exit status 1 if a node failed.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import termios
from dataclasses import asdict
from pathlib import Path
from typing import Any

import serial

from ..errors import InputError, LinkError
from ..flashing import (
    BAUD_MAX,
    BAUD_MIN,
    DEFAULT_BAUD,
    DEFAULT_TIMEOUT_S,
    FLASH_BASE,
    PAGE_BYTES,
    PID_STM32F04X,
    Bootloader,
    FlashReport,
    Image,
    Progress,
    flash_image,
    load_image,
    parse_gpio,
    run_gpio,
)

DEFAULT_IMAGE = Path("build/fw/robomat.bin")
DEFAULT_CHAIN_IMAGE = Path("build/fw/robomat-app.bin")


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("flash", help="flash boards over their ROM UART bootloader",
                                   description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("ports", nargs="+", metavar="PORT",
                        help="serial device, pty or pyserial URL of a board's base-side UART")
    parser.add_argument("--image", type=Path, default=None,
                        help=f"raw binary to write at 0x{FLASH_BASE:08x} (default "
                             f"{DEFAULT_IMAGE}; with --chain the application alone, "
                             f"default {DEFAULT_CHAIN_IMAGE})")
    parser.add_argument("--chain", action="store_true",
                        help="update every node of a beam through the base node's PORT")
    parser.add_argument("--nodes", metavar="LIST",
                        help="with --chain: the nodes to update, e.g. 0,3-5 (default all)")
    parser.add_argument("--force", action="store_true",
                        help="with --chain: also write nodes that already hold the image")
    parser.add_argument("--baud", type=int, default=DEFAULT_BAUD,
                        help=f"baud rate, {BAUD_MIN}..{BAUD_MAX} (the ROM autobauds; default "
                             f"{DEFAULT_BAUD})")
    parser.add_argument("--timeout", type=float, default=DEFAULT_TIMEOUT_S, dest="timeout_s",
                        metavar="S",
                        help=f"seconds to wait for each reply (default {DEFAULT_TIMEOUT_S:g})")
    parser.add_argument("--gpio", metavar="SEQ",
                        help="enter/exit the bootloader by RTS/DTR, stm32flash -i syntax, e.g. "
                             "'-dtr&rts,dtr:-dtr&-rts,dtr'")
    parser.add_argument("--no-go", dest="start", action="store_false",
                        help="do not start the application after verifying")
    parser.add_argument("--dry-run", action="store_true",
                        help="print what would be done per board; open nothing")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.set_defaults(func=run)


def _plan(args: argparse.Namespace, port: str) -> str:
    """The steps flash_image() takes, in order, as one line."""
    if args.image.exists():
        size = args.image.stat().st_size
        pages = f"pages 0-{max(0, (size + PAGE_BYTES - 1) // PAGE_BYTES - 1)}"
        what = f"{args.image} ({size} B)"
    else:
        pages, what = "the pages it covers", f"{args.image} (not built yet: make firmware)"
    gpio = f", BOOT0/NRST by RTS/DTR '{args.gpio}'" if args.gpio else ""
    go = f", go 0x{FLASH_BASE:08x}" if args.start else ""
    return (f"flash {port}: would open it at {args.baud} Bd 8{_parity(port)}1{gpio}, check "
            f"chip 0x{PID_STM32F04X:03x}, erase {pages}, write {what} at "
            f"0x{FLASH_BASE:08x}, read it back{go}")


def _parity(port: str) -> str:
    """Even, as the ROM bootloader needs (8E1); none on a pseudo-terminal, which has no
    parity to set (Linux refuses PARENB on a pty) and passes bytes unchanged anyway."""
    return (serial.PARITY_NONE if os.path.realpath(port).startswith("/dev/pts/")
            else serial.PARITY_EVEN)


def _flash_one(args: argparse.Namespace, image: Image, port: str) -> FlashReport:
    entry, leave = parse_gpio(args.gpio) if args.gpio else ([], [])
    try:
        link = serial.serial_for_url(port, baudrate=args.baud, parity=_parity(port),
                                     bytesize=serial.EIGHTBITS, stopbits=serial.STOPBITS_ONE,
                                     timeout=args.timeout_s)
    except termios.error as exc:
        raise LinkError(f"cannot set 8E1 at {args.baud} Bd on it ({exc}); the ROM bootloader "
                        "needs even parity (a CH340 needs its parity-capable driver)") from None
    except (serial.SerialException, OSError, ValueError) as exc:
        raise LinkError(f"cannot open it ({exc})") from None
    progress = Progress(f"flash {port}")
    try:
        run_gpio(link, entry)
        report = flash_image(Bootloader(link, args.timeout_s), image, port, progress,
                             start=args.start)
        run_gpio(link, leave)
        return report
    except (serial.SerialException, OSError, termios.error) as exc:
        raise LinkError(f"port failed ({exc})") from None
    finally:
        progress.clear()
        link.close()


def _summary(report: FlashReport) -> str:
    started = (f", started at 0x{report.started_at:08x}" if report.started_at is not None
               else ", not started (--no-go)")
    pages = report.pages_erased
    return (f"flash {report.port}: {report.bytes_written} B written at 0x{FLASH_BASE:08x} and "
            f"verified, pages {pages[0]}-{pages[-1]} erased{started} (chip "
            f"0x{report.chip_id:03x}, bootloader {report.bootloader_version})")


def _open_beam(port: str, baud: int) -> Any:
    """The base node's port as a Beam (a seam for the tests: a simulated chain's)."""
    from ..beamlink import Beam

    return Beam(port, baudrate=baud)


def run_chain(args: argparse.Namespace) -> int:
    from ..chainflash import ChainFlasher, ProgressBar, load_app_image, parse_nodes

    if len(args.ports) != 1:
        raise InputError(f"--chain takes the base node's port alone, got {len(args.ports)}")
    nodes = parse_nodes(args.nodes) if args.nodes else None
    image = load_app_image(args.image or DEFAULT_CHAIN_IMAGE)
    port = args.ports[0]
    if args.dry_run:
        plan = (f"flash --chain {port}: would put every node into its bootloader, check "
                f"board 0x{image.board:08x} and protocol {image.protocol}, stream {image.path} "
                f"({len(image.data)} B, robomat {image.version_text} build "
                f"0x{image.build_id:08x}) to "
                f"{'nodes ' + args.nodes if args.nodes else 'every node'}, restart them")
        print(json.dumps({"dry_run": True, "plan": [plan]}) if args.json else plan)
        return 0
    if not args.json:
        print(f"flash --chain {port}: {image.path}: robomat {image.version_text} build "
              f"0x{image.build_id:08x}, {len(image.data)} B", flush=True)
    beam = _open_beam(port, args.baud)
    try:
        report = ChainFlasher(beam, image, nodes, progress=ProgressBar(sys.stderr),
                              force=args.force).flash()
    finally:
        beam.close()
    if args.json:
        print(json.dumps(report.to_dict()))
    else:
        for row in report.nodes:
            state = ("updated" if row.updated else "up to date" if row.skipped
                     else "not selected" if not row.selected else "FAILED")
            running = (f"runs {row.version} build 0x{row.build_id}" if row.version
                       else "in its bootloader")
            print(f"node {row.node:>3}: {state}, {running}"
                  + (f" ({row.error})" if row.error else ""))
        done = sum(r.updated for r in report.nodes)
        print(f"flash --chain: {done} node(s) updated, "
              f"{sum(r.skipped for r in report.nodes)} up to date, "
              f"{sum(r.error is not None for r in report.nodes)} failed in "
              f"{report.elapsed_s:.1f} s")
    return 0 if report.ok else 1


def run(args: argparse.Namespace) -> int:
    if args.chain:
        return run_chain(args)
    if args.nodes or args.force:
        raise InputError("--nodes and --force need --chain")
    if args.image is None:
        args.image = DEFAULT_IMAGE
    if not BAUD_MIN <= args.baud <= BAUD_MAX:
        raise InputError(f"--baud {args.baud}: the ROM bootloader autobauds "
                         f"{BAUD_MIN}..{BAUD_MAX}")
    if not args.timeout_s > 0:
        raise InputError(f"--timeout {args.timeout_s} s must be > 0")
    if args.gpio:
        parse_gpio(args.gpio)  # a typo is bad input, found before any port is touched
    if args.dry_run:
        plans = [_plan(args, port) for port in args.ports]
        if args.json:
            print(json.dumps({"dry_run": True, "plan": plans}))
        else:
            print("\n".join(plans))
        return 0

    image = load_image(args.image)
    if not args.json:
        print(f"flash: {image.path}: {image.version}, {len(image.data)} B", flush=True)
    boards: list[dict[str, object]] = []
    failures: list[str] = []
    for port in args.ports:
        try:
            report = _flash_one(args, image, port)
        except LinkError as exc:
            print(f"robomat flash: {port}: {exc}", file=sys.stderr, flush=True)
            failures.append(port)
            boards.append({"port": port, "ok": False, "error": str(exc)})
            continue
        boards.append({"ok": True, "error": None, **asdict(report)})
        if not args.json:
            print(_summary(report), flush=True)
    ok = len(args.ports) - len(failures)
    if args.json:
        print(json.dumps({"image": str(image.path), "image_bytes": len(image.data),
                          "version": image.version, "flashed": ok, "total": len(args.ports),
                          "boards": boards}))
    elif len(args.ports) > 1:
        print(f"flash: {ok}/{len(args.ports)} boards flashed"
              + (f"; failed: {', '.join(failures)}" if failures else ""))
    return 1 if failures else 0
