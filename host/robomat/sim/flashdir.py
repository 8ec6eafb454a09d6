"""Simulated nodes' calibration flash kept across runs: ``robomat sim --flash-dir DIR``.

One file per node, ``DIR/node-0003.flash``: the RM_STORE_PAGES x RM_STORE_PAGE_BYTES of its
two calibration pages, byte for byte as the node reads them (erased bytes 0xFF), the same
on both engines (the host board's emulated flash, or the image's flash at
``__rm_calib_page0``). :func:`load` puts the files into the chain's boards and restarts the
nodes that got one (so they boot with their table, as a powered-up element does);
:func:`save` writes every node's pages back. A missing file is an erased, fresh node.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..errors import InputError
from ..hardware import calibstore
from ..validate import atomic_write

__all__ = ["load", "save", "node_file", "read_pages", "write_pages"]

SIZE = calibstore.FLASH_BYTES


def node_file(folder: Path, i: int) -> Path:
    return Path(folder) / f"node-{i:04d}.flash"


def _image_base(chain: Any) -> int:
    return chain.image.symbol("__rm_calib_page0")


def read_pages(chain: Any, i: int) -> bytes:
    """Node i's two calibration pages as it reads them now."""
    if getattr(chain, "engine", "host") == "image":
        return bytes(chain.mcus[i].flash_read(_image_base(chain), SIZE))
    out = chain.ffi.new("uint8_t[]", SIZE)
    chain.lib.rm_host_board_flash_dump(chain.boards + i, out, SIZE)
    return bytes(chain.ffi.buffer(out))


def write_pages(chain: Any, i: int, data: bytes) -> None:
    """Replace node i's pages (the node reads them at its next boot)."""
    data = bytes(data) + b"\xff" * (SIZE - len(data))
    if getattr(chain, "engine", "host") == "image":
        chain.mcus[i].flash_write(_image_base(chain), data)
        return
    chain.lib.rm_host_board_flash_load(chain.boards + i, data, SIZE)


def load(chain: Any, folder: Path) -> list[calibstore.StoredRecord | None]:
    """Every node's file into its flash, restarting the nodes that had one; returns the
    newest valid record of each node (None: no file, or no valid record in it)."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise InputError(f"--flash-dir {folder} is a file, not a directory")
    records: list[calibstore.StoredRecord | None] = []
    for i in range(chain.n):
        path = node_file(folder, i)
        if not path.is_file():
            records.append(None)
            continue
        data = path.read_bytes()
        if len(data) != SIZE:
            raise InputError(f"{path}: {len(data)} bytes, a node's calibration flash is "
                             f"{SIZE} (two {SIZE // 2}-byte pages)")
        write_pages(chain, i, data)
        chain.reset(i)
        records.append(calibstore.newest(data))
    return records


def save(chain: Any, folder: Path) -> None:
    """Every node's pages into its file (the folder is created)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(chain.n):
        # atomically: a run killed while saving leaves every file whole, old or new
        with atomic_write(node_file(folder, i)) as tmp:
            tmp.write_bytes(read_pages(chain, i))
