# swarmrt-agent for the Khepera IV (see ../README.md).
#
#   make host       the agent against a simulated robot, for trying it and for the tests
#   make host-test  agent-codec, the C codec driven by the tests (tests/test_agent_c.py)
#   make robot      the agent for the robot, with K-Team's cross toolchain and libkhepera
#   make clean
#
# OUT puts the binaries elsewhere (the tests build into a temporary directory).

OUT ?= build
CFLAGS_COMMON = -std=c99 -D_POSIX_C_SOURCE=200809L -O2 -Wall -Wextra -Werror -pedantic
COMMON = protocol.c mac.c sha256.c session.c keyfile.c
HEADERS = protocol.h mac.h sha256.h session.h keyfile.h robot_io.h

# Host build: Debian's gcc; no library beyond libc and libm.
ifeq ($(origin CC),default)
CC = gcc
endif
HOST_LIBS = -lm

# Robot build: K-Team's Angstrom toolchain for the Khepera IV's ARM (Gumstix Overo) and
# libkhepera built for it. Adjust the paths to your installation of K-Team's SDK. Not
# runnable on our machines: nobody here has the toolchain.
CROSS_COMPILE ?= arm-angstrom-linux-gnueabi-
ROBOT_CC ?= $(CROSS_COMPILE)gcc
LIBKHEPERA ?= $(HOME)/khepera4_development/libkhepera
LIBKHEPERA_INCLUDE ?= $(LIBKHEPERA)/build-khepera/include
LIBKHEPERA_LIB ?= $(LIBKHEPERA)/build-khepera/lib
ROBOT_LIBS = -L$(LIBKHEPERA_LIB) -lkhepera -lpthread -lrt -lm  # -lrt: clock_gettime on older glibc
# Our sources are C99 (the host build checks them with -std=c99 -pedantic). libkhepera's
# headers use GNU and BSD definitions, so the robot build allows those and takes the
# headers as system headers (their warnings are not ours to fail on).
ROBOT_CFLAGS = -std=gnu99 -O2 -Wall -Wextra -Werror -isystem $(LIBKHEPERA_INCLUDE)

.PHONY: host host-test robot clean

host: $(OUT)/swarmrt-agent-host

host-test: $(OUT)/agent-codec

robot: $(OUT)/swarmrt-agent

$(OUT):
	mkdir -p $(OUT)

$(OUT)/swarmrt-agent-host: agent.c robot_io_sim.c $(COMMON) $(HEADERS) | $(OUT)
	$(CC) $(CFLAGS_COMMON) $(CFLAGS) -o $@ agent.c robot_io_sim.c $(COMMON) $(HOST_LIBS)

$(OUT)/agent-codec: codec_tool.c $(COMMON) $(HEADERS) | $(OUT)
	$(CC) $(CFLAGS_COMMON) $(CFLAGS) -o $@ codec_tool.c $(COMMON) $(HOST_LIBS)

$(OUT)/swarmrt-agent: agent.c robot_io_kh4.c $(COMMON) $(HEADERS) | $(OUT)
	$(ROBOT_CC) $(ROBOT_CFLAGS) $(CFLAGS) -o $@ agent.c robot_io_kh4.c $(COMMON) $(ROBOT_LIBS)

clean:
	rm -rf $(OUT)
