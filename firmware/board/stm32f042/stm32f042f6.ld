/*
 * stm32f042f6.ld - STM32F042F6P6: 32 KiB flash at 0x08000000 (1 KiB pages), 6 KiB SRAM at
 * 0x20000000.
 *
 * The flash map (docs/board.md, "Flash map"):
 *
 *   0x08000000   4 KiB  chain bootloader (issue 15; not written yet)
 *   0x08001000  24 KiB  application
 *   0x08007000   1 KiB  calibration / identity page 0   (__rm_calib_page0)
 *   0x08007400   1 KiB  calibration / identity page 1   (__rm_calib_page1)
 *   0x08007800   2 KiB  spare
 *
 * Today, with no bootloader, the application links at 0x08000000: the M0 has no VTOR and
 * boots from the vector table at 0x08000000, so region APP spans the bootloader's slot and
 * the application's (28 KiB) and ends where the calibration pages start; the link fails if
 * the image grows into them. tools/check_budgets.py holds the image to the application's
 * 24 KiB (FW_FLASH_BUDGET), so it will fit its final slot once the bootloader exists (then
 * APP becomes ORIGIN = 0x08001000, LENGTH = 24K and the vectors are copied to SRAM at
 * 0x20000000 and remapped there by SYSCFG_CFGR1.MEM_MODE). The tighter budgets (flash
 * 24 KiB, static RAM 2 KiB, stack 1 KiB) are checked after the link, which prints the
 * table first.
 */
ENTRY(Reset_Handler)

MEMORY
{
    APP   (rx)  : ORIGIN = 0x08000000, LENGTH = 28K
    CALIB (r)   : ORIGIN = 0x08007000, LENGTH = 2K
    SPARE (r)   : ORIGIN = 0x08007800, LENGTH = 2K
    RAM   (rwx) : ORIGIN = 0x20000000, LENGTH = 6K
}

/* The persisted calibration and identity: one 1 KiB page each, erased and written whole.
 * Nothing is linked there; C finds them through these symbols, the host through the map. */
__rm_calib_page0 = ORIGIN(CALIB);
__rm_calib_page1 = ORIGIN(CALIB) + 1K;

/* The stack grows down from the top of RAM; .data and .bss sit at the bottom. */
_estack = ORIGIN(RAM) + LENGTH(RAM);
RM_STACK_RESERVE = 1K;

SECTIONS
{
    .isr_vector ORIGIN(APP) :
    {
        KEEP(*(.isr_vector))
    } > APP

    /* Version record at a fixed address: tools read it without symbols. */
    .rm_version :
    {
        KEEP(*(.rm_version))
    } > APP

    .text :
    {
        *(.text .text.*)
        *(.rodata .rodata.*)
        . = ALIGN(4);
    } > APP

    /* libgcc's objects carry unwind tables; keep them placed (a few bytes) so the link
     * does not depend on how libgcc was built. */
    .ARM.exidx :
    {
        *(.ARM.exidx* .gnu.linkonce.armexidx.*)
    } > APP

    _sidata = LOADADDR(.data);
    .data :
    {
        . = ALIGN(4);
        _sdata = .;
        *(.data .data.*)
        . = ALIGN(4);
        _edata = .;
    } > RAM AT > APP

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
ASSERT(__rm_calib_page0 == 0x08007000 && __rm_calib_page1 == 0x08007400,
    "flash map: the calibration pages sit at 0x08007000 and 0x08007400 (docs/board.md)")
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
