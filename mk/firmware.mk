# mk/firmware.mk - the Cortex-M0 image (STM32F042F6P6 board), its budgets, and flashing.
#
#   make firmware                    cross-build build/fw/robomat.{elf,bin,hex}, print the
#                                    size and budget table, fail on a broken budget
#   make flash PORT=/dev/ttyUSB0     flash one board over its ROM UART bootloader (robomat flash)
#   make flash-beam PORTS="/dev/ttyUSB0 /dev/ttyUSB1"   flash every board, one by one
#   make flash-swd [SERIAL=...]      flash one board over SWD (openocd + ST-Link)
#   DRY_RUN=1                        print what flashing would do, touch nothing
#   make fw-qemu-test                tests/c/test_*.c built for the M0, run under qemu-arm
#
# The image takes every firmware/core/*.c present at build time plus the board's sources.
# FW_EXTRA_SRCS adds C files to the image (the tests use it to prove the checks fail).

ARM_PREFIX ?= arm-none-eabi-
ARM_CC := $(ARM_PREFIX)gcc
ARM_OBJCOPY := $(ARM_PREFIX)objcopy
FW_BOARD ?= stm32f042
FW_BOARD_DIR := firmware/board/$(FW_BOARD)
FW_DIR := $(BUILD)/fw
FW_OBJ := $(FW_DIR)/obj
FW_GEN := $(BUILD)/gen
FW_ELF := $(FW_DIR)/robomat.elf
# The application alone (at 0x08001000, what `robomat flash --chain` sends) and the whole
# flash as `make flash` writes it over the ROM bootloader: the chain bootloader, 0xFF up
# to 0x08001000, the application (mk/boot.mk builds the bootloader).
FW_APP_BIN := $(FW_DIR)/robomat-app.bin
FW_BIN := $(FW_DIR)/robomat.bin
FW_HEX := $(FW_DIR)/robomat.hex
FW_MAP := $(FW_DIR)/robomat.map
FW_LDSCRIPT := $(FW_BOARD_DIR)/stm32f042f6.ld

# The application's budgets. Flash: the application slot of the flash map (docs/board.md,
# "Flash map"; the linker script's MEMORY): 24 KiB of the part's 32, beside a 4 KiB chain
# bootloader, two 1 KiB calibration/identity pages and 2 KiB spare. Static RAM 2 KiB and
# stack 1 KiB of the part's 6 KiB (issue 3). docs/board.md has the measured figures and
# where the bytes go; override one for an experiment: make firmware FW_..._BUDGET=
FW_FLASH_BUDGET ?= 24576
# 2 KiB plus exactly the SRAM copy of the vector table (0xC0 = 192 B): the M0 has no VTOR,
# so the application behind the bootloader takes its vectors from SRAM (startup.c); plus
# 128 B for the symmetric IK (issue 13: its backward window's pose and values and its flags,
# 88 B, docs/board.md). The part has 6 KiB.
FW_RAM_BUDGET ?= 2368
FW_STACK_BUDGET ?= 1024

FW_CORE_SRCS = $(sort $(wildcard firmware/core/*.c))
FW_BOARD_SRCS = $(sort $(wildcard $(FW_BOARD_DIR)/*.c))
FW_EXTRA_SRCS ?=
FW_OBJS = $(patsubst firmware/core/%.c,$(FW_OBJ)/core/%.o,$(FW_CORE_SRCS)) \
          $(patsubst $(FW_BOARD_DIR)/%.c,$(FW_OBJ)/board/%.o,$(FW_BOARD_SRCS)) \
          $(patsubst %.c,$(FW_OBJ)/extra/%.o,$(notdir $(FW_EXTRA_SRCS)))

FW_ARCH := -mcpu=cortex-m0 -mthumb
# FW_DEFINES: board knobs, e.g. FW_DEFINES=-DRM_BOARD_TX_BYTES=64u (a clean rebuild applies it)
FW_DEFINES ?=
# -ffreestanding: no hosted libc assumptions; -fno-tree-loop-distribute-patterns: keep
# copy/zero loops as loops (no memcpy/memset calls the image would have to provide);
# -fno-jump-tables: the node's sparse message switches as compare chains, without libgcc's
# __gnu_thumb1_case_* helpers (-36 B measured on 2026-12-13).
FW_CFLAGS := $(FW_ARCH) -Os -ffreestanding -ffunction-sections -fdata-sections -std=c99 \
    -Wall -Wextra -Werror -pedantic -fstack-usage -fno-tree-loop-distribute-patterns \
    -fno-jump-tables -g \
    -MMD -MP -Ifirmware/core -I$(FW_BOARD_DIR) -I$(FW_GEN) $(FW_DEFINES)
# No -flto: measured on 2026-12-13 it saved ~500 B (24348 -> 23856 B of text; libc_min.c
# must then be compiled without it, as LTO codegen emits memcpy/memset calls after the libc
# objects were resolved), but the stack analysis reads GCC's per-object .su files, which
# LTO moves to link-time temporaries under other names (foo.lto_priv.0), and cross-object
# inlining merges the frames that rm_node.c keeps apart on purpose. Not worth losing a
# checked stack bound.
# -nostdlib: no newlib, no crt0; libgcc for 64-bit multiply and the software divides.
FW_LDFLAGS_BASE := $(FW_ARCH) -nostdlib -T$(FW_LDSCRIPT) -Wl,--no-warn-rwx-segments
# FW_LDFLAGS_EXTRA: more linker flags, e.g. -Wl,--undefined=SYM to keep an extra object's
# symbol through --gc-sections (the flash-map test grows the image that way).
FW_LDFLAGS_EXTRA ?=
FW_LDFLAGS := $(FW_LDFLAGS_BASE) -Wl,--gc-sections -Wl,-Map=$(FW_MAP) -Wl,--cref \
    $(FW_LDFLAGS_EXTRA)
# The same objects without --gc-sections: what the core costs once the node uses all of it.
FW_ALL_ELF := $(FW_DIR)/robomat-all.elf

.PHONY: firmware fw-toolchain fw-gen flash flash-beam flash-swd

TEST_DEPS += firmware

firmware: fw-toolchain $(FW_BIN) $(FW_HEX) $(FW_ALL_ELF) boot-budget
	@$(PY) tools/check_budgets.py --elf $(FW_ELF) --bin $(FW_APP_BIN) --objdir $(FW_OBJ) \
	    --all-elf $(FW_ALL_ELF) --flash-base 0x08001000 \
	    --flash-budget $(FW_FLASH_BUDGET) --ram-budget $(FW_RAM_BUDGET) \
	    --stack-budget $(FW_STACK_BUDGET) --prefix $(ARM_PREFIX) \
	    --report $(FW_DIR)/budget.json

fw-toolchain: deps
	@command -v $(ARM_CC) >/dev/null 2>&1 || { \
	    echo "make firmware: $(ARM_CC) not found. Install the Arm toolchain:" >&2; \
	    echo "    sudo apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi" >&2; \
	    exit 1; }

# Generated headers (rm_version.h and the core's tables); generators write only on change.
fw-gen: $(STAMP)
	@$(PY) tools/generate.py --out $(FW_GEN)

$(FW_OBJ)/core/%.o: firmware/core/%.c | fw-toolchain fw-gen
	@mkdir -p $(@D)
	$(ARM_CC) $(FW_CFLAGS) -c $< -o $@

$(FW_OBJ)/board/%.o: $(FW_BOARD_DIR)/%.c | fw-toolchain fw-gen
	@mkdir -p $(@D)
	$(ARM_CC) $(FW_CFLAGS) -c $< -o $@

ifneq ($(strip $(FW_EXTRA_SRCS)),)
vpath %.c $(sort $(dir $(FW_EXTRA_SRCS)))
endif
$(FW_OBJ)/extra/%.o: %.c | fw-toolchain fw-gen
	@mkdir -p $(@D)
	$(ARM_CC) $(FW_CFLAGS) -c $< -o $@

# The object list is part of the link's inputs: a core file added or removed relinks.
$(FW_DIR)/objects.txt: FORCE_FW_OBJLIST
	@mkdir -p $(@D)
	@echo '$(FW_OBJS)' | cmp -s - $@ || echo '$(FW_OBJS)' > $@
.PHONY: FORCE_FW_OBJLIST

# Linked with the CRC word unset, then tools/image_crc.py fills it in (boot_abi.h).
$(FW_ELF): $(FW_OBJS) $(FW_LDSCRIPT) $(FW_DIR)/objects.txt tools/image_crc.py | fw-toolchain
	$(ARM_CC) $(FW_LDFLAGS) -o $(FW_DIR)/robomat-nocrc.elf $(FW_OBJS) -lgcc
	@$(PY) tools/image_crc.py --elf $(FW_DIR)/robomat-nocrc.elf --out $@ \
	    --objcopy $(ARM_OBJCOPY)

# Informational only: if everything does not fit the part, say so and go on. It is linked
# with the application's slot stretched over the calibration and spare pages (a measurement
# link, never flashed), so every function of the core is measured (stack, divides) also
# when the whole core is larger than the slot; check_budgets then notes that it is.
FW_ALL_LDSCRIPT := $(FW_DIR)/robomat-all.ld
$(FW_ALL_LDSCRIPT): $(FW_LDSCRIPT) | fw-toolchain
	@mkdir -p $(@D)
	@sed 's/^\( *APP .*LENGTH = \)24K$$/\128K/' $< > $@
	@grep -q 'LENGTH = 28K$$' $@ || { echo "$@: the APP region of $< not found" >&2; exit 1; }

$(FW_ALL_ELF): $(FW_OBJS) $(FW_ALL_LDSCRIPT) $(FW_DIR)/objects.txt | fw-toolchain
	@rm -f $@ $(@:.elf=.bin)
	@$(ARM_CC) $(subst -T$(FW_LDSCRIPT),-T$(FW_ALL_LDSCRIPT),$(FW_LDFLAGS_BASE)) -o $@ $(FW_OBJS) -lgcc \
	    && $(ARM_OBJCOPY) -O binary $@ $(@:.elf=.bin) \
	    || { rm -f $@; echo "note: the core objects together do not link into the part" >&2; }

$(FW_APP_BIN): $(FW_ELF)
	$(ARM_OBJCOPY) -O binary $< $@

# The bootloader padded with erased flash to the application's slot, then the application.
$(FW_BIN): $(BOOT_BIN) $(FW_APP_BIN)
	@$(PY) -c "import sys; b = open(sys.argv[1], 'rb').read(); \
	    assert len(b) <= 4096, 'bootloader over 4 KiB'; \
	    open(sys.argv[3], 'wb').write(b + b'\xff' * (4096 - len(b)) + open(sys.argv[2], 'rb').read())" \
	    $(BOOT_BIN) $(FW_APP_BIN) $@

# The same whole-flash image as Intel HEX (addresses included), for programmers that take one.
$(FW_HEX): $(FW_BIN)
	$(ARM_OBJCOPY) -I binary -O ihex --change-addresses 0x08000000 $< $@

-include $(FW_OBJS:.o=.d)

# ---- The core's C tests built for Thumb (ARMv6-M) and run under qemu-arm (littlefs style) ----
# Same -mcpu, -Os and libgcc as the image, so 64-bit helpers, struct layout, int widths and
# the out-of-line Q helpers that -Os selects (rm_fix.h; tests/c/test_qhelpers.c) are the
# M0's. Newlib provides stdio; firmware/board/stm32f042/qemu/rt.c the Linux syscalls.
QEMU_ARM ?= qemu-arm
FW_CTESTS ?= $(sort $(wildcard tests/c/test_*.c))
FW_QEMU_DIR := $(FW_DIR)/qemu
FW_QEMU_RT := $(FW_BOARD_DIR)/qemu/rt.c
FW_QEMU_ELFS = $(patsubst %.c,$(FW_QEMU_DIR)/%.elf,$(notdir $(FW_CTESTS)))
FW_QEMU_CFLAGS := $(FW_ARCH) -Os -g -std=c99 -Wall -Wextra -Werror -pedantic \
    -ffunction-sections -fdata-sections -Ifirmware/core -I$(FW_GEN)
.PHONY: fw-qemu-test
TEST_DEPS += fw-qemu-test

ifneq ($(strip $(FW_CTESTS)),)
vpath test_%.c $(sort $(dir $(FW_CTESTS)))
endif
$(FW_QEMU_DIR)/%.elf: %.c $(FW_CORE_SRCS) $(FW_QEMU_RT) | fw-toolchain fw-gen
	@mkdir -p $(@D)
	$(ARM_CC) $(FW_QEMU_CFLAGS) -Wl,--gc-sections -nostartfiles -static $< $(FW_CORE_SRCS) \
	    $(FW_QEMU_RT) -o $@ -lgcc

fw-qemu-test: $(FW_QEMU_ELFS)
	@if ! command -v $(QEMU_ARM) >/dev/null 2>&1; then \
	    echo "fw-qemu-test: $(QEMU_ARM) not found, Thumb test run skipped" \
	         "(sudo apt-get install qemu-user)"; exit 0; fi; \
	status=0; for t in $(FW_QEMU_ELFS); do \
	    if $(QEMU_ARM) $$t; then echo "fw-qemu-test: $$t ok"; \
	    else echo "fw-qemu-test: $$t FAILED (exit $$?)" >&2; status=1; fi; \
	done; exit $$status

# ---- Flashing: robomat flash over the ROM UART bootloader, openocd over SWD ----
# robomat flash (host/robomat/hardware/flashing.py) is our own AN3155 client on pyserial: it runs
# from .venv, so flashing needs no system package (issue 9; why not stm32flash or
# stm32loader: docs/board.md). FLASH_GPIO uses stm32flash's -i syntax; FLASH_TIMEOUT is
# the wait for each bootloader reply in seconds.
FLASH_BAUD ?= 115200
FLASH_GPIO ?=
FLASH_TIMEOUT ?= 1
FLASH_ARGS = --image $(FW_BIN) --baud $(FLASH_BAUD) --timeout $(FLASH_TIMEOUT) \
    $(if $(FLASH_GPIO),--gpio='$(FLASH_GPIO)') $(if $(DRY_RUN),--dry-run)

ifneq ($(filter flash,$(MAKECMDGOALS)),)
ifeq ($(strip $(PORT)),)
$(error make flash: PORT is not set. Example: make flash PORT=/dev/ttyUSB0 (the board's \
base-side UART through a 3.3 V USB-UART adapter, BOOT0 high, then reset; docs/board.md; \
no board: .venv/bin/python -m robomat.sim.stm32_rom prints a pty to use))
endif
ifneq ($(words $(PORT)),1)
$(error make flash: PORT must name one port, got "$(PORT)"; use make flash-beam PORTS="...")
endif
endif
ifneq ($(filter flash-beam,$(MAKECMDGOALS)),)
ifeq ($(strip $(PORTS)),)
$(error make flash-beam: PORTS is not set. Example: \
make flash-beam PORTS="/dev/ttyUSB0 /dev/ttyUSB1" (one port per board, base first))
endif
endif

flash: $(STAMP) $(if $(DRY_RUN),,firmware)
	@$(ROBOMAT) flash $(FLASH_ARGS) $(PORT)

flash-beam: $(STAMP) $(if $(DRY_RUN),,firmware)
	@$(ROBOMAT) flash $(FLASH_ARGS) $(PORTS)

flash-swd: $(STAMP) $(if $(DRY_RUN),,firmware)
	@$(PY) tools/flash_beam.py --tool openocd --image $(FW_BIN) $(if $(DRY_RUN),--dry-run) \
	    $(SERIAL)
