#!/usr/bin/env python3
"""Budgets of the Cortex-M0 image: size, worst-case stack, forbidden and reported helpers.

Usage (``make firmware`` runs it)::

    tools/check_budgets.py --elf build/fw/robomat.elf --bin build/fw/robomat.bin \\
        --objdir build/fw/obj [--flash-budget 16384 --ram-budget 2048 --stack-budget 1024]
        [--report build/fw/budget.json]

Prints the size table (text, data, bss; flash = text + data, static RAM = data + bss), the
worst-case stack with its call path, the libgcc helpers that are linked and which
functions call them (software divides singled out), the indirect call sites, and the core
objects' sizes before ``--gc-sections``, and on any failure the ten largest functions of the
image with the object each came from. Exits 1 if a budget is exceeded, a float or
double helper is linked, the stack cannot be bounded (recursion, dynamic frames), or a
``firmware/core`` object has mutable static state (.data or .bss).

Worst-case stack, conservatively:

- Frames come from GCC's ``-fstack-usage`` (``.su``) for our functions, and from the
  disassembly (every ``push`` and ``sub sp`` in the function, summed) for libgcc's.
- The call graph is that of the *linked* image (``objdump -d``): ``bl`` targets and
  tail-call branches to another function's entry. An indirect call (``blx rN``, ``bx rN``)
  may reach any address-taken function: any function whose Thumb address (``addr | 1``)
  appears as a word in the image outside the vector table (literal pools, const HAL
  structs, .data initialisers). Recursion makes the bound infinite: it is reported and fails.
- Thread mode starts at the reset vector. The board leaves every IRQ at the same
  priority, so interrupts do not nest among themselves; HardFault and NMI can still
  preempt. Worst case = thread + max over IRQs + HardFault + NMI, each exception adding its
  hardware frame (8 words, plus 4 bytes of alignment padding).
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import struct
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

EXCEPTION_FRAME_BYTES = 36
VECTOR_WORDS = 48

FLOAT_HELPER = re.compile(
    r"^__aeabi_(?:[fd][a-z0-9]+|[a-z0-9]*2[fd])$"
    r"|^__(?:add|sub|mul|div|neg)[sdt]f3$|^__(?:eq|ne|lt|le|gt|ge|unord|cmp)[sdt]f2$"
    r"|^__(?:fix|fixuns)[sdt]f[sdt]i$|^__float(?:un)?[sdt]i[sdt]f$"
    r"|^__(?:extend|trunc)[sdt]f[sdt]f2$")
DIVIDE_HELPER = re.compile(
    r"^__aeabi_u?idiv(?:mod)?$|^__aeabi_u?ldivmod$|^__aeabi_[il]div0$"
    r"|^__u?div[sd]i3$|^__u?mod[sd]i3$|^__udivmoddi4$|^__divmoddi4$")
#: libgcc's switch-table helpers return with a computed ``bx`` into their caller.
COMPUTED_RETURN = re.compile(r"^__gnu_thumb1_case_")

_HEADER = re.compile(r"^([0-9a-f]{8}) <([^>]+)>:$")
_INSN = re.compile(r"^\s*([0-9a-f]+):\s+[0-9a-f]{4}(?: [0-9a-f]{4})?\s+(\S+)\s*(.*)$")
_TARGET = re.compile(r"^([0-9a-f]+) <([^>+]+)(\+0x[0-9a-f]+)?>")
_PUSH = re.compile(r"^\{([^}]*)\}")
_SUB_SP = re.compile(r"^sp,\s*(?:sp,\s*)?#(\d+)")


class BudgetError(Exception):
    """The stack cannot be bounded (recursion, dynamic frame)."""


@dataclass
class Function:
    addr: int
    names: list[str]
    frame: int = 0
    frame_source: str = "disassembly"
    calls: set[int] = field(default_factory=set)
    indirect_sites: list[int] = field(default_factory=list)
    dynamic: bool = False
    source: str = ""

    @property
    def name(self) -> str:
        return self.names[0]


def run(tool: str, *args: str) -> str:
    return subprocess.run([tool, *args], capture_output=True, text=True, check=True).stdout


# ---- parsing ---------------------------------------------------------------------------

def parse_symbols(readelf_out: str) -> dict[str, list[tuple[int, str]]]:
    """{'FUNC'|'OBJECT'|'NOTYPE': [(address, name), ...]} from ``readelf -sW``."""
    table: dict[str, list[tuple[int, str]]] = {"FUNC": [], "OBJECT": [], "NOTYPE": []}
    for line in readelf_out.splitlines():
        parts = line.split()
        if len(parts) < 8 or not parts[0].endswith(":") or parts[3] not in table:
            continue
        if parts[6] == "UND":
            continue
        value = int(parts[1], 16)
        if parts[3] == "FUNC":
            value &= ~1
        table[parts[3]].append((value, parts[7]))
    return table


def parse_su(text: str, source: str = "") -> dict[str, tuple[int, bool, str]]:
    """{function: (bytes, unbounded, file)} from a GCC ``.su`` file."""
    out: dict[str, tuple[int, bool, str]] = {}
    for line in text.splitlines():
        parts = line.split("\t")
        if len(parts) != 3:
            continue
        where, size, kind = parts
        name = where.rsplit(":", 1)[-1]
        file = where.split(":", 1)[0] or source
        unbounded = "dynamic" in kind and "bounded" not in kind
        prev = out.get(name)
        if prev is None or int(size) > prev[0]:
            out[name] = (int(size), unbounded, file)
    return out


def _frame_from_disassembly(mnemonic: str, operands: str) -> tuple[int, bool]:
    """Bytes this instruction adds to the stack, and whether it makes the frame dynamic."""
    if mnemonic.startswith("push"):
        match = _PUSH.match(operands)
        return (4 * len(match.group(1).split(",")) if match else 0), False
    if mnemonic.startswith("sub") and operands.startswith("sp"):
        match = _SUB_SP.match(operands)
        return (int(match.group(1)), False) if match else (0, True)
    if mnemonic.startswith(("add", "mov")) and operands.startswith("sp,"):
        src = operands.split(",", 1)[1].strip()
        if not src.startswith("#") and src != "sp":
            return 0, True  # sp from a register: a variable-size frame
    return 0, False


def parse_disassembly(text: str, symbols: dict[str, list[tuple[int, str]]]
                      ) -> dict[int, Function]:
    """Functions of the linked image with their raw frames, direct calls and indirect sites."""
    funcs_at: dict[int, list[str]] = {}
    for addr, name in symbols["FUNC"]:
        funcs_at.setdefault(addr, []).append(name)
    objects = {addr for addr, _ in symbols["OBJECT"]}
    funcs: dict[int, Function] = {}
    alias: dict[int, int] = {}  # NOTYPE labels inside a function -> that function
    current: Function | None = None
    pending: list[tuple[Function, int, str]] = []  # (caller, target, kind)
    for line in text.splitlines():
        header = _HEADER.match(line)
        if header:
            addr = int(header.group(1), 16)
            if addr in funcs_at:
                current = funcs.setdefault(addr, Function(addr, sorted(funcs_at[addr])))
            elif addr in objects:
                current = None
            elif current is not None:
                alias[addr] = current.addr
            elif header.group(2).startswith("__"):
                # An assembler routine without a .type directive: a function all the same.
                current = funcs.setdefault(addr, Function(addr, [header.group(2)]))
            continue
        insn = _INSN.match(line)
        if insn is None or current is None:
            continue
        at = int(insn.group(1), 16)
        mnemonic, operands = insn.group(2), insn.group(3).split(";")[0].strip()
        grow, dynamic = _frame_from_disassembly(mnemonic, operands)
        current.frame += grow
        current.dynamic |= dynamic
        base = mnemonic.split(".")[0]
        target = _TARGET.match(operands)
        if base == "bl" and target:
            pending.append((current, int(target.group(1), 16), "call"))
        elif base in ("blx", "bx", "mov") and not target:
            reg = operands.split(",")[-1].strip() if base == "mov" else operands.strip()
            if base == "mov" and not operands.startswith("pc"):
                continue
            if reg != "lr" and not COMPUTED_RETURN.match(current.name):
                current.indirect_sites.append(at)
        elif base.startswith("b") and target and target.group(3) is None:
            pending.append((current, int(target.group(1), 16), "tail"))
    for caller, target, _kind in pending:
        target = alias.get(target, target)
        if target in funcs and target != caller.addr:
            caller.calls.add(target)
    return funcs


def address_taken(image: bytes, funcs: dict[int, Function], flash_base: int) -> set[int]:
    """Functions whose Thumb address is stored in the image outside the vector table."""
    taken = set()
    for off in range(VECTOR_WORDS * 4, len(image) - 3, 4):
        (word,) = struct.unpack_from("<I", image, off)
        if word & 1 and (word & ~1) in funcs and word >= flash_base:
            taken.add(word & ~1)
    return taken


def vectors(image: bytes) -> list[int]:
    return list(struct.unpack_from(f"<{VECTOR_WORDS}I", image, 0))


# ---- analysis --------------------------------------------------------------------------

def worst_stack(funcs: dict[int, Function], root: int, indirect: set[int],
                memo: dict[int, tuple[int, list[int]]] | None = None) -> tuple[int, list[int]]:
    """(bytes, path) of the deepest call chain from ``root``; BudgetError on recursion."""
    memo = {} if memo is None else memo
    active: list[int] = []

    def visit(addr: int) -> tuple[int, list[int]]:
        if addr in memo:
            return memo[addr]
        if addr in active:
            cycle = active[active.index(addr):] + [addr]
            raise BudgetError("recursion, stack unbounded: "
                              + " -> ".join(funcs[a].name for a in cycle))
        fn = funcs[addr]
        if fn.dynamic:
            raise BudgetError(f"{fn.name}: dynamic stack frame (alloca or VLA), unbounded")
        active.append(addr)
        callees = set(fn.calls) | (indirect if fn.indirect_sites else set())
        best: tuple[int, list[int]] = (0, [])
        for callee in sorted(callees):
            depth = visit(callee)
            if depth[0] > best[0] or not best[1]:
                best = depth
        active.pop()
        memo[addr] = (fn.frame + best[0], [addr, *best[1]])
        return memo[addr]

    return visit(root)


def callers_of(funcs: dict[int, Function], helper: int, is_helper) -> list[str]:
    """Non-helper functions that reach ``helper`` directly or through other helpers."""
    found: set[str] = set()
    frontier, seen = [helper], {helper}
    while frontier:
        target = frontier.pop()
        for fn in funcs.values():
            if target in fn.calls and fn.addr not in seen:
                seen.add(fn.addr)
                if is_helper(fn):
                    frontier.append(fn.addr)
                else:
                    found.add(f"{fn.name} ({fn.source})" if fn.source else fn.name)
    return sorted(found)


def apply_su(funcs: dict[int, Function], su: dict[str, tuple[int, bool, str]]) -> None:
    for fn in funcs.values():
        for name in fn.names:
            if name in su:
                size, unbounded, file = su[name]
                fn.frame, fn.dynamic, fn.source = size, unbounded, file
                fn.frame_source = "su"
                break


def load_functions(elf: Path, objdir: Path, prefix: str) -> tuple[Any, Any]:
    """Symbols and disassembled functions of ``elf``, with each function's stack frame
    from the objects' .su files (the largest entry wins where names repeat)."""
    symbols = parse_symbols(run(f"{prefix}readelf", "-sW", str(elf)))
    funcs = parse_disassembly(run(f"{prefix}objdump", "-d", str(elf)), symbols)
    su: dict[str, tuple[int, bool, str]] = {}
    for path in sorted(objdir.rglob("*.su")):
        for name, entry in parse_su(path.read_text(), path.stem).items():
            if name not in su or entry[0] > su[name][0]:
                su[name] = entry
    apply_su(funcs, su)
    return symbols, funcs


def analyse(elf: Path, image: bytes, objdir: Path, prefix: str,
            flash_base: int = 0x08000000) -> dict:
    symbols, funcs = load_functions(elf, objdir, prefix)
    vec = vectors(image)
    taken = address_taken(image, funcs, flash_base)

    def fn_at(word: int) -> int | None:
        addr = word & ~1
        return addr if word and addr in funcs else None

    roots = {"thread": [fn_at(vec[1])], "nmi": [fn_at(vec[2])], "hardfault": [fn_at(vec[3])],
             "irq": sorted({fn_at(w) for w in vec[4:] if fn_at(w) is not None})}
    memo: dict[int, tuple[int, list[int]]] = {}
    levels = {}
    for level, addrs in roots.items():
        best = (0, [])
        for addr in addrs:
            if addr is None:
                continue
            depth = worst_stack(funcs, addr, taken, memo)
            if depth[0] > best[0]:
                best = depth
        extra = 0 if level == "thread" else EXCEPTION_FRAME_BYTES
        levels[level] = {"bytes": best[0] + extra if best[1] else 0,
                         "path": [f"{funcs[a].name} ({funcs[a].frame})" for a in best[1]]}
    symbol_names = {n for kind in symbols.values() for _, n in kind}
    floats = sorted(n for n in symbol_names if FLOAT_HELPER.match(n))

    def is_helper(fn: Function) -> bool:
        return not fn.source and any(n.startswith("__") for n in fn.names)

    divides, helpers = {}, {}
    for fn in funcs.values():
        if not is_helper(fn):
            continue
        names = "/".join(fn.names)
        entry = callers_of(funcs, fn.addr, is_helper)
        if any(DIVIDE_HELPER.match(n) for n in fn.names):
            divides[names] = entry
        else:
            helpers[names] = entry
    indirect = [{"function": fn.name, "sites": [f"0x{s:08x}" for s in fn.indirect_sites]}
                for fn in funcs.values() if fn.indirect_sites]
    return {
        "stack": {"worst_bytes": sum(v["bytes"] for v in levels.values()), "levels": levels},
        "float_helpers": floats,
        "divide_helpers": divides,
        "other_helpers": helpers,
        "indirect_calls": indirect,
        "address_taken": sorted(funcs[a].name for a in taken),
    }


def core_analysis(elf: Path, image: bytes, objdir: Path, prefix: str,
                  flash_base: int = 0x08000000) -> dict:
    """Every core function as a root, in an image linked without --gc-sections.

    Informational: the placeholder node does not reach most of the core yet, so the shipped
    image's figures understate what the finished node will cost. This bounds it.
    """
    symbols, funcs = load_functions(elf, objdir, prefix)
    taken = address_taken(image, funcs, flash_base)
    memo: dict[int, tuple[int, list[int]]] = {}
    deepest, problems = [], []
    for fn in funcs.values():
        if "firmware/core/" not in fn.source:
            continue
        try:
            depth, path = worst_stack(funcs, fn.addr, taken, memo)
        except BudgetError as exc:
            problems.append(str(exc))
            continue
        deepest.append({"function": fn.name, "bytes": depth,
                        "path": [f"{funcs[a].name} ({funcs[a].frame})" for a in path]})
    deepest.sort(key=lambda d: -d["bytes"])

    def is_helper(fn: Function) -> bool:
        return not fn.source and any(n.startswith("__") for n in fn.names)

    divides = {"/".join(fn.names): callers_of(funcs, fn.addr, is_helper)
               for fn in funcs.values()
               if is_helper(fn) and any(DIVIDE_HELPER.match(n) for n in fn.names)}
    big_frames = sorted(((fn.frame, fn.name) for fn in funcs.values()
                         if "firmware/core/" in fn.source), reverse=True)[:5]
    return {"size": sizes(elf, prefix), "deepest": deepest[:5], "divide_helpers": divides,
            "largest_frames": [{"function": n, "bytes": b} for b, n in big_frames],
            "problems": sorted(set(problems))}


def sizes(elf: Path, prefix: str) -> dict[str, int]:
    line = run(f"{prefix}size", "-B", "-d", str(elf)).splitlines()[1].split()
    text, data, bss = (int(v) for v in line[:3])
    return {"text": text, "data": data, "bss": bss, "flash": text + data, "ram": data + bss}


def object_sizes(objdir: Path, prefix: str) -> dict[str, dict[str, int]]:
    objects = sorted(objdir.rglob("*.o"))
    if not objects:
        return {}
    out = {}
    for line in run(f"{prefix}size", "-B", "-d", *map(str, objects)).splitlines()[1:]:
        parts = line.split()
        rel = Path(parts[5]).relative_to(objdir).as_posix()
        out[rel] = {"text": int(parts[0]), "data": int(parts[1]), "bss": int(parts[2])}
    return out


def linked_symbols(elf: Path, objdir: Path, prefix: str, kinds: str = "tT") -> list[dict]:
    """Every sized symbol of the image of the given nm kinds, with the object it came from.

    Owners are matched by name and size against every object's symbols (static functions
    of the same name in two objects differ in size as a rule); a symbol found in no object
    is libgcc's.
    """
    owners: dict[tuple[str, int], str] = {}
    for obj in sorted(objdir.rglob("*.o")):
        for line in run(f"{prefix}nm", "-S", "--defined-only", str(obj)).splitlines():
            parts = line.split()
            if len(parts) == 4 and parts[2] in kinds:
                owners.setdefault((parts[3], int(parts[1], 16)),
                                  obj.relative_to(objdir).as_posix())
    out = []
    for line in run(f"{prefix}nm", "-S", "--defined-only", str(elf)).splitlines():
        parts = line.split()
        if len(parts) == 4 and parts[2] in kinds:
            size = int(parts[1], 16)
            out.append({"function": parts[3], "bytes": size, "address": int(parts[0], 16),
                        "object": owners.get((parts[3], size), "libgcc")})
    return out


def largest_functions(elf: Path, objdir: Path, prefix: str, count: int = 10) -> list[dict]:
    """The ``count`` largest functions of the image, each with the object it came from."""
    funcs = linked_symbols(elf, objdir, prefix)
    funcs.sort(key=lambda f: (-f["bytes"], f["function"]))
    return funcs[:count]


def flash_by_object(elf: Path, objdir: Path, prefix: str) -> dict[str, int]:
    """Bytes of code and constants each object leaves in the image after --gc-sections
    (what a change to one source file costs or saves), largest first. Symbols only: the
    alignment padding between them is in no object."""
    totals: dict[str, int] = {}
    seen: set[int] = set()  # libgcc's aliases (__aeabi_lmul = __muldi3) count once
    for sym in linked_symbols(elf, objdir, prefix, kinds="tTrR"):
        if sym["address"] not in seen:
            seen.add(sym["address"])
            totals[sym["object"]] = totals.get(sym["object"], 0) + sym["bytes"]
    return dict(sorted(totals.items(), key=lambda kv: (-kv[1], kv[0])))


# ---- report ----------------------------------------------------------------------------

def render(report: dict) -> str:
    s, b = report["size"], report["budgets"]
    st = report["analysis"]["stack"]
    rows = [("flash (text+data)", s["flash"], b["flash"], 32768),
            ("static RAM (data+bss)", s["ram"], b["ram"], 6144),
            ("worst-case stack", st["worst_bytes"], b["stack"], None)]
    lines = [f"{report.get('label', 'firmware')} {report['elf']}: text {s['text']} B, "
             f"data {s['data']} B, bss {s['bss']} B",
             f"  {'budget':<22}{'used':>8}{'budget':>9}{'part':>8}{'use':>7}  verdict"]
    for name, used, budget, part in rows:
        verdict = "ok" if used <= budget else "OVER BUDGET"
        lines.append(f"  {name:<22}{used:>8}{budget:>9}{(part or '-'):>8}"
                     f"{100 * used / budget:>6.1f}%  {verdict}")
    for level, info in st["levels"].items():
        if info["bytes"]:
            lines.append(f"  stack {level:<9} {info['bytes']:>5} B: {' -> '.join(info['path'])}")
    a = report["analysis"]
    div = a["divide_helpers"]
    lines.append("  software divides linked: " + ("none" if not div else ""))
    for name, callers in div.items():
        lines.append(f"    {name} <- {', '.join(callers) or '(no direct caller)'}")
    for name, callers in a["other_helpers"].items():
        lines.append(f"  libgcc helper {name} <- {', '.join(callers) or '-'}")
    for site in a["indirect_calls"]:
        lines.append(f"  indirect call in {site['function']} at {', '.join(site['sites'])}: "
                     f"assumed to reach any of {', '.join(a['address_taken']) or 'nothing'}")
    by_object = report.get("flash_by_object")
    if by_object:
        lines.append("  flash by object, linked: " + ", ".join(
            f"{name.rsplit('/', 1)[-1].removesuffix('.o')} {size}"
            for name, size in by_object.items()))
    core = {k: v for k, v in report["objects"].items() if k.startswith("core/")}
    if core:
        total = sum(v["text"] + v["data"] for v in core.values())
        lines.append(f"  core objects before --gc-sections: {total} B of flash in "
                     f"{len(core)} files (an upper bound once the node uses all of them)")
    core_all = report.get("core_all")
    if core_all:
        lines.append(f"  every core function linked (--no-gc-sections, informational): flash "
                     f"{core_all['size']['flash']} B, static RAM {core_all['size']['ram']} B")
        for d in core_all["deepest"][:3]:
            lines.append(f"    deepest core entry {d['bytes']:>5} B: {' -> '.join(d['path'])}")
        for name, callers in core_all["divide_helpers"].items():
            lines.append(f"    core divide {name} <- {', '.join(callers) or '-'}")
        for problem in core_all["problems"]:
            lines.append(f"    core: {problem}")
        if core_all["size"]["flash"] > b["flash"]:
            lines.append(f"    note: the whole core ({core_all['size']['flash']} B) exceeds the "
                         f"flash budget ({b['flash']} B): the node must not link all of it")
        for frame in core_all.get("largest_frames", []):
            if frame["bytes"] > b["stack"] // 2:
                lines.append(f"    note: {frame['function']} has a {frame['bytes']} B frame, "
                             f"over half the {b['stack']} B stack budget on its own")
    if report["problems"] and report.get("largest_functions"):
        lines.append("  largest functions of the image (where the flash goes):")
        for f in report["largest_functions"]:
            lines.append(f"    {f['bytes']:>6} B  {f['function']:<36} {f['object']}")
    for problem in report["problems"]:
        lines.append(f"  FAIL: {problem}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--elf", type=Path, required=True)
    parser.add_argument("--bin", type=Path, required=True)
    parser.add_argument("--objdir", type=Path, required=True)
    parser.add_argument("--flash-budget", type=int, default=16384)
    parser.add_argument("--ram-budget", type=int, default=2048)
    parser.add_argument("--stack-budget", type=int, default=1024)
    parser.add_argument("--prefix", default="arm-none-eabi-")
    parser.add_argument("--report", type=Path, help="write the figures as JSON here")
    parser.add_argument("--flash-base", type=lambda v: int(v, 0), default=0x08000000,
                        help="where the image (and its vector table) starts")
    parser.add_argument("--label", default="firmware",
                        help="what the table is of (firmware, bootloader)")
    parser.add_argument("--all-elf", type=Path,
                        help="the same objects linked without --gc-sections (informational)")
    args = parser.parse_args(argv)
    if shutil.which(f"{args.prefix}objdump") is None:
        print(f"check_budgets: {args.prefix}objdump not found; install gcc-arm-none-eabi",
              file=sys.stderr)
        return 2
    problems: list[str] = []
    try:
        analysis = analyse(args.elf, args.bin.read_bytes(), args.objdir, args.prefix,
                           args.flash_base)
    except BudgetError as exc:
        analysis = {"stack": {"worst_bytes": 0, "levels": {}}, "float_helpers": [],
                    "divide_helpers": {}, "other_helpers": {}, "indirect_calls": [],
                    "address_taken": []}
        problems.append(str(exc))
    report = {"label": args.label, "elf": str(args.elf), "size": sizes(args.elf, args.prefix),
              "budgets": {"flash": args.flash_budget, "ram": args.ram_budget,
                          "stack": args.stack_budget},
              "analysis": analysis, "objects": object_sizes(args.objdir, args.prefix),
              "largest_functions": largest_functions(args.elf, args.objdir, args.prefix),
              "flash_by_object": flash_by_object(args.elf, args.objdir, args.prefix),
              "problems": problems}
    all_bin = args.all_elf.with_suffix(".bin") if args.all_elf else None
    if args.all_elf and args.all_elf.exists() and all_bin and all_bin.exists():
        report["core_all"] = core_analysis(args.all_elf, all_bin.read_bytes(), args.objdir,
                                           args.prefix, args.flash_base)
    s = report["size"]
    if s["flash"] > args.flash_budget:
        problems.append(f"flash {s['flash']} B exceeds the budget of {args.flash_budget} B "
                        f"by {s['flash'] - args.flash_budget} B: the largest functions are "
                        "listed above (FW_FLASH_BUDGET=... overrides it for an experiment)")
    if s["ram"] > args.ram_budget:
        problems.append(f"static RAM {s['ram']} B exceeds the budget of {args.ram_budget} B "
                        f"by {s['ram'] - args.ram_budget} B: see the map file "
                        "build/fw/robomat.map (FW_RAM_BUDGET=... overrides it)")
    worst = analysis["stack"]["worst_bytes"]
    if worst > args.stack_budget:
        problems.append(f"worst-case stack {worst} B exceeds the budget of "
                        f"{args.stack_budget} B by {worst - args.stack_budget} B: the deepest "
                        "path is printed above (FW_STACK_BUDGET=... overrides it)")
    if analysis["float_helpers"]:
        problems.append("float/double helpers linked: " + ", ".join(analysis["float_helpers"]))
    for name, size in report["objects"].items():
        if name.startswith("core/") and size["data"] + size["bss"] > 0:
            problems.append(f"{name}: {size['data'] + size['bss']} B of .data/.bss: the core "
                            "must keep no mutable static state")
    print(render(report))
    if args.report:
        args.report.write_text(json.dumps(report, indent=1) + "\n")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
