# rowsight-ecu hitch PWM firmware (ATmega328P @ 16 MHz).
#   make            build build/rowsight-pwm.elf and .hex, print flash/RAM use
#   make flash PORT=/dev/ttyUSB0    flash an Arduino Uno (optiboot) with avrdude
#   make host-test  portable logic on the host, gcc + ASan/UBSan, unit + golden tests
#   make sim-test   the real ELF in simavr (UART, PD3 frequency/duty, watchdog timing)
#   make cosim      build/cosim: the real ELF in simavr stepped by a parent process
#                   (ecu/sim/simavr_port.py); run as: build/cosim build/rowsight-pwm.elf
#   make clean
# Toolchain: ../tools/install-avr-toolchain (Debian: gcc-avr avr-libc simavr libsimavr-dev libelf-dev)

MCU      := atmega328p
F_CPU    := 16000000UL
PORT     ?= /dev/ttyUSB0
BAUD_ISP ?= 115200

BUILD    := build
NAME     := rowsight-pwm
ELF      := $(BUILD)/$(NAME).elf
HEX      := $(BUILD)/$(NAME).hex

AVR_CC   := avr-gcc
AVR_OBJCOPY := avr-objcopy
AVR_SIZE := avr-size
AVR_CFLAGS := -mmcu=$(MCU) -DF_CPU=$(F_CPU) -std=gnu11 -Os -g \
	-Wall -Wextra -Werror -ffunction-sections -fdata-sections
AVR_LDFLAGS := -mmcu=$(MCU) -Wl,--gc-sections

HOST_CC  ?= gcc
SAN      := -fsanitize=address,undefined -fno-sanitize-recover=all
HOST_CFLAGS := -std=c11 -O1 -g -Wall -Wextra -Werror -Wshadow -Wconversion $(SAN)

FW_SRC   := src/fw.c
FW_HDR   := src/fw.h
GOLDEN   := protocol-golden.txt

SIMAVR_CFLAGS := $(shell pkg-config --cflags simavr 2>/dev/null)
SIMAVR_LIBS   := $(shell pkg-config --libs simavr 2>/dev/null) -lelf

.PHONY: all flash host-test sim-test cosim clean size

all: $(ELF) $(HEX) size

$(BUILD):
	mkdir -p $@

$(ELF): $(FW_SRC) board/avr328p.c $(FW_HDR) | $(BUILD)
	$(AVR_CC) $(AVR_CFLAGS) $(AVR_LDFLAGS) -o $@ $(FW_SRC) board/avr328p.c

$(HEX): $(ELF)
	$(AVR_OBJCOPY) -O ihex -R .eeprom $< $@

size: $(ELF)
	@$(AVR_SIZE) --format=avr --mcu=$(MCU) $(ELF) 2>/dev/null | grep -E 'Program|Data' \
	  || $(AVR_SIZE) $(ELF)

flash: $(HEX)
	@command -v avrdude >/dev/null || { echo "avrdude missing: apt-get install avrdude" >&2; exit 3; }
	avrdude -p $(MCU) -c arduino -P $(PORT) -b $(BAUD_ISP) -D -U flash:w:$(HEX):i

$(BUILD)/host_test: tests/test_fw.c $(FW_SRC) $(FW_HDR) | $(BUILD)
	$(HOST_CC) $(HOST_CFLAGS) -o $@ tests/test_fw.c $(FW_SRC)

host-test: $(BUILD)/host_test
	$(BUILD)/host_test $(GOLDEN)

$(BUILD)/sim_harness: sim/sim_harness.c | $(BUILD)
	@pkg-config --exists simavr || { echo "simavr pkg-config missing: run tools/install-avr-toolchain" >&2; exit 3; }
	$(HOST_CC) -std=gnu11 -O2 -g -Wall -Wextra -Werror $(SIMAVR_CFLAGS) -o $@ $< $(SIMAVR_LIBS)

sim-test: $(ELF) $(BUILD)/sim_harness
	$(BUILD)/sim_harness $(ELF) $(GOLDEN)

$(BUILD)/cosim: sim/cosim.c | $(BUILD)
	@pkg-config --exists simavr || { echo "simavr pkg-config missing: run tools/install-avr-toolchain" >&2; exit 3; }
	$(HOST_CC) -std=gnu11 -O2 -g -Wall -Wextra -Werror $(SIMAVR_CFLAGS) -o $@ $< $(SIMAVR_LIBS)

cosim: $(ELF) $(BUILD)/cosim

clean:
	rm -rf $(BUILD)
