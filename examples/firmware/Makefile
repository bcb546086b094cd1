# The bare-metal flight example: the generated float plant under the generated cascaded PID in a
# closed loop on a Cortex-M4F (the QEMU machine mps2-an386), and the same loop in double on the host.
#
#   make -C examples/firmware [MODEL=quat_x] [BUILD=dir] [elf|run|host|size]
#     elf   $(BUILD)/$(MODEL)/flight.elf (and .map): the firmware
#     run   run the firmware in QEMU; its log goes to stdout, and a non-zero exit status of the
#           firmware fails the make ("Error <status>")
#     host  $(BUILD)/$(MODEL)/flight_host: the same loop in double precision for the host
#     size  code size and stack use of every generated float function of every model
#     ekf-elf, ekf-run, ekf-host  the same flight on the generated EKF (flight.c -DFLIGHT_EKF), for a
#           model with an IMU and motion capture: MODEL=quat_x_real (or rigid_x_real, table6_x_real)
# The top-level Makefile's firmware, firmware-run and firmware-size call elf, run and size.

MODEL ?= table6_plus
HERE  := $(dir $(abspath $(lastword $(MAKEFILE_LIST))))
BUILD ?= $(abspath $(HERE)../../build/firmware)

# The generated sources, added the way a firmware project adds them.
include $(abspath $(HERE)../../generated/c)/quadcopter_models.mk

# The plants: the list names each model's controller (<model>_pid) too.
PLANTS := $(filter-out %_pid %_lqr %_ekf %_ekf_bias,$(QUADCOPTER_MODELS))
ifeq ($(filter $(MODEL),$(PLANTS)),)
$(error MODEL=$(MODEL) is not one of: $(PLANTS))
endif
MODEL_UPPER := $(shell echo $(MODEL) | tr a-z A-Z)
MODEL_DEFS  := -DMODEL=$(MODEL) -DMODEL_UPPER=$(MODEL_UPPER)
FLIGHT_CFLAGS ?=

WARN := -std=c99 -Wall -Wextra -Wpedantic -Werror -Wconversion -Wdouble-promotion -Wshadow \
        -Wstrict-prototypes

# Target: Cortex-M4 with its single-precision FPU, hard-float ABI; newlib with semihosting.
CROSS    ?= arm-none-eabi-
ARCH     := -mcpu=cortex-m4 -mthumb -mfpu=fpv4-sp-d16 -mfloat-abi=hard
OPT      ?= -O2
CFLAGS   := $(ARCH) $(OPT) -g $(WARN) -ffunction-sections -fdata-sections -fno-math-errno \
            -fstack-usage -I$(QUADCOPTER_MODELS_DIR)
LDFLAGS  := $(ARCH) -nostartfiles -T $(HERE)mps2_an386.ld -Wl,--gc-sections

# Host: the reference build in double.
HOST_CC     ?= gcc
HOST_CFLAGS := -O2 $(WARN) -DFLIGHT_DOUBLE -I$(QUADCOPTER_MODELS_DIR)

QEMU       ?= qemu-system-arm
QEMU_FLAGS := -M mps2-an386 -nographic -monitor none -semihosting-config enable=on,target=native
QEMU_TIMEOUT ?= 60

OBJ      := $(BUILD)/obj
OUT      := $(BUILD)/$(MODEL)
ELF      := $(OUT)/flight.elf
HOST     := $(OUT)/flight_host
# Every plant and controller (the EKFs only where a flight flies one: ekf-elf, its model's filter).
GEN_OBJS := $(patsubst $(QUADCOPTER_MODELS_DIR)%.c,$(OBJ)/%.o,$(filter-out %_ekf_f32.c %_ekf_bias_f32.c,$(QUADCOPTER_MODELS_F32_SOURCES)))
EKF_OBJS := $(OBJ)/$(MODEL)_ekf_f32.o

EKF_ELF  := $(OUT)/flight_ekf.elf
EKF_HOST := $(OUT)/flight_ekf_host

.PHONY: elf run host size ekf-elf ekf-run ekf-host
elf: $(ELF)
host: $(HOST)
ekf-elf: $(EKF_ELF)
ekf-host: $(EKF_HOST)

# Every plant and controller is compiled and linked (QUADCOPTER_MODELS_F32_SOURCES but the EKFs); --gc-sections keeps
# only what the loop calls.
$(ELF): $(OUT)/flight.o $(OBJ)/startup.o $(OBJ)/semihosting.o $(GEN_OBJS) $(HERE)mps2_an386.ld
	$(CROSS)gcc $(LDFLAGS) -Wl,-Map=$(@:.elf=.map) $(filter %.o,$^) -lm -o $@

$(OUT)/flight.o: $(HERE)flight.c $(QUADCOPTER_MODELS_DIR)$(MODEL).h $(QUADCOPTER_MODELS_DIR)$(MODEL)_pid.h \
                 $(MAKEFILE_LIST)
	@mkdir -p $(@D)
	$(CROSS)gcc $(CFLAGS) $(MODEL_DEFS) $(FLIGHT_CFLAGS) -c $< -o $@

$(EKF_ELF): $(OUT)/flight_ekf.o $(OBJ)/startup.o $(OBJ)/semihosting.o $(GEN_OBJS) $(EKF_OBJS) $(HERE)mps2_an386.ld
	$(CROSS)gcc $(LDFLAGS) -Wl,-Map=$(@:.elf=.map) $(filter %.o,$^) -lm -o $@

$(OUT)/flight_ekf.o: $(HERE)flight.c $(QUADCOPTER_MODELS_DIR)$(MODEL).h $(QUADCOPTER_MODELS_DIR)$(MODEL)_pid.h \
                     $(QUADCOPTER_MODELS_DIR)$(MODEL)_ekf.h $(MAKEFILE_LIST)
	@mkdir -p $(@D)
	$(CROSS)gcc $(CFLAGS) $(MODEL_DEFS) -DFLIGHT_EKF $(FLIGHT_CFLAGS) -c $< -o $@

$(EKF_HOST): $(HERE)flight.c $(QUADCOPTER_MODELS_DIR)$(MODEL).c $(QUADCOPTER_MODELS_DIR)$(MODEL)_pid.c \
             $(QUADCOPTER_MODELS_DIR)$(MODEL)_ekf.c $(QUADCOPTER_MODELS_DIR)$(MODEL).h \
             $(QUADCOPTER_MODELS_DIR)$(MODEL)_pid.h $(QUADCOPTER_MODELS_DIR)$(MODEL)_ekf.h $(MAKEFILE_LIST)
	@mkdir -p $(@D)
	$(HOST_CC) $(HOST_CFLAGS) $(MODEL_DEFS) -DFLIGHT_EKF $(FLIGHT_CFLAGS) $(filter %.c,$^) -lm -o $@

ekf-run: $(EKF_ELF)
	timeout $(QEMU_TIMEOUT) $(QEMU) $(QEMU_FLAGS) -kernel $<

$(OBJ)/%.o: $(HERE)%.c $(HERE)semihosting.h $(MAKEFILE_LIST)
	@mkdir -p $(@D)
	$(CROSS)gcc $(CFLAGS) -c $< -o $@

$(OBJ)/%_f32.o: $(QUADCOPTER_MODELS_DIR)%_f32.c $(QUADCOPTER_MODELS_DIR)%.h $(MAKEFILE_LIST)
	@mkdir -p $(@D)
	$(CROSS)gcc $(CFLAGS) -c $< -o $@

$(HOST): $(HERE)flight.c $(QUADCOPTER_MODELS_DIR)$(MODEL).c $(QUADCOPTER_MODELS_DIR)$(MODEL)_pid.c \
         $(QUADCOPTER_MODELS_DIR)$(MODEL).h $(QUADCOPTER_MODELS_DIR)$(MODEL)_pid.h $(MAKEFILE_LIST)
	@mkdir -p $(@D)
	$(HOST_CC) $(HOST_CFLAGS) $(MODEL_DEFS) $(FLIGHT_CFLAGS) $(filter %.c,$^) -lm -o $@

run: $(ELF)
	timeout $(QEMU_TIMEOUT) $(QEMU) $(QEMU_FLAGS) -kernel $<

# Code size from the symbol table (nm -S, decimal), stack use from gcc's -fstack-usage (.su).
size: $(GEN_OBJS)
	@$(CROSS)nm -S -t d --defined-only $(GEN_OBJS) | awk -f $(HERE)size_table.awk - $(GEN_OBJS:.o=.su)
