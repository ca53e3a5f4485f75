# lib.sh -- shared by the shell tests in tests/it/: counters and checks.
# Each test script sources this, calls ok/fail (or check CMD...), and ends
# with `finish NAME`, which prints "NAME: N passed, N failed" for run.sh.

T_PASSED=0
T_FAILED=0
: "${B:?B (the build folder) must be set}"
TESSERAD="$B/tesserad"
EXRCHECK="$B/tests/exrcheck"
T_TMP=$(mktemp -d "${TMPDIR:-/tmp}/tessera-test.XXXXXX")
D_PID=
trap '[ -n "$D_PID" ] && kill -9 $D_PID 2>/dev/null; rm -rf "$T_TMP"' EXIT

ok()   { T_PASSED=$((T_PASSED + 1)); }
fail() { T_FAILED=$((T_FAILED + 1)); echo "FAIL: $*" >&2; }

# check DESCRIPTION CMD... : passes when CMD exits 0
check() {
    _desc=$1; shift
    if "$@" >"$T_TMP/out" 2>"$T_TMP/err"; then ok; else
        fail "$_desc"; sed 's/^/    /' "$T_TMP/err" | head -20 >&2; fi
}

# check_fails DESCRIPTION STATUS PATTERN CMD... : CMD must exit with STATUS
# and print PATTERN (grep -E) on stderr
check_fails() {
    _desc=$1; _st=$2; _pat=$3; shift 3
    "$@" >"$T_TMP/out" 2>"$T_TMP/err"; _rc=$?
    if [ "$_rc" -ne "$_st" ]; then
        fail "$_desc: exit $_rc, expected $_st"; sed 's/^/    /' "$T_TMP/err" | head -5 >&2
    elif ! grep -Eq -- "$_pat" "$T_TMP/err"; then
        fail "$_desc: stderr lacks '$_pat'"; sed 's/^/    /' "$T_TMP/err" | head -5 >&2
    else ok; fi
}

finish() {
    echo "$1: $T_PASSED passed, $T_FAILED failed"
    [ "$T_FAILED" -eq 0 ]
}

# start_daemon [FLAGS...]: starts tesserad on a free loopback port (or on
# $D_LISTEN) with a
# spool and a Unix socket under $T_TMP; sets D_PID, D_ADDR (HOST:PORT),
# D_SOCK, D_SPOOL and exports TESSERA_SERVER. Reuses $D_SPOOL if set.
# TCP clients are anonymous (--auth none, and TESSERA_AUTH=none for the
# client, whatever munged or token file this machine has): the tests of
# other things talk TCP as before authentication existed. With D_AUTH=config
# neither is set and the daemon's config decides (auth.sh).
start_daemon() {
    D_SPOOL=${D_SPOOL:-$T_TMP/spool}
    D_SOCK=$T_TMP/tesserad.sock
    D_LOG=$T_TMP/tesserad.log
    rm -f "$T_TMP/tesserad.out"     # not the previous daemon's line
    if [ "${D_AUTH:-none}" = none ]; then
        set -- --auth none "$@"
        TESSERA_AUTH=${TESSERA_AUTH:-none}
        export TESSERA_AUTH
    fi
    "$TESSERAD" --listen "${D_LISTEN:-127.0.0.1:0}" --socket "$D_SOCK" --spool "$D_SPOOL" \
        --log-level debug "$@" >"$T_TMP/tesserad.out" 2>>"$D_LOG" &
    D_PID=$!
    D_ADDR=
    _i=0
    while [ $_i -lt 100 ]; do
        D_ADDR=$(sed -n 's/^tesserad: listening on \([^ ]*\).*/\1/p' "$T_TMP/tesserad.out" 2>/dev/null)
        [ -n "$D_ADDR" ] && break
        kill -0 "$D_PID" 2>/dev/null || break
        sleep 0.05
        _i=$((_i + 1))
    done
    if [ -z "$D_ADDR" ]; then
        echo "tesserad did not start:" >&2
        sed 's/^/    /' "$D_LOG" >&2
        return 1
    fi
    TESSERA_SERVER=$D_ADDR
    export TESSERA_SERVER
}

# stop_daemon [SIGNAL]: stops it (default TERM) and waits.
stop_daemon() {
    kill -"${1:-TERM}" "$D_PID" 2>/dev/null
    wait "$D_PID" 2>/dev/null
    D_STATUS=$?
}

# wait_grep PATTERN FILE: until FILE has a line matching PATTERN (grep -E),
# 20 s at most.
wait_grep() {
    _i=0
    while [ $_i -lt 800 ]; do
        grep -Eq -- "$1" "$2" 2>/dev/null && return 0
        sleep 0.025
        _i=$((_i + 1))
    done
    return 1
}

# wait_log PATTERN COUNT: until the daemon's log has COUNT lines matching
# PATTERN (grep -E), 20 s at most. Waits for a state, not for a time.
wait_log() {
    _i=0
    while [ $_i -lt 800 ]; do
        [ "$(grep -Ec -- "$1" "$D_LOG" 2>/dev/null)" -ge "$2" ] && return 0
        kill -0 "$D_PID" 2>/dev/null || return 1
        sleep 0.025
        _i=$((_i + 1))
    done
    return 1
}

# hold_queue / release_queue: the daemon's queue hold (SIGUSR1, SIGUSR2:
# no new tile starts), returning once the log says it took effect. A job
# submitted while the queue is held stays queued until it is released.
hold_queue() {
    _n=$(grep -c "queue paused" "$D_LOG" 2>/dev/null)
    kill -USR1 "$D_PID" && wait_log "queue paused" $((_n + 1))
}
release_queue() {
    _n=$(grep -c "queue resumed" "$D_LOG" 2>/dev/null)
    kill -USR2 "$D_PID" && wait_log "queue resumed" $((_n + 1))
}

# step_queue: releases the held queue and holds it again as soon as the
# log says it was released, so the workers take a few tiles in between
# (the tiles they took still finish). A test that needs a job part way
# steps until the job has a tile, and never races the whole render. (The
# two signals are sent one after the other: pending together, SIGUSR1 would
# be delivered first.)
step_queue() {
    _r=$(grep -c "queue resumed" "$D_LOG" 2>/dev/null)
    _p=$(grep -c "queue paused" "$D_LOG" 2>/dev/null)
    kill -USR2 "$D_PID" && wait_log "queue resumed" $((_r + 1)) &&
        kill -USR1 "$D_PID" && wait_log "queue paused" $((_p + 1))
}

# wait_until TRIES CMD...: until CMD succeeds, TRIES polls 25 ms apart at
# most (800 is 20 s). For a state that comes on its own; a test never
# sleeps and then assumes it came.
wait_until() {
    _wu_n=$1; shift
    _wu_i=0
    while [ $_wu_i -lt "$_wu_n" ]; do
        "$@" 2>/dev/null && return 0
        sleep 0.025
        _wu_i=$((_wu_i + 1))
    done
    return 1
}

# step_until CMD...: with the queue held, steps it (step_queue) until CMD
# succeeds, 100 steps at most; T_STEPS says how many it took. CMD should
# poll for a while itself (the tiles taken in a step finish on their own),
# e.g. daemon.sh's wait_tiles_for JOB 1 40.
step_until() {
    T_STEPS=0
    while [ "$T_STEPS" -lt 100 ]; do
        step_queue || return 1
        T_STEPS=$((T_STEPS + 1))
        "$@" && return 0
    done
    return 1
}

# cpu_ticks PID: the process's user + system time, in clock ticks
# (/proc/PID/stat fields 14 and 15, counted after the command's name)
cpu_ticks() {
    sed 's/^.*) //' "/proc/$1/stat" 2>/dev/null | awk '{ print $12 + $13 }'
}

# wait_cpu PID TICKS: until the process has used TICKS more clock ticks of
# CPU than now (a worker is in a tile: rendering is what burns it), 30 s
# at most
wait_cpu() {
    _wc_0=$(cpu_ticks "$1")
    [ -n "$_wc_0" ] || return 1
    _wc_i=0
    while [ $_wc_i -lt 1200 ]; do
        [ "$(cpu_ticks "$1")" -ge $((_wc_0 + $2)) ] 2>/dev/null && return 0
        kill -0 "$1" 2>/dev/null || return 1
        sleep 0.025
        _wc_i=$((_wc_i + 1))
    done
    return 1
}

# stop_daemon_within SECONDS [SIGNAL]: stop_daemon, with a watchdog that
# SIGKILLs the daemon after SECONDS (a hang guard, not a measurement:
# D_STATUS is then 137, never 0)
stop_daemon_within() {
    _sd_s=$1; shift
    ( sleep "$_sd_s"; kill -9 "$D_PID" 2>/dev/null ) &
    _sd_w=$!
    stop_daemon "$@"
    kill "$_sd_w" 2>/dev/null
    wait "$_sd_w" 2>/dev/null
}
