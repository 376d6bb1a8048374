# hmodquad: `make demo` (the main job) and `make test` (everything CI runs).
# Every target installs what it needs on a fresh Debian machine.

PYTHON    ?= python3
VENV      := .venv
VPY       := $(VENV)/bin/python
BUILD     := build
CORE_DIR  := firmware/core
CORE_SRC  := $(wildcard $(CORE_DIR)/*.c)
CORE_HDR  := $(wildcard $(CORE_DIR)/*.h)
LIB       := $(BUILD)/lib/libhmodquad.so
SIM_SRC   := $(wildcard sim/csrc/*.c)
SIM_HDR   := $(wildcard sim/csrc/*.h)
SIM_LIB   := $(BUILD)/lib/libhmodquad_sim.so
BENCH_BIN := $(BUILD)/bench/hmq_bench

CC        ?= cc
HOST_CFLAGS := -std=gnu11 -O2 -fPIC -Wall -Wextra -Werror -Wdouble-promotion -Wmissing-braces -fno-math-errno

# The Crazyflie firmware's flags for the STM32F405 (Cortex-M4F), see docs/testing.md.
ARM_CC    := arm-none-eabi-gcc
ARM_CFLAGS := -mcpu=cortex-m4 -mthumb -mfloat-abi=hard -mfpu=fpv4-sp-d16 -Os -Werror -Wall \
              -Wmissing-braces -Wdouble-promotion -fno-strict-aliasing -std=gnu11 \
              -ffunction-sections -fdata-sections -fno-math-errno
FW_CHECK  := $(BUILD)/firmware-check
ARM_OBJS  := $(patsubst $(CORE_DIR)/%.c,$(FW_CHECK)/%.o,$(CORE_SRC))

SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)

.PHONY: setup lib test pytest firmware-check arm-toolchain bench bench-docs bench-m4 qemu crazyflie demo clean fuzz clang sitl multilib

setup: $(VENV)/.installed $(LIB) $(SIM_LIB)

$(VENV)/.installed: pyproject.toml
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "hmodquad needs Python >= 3.11, found " + sys.version.split()[0])'
	@[ -x $(VPY) ] || $(PYTHON) -m venv $(VENV)
	$(VPY) -m pip install --quiet --upgrade pip
	$(VPY) -m pip install --quiet -e '.[test]'
	@touch $@

lib: $(LIB)

$(LIB): $(CORE_SRC) $(CORE_HDR) Makefile
	@mkdir -p $(dir $@)
	$(CC) $(HOST_CFLAGS) -shared -o $@ $(CORE_SRC) -lm

# the simulator's inner loop: host-only C, with the core's module runtime linked in
$(SIM_LIB): $(SIM_SRC) $(SIM_HDR) $(CORE_SRC) $(CORE_HDR) firmware/sitl/sitl_wire.h Makefile
	@mkdir -p $(dir $@)
	$(CC) $(HOST_CFLAGS) -I$(CORE_DIR) -Ifirmware/sitl -shared -o $@ $(SIM_SRC) $(CORE_SRC) -lm

test: setup arm-toolchain
	$(VPY) -m pytest
	$(MAKE) --no-print-directory firmware-check

pytest: setup
	$(VPY) -m pytest

arm-toolchain:
	@command -v $(ARM_CC) >/dev/null 2>&1 || { \
	  echo "installing Debian's gcc-arm-none-eabi and libnewlib-arm-none-eabi"; \
	  $(SUDO) apt-get update -qq && \
	  DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq gcc-arm-none-eabi libnewlib-arm-none-eabi >/dev/null; }

$(FW_CHECK)/%.o: $(CORE_DIR)/%.c $(CORE_HDR) Makefile | arm-toolchain
	@mkdir -p $(dir $@)
	$(ARM_CC) $(ARM_CFLAGS) -fstack-usage -fcallgraph-info=su -c -o $@ $<

# Worst-case stack of the paths the Crazyflie app runs, summed over the call graph
# (docs/crazyflie-app.md): the 500 Hz step runs in the firmware's 1800-byte
# stabilizer stack, uploads and commits in the app task's 5120 bytes (app-config),
# parameter writes in the param task's 1200.
# libm, libc and libgcc's own frames count (read from their prologues); newlib's large-argument
# path of sinf/cosf (__kernel_rem_pio2f, over 400 bytes) is never entered: every angle goes
# through hmq_wrap_pi() first (hmq_math.h; tests/test_tooling.py checks there is no other way in).
ARM_LIBS = $(foreach l,libm.a libc.a,$(shell $(ARM_CC) $(filter -m%,$(ARM_CFLAGS)) -print-file-name=$(l) 2>/dev/null)) \
           $(shell $(ARM_CC) $(filter -m%,$(ARM_CFLAGS)) -print-libgcc-file-name 2>/dev/null)
STACK_LIMITS = --limit hmq_module_step=1200 --limit hmq_module_receive=4096 \
                --limit hmq_module_set_gains=256 --limit hmq_module_set_limits=256 \
                $(addprefix --lib ,$(ARM_LIBS)) --unreachable __kernel_rem_pio2f

firmware-check: arm-toolchain $(ARM_OBJS)
	@firmware/check-objects.sh $(ARM_OBJS)
	@echo "worst-case stack depth of the app's entry points:"
	@$(PYTHON) firmware/stack_depth.py $(STACK_LIMITS) $(ARM_OBJS:.o=.ci)

$(BENCH_BIN): firmware/bench/hmq_bench.c firmware/bench/hmq_scenario.c firmware/bench/hmq_scenario.h $(CORE_SRC) $(CORE_HDR) Makefile
	@mkdir -p $(dir $@)
	$(CC) -std=gnu11 -O2 -Wall -Wextra -Werror -Wdouble-promotion -fno-math-errno -I$(CORE_DIR) \
	  -o $@ firmware/bench/hmq_bench.c firmware/bench/hmq_scenario.c $(CORE_SRC) -lm

# The Crazyflie app against a firmware checkout (not in CI: it has none). The firmware's whole build
# output goes to build/crazyflie/PLATFORM.log; everything but Kbuild's progress lines ("  CC   file")
# is printed, so every warning and error shows, with a count of the warnings.
CRAZYFLIE_BASE ?=
crazyflie: arm-toolchain
	@if [ -z "$(CRAZYFLIE_BASE)" ] || [ ! -f "$(CRAZYFLIE_BASE)/tools/make/oot.mk" ]; then \
	  echo "crazyflie: skipped: set CRAZYFLIE_BASE to a crazyflie-firmware checkout (git clone --recursive) to build the app"; \
	else \
	  mkdir -p $(BUILD)/crazyflie; \
	  for platform in bolt cf2; do \
	    log=$(BUILD)/crazyflie/$$platform.log; \
	    rm -rf firmware/crazyflie/build; \
	    { $(MAKE) -C firmware/crazyflie CRAZYFLIE_BASE=$(abspath $(CRAZYFLIE_BASE)) $${platform}_defconfig && \
	      $(MAKE) -C firmware/crazyflie CRAZYFLIE_BASE=$(abspath $(CRAZYFLIE_BASE)) -j2; } > $$log 2>&1; rc=$$?; \
	    grep -Ev '^  (CC|AS|AR|LD|HOSTCC|HOSTLD|GEN|CHK|UPD|SHIPPED|CPP)( |$$)|^make(\[[0-9]+\])?: (Entering|Leaving) directory' $$log; \
	    echo "crazyflie: $$platform: $$(grep -c 'warning:' $$log) warning(s); full log $$log"; \
	    [ $$rc -eq 0 ] || { echo "crazyflie: $$platform: the firmware build failed (exit $$rc)"; exit 1; }; \
	    cp firmware/crazyflie/build/$$platform.bin $(BUILD)/crazyflie/ && \
	    echo "crazyflie: built $(BUILD)/crazyflie/$$platform.bin" || exit 1; \
	  done; \
	fi

# The firmware in the loop (docs/sitl.md): the firmware of the checkout, built natively (32-bit x86, FreeRTOS's
# POSIX port) with this project's app and core and the hardware layer of firmware/sitl, out of tree into
# build/sitl. Not in CI (it has no checkout); its tests skip without CRAZYFLIE_BASE.
multilib:
	@echo 'int main(void){return 0;}' | $(CC) -m32 -x c -o /dev/null - >/dev/null 2>&1 || { \
	  echo "installing Debian's gcc-multilib (the firmware in the loop is a 32-bit x86 program)"; \
	  $(SUDO) apt-get update -qq && DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq gcc-multilib >/dev/null; }

# SITL_ARMING=auto builds a board that arms itself, as a CF2 does (firmware/sitl/auto-arm-config), into
# build/sitl-auto-arm; the default, required, is the Bolt's (arming required), into build/sitl.
SITL_ARMING ?= required
ifeq ($(SITL_ARMING),auto)
SITL_OUT := $(BUILD)/sitl-auto-arm
SITL_EXTRA := firmware/sitl/auto-arm-config
else ifeq ($(SITL_ARMING),required)
SITL_OUT := $(BUILD)/sitl
SITL_EXTRA :=
else
SITL_OUT := $(error SITL_ARMING=$(SITL_ARMING): use required (a Bolt, the default) or auto (arms itself, as a CF2))
endif

sitl:
	@if [ -z "$(CRAZYFLIE_BASE)" ]; then \
	  echo "sitl: skipped: set CRAZYFLIE_BASE to a crazyflie-firmware checkout (git clone --recursive) to build the firmware in the loop"; \
	elif [ ! -f "$(CRAZYFLIE_BASE)/src/modules/src/stabilizer.c" ]; then \
	  echo "sitl: CRAZYFLIE_BASE=$(CRAZYFLIE_BASE) is not a crazyflie-firmware checkout (no src/modules/src/stabilizer.c)" >&2; exit 2; \
	else \
	  $(MAKE) --no-print-directory multilib && \
	  $(MAKE) --no-print-directory -f firmware/sitl/Makefile CRAZYFLIE_BASE=$(abspath $(CRAZYFLIE_BASE)) OUT=$(SITL_OUT) EXTRA_CONFIG=$(SITL_EXTRA) -j2; \
	fi

# The core on a Cortex-M4F in qemu (netduinoplus2 = STM32F405), instructions counted; see firmware/bench/m4.
M4_ELF := $(BUILD)/m4/m4_bench.elf
M4_CORE := $(filter-out $(CORE_DIR)/hmq_abi.c,$(CORE_SRC))
qemu:
	@command -v qemu-system-arm >/dev/null 2>&1 || { \
	  echo "installing Debian's qemu-system-arm"; \
	  $(SUDO) apt-get update -qq && DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq qemu-system-arm >/dev/null; }

$(M4_ELF): firmware/bench/m4/m4_bench.c firmware/bench/m4/startup.c firmware/bench/m4/m4.ld firmware/bench/hmq_scenario.c $(CORE_SRC) $(CORE_HDR) Makefile | arm-toolchain
	@mkdir -p $(dir $@)
	$(ARM_CC) $(ARM_CFLAGS) -I$(CORE_DIR) -Ifirmware/bench -nostartfiles --specs=rdimon.specs -Wl,--gc-sections \
	  -T firmware/bench/m4/m4.ld -o $@ firmware/bench/m4/startup.c firmware/bench/m4/m4_bench.c \
	  firmware/bench/hmq_scenario.c $(M4_CORE) -lm

bench-m4: qemu $(M4_ELF)
	@qemu-system-arm -M netduinoplus2 -nographic -monitor none -serial none \
	  -semihosting-config enable=on,target=native -icount shift=0 -kernel $(M4_ELF)

BENCH_ARGS ?=
bench: setup $(BENCH_BIN) $(M4_ELF)
	@$(VPY) -m hmodquad.bench --core $(BENCH_BIN) --m4 $(M4_ELF) $(BENCH_ARGS)

# The tables of docs/benchmarks.md, rendered from a fresh `make bench` (BENCH_ARGS as for bench)
bench-docs:
	@mkdir -p $(BUILD)
	@$(MAKE) --no-print-directory -s bench BENCH_ARGS="$(BENCH_ARGS)" > $(BUILD)/bench.json
	$(VPY) -m hmodquad.bench_report $(BUILD)/bench.json --write docs/benchmarks.md

# libFuzzer over the module runtime, under AddressSanitizer and UBSan: make fuzz FUZZ_SECONDS=600
FUZZ_SECONDS ?= 60
FUZZ_BIN := $(BUILD)/fuzz/fuzz_module
FUZZ_CORPUS := $(BUILD)/fuzz/corpus

clang:
	@command -v clang >/dev/null 2>&1 || { \
	  echo "installing Debian's clang and libclang-rt-14-dev (libFuzzer, sanitizers)"; \
	  $(SUDO) apt-get update -qq && \
	  DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq clang libclang-rt-14-dev >/dev/null; }

FUZZ_PRELUDES := $(BUILD)/fuzz/include/fuzz_preludes.inc

# the seeds and the snapshots' preludes come from the host's own encoders
$(FUZZ_PRELUDES): firmware/fuzz/make_seeds.py $(VENV)/.installed $(LIB)
	@mkdir -p $(dir $@) $(FUZZ_CORPUS)
	$(VPY) firmware/fuzz/make_seeds.py $(FUZZ_CORPUS) $@

# The numerical files are built without libFuzzer's comparison tracing: it took 45 % of the time
# there (every float loop's 64-bit compares) and guides nothing the coverage counters do not; the
# packet, upload and mode files keep it, so the fuzzer still learns message types and lengths.
FUZZ_NO_CMP := hmq_alloc hmq_control hmq_detect hmq_estimator hmq_fframe hmq_linalg hmq_monitor \
               hmq_structure hmq_traj hmq_wls
FUZZ_CFLAGS := -std=gnu11 -g -O1 -fsanitize=address,undefined -fno-sanitize-recover=undefined -I$(CORE_DIR)
FUZZ_OBJS := $(patsubst $(CORE_DIR)/%.c,$(BUILD)/fuzz/obj/%.o,$(CORE_SRC))

$(BUILD)/fuzz/obj/%.o: $(CORE_DIR)/%.c $(CORE_HDR) Makefile | clang
	@mkdir -p $(dir $@)
	clang $(FUZZ_CFLAGS) -fsanitize=fuzzer-no-link \
	  $(if $(filter $*,$(FUZZ_NO_CMP)),-fno-sanitize-coverage=trace-cmp) -c $< -o $@

$(FUZZ_BIN): firmware/fuzz/fuzz_module.c $(FUZZ_PRELUDES) $(FUZZ_OBJS) $(CORE_HDR) Makefile | clang
	@mkdir -p $(dir $@)
	clang $(FUZZ_CFLAGS) -fsanitize=fuzzer -I$(dir $(FUZZ_PRELUDES)) -o $@ firmware/fuzz/fuzz_module.c $(FUZZ_OBJS) -lm

fuzz: setup $(FUZZ_BIN)
	$(FUZZ_BIN) -max_total_time=$(FUZZ_SECONDS) -print_final_stats=1 -max_len=4096 -artifact_prefix=$(BUILD)/fuzz/ $(FUZZ_CORPUS)

demo: setup
	@for p in helix4 rect5 rect6; do $(VENV)/bin/hmodquad design $$p || exit 1; echo; done
	@$(VPY) -m hmodquad.demo build/demo

clean:
	rm -rf $(BUILD)
