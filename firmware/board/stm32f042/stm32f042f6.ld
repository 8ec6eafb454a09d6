/*
 * stm32f042f6.ld - the application of the STM32F042F6P6 element (32 KiB flash at
 * 0x08000000 in 1 KiB pages, 6 KiB SRAM at 0x20000000), behind the chain bootloader.
 *
 * The flash map (docs/board.md, "Flash map"):
 *
 *   0x08000000   4 KiB  chain bootloader (firmware/boot, boot.ld)
 *   0x08001000  24 KiB  application: this image
 *   0x08007000   1 KiB  calibration / identity page 0   (__rm_calib_page0)
 *   0x08007400   1 KiB  calibration / identity page 1   (__rm_calib_page1)
 *   0x08007800   2 KiB  spare
 *
 * The M0 has no VTOR and boots from the vectors at address 0, which alias the bootloader's
 * at 0x08000000. The bootloader jumps to this image's reset vector; startup.c then copies
 * this image's vector table (0xC0 B) to the bottom of SRAM (.ram_vectors) and sets
 * SYSCFG_CFGR1.MEM_MODE = 11, so that address 0 aliases SRAM and every exception takes
 * this image's vectors. The last 8 bytes of SRAM are the boot mailbox (__rm_boot_mailbox,
 * the same address in boot.ld): neither image's startup clears them, so a word written
 * there before a reset tells the bootloader why it runs (firmware/boot/boot_mailbox.h).
 *
 * After the link, tools/image_crc.py writes the CRC (rm_image_crc) of the image into .rm_crc, the
 * last word of the image; the bootloader starts the application only if the record's
 * magic and that CRC check out. The budgets (flash 24 KiB, static RAM 2 KiB plus the
 * vector copy, stack 1 KiB) are checked after the link, which prints the table first.
 */
ENTRY(Reset_Handler)

MEMORY
{
    BOOT  (rx)  : ORIGIN = 0x08000000, LENGTH = 4K
    APP   (rx)  : ORIGIN = 0x08001000, LENGTH = 24K
    CALIB (r)   : ORIGIN = 0x08007000, LENGTH = 2K
    SPARE (r)   : ORIGIN = 0x08007800, LENGTH = 2K
    RAM   (rwx) : ORIGIN = 0x20000000, LENGTH = 6K
}

/* The persisted calibration and identity: one 1 KiB page each, erased and written whole.
 * Nothing is linked there; C finds them through these symbols, the host through the map. */
__rm_calib_page0 = ORIGIN(CALIB);
__rm_calib_page1 = ORIGIN(CALIB) + 1K;

/* The stack grows down from below the boot mailbox; the vector copy, .data and .bss sit at
 * the bottom. */
__rm_boot_mailbox = ORIGIN(RAM) + LENGTH(RAM) - 8;
_estack = __rm_boot_mailbox;
__rm_app_base = ORIGIN(APP);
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

    /* Image record: where the image ends (its CRC word), for the bootloader's check. */
    .rm_image :
    {
        KEEP(*(.rm_image))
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

    /* startup.c copies the vector table here; SYSCFG's remap aliases it at 0. */
    .ram_vectors (NOLOAD) :
    {
        KEEP(*(.ram_vectors))
    } > RAM

    _sidata = LOADADDR(.data);
    .data :
    {
        . = ALIGN(4);
        _sdata = .;
        *(.data .data.*)
        . = ALIGN(4);
        _edata = .;
    } > RAM AT > APP

    /* The image's CRC (rm_image_crc, low half), last word of the image (tools/image_crc.py fills it in). */
    .rm_crc :
    {
        . = ALIGN(4);
        __rm_image_end = .;
        LONG(0xFFFFFFFF)
    } > APP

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
ASSERT(ADDR(.rm_version) == 0x080010C0, "version record must sit at 0x080010C0")
ASSERT(ADDR(.rm_image) == 0x080010D0 && SIZEOF(.rm_image) == 8,
    "image record must be 8 bytes at 0x080010D0")
ASSERT(ADDR(.ram_vectors) == ORIGIN(RAM) && SIZEOF(.ram_vectors) == 0xC0,
    "the vector copy must be the first 0xC0 bytes of SRAM (MEM_MODE = 11 aliases it at 0)")
ASSERT(__rm_boot_mailbox == 0x200017F8, "boot mailbox: the last 8 bytes of SRAM (boot.ld)")
ASSERT(SIZEOF(.rm_version) == 16, "version record must be 16 bytes")
ASSERT(_sbss == _edata, "startup.c: .bss must follow .data directly (one copy/zero loop)")
ASSERT(__rm_calib_page0 == 0x08007000 && __rm_calib_page1 == 0x08007400,
    "flash map: the calibration pages sit at 0x08007000 and 0x08007400 (docs/board.md)")
ASSERT(_ebss + RM_STACK_RESERVE <= _estack,
    "RAM: vectors + .data + .bss + 1 KiB stack + mailbox exceed 6 KiB")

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
