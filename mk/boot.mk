# mk/boot.mk - the chain bootloader image (firmware/boot, firmware/board/stm32f042/boot) and
# its budget; `make firmware` builds it with the application (mk/firmware.mk) and puts both
# into build/fw/robomat.bin, the whole flash as `make flash` writes it.
#
#   make boot-budget                 build build/fw/boot.{elf,bin}, print its budget table
#   make flash-chain PORT=/dev/ttyUSB0 [NODES=0,3-5]   update a beam through its base node
#
# The bootloader is the protocol (firmware/boot/rm_boot.c, no hardware), the application's
# link (firmware/core/rm_link.c), the flash driver, the clock and a small board of its own;
# its budget is its slot of the flash map: 4 KiB at 0x08000000 (docs/board.md).

# Read before mk/firmware.mk (mk/*.mk in name order): only make's own and the Makefile's
# variables are set yet, so the paths are spelled here and the flags expanded late.
BOOT_BOARD_DIR := firmware/board/stm32f042
BOOT_FW_DIR := $(BUILD)/fw
BOOT_DIR := $(BOOT_FW_DIR)/boot
BOOT_OBJ := $(BOOT_DIR)/obj
BOOT_ELF := $(BOOT_FW_DIR)/boot.elf
BOOT_BIN := $(BOOT_FW_DIR)/boot.bin
BOOT_MAP := $(BOOT_FW_DIR)/boot.map
BOOT_LDSCRIPT := $(BOOT_BOARD_DIR)/boot/boot.ld
BOOT_FLASH_BUDGET ?= 4096
# RAM: two link ports (600 B), two 1 KiB page buffers and the forwarding fifos; the part
# has 6 KiB and nothing else runs.
BOOT_RAM_BUDGET ?= 4096
BOOT_STACK_BUDGET ?= 1024
BOOT_SRCS := firmware/boot/rm_boot.c firmware/core/rm_link.c \
    $(BOOT_BOARD_DIR)/boot/boot_start.c $(BOOT_BOARD_DIR)/boot/boot_board.c \
    $(BOOT_BOARD_DIR)/flash.c $(BOOT_BOARD_DIR)/clock.c $(BOOT_BOARD_DIR)/libc_min.c
BOOT_OBJS := $(patsubst %.c,$(BOOT_OBJ)/%.o,$(notdir $(BOOT_SRCS)))
BOOT_CFLAGS = $(FW_CFLAGS) -Ifirmware/boot -I$(BOOT_BOARD_DIR)/boot

.PHONY: boot-budget flash-chain

vpath %.c firmware/boot $(BOOT_BOARD_DIR)/boot

$(BOOT_OBJ)/rm_link.o: firmware/core/rm_link.c | fw-toolchain fw-gen
	@mkdir -p $(@D)
	$(ARM_CC) $(BOOT_CFLAGS) -c $< -o $@
$(BOOT_OBJ)/flash.o $(BOOT_OBJ)/clock.o $(BOOT_OBJ)/libc_min.o: $(BOOT_OBJ)/%.o: \
    $(BOOT_BOARD_DIR)/%.c | fw-toolchain fw-gen
	@mkdir -p $(@D)
	$(ARM_CC) $(BOOT_CFLAGS) -c $< -o $@
$(BOOT_OBJ)/rm_boot.o: firmware/boot/rm_boot.c | fw-toolchain fw-gen
	@mkdir -p $(@D)
	$(ARM_CC) $(BOOT_CFLAGS) -c $< -o $@
$(BOOT_OBJ)/boot_%.o: $(BOOT_BOARD_DIR)/boot/boot_%.c | fw-toolchain fw-gen
	@mkdir -p $(@D)
	$(ARM_CC) $(BOOT_CFLAGS) -c $< -o $@

-include $(BOOT_OBJS:.o=.d)

$(BOOT_ELF): $(BOOT_OBJS) $(BOOT_LDSCRIPT) | fw-toolchain
	$(ARM_CC) $(FW_ARCH) -nostdlib -T$(BOOT_LDSCRIPT) -Wl,--no-warn-rwx-segments \
	    -Wl,--gc-sections -Wl,-Map=$(BOOT_MAP) -o $@ $(BOOT_OBJS) -lgcc

$(BOOT_BIN): $(BOOT_ELF)
	$(ARM_OBJCOPY) -O binary $< $@

boot-budget: fw-toolchain $(BOOT_BIN)
	@$(PY) tools/check_budgets.py --label bootloader --elf $(BOOT_ELF) --bin $(BOOT_BIN) \
	    --objdir $(BOOT_OBJ) --flash-budget $(BOOT_FLASH_BUDGET) \
	    --ram-budget $(BOOT_RAM_BUDGET) --stack-budget $(BOOT_STACK_BUDGET) \
	    --prefix $(ARM_PREFIX) --report $(BOOT_DIR)/budget.json

ifneq ($(filter flash-chain,$(MAKECMDGOALS)),)
ifeq ($(strip $(PORT)),)
$(error make flash-chain: PORT is not set. Example: make flash-chain PORT=/dev/ttyUSB0 \
[NODES=0,3-5] (the base node's UART; every node is updated through it, docs/board.md))
endif
endif

flash-chain: $(STAMP) $(if $(DRY_RUN),,firmware)
	@$(ROBOMAT) flash --chain --image $(FW_APP_BIN) $(if $(NODES),--nodes $(NODES)) $(PORT)
