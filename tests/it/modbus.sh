#!/bin/sh
# modbus.sh -- the Modbus TCP status server (proto/MODBUS.md) as a lab's
# monitoring sees it, through independent clients (mbpoll, pymodbus): off
# unless configured; the registers agree with `tessera --json list` while
# jobs run and after; writes are refused unless modbus_writes = 1 (also
# after a reload), and then pause, resume and drain the queue; malformed,
# unknown, truncated and trickled frames, and 100 connections at once,
# neither crash the daemon nor hold up another client or the renders; the
# daemon stops promptly with a Modbus client connected.
. tests/lib.sh
TESSERA="$B/tessera"
PY=/usr/bin/python3         # Debian's, which has pymodbus
MB="$PY tests/it/modbus_client.py"

if ! $PY -c 'import pymodbus' 2>/dev/null || ! command -v mbpoll >/dev/null 2>&1; then
    fail "mbpoll and python3-pymodbus are installed (sh tools/deps.sh)"
    finish modbus
    exit 1
fi

free_port() {
    $PY -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'
}
# field KEY: KEY of the JSON object on stdin's first line
field() { $PY -c "import json,sys; print(json.loads(sys.stdin.readline())['$1'])"; }
# submit [OPTIONS]: a ~2 s job on one worker, detached; prints its id
submit() {
    "$TESSERA" --json submit scenes/spheres.json -o "$T_TMP/x.exr" --detach \
        --width 640 --height 360 --spp 8 "$@" | field job
}
job() { "$TESSERA" --json status "$1" | field "$2"; }
# wait_tiles JOB: until JOB has rendered a tile (10 s at most)
wait_tiles() {
    _n=0
    while [ "$_n" -lt 200 ]; do
        [ "$(job "$1" tiles_done)" -gt 0 ] && return 0
        sleep 0.05
        _n=$((_n + 1))
    done
    return 1
}

# --- off by default; a bad address stops the start -------------------------
check "modbus is off by default" sh -c "'$TESSERAD' --print-config | grep -qx 'modbus = \"\"'"
check "writes are off by default" sh -c "'$TESSERAD' --print-config | grep -qx 'modbus_writes = 0'"
check_fails "a bad --modbus address" 69 "modbus: expected HOST:PORT, got 'nowhere'" \
    "$TESSERAD" --listen 127.0.0.1:0 --socket "" --spool "$T_TMP/s0" --modbus nowhere
check "no Modbus thread without --modbus" sh -c "
    '$TESSERAD' --listen 127.0.0.1:0 --socket '' --spool '$T_TMP/s1' >/dev/null 2>'$T_TMP/off.log' &
    p=\$!; sleep 0.5; kill \$p; wait \$p; ! grep -q 'modbus: listening' '$T_TMP/off.log'"

# --- daemon A: one worker, writes off ------------------------------------------
P=$(free_port)
if ! start_daemon --threads 1 --modbus "127.0.0.1:$P"; then
    fail "the daemon starts with --modbus"
    finish modbus
    exit 1
fi
check "the log says where Modbus listens" grep -q "modbus: listening on 127.0.0.1:$P" "$D_LOG"
check "mbpoll reads the map version" sh -c \
    "mbpoll -m tcp -p $P -a 255 -t 3 -r 0 -c 1 -1 -0 127.0.0.1 | grep -q '^\[0\]:[[:space:]]*1\$'"
check "mbpoll reads the uptime as a 32-bit value, high word first" sh -c \
    "mbpoll -m tcp -p $P -a 1 -t 3:int -B -r 19 -c 1 -1 -0 127.0.0.1 |
     grep -Eq '^\[19\]:[[:space:]]*[0-9]\$'"
check "idle: the counts match tessera list" $MB "$P" match "$TESSERA"

J1=$(submit)
J2=$(submit)
check "job $J1 renders" wait_tiles "$J1"
check "running: the counts, job id and progress match tessera list" $MB "$P" match "$TESSERA"
check "writes are refused with illegal function" $MB "$P" refused
check "unknown functions, bad lengths, truncated and trickled frames" $MB "$P" abuse
check "100 connections at once: 16 served, the rest closed" $MB "$P" cap 16
check "job $J1 completes" "$TESSERA" -q wait "$J1"
check "job $J2 completes" "$TESSERA" -q wait "$J2"
J3=$(submit --priority -5)
"$TESSERA" -q cancel "$J3"
check "done and cancelled: the counts match tessera list" $MB "$P" match "$TESSERA"

# a client trickling bytes for 10 s holds up neither a poller nor a render
J4=$(submit)
check "a trickling client for 10 s: 50 reads each < 1 s, stalled frame closed" \
    $MB "$P" slow 10
check "job $J4 completed meanwhile" test "$(job "$J4" state)" = done
check "the daemon survived" kill -0 "$D_PID"

# stops promptly with a Modbus client connected
$PY -c "import socket,time; s = socket.create_connection(('127.0.0.1', $P)); time.sleep(30)" &
HOLD=$!
sleep 0.3
t0=$(date +%s)
stop_daemon
check "the daemon stops at once with a Modbus client connected" \
    test "$(( $(date +%s) - t0 ))" -le 3
check "exit 0 after SIGTERM" test "$D_STATUS" -eq 0
kill "$HOLD" 2>/dev/null
wait "$HOLD" 2>/dev/null

# --- daemon B: writes on (config file), pause / resume / drain, reload -------------
P=$(free_port)
CONF=$T_TMP/modbus.conf
printf 'modbus = 127.0.0.1:%s\nmodbus_writes = 1\nthreads = 1\n' "$P" >"$CONF"
D_SPOOL=$T_TMP/spool-b
# start_daemon reads the address from tesserad.out: without this it may
# read daemon A's line before daemon B's start truncates the file
rm -f "$T_TMP/tesserad.out"
if ! start_daemon --config "$CONF"; then
    fail "the daemon starts with modbus_writes = 1"
    finish modbus
    exit 1
fi
check "the log says writes are allowed" grep -q "modbus: listening on 127.0.0.1:$P, writes allowed" "$D_LOG"

J5=$(submit)
check "job $J5 renders" wait_tiles "$J5"
check "pause: coil 0 = 1" $MB "$P" write 0 1
check "state: paused" $MB "$P" expect-state 2
sleep 0.5                   # the tile being rendered finishes
t1=$(job "$J5" tiles_done)
sleep 1
t2=$(job "$J5" tiles_done)
check "paused: no tile in 1 s ($t1 then $t2)" test "$t1" -eq "$t2"
check "paused: the job is still running, not done" test "$(job "$J5" state)" = running
check "resume: coil 0 = 0" $MB "$P" write 0 0
check "state: running" $MB "$P" expect-state 1
check "job $J5 completes after the resume" "$TESSERA" -q wait "$J5"

J6=$(submit)
check "job $J6 renders" wait_tiles "$J6"
check "drain: coil 1 = 1" $MB "$P" write 1 1
check "state: draining" $MB "$P" expect-state 3
J7=$(submit)
check "draining: the running job $J6 completes" "$TESSERA" -q wait "$J6"
sleep 0.5
check "draining: the queued job $J7 does not start" test "$(job "$J7" state)" = queued
check "the counts match tessera list while draining" $MB "$P" match "$TESSERA"
check "end the drain: coil 1 = 0" $MB "$P" write 1 0
check "job $J7 completes after the drain" "$TESSERA" -q wait "$J7"

# a reload that turns writes off takes effect at once
printf 'modbus = 127.0.0.1:%s\nmodbus_writes = 0\nthreads = 1\n' "$P" >"$CONF"
kill -HUP "$D_PID"
_n=0
until grep -q "configuration reloaded" "$D_LOG" || [ $_n -ge 50 ]; do
    sleep 0.1
    _n=$((_n + 1))
done
check "after a reload with modbus_writes = 0, writes are refused" $MB "$P" refused
stop_daemon
check "exit 0 after SIGTERM" test "$D_STATUS" -eq 0

# --- a listening socket passed by systemd (tesserad-modbus.socket) -------------
if command -v systemd-socket-activate >/dev/null 2>&1; then
    P1=$(free_port)
    P=$(free_port)
    # it execs tesserad at the first connection, on either socket
    systemd-socket-activate -l "127.0.0.1:$P1" -l "127.0.0.1:$P" --fdname=tcp:modbus \
        "$TESSERAD" --socket "" --spool "$T_TMP/spool-c" --log-level debug \
        >"$T_TMP/sa.out" 2>>"$D_LOG" &
    SA=$!
    sleep 0.3
    check "a passed socket: the map answers" $MB "$P" expect-state 1
    check "a passed socket: writes are refused" $MB "$P" refused
    check "a passed socket: the log says so" \
        grep -q "modbus: serving on the socket passed by systemd" "$D_LOG"
    kill "$SA"
    wait "$SA"
    check "exit 0 after SIGTERM" test $? -eq 0
fi

check "no sanitizer report" sh -c "! grep -q 'runtime error\|AddressSanitizer\|LeakSanitizer' '$D_LOG'"
[ "$T_FAILED" -eq 0 ] || { echo "--- the daemons' log, last lines:" >&2; tail -n 30 "$D_LOG" >&2; }
finish modbus
