# mk/deps.mk - the system packages `make test` and `make firmware` need, installed when missing.
#
#   make deps        check every tool below; install the missing Debian packages with
#                    apt-get (as root) or `sudo -n apt-get` (passwordless sudo), otherwise
#                    stop with one line naming the packages and the command to run
#
# A check is one `command -v` (or a file test) per tool, so `make deps` costs milliseconds
# once everything is present. Python tools (ruff, clang-format, stm32loader, ...) come from
# PyPI into .venv through pyproject.toml, not from here: fewer system packages to ask for.
# Each line: <command or file that proves the package is there>:<Debian package>.
# A later issue that needs another system tool adds one line here.
DEPS_CHECKS ?= \
    arm-none-eabi-gcc:gcc-arm-none-eabi \
    /usr/lib/arm-none-eabi/newlib/libc.a:libnewlib-arm-none-eabi \
    clang:clang \
    /usr/lib/llvm-14/lib/clang/*/lib/linux/libclang_rt.fuzzer-*.a:libclang-rt-14-dev \
    qemu-arm:qemu-user
# DEPS_SKIP=1: check nothing, install nothing (a machine whose tools live elsewhere; the
# targets that need them then say which one is missing).
DEPS_SKIP ?=

.PHONY: deps

deps:
ifeq ($(strip $(DEPS_SKIP)),)
	@$(SHELL) tools/deps.sh $(DEPS_CHECKS)
endif
