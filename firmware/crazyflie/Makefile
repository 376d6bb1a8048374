# The H-ModQuad module runtime as an out-of-tree app of the Crazyflie firmware.
#
#   make CRAZYFLIE_BASE=/path/to/crazyflie-firmware bolt_defconfig   (or cf2_defconfig)
#   make CRAZYFLIE_BASE=/path/to/crazyflie-firmware                  -> build/bolt.bin (build/cf2.bin)
#   make CRAZYFLIE_BASE=/path/to/crazyflie-firmware cload            (flash over the radio, cflib's cfloader)
#
# CRAZYFLIE_BASE is a checkout of bitcraze/crazyflie-firmware with its
# submodules (git clone --recursive); by default one beside this repository.
CRAZYFLIE_BASE ?= $(abspath $(CURDIR)/../../../crazyflie-firmware)

ifeq ($(wildcard $(CRAZYFLIE_BASE)/tools/make/oot.mk),)
$(error CRAZYFLIE_BASE=$(CRAZYFLIE_BASE) is not a Crazyflie firmware checkout (no tools/make/oot.mk); \
  clone github.com/bitcraze/crazyflie-firmware --recursive and pass CRAZYFLIE_BASE=its path)
endif

OOT := $(CURDIR)
OOT_CONFIG := $(CURDIR)/app-config
EXTRA_CFLAGS += -I$(CURDIR)/core

include $(CRAZYFLIE_BASE)/tools/make/oot.mk
