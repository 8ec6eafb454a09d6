#!/usr/bin/env python3
"""Write the application image's CRC into its ``.rm_crc`` section (the image's last word).

Usage (``make firmware`` runs it after the link)::

    tools/image_crc.py --elf build/fw/robomat-nocrc.elf --out build/fw/robomat.elf

The chain bootloader starts the application only if the CRC-16/CCITT-FALSE (the link's,
``robomat.protocol.crc16``; firmware/boot/rm_boot.h says why not a CRC-32) of every byte
from the image's start up to ``.rm_crc`` equals that word (firmware/board/stm32f042/
boot_abi.h). The linker cannot compute it, so the image is linked
with 0xFFFFFFFF there and this script fills it in with ``objcopy --update-section``; the
ELF (what the image engine and SWD load) and the .bin made from it then agree.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

from elftools.elf.elffile import ELFFile

from robomat.protocol import crc16


def image_bytes(elf: Path) -> tuple[int, bytes, int]:
    """(start address, the loadable bytes from there up to .rm_crc, .rm_crc's address)."""
    with elf.open("rb") as fh:
        f = ELFFile(fh)
        crc = f.get_section_by_name(".rm_crc")
        if crc is None:
            raise SystemExit(f"image_crc: {elf} has no .rm_crc section")
        crc_addr = crc["sh_addr"]
        segs = [(s["p_paddr"], s.data()) for s in f.iter_segments()
                if s["p_type"] == "PT_LOAD" and s["p_filesz"] > 0]
    start = min(a for a, _ in segs)
    out = bytearray(b"\xff" * (crc_addr - start))
    for addr, data in segs:
        if addr < crc_addr:
            chunk = data[:crc_addr - addr]
            out[addr - start:addr - start + len(chunk)] = chunk
    return start, bytes(out), crc_addr


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--elf", type=Path, required=True, help="linked image, CRC unset")
    parser.add_argument("--out", type=Path, required=True, help="the image with its CRC")
    parser.add_argument("--objcopy", default="arm-none-eabi-objcopy")
    args = parser.parse_args(argv)
    start, data, crc_addr = image_bytes(args.elf)
    crc = crc16(data)
    with tempfile.TemporaryDirectory() as tmp:
        word = Path(tmp) / "crc.bin"
        word.write_bytes(crc.to_bytes(4, "little"))
        subprocess.run([args.objcopy, f"--update-section=.rm_crc={word}", str(args.elf),
                        str(args.out)], check=True)
    print(f"image_crc: {args.out}: {len(data)} B from 0x{start:08x}, CRC 0x{crc:08x} at "
          f"0x{crc_addr:08x}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
