# Tessera -- one non-recursive Makefile.
#
#   make            build everything into build/
#   make demo       install what is missing, build, render the demo scene
#   make check      install what is missing, build, run every test
#   make bench      benchmarks (BENCH_QUICK=1 for the short set)
#   make fuzz       libFuzzer on every parser, FUZZ_SECONDS=60 each
#                   (FUZZ_TARGETS= picks some; tests/fuzz/README.md)
#   make install    PREFIX=/usr/local DESTDIR=
#   make SAN=1 ...  the same with ASan + UBSan, into build-san/

ifeq ($(origin CC),default)
CC      := gcc
endif
PREFIX  ?= /usr/local
DESTDIR ?=
SYSCONFDIR ?= /etc
UNITDIR ?= $(PREFIX)/lib/systemd/system
MANDIR  ?= $(PREFIX)/share/man

ifeq ($(SAN),1)
B       := build-san
SANFLAGS := -fsanitize=address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=all
OPT     := -O1
else
B       := build
SANFLAGS :=
OPT     := -O2
endif

WARN := -Wall -Wextra -Werror -Wmissing-prototypes -Wstrict-prototypes \
        -Wshadow -Wpointer-arith -Wformat=2 -Wundef -Wvla \
        -Wno-unused-parameter
CPPFLAGS += -D_DEFAULT_SOURCE -D_POSIX_C_SOURCE=200809L -I. \
            -I/usr/include/OpenEXR
CFLAGS  += -std=c11 $(OPT) -fno-math-errno -g $(WARN) $(SANFLAGS) -pthread -MMD -MP
LDFLAGS += $(SANFLAGS) -pthread

LIBS_RENDER := -lembree3 -ljansson -lm
LIBS_EXR    := -lOpenEXRCore-3_1 -lpng16 -lz -lm
LIBS_SYSTEMD := -lsystemd
LIBS_SQLITE := -lsqlite3
LIBS_AUTH   := -lmunge -lssl -lcrypto

# --- sources ------------------------------------------------------------
RENDER_SRC := render/scene.c render/jsonloc.c render/shapes.c render/build.c \
              render/trace.c render/camera.c render/sphere.c render/meshfile.c
EXRIO_SRC  := exrio/exrio.c exrio/exrrle.c exrio/preview.c exrio/outfile.c
DAEMON_SRC := daemon/main.c daemon/oneshot.c daemon/log.c daemon/config.c \
              daemon/spool.c daemon/jobs.c daemon/sched.c daemon/worker.c \
              daemon/intake.c daemon/server.c daemon/request.c \
              daemon/conn.c daemon/stream.c daemon/upload.c \
              daemon/modbus.c daemon/notify.c daemon/listen.c daemon/ident.c \
              daemon/access.c daemon/acct.c daemon/quota.c daemon/ledger.c \
              daemon/usage.c daemon/auth.c daemon/tokens.c daemon/tokencmd.c \
              daemon/tls.c
PROTO_SRC  := proto/proto.c
CLIENT_SRC := client/auth.c client/backoff.c client/client.c client/cmd_fetch.c \
              client/cmd_jobs.c client/cmd_submit.c client/cmd_usage.c \
              client/cmd_wait.c client/cmd_whoami.c client/main.c client/net.c \
              client/output.c client/scene.c client/stream.c client/tls.c \
              client/ui.c
TOOLS_SRC  := tools/mkmesh.c

UNIT_TESTS := test_shade test_scene test_exrio test_proto test_spool test_acct \
              test_ledger test_tokens

RENDER_OBJ := $(RENDER_SRC:%.c=$(B)/%.o)
EXRIO_OBJ  := $(EXRIO_SRC:%.c=$(B)/%.o)
DAEMON_OBJ := $(DAEMON_SRC:%.c=$(B)/%.o)
PROTO_OBJ  := $(PROTO_SRC:%.c=$(B)/%.o)
CLIENT_OBJ := $(CLIENT_SRC:%.c=$(B)/%.o)

# libFuzzer harnesses (tools/fuzz/NAME_fuzz.c), corpora in tests/fuzz/NAME/
FUZZ_TARGETS := proto scene mesh config modbus

BINS := $(B)/tesserad $(B)/tessera $(B)/mkmesh $(B)/tests/exrcheck \
        $(UNIT_TESTS:%=$(B)/tests/%) $(FUZZ_TARGETS:%=$(B)/tests/fuzz_%)

all: $(BINS)

$(B)/%.o: %.c
	@mkdir -p $(dir $@)
	$(CC) $(CPPFLAGS) $(CFLAGS) -c $< -o $@

# The per-lane ray-sphere loop and the RLE byte shuffles are written for the
# vectoriser; -O2 alone vectorises only loops it can prove need no checks.
$(B)/render/sphere.o $(B)/exrio/exrrle.o: CFLAGS += -ftree-loop-vectorize -fvect-cost-model=dynamic

$(B)/librender.a: $(RENDER_OBJ)
	rm -f $@; ar rcs $@ $^
$(B)/libexrio.a: $(EXRIO_OBJ)
	rm -f $@; ar rcs $@ $^

$(B)/tesserad: $(DAEMON_OBJ) $(PROTO_OBJ) $(B)/librender.a $(B)/libexrio.a
	$(CC) $(LDFLAGS) -o $@ $^ $(LIBS_RENDER) $(LIBS_EXR) $(LIBS_SYSTEMD) -lmodbus \
	    $(LIBS_SQLITE) $(LIBS_AUTH)

$(B)/tessera: $(CLIENT_OBJ) $(PROTO_OBJ) $(B)/libexrio.a
	$(CC) $(LDFLAGS) -o $@ $^ $(LIBS_EXR) $(LIBS_AUTH)

$(B)/mkmesh: $(B)/tools/mkmesh.o $(B)/render/meshfile.o
	$(CC) $(LDFLAGS) -o $@ $^ -lm

$(B)/tests/exrcheck: $(B)/tests/exrcheck.o $(B)/libexrio.a
	$(CC) $(LDFLAGS) -o $@ $^ $(LIBS_EXR)

$(B)/tests/test_proto: $(B)/tests/unit/test_proto.o $(PROTO_OBJ)
	@mkdir -p $(dir $@)
	$(CC) $(LDFLAGS) -o $@ $^

$(B)/tests/test_spool: $(B)/tests/unit/test_spool.o $(B)/daemon/spool.o \
                      $(B)/daemon/log.o $(PROTO_OBJ) $(B)/libexrio.a
	@mkdir -p $(dir $@)
	$(CC) $(LDFLAGS) -o $@ $^ -ljansson $(LIBS_EXR) $(LIBS_SYSTEMD)

$(B)/tests/test_acct: $(B)/tests/unit/test_acct.o $(B)/daemon/acct.o
	@mkdir -p $(dir $@)
	$(CC) $(LDFLAGS) -o $@ $^ $(LIBS_SQLITE) -lm

$(B)/tests/test_ledger: $(B)/tests/unit/test_ledger.o $(B)/daemon/ledger.o \
                       $(B)/daemon/acct.o $(B)/daemon/log.o $(PROTO_OBJ)
	@mkdir -p $(dir $@)
	$(CC) $(LDFLAGS) -o $@ $^ $(LIBS_SQLITE) $(LIBS_SYSTEMD) -lm

$(B)/tests/test_tokens: $(B)/tests/unit/test_tokens.o $(B)/daemon/tokens.o \
                       $(B)/daemon/ident.o $(B)/daemon/log.o
	@mkdir -p $(dir $@)
	$(CC) $(LDFLAGS) -o $@ $^ -lcrypto $(LIBS_SYSTEMD)

$(B)/tests/%: $(B)/tests/unit/%.o $(B)/librender.a $(B)/libexrio.a
	@mkdir -p $(dir $@)
	$(CC) $(LDFLAGS) -o $@ $^ $(LIBS_RENDER) $(LIBS_EXR)

# --- user-facing targets ------------------------------------------------
deps:
	@sh tools/deps.sh

demo: deps
	$(MAKE) all
	sh tools/demo.sh $(B)

# every test against the normal build (the fuzz corpora replayed too), a
# few seconds of each fuzzer, then the tests again under ASan + UBSan
check: deps
	$(MAKE) all
	sh tests/run.sh build
	$(MAKE) fuzz-smoke
	$(MAKE) bench BENCH_QUICK=1
	$(MAKE) check-san

check-san:
	$(MAKE) SAN=1 all
	sh tests/run.sh build-san

# bench/: the Embree probe and the mesh converter for POV-Ray
$(B)/bench-probe: $(B)/bench/probe.o $(B)/render/sphere.o $(B)/render/meshfile.o
	$(CC) $(LDFLAGS) -o $@ $^ -lembree3 -ljansson -lm
$(B)/bench-tmsh2pov: $(B)/bench/tmsh2pov.o $(B)/render/meshfile.o
	$(CC) $(LDFLAGS) -o $@ $^

bench: deps
	$(MAKE) all $(B)/bench-probe $(B)/bench-tmsh2pov
	BENCH_QUICK=$(BENCH_QUICK) sh bench/run.sh $(B)

# --- fuzzing (tools/fuzz/; how to use it: tests/fuzz/README.md) ---------
# Each harness is built twice: with gcc and -DFUZZ_MAIN into
# $(B)/tests/fuzz_NAME, a plain program that tests/run.sh runs on the
# corpus tests/fuzz/NAME/ (so check and check-san replay every seed and
# regression input), and with clang's libFuzzer, ASan and UBSan into
# $(B)/fuzz/NAME, from objects of its own in $(B)/fuzz/obj/.
FUZZ_SRC_proto  := proto/proto.c
FUZZ_SRC_scene  := tools/fuzz/desc_check.c render/scene.c render/jsonloc.c render/meshfile.c \
                   render/shapes.c
FUZZ_SRC_mesh   := $(FUZZ_SRC_scene)
FUZZ_SRC_config := daemon/config.c daemon/log.c $(RENDER_SRC)
FUZZ_SRC_modbus := daemon/modbus.c daemon/log.c
FUZZ_LIBS_scene  := -ljansson -lm
FUZZ_LIBS_mesh   := -ljansson -lm
FUZZ_LIBS_config := $(LIBS_RENDER) $(LIBS_SYSTEMD)
FUZZ_LIBS_modbus := -lmodbus $(LIBS_SYSTEMD)

FUZZ_PKGS    := clang libclang-rt-dev
FUZZ_CC      := clang
FUZZ_SAN     := -fsanitize=address,undefined -fno-sanitize-recover=all \
                -fno-omit-frame-pointer
# clang's -Wformat=2 also wants format attributes on va_list helpers
FUZZ_CFLAGS  := -std=c11 -O1 -g $(WARN) -Wno-format-nonliteral $(FUZZ_SAN) \
                -fsanitize=fuzzer-no-link -pthread -MMD -MP
FUZZ_LDFLAGS := $(FUZZ_SAN) -fsanitize=fuzzer -pthread
FUZZ_SECONDS ?= 60
FUZZ_SMOKE_SECONDS ?= 3

$(B)/tools/fuzz/%.o: CPPFLAGS += -DFUZZ_MAIN

$(B)/fuzz/obj/%.o: %.c
	@mkdir -p $(dir $@)
	$(FUZZ_CC) $(CPPFLAGS) $(FUZZ_CFLAGS) -c $< -o $@

define FUZZ_RULES
$(B)/tests/fuzz_$(1): $(B)/tools/fuzz/$(1)_fuzz.o $(B)/tools/fuzz/main.o \
                      $(FUZZ_SRC_$(1):%.c=$(B)/%.o)
	@mkdir -p $$(dir $$@)
	$$(CC) $$(LDFLAGS) -o $$@ $$^ $(FUZZ_LIBS_$(1))
$(B)/fuzz/$(1): $(B)/fuzz/obj/tools/fuzz/$(1)_fuzz.o \
                $(FUZZ_SRC_$(1):%.c=$(B)/fuzz/obj/%.o)
	$(FUZZ_CC) $(FUZZ_LDFLAGS) -o $$@ $$^ $(FUZZ_LIBS_$(1))
endef
$(foreach t,$(FUZZ_TARGETS),$(eval $(call FUZZ_RULES,$(t))))

fuzz-deps:
	@sh tools/deps.sh $(FUZZ_PKGS)

# each fuzzer for FUZZ_SECONDS on a copy of its corpus in $(B)/fuzz/corpus/
fuzz: fuzz-deps
	$(MAKE) $(FUZZ_TARGETS:%=$(B)/fuzz/%)
	sh tools/fuzz/run.sh $(B) $(FUZZ_SECONDS) $(FUZZ_TARGETS)

# the same for FUZZ_SMOKE_SECONDS each on the repository's corpus alone
# (make check)
fuzz-smoke: fuzz-deps
	$(MAKE) $(FUZZ_TARGETS:%=$(B)/fuzz/%)
	sh tools/fuzz/run.sh -fresh $(B) $(FUZZ_SMOKE_SECONDS) $(FUZZ_TARGETS)

# Units go to $(PREFIX)/lib/systemd/system (/usr/lib/... with PREFIX=/usr;
# systemd also reads /usr/local/lib/systemd/system), with ExecStart= naming
# $(PREFIX)/bin. The example config is not installed over an existing one.
install: all
	install -d $(DESTDIR)$(PREFIX)/bin
	install -m 755 $(B)/tesserad $(DESTDIR)$(PREFIX)/bin/tesserad
	install -m 755 $(B)/tessera $(DESTDIR)$(PREFIX)/bin/tessera
	install -d $(DESTDIR)$(UNITDIR)
	sed -e 's|/usr/bin/tesserad|$(PREFIX)/bin/tesserad|' \
	    -e 's|/etc/tessera/|$(SYSCONFDIR)/tessera/|' \
	    systemd/tesserad.service >$(DESTDIR)$(UNITDIR)/tesserad.service
	chmod 644 $(DESTDIR)$(UNITDIR)/tesserad.service
	install -m 644 systemd/tesserad.socket systemd/tesserad-unix.socket \
	    systemd/tesserad-modbus.socket $(DESTDIR)$(UNITDIR)/
	install -d $(DESTDIR)$(SYSCONFDIR)/tessera
	if [ -e $(DESTDIR)$(SYSCONFDIR)/tessera/tesserad.conf ]; then \
	    echo "install: keeping $(DESTDIR)$(SYSCONFDIR)/tessera/tesserad.conf"; \
	else install -m 644 systemd/tesserad.conf \
	    $(DESTDIR)$(SYSCONFDIR)/tessera/tesserad.conf; fi
	install -d $(DESTDIR)$(MANDIR)/man1 $(DESTDIR)$(MANDIR)/man8
	install -m 644 docs/tessera.1 $(DESTDIR)$(MANDIR)/man1/tessera.1
	install -m 644 docs/tesserad.8 $(DESTDIR)$(MANDIR)/man8/tesserad.8

clean:
	rm -rf build build-san demo.exr demo.png

.PHONY: all deps demo check check-san bench fuzz fuzz-deps fuzz-smoke install \
        clean
.SECONDARY:

-include $(shell find $(B) -name '*.d' 2>/dev/null)
