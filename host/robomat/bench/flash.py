"""``robomat bench flash``: how long a chain update of an emulated beam takes (issue 15).

Runs ``robomat flash --chain``'s client (:class:`robomat.chainflash.ChainFlasher`) on the
image engine (every node the real bootloader and application images at 115200 baud) for
each beam length of ``--nodes`` (default 10 and 100), and records the simulated time of
the whole update (gather, stream, run, versions) and of the stream alone, the wall time
the emulation took, and each node's result. Simulated time is what a real beam would
take but for the flash stalls the emulator does not model (an erase stops the CPU for
20-40 ms on the chip; here it is instantaneous: see docs/board.md, "Update protocol").
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from . import common

NAME = "flash"
HELP = "chain update time of a 10- and a 100-element emulated beam at 115200 baud"


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--nodes", type=common.positive_int, nargs="+", default=[10, 100],
                        help="beam lengths to update (default 10 100)")
    parser.add_argument("--image", type=Path, default=None,
                        help="application image (default build/fw/robomat-app.bin)")


def run(args: argparse.Namespace) -> int:
    from ..chainflash import ChainFlasher, load_app_image
    from ..paths import build_dir
    from ..sim.image import ImageChain

    out = Path(args.out) if args.out else Path("bench/results/flash")
    out.mkdir(parents=True, exist_ok=True)
    image = load_app_image(args.image or build_dir() / "fw" / "robomat-app.bin")
    sizes = [3] if args.quick else args.nodes
    rows = []
    for n in sizes:
        wall = time.monotonic()
        chain = ImageChain(n, seed=args.seed or 0)
        flasher = ChainFlasher(chain.beam, image, force=True)
        t0 = chain.now_us
        report = flasher.flash()
        rows.append({"n": n, "image_bytes": len(image.data), "baud": 115200,
                     "update_s": round((chain.now_us - t0) / 1e6, 3),
                     "stream_s": round(flasher.stream_us / 1e6, 3),
                     "wall_s": round(time.monotonic() - wall, 1),
                     "updated": sum(r.updated for r in report.nodes),
                     "ok": report.ok})
        print(f"n = {n:>3}: update {rows[-1]['update_s']:.2f} s simulated (stream "
              f"{rows[-1]['stream_s']:.2f} s) for {len(image.data)} B, "
              f"{rows[-1]['updated']}/{n} updated, {rows[-1]['wall_s']:.0f} s wall",
              flush=True)
    (out / "flash.json").write_text(json.dumps({"image": str(image.path),
                                                "build_id": f"{image.build_id:08x}",
                                                "trials": rows}, indent=1) + "\n")
    return 0
