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
# has_tiles JOB: JOB has rendered a tile
has_tiles() { [ "$(job "$1" tiles_done)" -gt 0 ]; }
# part_way JOB: JOB is running with tiles done and tiles left
part_way() {
    _st=$(job "$1" state); _d=$(job "$1" tiles_done); _n=$(job "$1" tiles_total)
    echo "$_st, $_d of $_n tiles"
    [ "$_st" = running ] && [ "$_d" -ge 1 ] && [ "$_d" -lt "$_n" ]
}
# the map's field KEY now
reg() { $MB "$P" snapshot | field "$1"; }

# --- off by default; a bad address stops the start -------------------------
check "modbus is off by default" sh -c "'$TESSERAD' --print-config | grep -qx 'modbus = \"\"'"
check "writes are off by default" sh -c "'$TESSERAD' --print-config | grep -qx 'modbus_writes = 0'"
check_fails "a bad --modbus address" 69 "modbus: expected HOST:PORT, got 'nowhere'" \
    "$TESSERAD" --listen 127.0.0.1:0 --socket "" --spool "$T_TMP/s0" --modbus nowhere
# (the Modbus server starts before the daemon says it is ready)
"$TESSERAD" --listen 127.0.0.1:0 --socket '' --spool "$T_TMP/s1" >"$T_TMP/off.out" \
    2>"$T_TMP/off.log" &
p=$!
check "a daemon without --modbus gets ready" wait_grep "listening on" "$T_TMP/off.out"
kill $p; wait $p
check "no Modbus thread without --modbus" sh -c \
    "grep -q 'tesserad ready' '$T_TMP/off.log' && ! grep -q 'modbus: listening' '$T_TMP/off.log'"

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

# J1 held part way (the queue stepped until it has a tile), J2 behind it:
# the map is read while a job is running for certain
check "the queue is held" hold_queue
J1=$(submit)
J2=$(submit)
step_until wait_until 40 has_tiles "$J1"
check "job $J1 is part way after $T_STEPS steps ($(part_way "$J1"))" part_way "$J1"
check "running: the counts, job id and progress match tessera list" \
    $MB "$P" match "$TESSERA" "$J1"
check "writes are refused with illegal function" $MB "$P" refused
check "unknown functions, bad lengths, truncated and trickled frames" $MB "$P" abuse
check "100 connections at once: 16 served, the rest closed" $MB "$P" cap 16
check "the queue is released" release_queue
check "job $J1 completes" "$TESSERA" -q wait "$J1"
check "job $J2 completes" "$TESSERA" -q wait "$J2"
J3=$(submit --priority -5)
"$TESSERA" -q cancel "$J3"
check "done and cancelled: the counts match tessera list" $MB "$P" match "$TESSERA"

# a client trickling a request and one stalled mid-frame hold up neither a
# poller nor a render: J4 waits held until both are mid-frame, then the
# poller reads (one read per trickled byte) until J4 has ended
check "the queue is held" hold_queue
J4=$(submit)
check "a trickling client and a stalled frame: every read answered, J4 renders meanwhile" \
    $MB "$P" slow "$D_PID"
check "job $J4 completed meanwhile" test "$(job "$J4" state)" = done
check "the daemon survived" kill -0 "$D_PID"

# stops promptly with a Modbus client connected (and idle: the idle limit
# is 60 s); the watchdog is a hang guard
na=$(grep -c "modbus: connection [0-9]* accepted" "$D_LOG")
$PY -c "import socket,time; s = socket.create_connection(('127.0.0.1', $P)); time.sleep(600)" &
HOLD=$!
check "the Modbus client is connected" wait_log "modbus: connection [0-9]+ accepted" $((na + 1))
stop_daemon_within 30
check "the daemon stops with a Modbus client connected: exit 0, not the watchdog ($D_STATUS)" \
    test "$D_STATUS" -eq 0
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

# pause, set before J5 comes: J5 waits; the coil steps it (resume, pause
# again at once) until it has a tile. Then, paused, no worker may be busy
# although J5 has tiles left (unpaused, one worker on a running job is
# always busy), and no tile is rendered until the resume.
check "pause: coil 0 = 1" $MB "$P" write 0 1
check "state: paused" $MB "$P" expect-state 2
J5=$(submit)
check "paused before it came: job $J5 waits queued" test "$(job "$J5" state)" = queued
n=0
while [ $n -lt 100 ]; do
    $MB "$P" step || break
    n=$((n + 1))
    wait_until 40 has_tiles "$J5" && break
done
check "job $J5 is part way after $n steps of the coil ($(part_way "$J5"))" part_way "$J5"
check "paused: no worker busy, J5 running with tiles left" $MB "$P" expect-paused
t1=$(job "$J5" tiles_done); r1=$(reg tiles)
check "state: paused" $MB "$P" expect-state 2
check "the counts match tessera list while paused" $MB "$P" match "$TESSERA" "$J5"
check "paused: the job is still running, not done" test "$(job "$J5" state)" = running
t2=$(job "$J5" tiles_done); r2=$(reg tiles)
check "paused: no tile rendered ($t1 then $t2 of J5; $r1 then $r2 in all)" \
    sh -c "[ '$t1' = '$t2' ] && [ '$r1' = '$r2' ]"
check "resume: coil 0 = 0" $MB "$P" write 0 0
check "state: running" $MB "$P" expect-state 1
check "job $J5 completes after the resume" "$TESSERA" -q wait "$J5"

# drain, set while J6 is held part way; J7 comes after, with a higher
# priority: undrained, the one worker would render all of J7 before the
# rest of J6. Draining, J6 goes on to the end and J7 does not start.
check "the queue is held" hold_queue
J6=$(submit)
step_until wait_until 40 has_tiles "$J6"
check "job $J6 is part way after $T_STEPS steps ($(part_way "$J6"))" part_way "$J6"
check "drain: coil 1 = 1" $MB "$P" write 1 1
J7=$(submit --priority 10)
check "job $J7 (priority 10) is queued" test "$(job "$J7" state)" = queued
check "the queue is released" release_queue
check "state: draining" $MB "$P" expect-state 3
check "draining: the running job $J6 completes" "$TESSERA" -q wait "$J6"
s7=$(job "$J7" state); d7=$(job "$J7" tiles_done)
check "draining: the queued job $J7 did not start, above $J6 as it is ($s7, $d7 tiles)" \
    sh -c "[ '$s7' = queued ] && [ '$d7' -eq 0 ]"
check "the counts match tessera list while draining" $MB "$P" match "$TESSERA"
check "end the drain: coil 1 = 0" $MB "$P" write 1 0
check "job $J7 completes after the drain" "$TESSERA" -q wait "$J7"

# a reload that turns writes off takes effect at once
printf 'modbus = 127.0.0.1:%s\nmodbus_writes = 0\nthreads = 1\n' "$P" >"$CONF"
nr=$(grep -c "configuration reloaded" "$D_LOG")
kill -HUP "$D_PID"
check "the reload is logged" wait_log "configuration reloaded" $((nr + 1))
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
    # it says so once it listens (on stderr, into the log)
    check "systemd-socket-activate listens" wait_grep "Listening on 127.0.0.1:$P as" "$D_LOG"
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
