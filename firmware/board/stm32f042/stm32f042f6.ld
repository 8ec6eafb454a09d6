/*
 * stm32f042f6.ld - STM32F042F6P6: 32 KiB flash at 0x08000000, 6 KiB SRAM at 0x20000000.
 *
 * The linker enforces the part's physical limits and the no-float rule; the project's
 * tighter budgets (flash 16 KiB, static RAM 2 KiB, stack 1 KiB) are enforced after the
 * link by tools/check_budgets.py, which prints the table first.
 */
ENTRY(Reset_Handler)

MEMORY
{
    FLASH (rx)  : ORIGIN = 0x08000000, LENGTH = 32K
    RAM   (rwx) : ORIGIN = 0x20000000, LENGTH = 6K
}

/* The stack grows down from the top of RAM; .data and .bss sit at the bottom. */
_estack = ORIGIN(RAM) + LENGTH(RAM);
RM_STACK_RESERVE = 1K;

SECTIONS
{
    .isr_vector ORIGIN(FLASH) :
    {
        KEEP(*(.isr_vector))
    } > FLASH

    /* Version record at a fixed address: tools read it without symbols. */
    .rm_version :
    {
        KEEP(*(.rm_version))
    } > FLASH

    .text :
    {
        *(.text .text.*)
        *(.rodata .rodata.*)
        . = ALIGN(4);
    } > FLASH

    /* libgcc's objects carry unwind tables; keep them placed (a few bytes) so the link
     * does not depend on how libgcc was built. */
    .ARM.exidx :
    {
        *(.ARM.exidx* .gnu.linkonce.armexidx.*)
    } > FLASH

    _sidata = LOADADDR(.data);
    .data :
    {
        . = ALIGN(4);
        _sdata = .;
        *(.data .data.*)
        . = ALIGN(4);
        _edata = .;
    } > RAM AT > FLASH

    .bss (NOLOAD) :
    {
        . = ALIGN(4);
        _sbss = .;
        *(.bss .bss.* COMMON)
        . = ALIGN(4);
        _ebss = .;
    } > RAM
}

ASSERT(SIZEOF(.isr_vector) == 0xC0, "vector table must be 48 words (16 system + 32 IRQs)")
ASSERT(ADDR(.rm_version) == 0x080000C0, "version record must sit at 0x080000C0")
ASSERT(SIZEOF(.rm_version) == 16, "version record must be 16 bytes")
ASSERT(_sbss == _edata, "startup.c: .bss must follow .data directly (one copy/zero loop)")
ASSERT(_ebss + RM_STACK_RESERVE <= _estack, "RAM: .data + .bss + 1 KiB stack exceed 6 KiB")

/* No float or double anywhere: any soft-float helper pulled from libgcc fails the link. */
ASSERT(!DEFINED(__aeabi_fadd) && !DEFINED(__aeabi_fsub) && !DEFINED(__aeabi_frsub)
    && !DEFINED(__aeabi_fmul) && !DEFINED(__aeabi_fdiv) && !DEFINED(__aeabi_fcmpeq)
    && !DEFINED(__aeabi_fcmplt) && !DEFINED(__aeabi_fcmple) && !DEFINED(__aeabi_fcmpge)
    && !DEFINED(__aeabi_fcmpgt) && !DEFINED(__aeabi_fcmpun) && !DEFINED(__aeabi_f2iz)
    && !DEFINED(__aeabi_f2uiz) && !DEFINED(__aeabi_f2lz) && !DEFINED(__aeabi_f2ulz)
    && !DEFINED(__aeabi_f2d) && !DEFINED(__aeabi_i2f) && !DEFINED(__aeabi_ui2f)
    && !DEFINED(__aeabi_l2f) && !DEFINED(__aeabi_ul2f),
    "float helper (__aeabi_f*) linked: the firmware must not use float")
ASSERT(!DEFINED(__aeabi_dadd) && !DEFINED(__aeabi_dsub) && !DEFINED(__aeabi_drsub)
    && !DEFINED(__aeabi_dmul) && !DEFINED(__aeabi_ddiv) && !DEFINED(__aeabi_dcmpeq)
    && !DEFINED(__aeabi_dcmplt) && !DEFINED(__aeabi_dcmple) && !DEFINED(__aeabi_dcmpge)
    && !DEFINED(__aeabi_dcmpgt) && !DEFINED(__aeabi_dcmpun) && !DEFINED(__aeabi_d2iz)
    && !DEFINED(__aeabi_d2uiz) && !DEFINED(__aeabi_d2lz) && !DEFINED(__aeabi_d2ulz)
    && !DEFINED(__aeabi_d2f) && !DEFINED(__aeabi_i2d) && !DEFINED(__aeabi_ui2d)
    && !DEFINED(__aeabi_l2d) && !DEFINED(__aeabi_ul2d),
    "double helper (__aeabi_d*) linked: the firmware must not use double")
