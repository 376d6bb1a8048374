# The firmware in the loop: the Crazyflie firmware of a user's checkout, built natively for Linux with
# FreeRTOS's POSIX port, with this project's app and core as `make crazyflie` builds them, and only the
# hardware layer replaced by this folder's sources. See docs/sitl.md.
#
#   make -f firmware/sitl/Makefile CRAZYFLIE_BASE=DIR OUT=build/sitl      (the top Makefile's `make sitl`)
#
# Out of tree: everything built goes under $(OUT); the checkout is only read (its Kconfig runs with
# KBUILD_OUTPUT=$(OUT)/kconfig, its version template writes $(OUT)/fw/version_gen.c). One line per file
# ("  CC file"); every compiler warning and error shows in full.

CRAZYFLIE_BASE ?=
OUT ?= build/sitl
# Kconfig fragments merged last, after sitl-config (the top Makefile's SITL_ARMING=auto: auto-arm-config)
EXTRA_CONFIG ?=
B := $(CRAZYFLIE_BASE)
SITL := firmware/sitl
APP := firmware/crazyflie
CORE := firmware/core
CC ?= cc
PYTHON ?= python3

ifeq ($(wildcard $(B)/src/modules/src/stabilizer.c),)
$(error CRAZYFLIE_BASE=$(B) is not a crazyflie-firmware checkout)
endif
ifeq ($(wildcard $(B)/vendor/FreeRTOS/portable/ThirdParty/GCC/Posix/port.c),)
$(error $(B)/vendor/FreeRTOS has no POSIX port: check out the firmware's submodules (git submodule update --init))
endif

EXE := $(OUT)/hmodquad-sitl
.DEFAULT_GOAL := all
KCONFIG := $(abspath $(OUT)/kconfig)
AUTOCONF := $(KCONFIG)/include/generated/autoconf.h

# ---- Kconfig: bolt_defconfig, then the app's app-config, then the loop's sitl-config (then EXTRA_CONFIG) ----
$(AUTOCONF): $(APP)/app-config $(SITL)/sitl-config $(EXTRA_CONFIG) $(SITL)/Makefile
	@mkdir -p $(KCONFIG)
	@echo "sitl: Kconfig (bolt_defconfig + $(APP)/app-config + $(SITL)/sitl-config$(addprefix + ,$(EXTRA_CONFIG))) in $(KCONFIG)"
	@$(MAKE) -s -C $(B) KBUILD_OUTPUT=$(KCONFIG) KCONFIG_ALLCONFIG=configs/bolt_defconfig alldefconfig >$(KCONFIG)/kconfig.log 2>&1
	@$(B)/scripts/kconfig/merge_config.sh -O $(KCONFIG) -m $(KCONFIG)/.config $(APP)/app-config $(SITL)/sitl-config $(EXTRA_CONFIG) >>$(KCONFIG)/kconfig.log 2>&1
	@$(MAKE) -s -C $(B) KBUILD_OUTPUT=$(KCONFIG) olddefconfig >>$(KCONFIG)/kconfig.log 2>&1
	@$(MAKE) -s -C $(B) KBUILD_OUTPUT=$(KCONFIG) silentoldconfig >>$(KCONFIG)/kconfig.log 2>&1
	@test -f $@ || { cat $(KCONFIG)/kconfig.log; echo "sitl: the firmware's Kconfig wrote no autoconf.h"; exit 1; }

# ---- the firmware's own sources (paths in the checkout), as its Kbuild files list them for this config ----
FW_MODULES := app_channel app_handler collision_avoidance commander comm console crtp_supervisor \
  crtp_commander_generic crtp_commander_high_level crtp_commander crtp_commander_rpyt crtp_localization_service \
  crtp crtpservice eventtrigger extrx health kalman_supervisor axis3fSubSampler log mem crtp_mem param_logic \
  param_task peer_localization planner platformservice power_distribution_quadrotor pptraj_compressed pptraj \
  queuemonitor range sensfusion6 sound_cf2 stabilizer static_mem supervisor supervisor_state_machine sysload system \
  worker
FW_SRC := $(addprefix src/modules/src/,$(addsuffix .c,$(FW_MODULES))) \
  $(addprefix src/modules/src/controller/,attitude_pid_controller.c controller_indi.c controller_mellinger.c \
    controller.c controller_pid.c controller_brescianini.c position_controller_indi.c position_controller_pid.c \
    controller_lee.c) \
  $(addprefix src/modules/src/estimator/,estimator_complementary.c estimator_kalman.c estimator.c \
    position_estimator_altitude.c) \
  $(addprefix src/modules/src/kalman_core/,kalman_core.c mm_absolute_height.c mm_distance.c mm_distance_robust.c \
    mm_flow.c mm_pose.c mm_position.c mm_sweep_angles.c mm_tdoa.c mm_tdoa_robust.c mm_tof.c mm_yaw_error.c) \
  $(addprefix src/modules/src/outlierfilter/,outlierFilterTdoa.c outlierFilterLighthouse.c) \
  $(addprefix src/modules/src/p2pDTR/,DTR_handlers.c DTR_p2p_interface.c queueing.c token_ring.c) \
  $(addprefix src/utils/src/,cfassert.c clockCorrectionEngine.c configblockeeprom.c cpuid.c crc32.c debug.c \
    eprintf.c buf2buf.c filter.c num.c rateSupervisor.c statsCnt.c pid.c kve/kve.c kve/kve_storage.c) \
  $(addprefix src/hal/src/,buzzer.c freeRTOSdebug.c ledseq.c storage.c) \
  $(addprefix src/platform/src/,platform_bolt.c platform.c platform_stm32f4.c platform_utils.c) \
  $(addprefix src/deck/core/,deck.c deck_drivers.c deck_discovery.c deck_info.c deck_memory.c deckctrl_dfu_memory.c) \
  src/deck/backends/deck_backend_onewire.c \
  src/init/main.c
RTOS_SRC := $(addprefix vendor/FreeRTOS/,list.c queue.c tasks.c timers.c event_groups.c stream_buffer.c \
  portable/MemMang/heap_4.c portable/ThirdParty/GCC/Posix/port.c portable/ThirdParty/GCC/Posix/utils/wait_for_event.c)
DSP_SRC := $(addprefix vendor/CMSIS/CMSIS/DSP/Source/MatrixFunctions/,arm_mat_init_f32.c arm_mat_mult_f32.c \
  arm_mat_trans_f32.c arm_mat_inverse_f32.c arm_mat_add_f32.c arm_mat_sub_f32.c arm_mat_scale_f32.c) \
  $(addprefix vendor/CMSIS/CMSIS/DSP/Source/FastMathFunctions/,arm_sin_f32.c arm_cos_f32.c) \
  vendor/CMSIS/CMSIS/DSP/Source/CommonTables/arm_common_tables.c

# ---- this project's app and core: the same files `make crazyflie` builds (its Kbuild lists) ----
APP_SRC := $(APP)/src/$(patsubst %.o,%.c,$(shell sed -n 's/^obj-y += \(.*\.o\)$$/\1/p' $(APP)/src/Kbuild))
CORE_SRC := $(addprefix $(CORE)/,$(patsubst %.o,%.c,$(shell sed -n 's/^obj-y += \(.*\.o\)$$/\1/p' $(CORE)/Kbuild)))

# ---- the hardware layer: this folder ----
HW_SRC := $(wildcard $(SITL)/*.c)
HW_ASM := $(wildcard $(SITL)/*.S)

INCLUDES := -I$(SITL)/include -I$(KCONFIG)/include/generated \
  $(addprefix -I$(B)/,src/config src/platform/interface src/deck/interface src/deck/drivers/interface \
    src/drivers/interface src/drivers/bosch/interface src/drivers/esp32/interface src/hal/interface \
    src/modules/interface src/modules/interface/kalman_core src/modules/interface/lighthouse \
    src/modules/interface/outlierfilter src/modules/interface/cpx src/modules/interface/p2pDTR \
    src/modules/interface/controller src/modules/interface/estimator src/utils/interface src/utils/interface/kve \
    src/utils/interface/lighthouse src/utils/interface/tdoa vendor/FreeRTOS/include \
    vendor/FreeRTOS/portable/ThirdParty/GCC/Posix vendor/FreeRTOS/portable/ThirdParty/GCC/Posix/utils \
    vendor/CMSIS/CMSIS/DSP/Include vendor/CMSIS/CMSIS/Core/Include vendor/libdw1000/inc)

# The firmware's own flags (tools/kbuild/Makefile.kbuild, Makefile) less the Cortex-M4's. Natively for 32-bit
# x86 (-m32), the Cortex-M4's data model: the firmware keeps addresses in uint32_t (param defaults, log and
# memory addresses) and its ticks in uint32_t variables it hands to FreeRTOS as TickType_t (unsigned long in
# the POSIX port); single-precision floating point in SSE registers, as the M4's FPU computes it (no x87
# excess precision).
ARCH := -m32 -msse2 -mfpmath=sse
COMMON := $(ARCH) -std=gnu11 -g -O2 -fno-pie -fno-strict-aliasing -ffunction-sections -fdata-sections \
  -DCRAZYFLIE_FW -D__firmware__ -DSTM32F4XX -DSTM32F40_41xxx -DHSE_VALUE=8000000 -D__fp16=_Float16 \
  -include $(AUTOCONF) -include $(SITL)/include/sitl_cpu.h $(INCLUDES) $(SITL_EXTRA_CFLAGS)
FW_CFLAGS := $(COMMON) -Wall -Wmissing-braces -Wdouble-promotion -Wno-pointer-to-int-cast -Wno-int-to-pointer-cast \
  -Wno-unused-variable -Wno-unused-but-set-variable -Wno-unused-const-variable -Wno-pointer-sign -Wno-format \
  -Wno-array-bounds -Wno-stringop-overread -Wno-stringop-overflow -Wno-address-of-packed-member
# The app and core: -Werror with the board's warnings, as on the board
APP_CFLAGS := $(COMMON) -Werror -Wall -Wmissing-braces -Wdouble-promotion -fno-math-errno -I$(CORE)
HW_CFLAGS := $(COMMON) -Werror -Wall -Wextra -Wdouble-promotion -Wno-unused-parameter
# The POSIX port, unmodified; some of its calls into libc go to the hardware layer (sitl_cpu.c): the tick
# comes from simulated time, not a wall-clock timer (setitimer, sigaction), critical sections need no signal
# masking (pthread_sigmask: interrupts are raised only by the idle task, see sitl_loop.c), and each task gets
# a native stack (pthread_attr_setstack: the board's word counts are too small for x86 frames)
PORT_CFLAGS := $(FW_CFLAGS) -Dsetitimer=sitl_setitimer -Dgetitimer=sitl_getitimer -Dsigaction=sitl_sigaction \
  -Dpthread_sigmask=sitl_pthread_sigmask -Dpthread_attr_setstack=sitl_pthread_attr_setstack

FW_OBJ := $(patsubst %.c,$(OUT)/fw/%.o,$(FW_SRC) $(RTOS_SRC) $(DSP_SRC)) $(OUT)/fw/version_gen.o
APP_OBJ := $(patsubst %.c,$(OUT)/app/%.o,$(APP_SRC) $(CORE_SRC))
HW_OBJ := $(patsubst %.c,$(OUT)/hw/%.o,$(HW_SRC)) $(patsubst %.S,$(OUT)/hw/%.o,$(HW_ASM))
DEPS := $(FW_OBJ:.o=.d) $(APP_OBJ:.o=.d) $(HW_OBJ:.o=.d)

all: $(EXE)

$(OUT)/fw/vendor/FreeRTOS/portable/ThirdParty/GCC/Posix/port.o: $(B)/vendor/FreeRTOS/portable/ThirdParty/GCC/Posix/port.c $(AUTOCONF)
	@mkdir -p $(dir $@)
	@echo "  CC $<"
	@$(CC) $(PORT_CFLAGS) -MMD -c -o $@ $<
	@$(SITL)/tables.sh $@

$(OUT)/fw/%.o: $(B)/%.c $(AUTOCONF)
	@mkdir -p $(dir $@)
	@echo "  CC $<"
	@$(CC) $(FW_CFLAGS) -MMD -c -o $@ $<
	@$(SITL)/tables.sh $@

$(OUT)/fw/version_gen.c: $(B)/src/utils/src/version.vtpl
	@mkdir -p $(dir $@)
	@$(PYTHON) $(B)/tools/make/versionTemplate.py --crazyflie-base $(B) $< $@

$(OUT)/fw/version_gen.o: $(OUT)/fw/version_gen.c $(AUTOCONF)
	@echo "  CC $<"
	@$(CC) $(FW_CFLAGS) -c -o $@ $<
	@$(SITL)/tables.sh $@

$(OUT)/app/%.o: %.c $(AUTOCONF)
	@mkdir -p $(dir $@)
	@echo "  CC $<"
	@$(CC) $(APP_CFLAGS) -MMD -c -o $@ $<
	@$(SITL)/tables.sh $@

$(OUT)/hw/%.o: %.c $(AUTOCONF)
	@mkdir -p $(dir $@)
	@echo "  CC $<"
	@$(CC) $(HW_CFLAGS) -MMD -c -o $@ $<
	@$(SITL)/tables.sh $@

$(OUT)/hw/%.o: %.S
	@mkdir -p $(dir $@)
	@echo "  AS $<"
	@$(CC) $(ARCH) -c -o $@ $<

$(EXE): $(FW_OBJ) $(APP_OBJ) $(HW_OBJ) $(SITL)/sitl.ld
	@echo "  LD $@"
	@$(CC) $(ARCH) -no-pie -o $@ $(FW_OBJ) $(APP_OBJ) $(HW_OBJ) -Wl,-T,$(SITL)/sitl.ld -Wl,--gc-sections \
	  -Wl,--wrap=workerSchedule -Wl,--wrap=crtpReset -lpthread -lm  # sitl_log_guard.c
	@echo "sitl: built $@"

-include $(DEPS)

.PHONY: all
