# robomat: the one entry point. `make sim` and `make test` work on a fresh machine with
# Python 3.11, gcc and make: they create .venv if it is missing and install the package.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
ROBOMAT := $(VENV)/bin/robomat
BUILD ?= build
STAMP := $(VENV)/.robomat-installed
# pytest workers (pytest-xdist): one per core; PYTEST_WORKERS=0 runs in one process.
PYTEST_WORKERS ?= auto

# Each part of the tree adds its targets in mk/<part>.mk and may append to TEST_DEPS
# (targets that `make test` runs before pytest: C unit tests, fuzzing, budgets).
TEST_DEPS :=
-include mk/*.mk

.PHONY: all env sim test lint pytest clean

all: sim

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	@touch $@

env: $(STAMP)

sim: $(STAMP)
	@mkdir -p $(BUILD)
	$(ROBOMAT) sim --nodes 10 --config g --plot $(BUILD)/sim.png

# The C style (.clang-format) in check mode on every hand-written C file of the firmware, its
# tests and the fuzzer; the generated headers (rm_err.h, rm_facts.h) are laid out by
# tools/shared_facts.py.
C_FORMAT_FILES = $(filter-out firmware/core/rm_err.h firmware/core/rm_facts.h, \
    $(sort $(wildcard firmware/core/*.[ch] firmware/boot/*.[ch] firmware/board/*/*.[ch] \
    firmware/board/*/*/*.[ch] tests/c/*.[ch] fuzz/*.[ch])))

# lint-imports: the host package's layers and "production never imports a simulator"
# (the contracts in pyproject.toml, the picture in docs/architecture.md).
lint: $(STAMP)
	$(VENV)/bin/ruff check host tests tools
	$(VENV)/bin/clang-format --dry-run -Werror $(C_FORMAT_FILES)
	$(VENV)/bin/lint-imports --no-cache

# pytest runs outside make's own variables: the tests that run make themselves would
# otherwise be sub-makes of this one (their messages "make[1]: ...", our MAKEFLAGS).
PYTEST := env -u MAKELEVEL -u MAKEFLAGS -u MFLAGS $(PY) -m pytest -q -n $(PYTEST_WORKERS)

pytest: $(STAMP)
	$(PYTEST)

# deps first: it installs the system packages the firmware, qemu and fuzz steps need.
test: deps $(STAMP) lint $(TEST_DEPS)
	$(PYTEST)

clean:
	rm -rf $(BUILD)
