/*
 * boot.ld - the chain bootloader of the STM32F042F6P6 element: the first 4 KiB of flash
 * (the flash map: stm32f042f6.ld, docs/board.md), where the M0 takes its reset vector.
 *
 * Its RAM is the part's 6 KiB less the boot mailbox (the last 8 bytes, as in the
 * application's script): the bootloader's startup never clears it, so it reads what the
 * application (or its own last run) left there.
 */
ENTRY(Reset_Handler)

MEMORY
{
    BOOT  (rx)  : ORIGIN = 0x08000000, LENGTH = 4K
    RAM   (rwx) : ORIGIN = 0x20000000, LENGTH = 6K - 8
}

__rm_boot_mailbox = ORIGIN(RAM) + LENGTH(RAM);
_estack = __rm_boot_mailbox;

SECTIONS
{
    .isr_vector ORIGIN(BOOT) :
    {
        KEEP(*(.isr_vector))
    } > BOOT

    .text :
    {
        *(.text .text.*)
        *(.rodata .rodata.*)
        . = ALIGN(4);
    } > BOOT

    .ARM.exidx :
    {
        *(.ARM.exidx* .gnu.linkonce.armexidx.*)
    } > BOOT

    _sidata = LOADADDR(.data);
    .data :
    {
        . = ALIGN(4);
        _sdata = .;
        *(.data .data.*)
        . = ALIGN(4);
        _edata = .;
    } > RAM AT > BOOT

    .bss (NOLOAD) :
    {
        . = ALIGN(4);
        _sbss = .;
        *(.bss .bss.* COMMON)
        . = ALIGN(4);
        _ebss = .;
    } > RAM
}

ASSERT(SIZEOF(.isr_vector) == 0xB4, "vector table: 16 system words and IRQs 0..28")
ASSERT(_sdata == _edata && _sbss == _edata, "boot_start.c: no .data, one .bss zero loop")
ASSERT(__rm_boot_mailbox == 0x200017F8, "boot mailbox: the last 8 bytes of SRAM")
ASSERT(_ebss + 1K <= _estack, "RAM: .data + .bss + 1 KiB stack exceed the SRAM")
ASSERT(!DEFINED(__aeabi_fadd) && !DEFINED(__aeabi_dadd) && !DEFINED(__aeabi_i2f)
    && !DEFINED(__aeabi_i2d), "float helper linked: the bootloader must not use float")
