"""firmware/board/stm32f042/stm32f042.h against ST's SVD (shared/svd/stm32f0x2.svd).

The header was typed from RM0091; the SVD is ST's machine-readable map. Every register
macro's address must be a register of the right peripheral in the SVD, and every bit macro
must lie inside one field of that register (a ``_MASK`` must be the whole field), so a typo
in either shows up here, not on a board.
"""

from __future__ import annotations

import re

import pytest

from robomat.paths import FIRMWARE
from robomat.sim.image import svd

HEADER = FIRMWARE / "board" / "stm32f042" / "stm32f042.h"

# Header base macro -> SVD peripheral name (the SVD spells the flash interface "Flash").
BASES = {"TIM2_BASE": "TIM2", "TIM3_BASE": "TIM3", "IWDG_BASE": "IWDG",
         "USART2_BASE": "USART2", "SYSCFG_BASE": "SYSCFG", "ADC_BASE": "ADC",
         "USART1_BASE": "USART1", "RCC_BASE": "RCC", "FLASH_R_BASE": "Flash",
         "GPIOA_BASE": "GPIOA"}
# Register macros with a base parameter: the instances board.c uses.
FAMILIES = {"USART": ("USART1_BASE", "USART2_BASE"), "TIM": ("TIM2_BASE", "TIM3_BASE")}
# Bit macros whose name is not REGISTER_FIELD[_VALUE]: (register macro, SVD fields).
ALIASES = {
    "USART_ICR_ERRORS": ("USART_ICR", ("PECF", "FECF", "NCF", "ORECF")),
    "ADC_SMPR_239_5": ("ADC_SMPR", ("SMP",)),
    "IWDG_KEY_START": ("IWDG_KR", ("KEY",)),
    "IWDG_KEY_REFRESH": ("IWDG_KR", ("KEY",)),
    "IWDG_KEY_UNLOCK": ("IWDG_KR", ("KEY",)),
}
# Values of a per-pin 2-bit field (shifted by board.c): checked against pin 0's field.
PIN_VALUES = {"GPIO_MODE_": ("GPIOA_MODER", "MODER0"), "GPIO_PUPD_": ("GPIOA_PUPDR", "PUPDR0")}
# Not registers: the memory map (no SVD peripheral), the SCS base, the IRQ table size.
NOT_IN_SVD = {"FLASH_BASE_ADDR", "SRAM_BASE_ADDR", "SCS_BASE", "IRQ_COUNT"}


def _macros() -> dict[str, tuple[tuple[str, ...], str]]:
    """name -> (parameters, body) of every #define in the header (continuations joined)."""
    text = HEADER.read_text().replace("\\\n", " ")
    text = re.sub(r"/\*.*?\*/", " ", text, flags=re.S)
    out = {}
    for m in re.finditer(r"^#define[ \t]+(\w+)(\(([^)]*)\))?[ \t]*(.*)$", text, flags=re.M):
        params = tuple(p.strip() for p in m.group(3).split(",")) if m.group(2) else ()
        if not m.group(4).strip():
            continue  # the include guard
        out[m.group(1)] = (params, m.group(4).strip())
    return out


MACROS = _macros()


def _value(expr: str, env: dict[str, str] | None = None) -> int:
    """A constant C expression of the header (integers with u suffixes, <<, |, ~, macros)."""
    env = env or {}

    def name(m: re.Match[str]) -> str:
        n = m.group(0)
        if n in env:
            return f"({_value(env[n])})"
        if n in MACROS and not MACROS[n][0]:
            return f"({_value(MACROS[n][1])})"
        raise KeyError(f"unknown name {n} in {expr!r}")

    py = re.sub(r"\b(0[xX][0-9a-fA-F]+|\d+)[uU]\b", r"\1", expr)
    py = re.sub(r"\b[A-Za-z_]\w*\b", name, py)
    if not re.fullmatch(r"[\s0-9a-fA-FxX()|<>~+\-*&]*", py):
        raise ValueError(f"not a constant expression: {expr!r}")
    return int(eval(py)) & 0xFFFFFFFF  # noqa: S307 - digits and operators only (checked)


def _register_macros() -> dict[str, list[tuple[str, int]]]:
    """register macro -> [(SVD peripheral, address)] (one per instance of a family)."""
    out: dict[str, list[tuple[str, int]]] = {}
    for name, (params, body) in MACROS.items():
        m = re.fullmatch(r"RM_REG\((\w+),\s*(\w+)\)", body)
        if not m:
            continue
        base, off = m.group(1), _value(m.group(2))
        if params:
            family = name.split("_")[0]
            out[name] = [(BASES[b], _value(b) + off) for b in FAMILIES[family]]
        elif base == "SCS_BASE":
            out[name] = [("SCS", _value(base) + off)]
        else:
            out[name] = [(BASES[base], _value(base) + off)]
    return out


REGISTERS = _register_macros()


def _svd_register(periph: str, address: int) -> list[svd.Register]:
    dev = svd.load()
    names = ("STK", "NVIC", "SCB") if periph == "SCS" else (periph,)
    found = []
    for n in names:
        p = dev[n]
        found += [r for r in p.registers.values() if p.base + r.offset == address]
    return found


def test_the_svd_is_the_family_of_the_part():
    dev = svd.load()
    assert dev.name == "STM32F0x2"
    assert dev["USART2"].registers.keys() == dev["USART1"].registers.keys()  # derivedFrom
    assert dev["TIM3"].registers["CCR4"].offset == 0x40  # dim array CCR%s


@pytest.mark.parametrize("base", sorted(BASES))
def test_base_addresses(base):
    assert _value(MACROS[base][1]) == svd.load()[BASES[base]].base


@pytest.mark.parametrize("reg", sorted(REGISTERS))
def test_register_addresses(reg):
    for periph, address in REGISTERS[reg]:
        found = _svd_register(periph, address)
        assert found, f"{reg}: no {periph} register at {address:#010x} in the SVD"
        # the header's name ends with the SVD's (CCMR1 is CCMR1_Output / _Input there)
        short = reg.split("_", 1)[1] if "_" in reg else reg
        assert any(r.name.split("_")[0] == short.split("_")[0] for r in found), \
            f"{reg} at {address:#010x} is {[r.name for r in found]} in the SVD"


def _bit_macros() -> list[str]:
    out = []
    for name, (params, _) in MACROS.items():
        if params or name in REGISTERS or name in BASES or name in NOT_IN_SVD:
            continue
        if name.startswith("IRQ_"):
            continue
        out.append(name)
    return out


def _owner(name: str) -> tuple[str, str]:
    """(register macro, rest of the name) for a bit macro: the longest register prefix."""
    best = ""
    for reg in REGISTERS:
        if name.startswith(reg + "_") and len(reg) > len(best):
            best = reg
    # SYST_CSR_ENABLE -> SYST_CSR; a family's bit: USART_ISR_RXNE -> USART_ISR
    assert best, f"{name}: no register macro is a prefix of it"
    return best, name[len(best) + 1:]


@pytest.mark.parametrize("name", sorted(_bit_macros()))
def test_bit_fields(name):
    value = _value(MACROS[name][1])
    if any(name.startswith(p) for p in PIN_VALUES):
        reg, field = next(v for p, v in PIN_VALUES.items() if name.startswith(p))
        f = _svd_register(*REGISTERS[reg][0])[0].fields[field]
        assert value & ~(f.mask >> f.bit_offset) == 0, f"{name} does not fit {field}"
        return
    if name in ALIASES:
        reg, fields = ALIASES[name]
        rest = None
    else:
        reg, rest = _owner(name)
        fields = ()
    for periph, address in REGISTERS[reg]:
        candidates = _svd_register(periph, address)
        for r in candidates:
            if rest is not None:
                names = [f for f in r.fields if rest == f or rest.startswith(f)]
                if not names:
                    continue
                fields = (max(names, key=len),)
            if not all(f in r.fields for f in fields):
                continue
            mask = 0
            for f in fields:
                mask |= r.fields[f].mask
            assert value != 0 and value & ~mask == 0, \
                f"{name} = {value:#x} outside {periph}.{r.name}.{'|'.join(fields)} ({mask:#x})"
            if name.endswith("_MASK") or name in ALIASES and len(fields) > 1:
                assert value == mask, f"{name} = {value:#x}, the field is {mask:#x}"
            break
        else:
            pytest.fail(f"{name}: no field of {periph} register at {address:#010x} matches "
                        f"{rest!r}")


@pytest.mark.parametrize("name", sorted(n for n in MACROS if n.startswith("IRQ_")
                                        and n not in NOT_IN_SVD))
def test_irq_numbers(name):
    assert _value(MACROS[name][1]) == svd.load().interrupt(name[4:])


def test_a_wrong_header_value_would_fail():
    """The checks bite: a field one bit off is outside its register's field."""
    r = _svd_register("USART1", _value("USART1_BASE") + 0x1C)[0]
    assert (1 << 6) & r.fields["RXNE"].mask == 0
    assert _value(MACROS["USART_ISR_RXNE"][1]) == r.fields["RXNE"].mask
