# ufsmm coil-driver firmware (ATmega2560, 16 MHz) and the host unit test of its protocol code.
#   make            -> build/ufsmm_coil.elf (+ .hex)
#   make test       -> host gcc build of src/protocol.c against ../protocol_vectors.json
MCU ?= atmega2560
F_CPU ?= 16000000UL
AVR_CC ?= avr-gcc
AVR_OBJCOPY ?= avr-objcopy
AVR_SIZE ?= avr-size
HOST_CC ?= gcc
BUILD ?= build

CFLAGS_COMMON = -std=c99 -Wall -Wextra -Werror -Os
AVR_CFLAGS = $(CFLAGS_COMMON) -mmcu=$(MCU) -DF_CPU=$(F_CPU) -ffunction-sections -fdata-sections
AVR_LDFLAGS = -mmcu=$(MCU) -Wl,--gc-sections
SRC = src/main.c src/protocol.c
HDR = src/protocol.h src/config.h

all: $(BUILD)/ufsmm_coil.elf $(BUILD)/ufsmm_coil.hex

$(BUILD)/ufsmm_coil.elf: $(SRC) $(HDR) Makefile
	@mkdir -p $(BUILD)
	$(AVR_CC) $(AVR_CFLAGS) $(SRC) $(AVR_LDFLAGS) -o $@
	$(AVR_SIZE) $@

$(BUILD)/ufsmm_coil.hex: $(BUILD)/ufsmm_coil.elf
	$(AVR_OBJCOPY) -O ihex -R .eeprom $< $@

$(BUILD)/test_protocol: test/test_protocol.c src/protocol.c src/protocol.h Makefile
	@mkdir -p $(BUILD)
	$(HOST_CC) $(CFLAGS_COMMON) -O1 -Isrc test/test_protocol.c src/protocol.c -o $@

test: $(BUILD)/test_protocol
	$(BUILD)/test_protocol ../protocol_vectors.json

clean:
	rm -rf $(BUILD)

.PHONY: all test clean
