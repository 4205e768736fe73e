# simavr harness that runs the firmware ELF with USART0 on a pty (needs libsimavr-dev).
CC ?= gcc
BUILD ?= build
CFLAGS ?= -O2 -Wall -Wextra -Werror -std=c99
# libsimavr.so brings its own libelf dependency (libelf-dev is not needed).
LDLIBS = -lsimavr -lutil -lpthread

all: $(BUILD)/ufsmm_emu

$(BUILD)/ufsmm_emu: ufsmm_emu.c Makefile
	@mkdir -p $(BUILD)
	$(CC) $(CFLAGS) $< -o $@ $(LDLIBS)

clean:
	rm -rf $(BUILD)

.PHONY: all clean
