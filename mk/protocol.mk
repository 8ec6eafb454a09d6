# mk/protocol.mk - the link protocol's C test and libFuzzer run (both part of `make test`).
#
#   make link-ctest          tests/c/test_link.c under ASan+UBSan: committed vectors, CRC
#                            check value, two links over a lossy wire
#   make fuzz-link           fuzz/fuzz_link.c (parser, link, message decoders) with
#                            clang -fsanitize=fuzzer,address,undefined for FUZZ_TIME seconds,
#                            seeded from shared/vectors/frames.json
#   make protocol-docs       regenerate docs/protocol.md from shared/protocol.json
#   make protocol-gen        regenerate the committed shared facts (firmware/core/rm_err.h,
#                            firmware/core/rm_facts.h, host/robomat/facts.py) from
#                            shared/facts.json and shared/protocol.json, and build/gen
#
# FUZZ_TIME (default 20 s) and FUZZ_RUNS bound the run; FUZZ_CC picks the compiler.

FUZZ_CC ?= clang
FUZZ_TIME ?= 20
FUZZ_RUNS ?= 2000000
PROTO_GEN := $(BUILD)/gen
PROTO_DIR := $(BUILD)/protocol
FUZZ_DIR := $(BUILD)/fuzz
PROTO_SRCS := firmware/core/rm_link.c firmware/core/rm_msgs.c
PROTO_HDRS := firmware/core/rm_link.h firmware/core/rm_hal.h firmware/core/rm_err.h \
    firmware/core/rm_facts.h firmware/core/rm_fix.h
PROTO_GEN_INPUTS := shared/protocol.json shared/vectors/frames.json tools/gen_protocol.py \
    $(wildcard host/robomat/protocol/*.py)
PROTO_SAN := -fsanitize=address,undefined -fno-sanitize-recover=undefined \
    -fno-omit-frame-pointer

.PHONY: link-ctest fuzz-link fuzz-toolchain protocol-docs protocol-gen proto-build-gen

TEST_DEPS += link-ctest fuzz-link

# build/gen and the fuzz seeds. Writes only on change, so the stamp-free phony rule costs one
# Python start. The committed facts are not rewritten here: `make test` must find a stale one
# (tests/test_facts.py), not regenerate it.
proto-build-gen: $(STAMP)
	@$(PY) tools/gen_protocol.py --out $(PROTO_GEN) --fuzz-seeds $(FUZZ_DIR)/seeds

protocol-gen: proto-build-gen
	$(PY) tools/gen_protocol.py --facts

$(PROTO_DIR)/test_link: tests/c/test_link.c $(PROTO_SRCS) $(PROTO_HDRS) $(PROTO_GEN_INPUTS) \
        | proto-build-gen
	@mkdir -p $(@D)
	gcc -std=c99 -Wall -Wextra -Werror -pedantic -O1 -g $(PROTO_SAN) -Ifirmware/core \
	    -I$(PROTO_GEN) tests/c/test_link.c $(PROTO_SRCS) -o $@

link-ctest: proto-build-gen $(PROTO_DIR)/test_link
	ASAN_OPTIONS=detect_leaks=1:abort_on_error=1 $(PROTO_DIR)/test_link

fuzz-toolchain: deps
	@command -v $(FUZZ_CC) >/dev/null 2>&1 || { \
	    echo "make fuzz-link: $(FUZZ_CC) not found. Install clang and its runtime:" >&2; \
	    echo "    sudo apt-get install clang libclang-rt-14-dev" >&2; \
	    exit 1; }

$(FUZZ_DIR)/fuzz_link: fuzz/fuzz_link.c $(PROTO_SRCS) $(PROTO_HDRS) $(PROTO_GEN_INPUTS) \
        | fuzz-toolchain proto-build-gen
	@mkdir -p $(@D)
	@$(FUZZ_CC) -std=c99 -g -O1 -Wall -Wextra -Werror -fsanitize=fuzzer,address,undefined \
	    -fno-sanitize-recover=undefined -Ifirmware/core -I$(PROTO_GEN) fuzz/fuzz_link.c \
	    $(PROTO_SRCS) -o $@ || { \
	    echo "make fuzz-link: linking with -fsanitize=fuzzer failed; the libFuzzer runtime" >&2; \
	    echo "    comes with libclang-rt-14-dev (sudo apt-get install libclang-rt-14-dev)" >&2; \
	    exit 1; }

fuzz-link: proto-build-gen $(FUZZ_DIR)/fuzz_link
	@mkdir -p $(FUZZ_DIR)/corpus
	@echo "fuzz-link: $(FUZZ_TIME) s at most, log in $(FUZZ_DIR)/fuzz.log"
	@$(FUZZ_DIR)/fuzz_link -max_total_time=$(FUZZ_TIME) -runs=$(FUZZ_RUNS) -max_len=2048 \
	    -timeout=10 -print_final_stats=1 $(FUZZ_DIR)/corpus $(FUZZ_DIR)/seeds \
	    > $(FUZZ_DIR)/fuzz.log 2>&1 || { tail -60 $(FUZZ_DIR)/fuzz.log >&2; \
	    echo "make fuzz-link: the fuzzer found a failure (crash input saved beside it)" >&2; \
	    exit 1; }
	@grep -E "^(Done|stat::number_of_executed_units|stat::peak_rss_mb)" $(FUZZ_DIR)/fuzz.log

protocol-docs: $(STAMP)
	$(PY) tools/gen_protocol.py --markdown docs/protocol.md
