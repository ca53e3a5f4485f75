#!/bin/sh
# systemd.sh -- tesserad as systemd runs it, without systemd as PID 1:
# the installed units pass `systemd-analyze verify` and rate an exposure of
# 2.0 or lower; `make install` lays out binaries, units, config and man
# pages; socket activation (systemd-socket-activate) serves jobs on the
# passed fds and refuses an fd of the wrong family; a harness playing
# systemd's NOTIFY_SOCKET sees READY=1 only once the daemon accepts, STATUS
# follow a running job, WATCHDOG=1 pings, RELOADING=1 .. READY=1 around a
# SIGHUP that applies a new limit (or keeps the old config when the file
# is broken), and STOPPING=1 on SIGTERM. Embree runs under
# MemoryDenyWriteExecute (PR_SET_MDWE).
. tests/lib.sh

TESSERA="$B/tessera"
HARNESS=tests/it/notify_harness.py
H_PID=
trap '[ -n "$D_PID" ] && kill -9 $D_PID 2>/dev/null; [ -n "$H_PID" ] && kill $H_PID 2>/dev/null
      rm -rf "$T_TMP"' EXIT

# free_port: a TCP port nobody listens on right now
free_port() {
    python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0))
print(s.getsockname()[1])'
}

# wait_for CMD...: until CMD succeeds (10 s at most)
wait_for() { wait_until 400 "$@"; }

# start_harness SOCKET LOG [--probe ADDR]: the NOTIFY_SOCKET listener
start_harness() {
    python3 "$HARNESS" "$@" &
    H_PID=$!
    wait_for test -S "$1"
}

stop_harness() {
    kill "$H_PID" 2>/dev/null
    wait "$H_PID" 2>/dev/null
    H_PID=
}

# count LOG PATTERN: harness lines matching PATTERN (grep -E)
count() { grep -Ec -- "$2" "$1"; }

# the sanitizers' options must survive systemd-socket-activate, which
# passes on only what -E names
SA_ENV=""
for v in ASAN_OPTIONS UBSAN_OPTIONS LSAN_OPTIONS; do
    eval "[ -n \"\${$v+x}\" ]" && SA_ENV="$SA_ENV -E $v"
done

# --- the units, installed ----------------------------------------------------
case "$B" in
    build) SAN="" ;;
    build-san) SAN="SAN=1" ;;
    *) SAN=none ;;
esac
if [ "$SAN" != none ]; then
    R=$T_TMP/root
    # shellcheck disable=SC2086
    check "make install DESTDIR PREFIX=/usr" make -s $SAN install DESTDIR="$R" PREFIX=/usr
    for f in usr/bin/tesserad usr/bin/tessera usr/lib/systemd/system/tesserad.service \
             usr/lib/systemd/system/tesserad.socket usr/lib/systemd/system/tesserad-unix.socket \
             usr/lib/systemd/system/tesserad-modbus.socket etc/tessera/tesserad.conf \
             usr/share/man/man8/tesserad.8 usr/share/man/man1/tessera.1; do
        check "installed $f" test -s "$R/$f"
    done
    check "ExecStart names the installed binary and config" grep -qx \
        'ExecStart=/usr/bin/tesserad --config /etc/tessera/tesserad.conf' \
        "$R/usr/lib/systemd/system/tesserad.service"
    echo "# the admin's own" >>"$R/etc/tessera/tesserad.conf"
    # shellcheck disable=SC2086
    make -s $SAN install DESTDIR="$R" PREFIX=/usr >/dev/null 2>&1
    check "a second install keeps the admin's config" grep -q "the admin's own" \
        "$R/etc/tessera/tesserad.conf"
    UNITS=$R/usr/lib/systemd/system
    MANP=$R/usr/share/man
else
    UNITS=systemd
    MANP=docs
fi

# verify needs ExecStart= to exist: a copy naming this build's binary
V=$T_TMP/units
mkdir -p "$V"
TD=$(cd "$(dirname "$TESSERAD")" && pwd)/tesserad
for f in tesserad.service tesserad.socket tesserad-unix.socket tesserad-modbus.socket; do
    sed "s|^ExecStart=[^ ]*|ExecStart=$TD|" "$UNITS/$f" >"$V/$f"
done
# verify reports bad keys and values as warnings with exit 0: it must say
# nothing at all. MANPATH lets it find the Documentation= pages.
HAVE_MAN=$(command -v man >/dev/null 2>&1 && echo true || echo false)
MANPATH=$(cd "$MANP" && pwd) systemd-analyze verify --man=$HAVE_MAN "$V/tesserad.service" \
    "$V/tesserad.socket" "$V/tesserad-unix.socket" "$V/tesserad-modbus.socket" \
    >"$T_TMP/verify" 2>&1
v_rc=$?
if [ $v_rc -eq 0 ] && [ ! -s "$T_TMP/verify" ]; then ok; else
    fail "systemd-analyze verify (exit $v_rc)"; sed 's/^/    /' "$T_TMP/verify" >&2; fi
for p in tesserad.8 tessera.1; do
    [ -f "docs/$p" ] && $HAVE_MAN && check "man page $p renders without warnings" sh -c \
        "man --warnings -l 'docs/$p' 2>&1 >/dev/null | grep . && exit 1; exit 0"
done
exposure=$(systemd-analyze security --offline=true "$V/tesserad.service" 2>/dev/null |
           sed -n 's/.*Overall exposure level for [^:]*: \([0-9.]*\).*/\1/p')
if [ -n "$exposure" ] && awk "BEGIN { exit !($exposure <= 2.0) }"; then ok; else
    fail "systemd-analyze security: exposure '$exposure', want 2.0 or lower"; fi

# the example config loads, names every key, and turns Modbus on
check "the example config loads" "$TESSERAD" --config systemd/tesserad.conf --print-config
for k in $("$TESSERAD" --print-config | awk '{ print $1 }'); do
    grep -q "^$k = " systemd/tesserad.conf || fail "the example config lacks '$k'"
done
check "the example config turns Modbus on" grep -qx 'modbus = 127.0.0.1:1502' \
    systemd/tesserad.conf

# MemoryDenyWriteExecute=yes: Embree and everything else render with W+X
# mappings refused (PR_SET_MDWE, kept across execve)
if python3 -c 'import ctypes; exit(ctypes.CDLL(None).prctl(65, 1, 0, 0, 0) != 0)' 2>/dev/null; then
    check "a render under PR_SET_MDWE (MemoryDenyWriteExecute)" python3 -c '
import ctypes, os, sys
if ctypes.CDLL(None).prctl(65, 1, 0, 0, 0): sys.exit("prctl failed")
os.execv(sys.argv[1], sys.argv[1:])' "$TESSERAD" render scenes/fig3.json --width 160 \
        --height 90 -o "$T_TMP/mdwe.exr" -q
fi

# --- readiness, status, watchdog, reload, stop ---------------------------------
"$TESSERAD" render scenes/fig3.json --width 96 --height 48 -o "$T_TMP/small-ref.exr" -q
N=$T_TMP/notify.sock
NL=$T_TMP/notify.log
CONF=$T_TMP/tesserad.conf
printf 'threads = 1\nmax_jobs_per_user = 64\n' >"$CONF"
start_harness "$N" "$NL" --probe "$T_TMP/tesserad.sock"
NOTIFY_SOCKET=$N WATCHDOG_USEC=400000 start_daemon --config "$CONF" || exit 1
check "READY=1 arrives" wait_for grep -q '^[0-9.]* READY=1$' "$NL"
check "READY=1 means the socket accepts" wait_for grep -q 'PROBE ok' "$NL"
check "STATUS before READY tells what it is doing" grep -q 'STATUS=recovering the spool' "$NL"
check "STATUS once ready" grep -q 'STATUS=0 queued, 0 running$' "$NL"

# a job long enough to be caught running (cancelled at the end)
"$TESSERA" --json submit scenes/spheres.json --width 640 --height 360 --spp 64 \
    --detach >"$T_TMP/a.json" 2>"$T_TMP/a.err"
A=$(sed -n 's/.*"job": *\([0-9]*\).*/\1/p' "$T_TMP/a.json" | head -n 1)
check "a long job is accepted" [ -n "$A" ]
check "STATUS shows the running job's progress" wait_for \
    grep -Eq "STATUS=0 queued, 1 running, [0-9]+% of job $A\$" "$NL"
wait_for sh -c "[ \$(grep -E 'STATUS=.*[1-9][0-9]*% of job $A\$' '$NL' | sort -u | wc -l) -ge 2 ]"
check "STATUS follows the progress" [ "$(grep -E "STATUS=.*% of job $A\$" "$NL" |
    sed 's/^[0-9.]* //' | sort -u | wc -l)" -ge 2 ]
check "WATCHDOG=1 at half of WATCHDOG_USEC" wait_for sh -c \
    "[ \$(grep -c ' WATCHDOG=1\$' '$NL') -ge 3 ]"
# A stays unfinished (its tiles held) for the limit checks below
hold_queue
"$TESSERA" --json submit scenes/fig3.json --width 96 --height 48 --detach \
    >"$T_TMP/b.json" 2>&1
BJ=$(sed -n 's/.*"job": *\([0-9]*\).*/\1/p' "$T_TMP/b.json" | head -n 1)
check "a second job of the same owner is accepted (limit 64)" [ -n "$BJ" ]

# reload: max_jobs_per_user 64 -> 1
printf 'threads = 1\nmax_jobs_per_user = 1\n' >"$CONF"
r0=$(count "$NL" ' READY=1$')
kill -HUP "$D_PID"
check "RELOADING=1 .. READY=1 around the reload" wait_for sh -c \
    "[ \$(grep -c ' READY=1\$' '$NL') -gt $r0 ] &&
     sed -n '/ RELOADING=1\$/,\$p' '$NL' | grep -q ' READY=1\$'"
check "job A is still unfinished" sh -c \
    "'$TESSERA' --json status $A | grep -q '\"state\":\"running\"'"
check_fails "after the reload the owner's limit is 1: LIMIT, exit 69" 69 \
    "already has 2 jobs queued or running, and 1 is the limit" \
    "$TESSERA" submit scenes/fig3.json --width 96 --height 48 -o "$T_TMP/c.exr"
check "the reload is logged" grep -q 'configuration reloaded' "$D_LOG"

# a broken config: refused, the running one stays, the reason is told
printf 'threads = 1\nmax_jobs_per_user = lots\n' >"$CONF"
r1=$(count "$NL" ' READY=1$')
kill -HUP "$D_PID"
check "a failed reload still ends with READY=1" wait_for sh -c \
    "[ \$(grep -c ' READY=1\$' '$NL') -gt $r1 ]"
check "the log says why the reload failed" grep -Eq \
    'reload failed, keeping the running configuration: .*tesserad.conf:2: max_jobs_per_user' \
    "$D_LOG"
check "STATUS says the reload failed" grep -Eq \
    'STATUS=.*; last reload failed: .*tesserad.conf:2: max_jobs_per_user' "$NL"
check "the daemon is still up" kill -0 "$D_PID"
check_fails "the old limit (1) is kept" 69 "and 1 is the limit" \
    "$TESSERA" submit scenes/fig3.json --width 96 --height 48 -o "$T_TMP/d.exr"

# fixed again: the note goes, the limit is 64 once more
printf 'threads = 1\nmax_jobs_per_user = 64\n' >"$CONF"
r2=$(count "$NL" ' READY=1$')
kill -HUP "$D_PID"
wait_for sh -c "[ \$(grep -c ' READY=1\$' '$NL') -gt $r2 ]"
check "a good reload clears the failure from STATUS" sh -c \
    "tail -n 3 '$NL' | grep 'STATUS=' | tail -n 1 | grep -vq 'reload failed'"
check "limit 64 again: a submit is accepted" "$TESSERA" submit scenes/fig3.json \
    --width 96 --height 48 --detach -q
"$TESSERA" cancel "$A" >/dev/null 2>&1
check "the cancel is logged" wait_for grep -q "job $A cancelled" "$D_LOG"
release_queue
stop_daemon
check "SIGTERM: exit 0" [ "$D_STATUS" -eq 0 ]
check "STOPPING=1 on SIGTERM" grep -q ' STOPPING=1$' "$NL"
check "no message after STOPPING=1 claims READY" sh -c \
    "! sed -n '/ STOPPING=1\$/,\$p' '$NL' | grep -q ' READY=1\$'"
stop_harness

# --- socket activation --------------------------------------------------------
P=$(free_port)
N2=$T_TMP/notify2.sock
NL2=$T_TMP/notify2.log
SA_SOCK=$T_TMP/sa.sock
SA_LOG=$T_TMP/sa.log
start_harness "$N2" "$NL2"
# the config's addresses must not be bound: --listen names the very port
# systemd-socket-activate holds (binding it would fail), --socket a path
# that must not appear
# shellcheck disable=SC2086
systemd-socket-activate -l "127.0.0.1:$P" --fdname=tcp -l "$SA_SOCK" --fdname=unix \
    -E NOTIFY_SOCKET="$N2" -E JOURNAL_STREAM=8:12345 $SA_ENV \
    "$TESSERAD" --spool "$T_TMP/spool2" --listen "127.0.0.1:$P" --auth none \
    --socket "$T_TMP/never.sock" --log-level debug >"$T_TMP/sa.out" 2>"$SA_LOG" &
D_PID=$!
wait_for test -S "$SA_SOCK"
# the first connection starts the daemon (systemd-socket-activate execs it)
check "a job over the passed TCP socket" "$TESSERA" --server "127.0.0.1:$P" submit \
    scenes/fig3.json --width 96 --height 48 -o "$T_TMP/sa-tcp.exr" -q
check "its image is the one-shot render" "$EXRCHECK" same "$T_TMP/sa-tcp.exr" \
    "$T_TMP/small-ref.exr"
check "a job over the passed Unix socket" "$TESSERA" --server "$SA_SOCK" submit \
    scenes/fig3.json --width 96 --height 48 -o "$T_TMP/sa-unix.exr" -q
check "the log names the tcp fd received" grep -q \
    "socket activation: tcp listener 127.0.0.1:$P (fd 3, \"tcp\")" "$SA_LOG"
check "the log names the unix fd received" grep -q \
    "socket activation: unix listener $SA_SOCK (fd 4, \"unix\")" "$SA_LOG"
check "stdout says where it listens" grep -qx \
    "tesserad: listening on 127.0.0.1:$P and $SA_SOCK" "$T_TMP/sa.out"
check "the config's socket is not bound" test ! -e "$T_TMP/never.sock"
# under systemd (JOURNAL_STREAM set) each line carries its syslog level
check "journal levels: a job's acceptance" grep -Eq '^<6>job 1 accepted: fig3.json' "$SA_LOG"
# (the worker logs a job's end after its END went out: waited for)
check "journal levels: its end, with time and rays" wait_grep \
    '^<6>job 1 done: [0-9.]+ s rendering, [0-9]+ rays$' "$SA_LOG"
check "READY=1 under socket activation" grep -q ' READY=1$' "$NL2"
check "no WATCHDOG=1 without WATCHDOG_USEC" [ "$(count "$NL2" 'WATCHDOG')" -eq 0 ]
stop_daemon
check "socket-activated: SIGTERM, exit 0" [ "$D_STATUS" -eq 0 ]
check "the passed Unix socket's file is left to its owner" test -S "$SA_SOCK"
stop_harness
D_PID=

# an fd that is not what its name says is refused
P2=$(free_port)
systemd-socket-activate -l "127.0.0.1:$P2" --fdname=unix \
    "$TESSERAD" --spool "$T_TMP/spool3" >/dev/null 2>"$T_TMP/bad.log" &
D_PID=$!
wait_for python3 -c 'import socket, sys
socket.create_connection(("127.0.0.1", int(sys.argv[1])), timeout=1).close()' "$P2"
wait "$D_PID"
rc=$?
D_PID=
check "a TCP fd named unix: exit 69" [ "$rc" -eq 69 ]
check "... saying why" grep -q 'fd 3 ("unix") is not a listening AF_UNIX stream socket' \
    "$T_TMP/bad.log"

# the modbus fd reaches the Modbus server (once it is built in)
P3=$(free_port)
P4=$(free_port)
systemd-socket-activate -l "127.0.0.1:$P3" --fdname=tcp -l "127.0.0.1:$P4" \
    --fdname=modbus $SA_ENV "$TESSERAD" --spool "$T_TMP/spool4" \
    >/dev/null 2>"$T_TMP/mb.log" &
D_PID=$!
wait_for python3 -c 'import socket, sys
socket.create_connection(("127.0.0.1", int(sys.argv[1])), timeout=1).close()' "$P3"
wait_for grep -q "socket activation: modbus listener" "$T_TMP/mb.log"
check "the log names the modbus fd received" grep -q \
    "socket activation: modbus listener 127.0.0.1:$P4 (fd 4, \"modbus\")" "$T_TMP/mb.log"
if grep -q 'modbus: not available in this build' "$T_TMP/mb.log"; then
    echo "systemd: Modbus is a placeholder in this build; its fd is not served"
else
    # read one holding register: any well-formed reply (data or exception)
    # with our transaction id means the passed socket is served
    check "Modbus answers on the passed fd" python3 -c '
import socket, struct, sys
s = socket.create_connection(("127.0.0.1", int(sys.argv[1])), timeout=5)
s.sendall(struct.pack(">HHHBBHH", 0x1234, 0, 6, 1, 3, 0, 1))
r = s.recv(260)
sys.exit(not (len(r) >= 9 and r[:2] == b"\x12\x34" and r[7] & 0x7f == 3))' "$P4"
fi
kill "$D_PID" 2>/dev/null
wait "$D_PID" 2>/dev/null
D_PID=

finish systemd
