"""Build and load the firmware core as a host shared library through cffi (API mode).

Klipper's chelper is the model: the C in ``firmware/core/`` and ``firmware/board/host/`` is
compiled on first use into ``build/host/<tag>/`` and rebuilt whenever a source, a header, a
generated file or a flag changes (the tag is a hash of all of them), so the library is never
committed and never stale. The C declarations cffi needs are collected from every core
header between the markers ``/* cffi:begin */`` and ``/* cffi:end */`` (plain declarations,
no preprocessor lines), so a new module declares its Python-visible API in its own header.

``ROBOMAT_SANITIZE=1`` builds a separate variant with ``-fsanitize=address,undefined``;
loading it needs the ASan runtime preloaded (``LD_PRELOAD=$(gcc -print-file-name=libasan.so)``),
which :func:`sanitizer_env` provides for a subprocess.
"""

from __future__ import annotations

import fcntl
import hashlib
import importlib.util
import os
import re
import subprocess
import sys
from collections.abc import Callable
from functools import cache
from pathlib import Path
from types import ModuleType

from .errors import BuildError
from .paths import CORE, FIRMWARE, ROOT, TOOLS, build_dir, gen_dir

#: Host-only C kernels (double precision, libm), each built as its own small cffi module by
#: :func:`load_kernel`; never compiled into a firmware image.
CSRC = ROOT / "host" / "csrc"

#: The host "board": C shims that implement rm_hal_t with buffers the simulator reads and
#: fills, so a simulated node runs without a Python callback per byte.
HOST_BOARD = FIRMWARE / "board" / "host"

_CFFI_BLOCK = re.compile(r"/\*\s*cffi:begin\s*\*/(.*?)/\*\s*cffi:end\s*\*/", re.S)

BASE_CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2", "-g"]
SANITIZE_FLAGS = ["-fsanitize=address,undefined", "-fno-sanitize-recover=undefined",
                  "-fno-omit-frame-pointer"]


def sanitizing() -> bool:
    return os.environ.get("ROBOMAT_SANITIZE", "") not in ("", "0")


def generate() -> Path:
    """Run the generators (``tools/generate.py``) and return the generated-header folder."""
    out = gen_dir()
    result = subprocess.run([sys.executable, str(TOOLS / "generate.py"), "--out", str(out)],
                            capture_output=True, text=True)
    if result.returncode != 0:
        raise BuildError(f"code generation failed:\n{result.stdout}{result.stderr}")
    return out


def _inputs(gen: Path) -> tuple[list[Path], list[Path]]:
    sources = sorted(CORE.glob("*.c")) + sorted(HOST_BOARD.glob("*.c"))
    headers = (sorted(CORE.glob("*.h")) + sorted(HOST_BOARD.glob("*.h"))
               + sorted(gen.glob("*.h")) + sorted(gen.glob("*.c")))
    return sources, headers


_INCLUDE = re.compile(r'^\s*#\s*include\s+"([^"]+)"', re.M)


def _include_order(headers: list[Path]) -> list[Path]:
    """Headers in name order, except that a header comes after the headers it includes
    (a block may use the types of the blocks it includes, e.g. rm_node.h of rm_pid.h)."""
    by_name = {h.name: h for h in headers}
    out: list[Path] = []
    seen: set[str] = set()

    def visit(h: Path) -> None:
        if h.name in seen:
            return
        seen.add(h.name)
        for dep in _INCLUDE.findall(h.read_text()):
            if dep in by_name:
                visit(by_name[dep])
        out.append(h)

    for header in headers:
        visit(header)
    return out


def _cdef(headers: list[Path]) -> str:
    blocks = []
    for header in _include_order(headers):
        for block in _CFFI_BLOCK.findall(header.read_text()):
            blocks.append(f"/* {header.name} */\n{block}")
    return "\n".join(blocks)


def _tag(files: list[Path], flags: list[str]) -> str:
    digest = hashlib.sha256()
    for path in files:
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    digest.update(" ".join(flags).encode())
    digest.update(sys.version.encode())
    return digest.hexdigest()[:12]


@cache
def load() -> ModuleType:
    """Compile (if needed) and import the firmware core: the cffi module (``.ffi``, ``.lib``)."""
    gen = generate()
    sources, headers = _inputs(gen)
    flags = BASE_CFLAGS + (SANITIZE_FLAGS if sanitizing() else [])
    tag = _tag(sources + headers, flags)
    variant = "asan" if sanitizing() else "plain"
    name = f"_robomat_fw_{variant}_{tag}"
    return build_and_import(name, lambda out: _compile(name, out, sources, headers, gen,
                                                       flags))


def build_and_import(name: str, compile_into: Callable[[Path], None]) -> ModuleType:
    """Import the cffi module ``name`` from build/host/<name>/, compiling it there first
    (``compile_into(out)``) if no library is there yet. The name carries a digest of the
    sources and flags, so a changed source is a new name; the lock keeps parallel test
    workers from compiling the same module at once."""
    out = build_dir() / "host" / name
    out.mkdir(parents=True, exist_ok=True)
    with open(out / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        built = sorted(out.glob(f"{name}*.so"))
        if not built:
            compile_into(out)
            built = sorted(out.glob(f"{name}*.so"))
        if not built:
            raise BuildError(f"cffi produced no library in {out}")
    spec = importlib.util.spec_from_file_location(name, built[0])
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _compile(name: str, out: Path, sources: list[Path], headers: list[Path], gen: Path,
             flags: list[str]) -> None:
    """Firmware C with the project's strict flags; cffi's own wrapper with its defaults."""
    includes = [CORE, HOST_BOARD, gen]
    preamble = "".join(f'#include "{h.name}"\n' for h in headers
                       if h.suffix == ".h" and _CFFI_BLOCK.search(h.read_text()))
    _build(name, out, sources, headers, includes, preamble, flags, [],
           "the host firmware library")


def _build(name: str, out: Path, sources: list[Path], headers: list[Path],
           includes: list[Path], preamble: str, flags: list[str], libraries: list[str],
           what: str) -> None:
    """Compile ``sources`` into objects in ``out`` with ``flags``, then the cffi module
    ``name`` over them: the declarations of the headers' cffi blocks, ``preamble`` as its
    C source (cffi's wrapper is built with cffi's own defaults)."""
    from cffi import FFI

    objects = []
    for source in sources:
        obj = out / f"{source.parent.name}_{source.stem}.o"
        cmd = ["gcc", *flags, "-fPIC", *(f"-I{d}" for d in includes), "-c", str(source),
               "-o", str(obj)]
        result = subprocess.run(cmd, capture_output=True, text=True)
        if result.returncode != 0:
            raise BuildError(f"compiling {source.name} for the host failed:\n{result.stderr}")
        objects.append(str(obj))
    ffi = FFI()
    ffi.cdef(_cdef(headers))
    sanitize = SANITIZE_FLAGS if sanitizing() else []
    ffi.set_source(name, preamble, include_dirs=[str(d) for d in includes],
                   extra_objects=objects, libraries=libraries, extra_compile_args=sanitize,
                   extra_link_args=sanitize)
    try:
        ffi.compile(tmpdir=str(out), verbose=False)
    except Exception as exc:  # distutils raises several unrelated types
        raise BuildError(f"building {what} failed: {exc}") from exc


def load_kernel(stem: str, sources: tuple[str, ...], headers: tuple[str, ...],
                extra_flags: tuple[str, ...] = ()) -> ModuleType:
    """Compile (if needed) and import the host-only kernel ``stem`` of :data:`CSRC` as its
    own cffi module (``.ffi``, ``.lib``): its ``sources`` with the project's strict flags
    (plus ``extra_flags``), linked with libm, the Python-visible API declared between
    ``/* cffi:begin */`` and ``/* cffi:end */`` in its ``headers``. Like :func:`load`, it
    is built into ``build/host/<name>/`` under a name that carries a digest of the sources
    and flags, so a changed source is rebuilt and a stale library never loads."""
    source_paths = [CSRC / s for s in sources]
    header_paths = [CSRC / h for h in headers]
    flags = BASE_CFLAGS + list(extra_flags) + (SANITIZE_FLAGS if sanitizing() else [])
    tag = _tag(source_paths + header_paths, flags)
    name = f"_robomat_{stem}_{'asan' if sanitizing() else 'plain'}_{tag}"
    preamble = "".join(f'#include "{h.name}"\n' for h in header_paths)
    return build_and_import(name, lambda out: _build(name, out, source_paths, header_paths,
                                                     [CSRC], preamble, flags, ["m"],
                                                     f"the host kernel {stem}"))


def sanitizer_env() -> dict[str, str]:
    """Environment for a subprocess that loads the sanitized build (ASan runtime preloaded)."""
    env = dict(os.environ)
    lib = subprocess.run(["gcc", "-print-file-name=libasan.so"], capture_output=True,
                         text=True, check=True).stdout.strip()
    env["LD_PRELOAD"] = lib
    env["ROBOMAT_SANITIZE"] = "1"
    # CPython itself leaks by design at exit; UBSan findings must still abort the run.
    env["ASAN_OPTIONS"] = "detect_leaks=0:abort_on_error=1"
    env["UBSAN_OPTIONS"] = "halt_on_error=1:print_stacktrace=1"
    return env
