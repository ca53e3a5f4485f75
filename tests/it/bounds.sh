#!/bin/sh
# bounds.sh -- one peer cannot spend what the others need: descriptors,
# connections, output memory, stream memory. Each attack runs against the
# real daemon with a legitimate user beside it, and the daemon's memory must
# come back after it (tests/it/bounds.py does the attacks). Memory figures
# mean little under ASan, so that build skips the RSS attacks.
. tests/lib.sh

TESSERA="$B/tessera"
TESSERAD="$B/tesserad"
PY=python3

bounds_py() {
    $PY tests/it/bounds.py "$@" --server "$D_ADDR" --pid "$D_PID" \
        --tessera "$TESSERA" --tmp "$T_TMP" >"$T_TMP/bounds.out" 2>&1
    _rc=$?
    cat "$T_TMP/bounds.out" >&2
    [ $_rc -eq 0 ]
}

daemon_fds() { ls "/proc/$D_PID/fd" | wc -l; }
EXRCHECK="$B/tests/exrcheck"

# state_is JOB STATE: whether the job is in STATE now (for wait_until)
state_is() { [ "$(jget "$1" state)" = "$2" ]; }

# jget JOB KEY: one field of `tessera --json status JOB`
jget() {
    "$TESSERA" --json status "$1" 2>/dev/null |
        python3 -c 'import json,sys; print(json.load(sys.stdin)[sys.argv[1]])' "$2"
}

# --- descriptors: 300 jobs under a limit of 256 descriptors -------------
# Ended jobs hold no descriptor (their tile logs are opened when read), so
# the daemon serves job 300 as it served job 1, and again after a restart.
D_SPOOL=$T_TMP/spool-fds
# start_fds_daemon NAME: the daemon under `ulimit -n 256`, in a subshell
# ($FDS_SH) that says its pid and address in $T_TMP/NAME
start_fds_daemon() {
    (
        ulimit -n 256 || exit 1
        start_daemon --threads 1 || exit 1
        echo "$D_PID $D_ADDR" >"$T_TMP/$1"
        wait "$D_PID"
    ) &
    FDS_SH=$!
    wait_grep . "$T_TMP/$1" || fail "the daemon with 256 descriptors did not start"
    read -r D_PID D_ADDR <"$T_TMP/$1"
}
start_fds_daemon fds.daemon
TESSERA_SERVER=$T_TMP/tesserad.sock; export TESSERA_SERVER
check "the daemon runs with a limit of 256 descriptors" sh -c \
    "grep -q '^Max open files *256 ' /proc/$D_PID/limits"
_n=0; _bad=0
while [ $_n -lt 300 ]; do
    _n=$((_n + 1))
    if ! "$TESSERA" -q submit scenes/tiny.json -o "$T_TMP/t.exr" 2>"$T_TMP/fds.err"; then
        _bad=$_n; break
    fi
done
if [ "$_bad" -eq 0 ]; then ok; else
    fail "job $_bad of 300 under a 256-descriptor limit: $(cat "$T_TMP/fds.err")"; fi
_fds=$(daemon_fds)
check "300 ended jobs hold no descriptor ($_fds open)" test "$_fds" -lt 64
check "fetch job 1 of 300 (its log opened on demand)" \
    "$TESSERA" -q fetch 1 -o "$T_TMP/f1.exr"
check "job 1 fetched is the image job 300 wrote" cmp "$T_TMP/f1.exr" "$T_TMP/t.exr"
kill "$D_PID"; wait "$FDS_SH"
start_fds_daemon fds.daemon2
_fds=$(daemon_fds)
check "after a restart, 300 recovered jobs hold no descriptor ($_fds open)" \
    test "$_fds" -lt 64
check "a new job after the restart, limit 256" \
    "$TESSERA" -q submit scenes/tiny.json -o "$T_TMP/t2.exr"
kill "$D_PID"; wait "$FDS_SH"
unset D_SPOOL

# --- connections: the per-owner cap and the reserve for owners of jobs -----
cat >"$T_TMP/reserve.conf" <<EOF
max_connections = 8
max_connections_per_user = 4
connection_reserve = 2
EOF
D_SPOOL=$T_TMP/spool-reserve
start_daemon --config "$T_TMP/reserve.conf" || { fail "daemon start"; finish bounds; exit 1; }
check "strangers cannot lock the owner of a job out (bounds.py reserve)" bounds_py reserve
stop_daemon
unset D_SPOOL

# --- work: per-job limits refuse a job that would take days or gigabytes ----
cat >"$T_TMP/work.conf" <<EOF
max_job_time = 1
EOF
D_SPOOL=$T_TMP/spool-work
start_daemon --config "$T_TMP/work.conf" --threads 1 || { fail "daemon start"; finish bounds; exit 1; }
TESSERA_SERVER=$D_ADDR; export TESSERA_SERVER
# 16384 x 16384 x 4096 = 1.1e12 samples > 2^34 (the default max_job_samples)
"$TESSERA" submit scenes/tiny.json --width 16384 --height 16384 --spp 4096 \
    --detach >"$T_TMP/w1.out" 2>"$T_TMP/w1.err"
check "16384x16384 at 4096 spp is refused (exit 69)" test $? -eq 69
check "... by max_job_samples, with the figures" grep -q \
    '16384x16384 at 4096 spp is 1099511627776 samples.*max_job_samples.*LIMIT' "$T_TMP/w1.err"
# 16384^2 pixels x 4 channels x 4 bytes = 4096 MiB > 2048 MiB (max_job_output)
"$TESSERA" submit scenes/tiny.json --width 16384 --height 16384 --float \
    --detach >"$T_TMP/w2.out" 2>"$T_TMP/w2.err"
check "16384x16384 in float is refused (exit 69)" test $? -eq 69
check "... by max_job_output, 4096 MiB" grep -q \
    'float image is 4096 MiB uncompressed.*at most 2048 MiB per job (max_job_output)' "$T_TMP/w2.err"
hold_queue
_rss0=$(awk '/^VmRSS/ { print $2 }' "/proc/$D_PID/status")
check "the same in half floats, 2048 MiB, in 8-pixel tiles, fits (detached)" \
    "$TESSERA" -q submit scenes/tiny.json --width 16384 --height 16384 --spp 1 \
    --tile 8 --detach
BIG=$(cat "$T_TMP/out")
check "it is queued (the queue is held)" sh -c \
    "'$TESSERA' --json status $BIG | grep -q '\"state\":\"queued\"'"
_rss1=$(awk '/^VmRSS/ { print $2 }' "/proc/$D_PID/status")
# its 4194304 tiles would take 68 MiB of index if a queued job kept one
check "a queued job of 4194304 tiles costs the daemon < 8 MiB ($(( (_rss1 - _rss0) / 1024 )) MiB)" \
    test $((_rss1 - _rss0)) -lt 8192
check "cancel it" "$TESSERA" -q cancel "$BIG"
release_queue
# about 5e8 camera rays on one thread: far more than the one second allowed
"$TESSERA" --json submit scenes/spheres.json --width 1920 --height 1080 --spp 256 \
    -o "$T_TMP/long.exr" >"$T_TMP/w3.out" 2>"$T_TMP/w3.err"
check "a job past max_job_time fails (exit 1)" test $? -eq 1
check "... saying the render time limit ran out" grep -q \
    'render time limit of 1 s (max_job_time) ran out with [0-9]* of 510 tiles' "$T_TMP/w3.out" "$T_TMP/w3.err"
stop_daemon
unset D_SPOOL

# --- disk: a job is accepted only with room for its image; a full disk
# blocks it (never FAILED) and it goes on when there is room again ------------
mkdir -p "$T_TMP/disk"
if [ "$(id -u)" -eq 0 ] && mount -t tmpfs -o size=20m tmpfs "$T_TMP/disk" 2>/dev/null; then
    D_SPOOL=$T_TMP/disk/spool
    start_daemon --spool-min-free 1 --threads 1 || { fail "daemon start"; finish bounds; exit 1; }
    TESSERA_SERVER=$D_ADDR; export TESSERA_SERVER
    # each 512x512 float, uncompressed: 4 MiB of tiles at worst; 19 MiB of
    # the 20 MiB disk may be promised, so four fit and a fifth does not
    hold_queue
    _ids=
    for _k in 1 2 3 4; do
        _j=$("$TESSERA" -q submit scenes/tiny.json --width 512 --height 512 \
            --float --compression none --detach 2>"$T_TMP/disk.err") ||
            fail "disk: job $_k of 4 refused: $(cat "$T_TMP/disk.err")"
        _ids="$_ids $_j"
    done
    check_fails "a fifth 4 MiB job is refused: the disk is promised (exit 69)" 69 \
        "the spool has no room for it now: [0-9]+ MiB free, [0-9]+ MiB of it promised.*[45] MiB needed" \
        "$TESSERA" --no-wait-busy submit scenes/tiny.json --width 512 --height 512 \
        --float --compression none --detach
    # now something else fills the disk
    dd if=/dev/zero of="$T_TMP/disk/filler" bs=64k 2>/dev/null
    check "the disk is full" sh -c "[ \$(df -k --output=avail '$T_TMP/disk' | tail -n 1) -lt 64 ]"
    check_fails "no job is accepted on a full disk (exit 69)" 69 \
        "the spool has no room for it now" \
        "$TESSERA" --no-wait-busy submit scenes/tiny.json --detach
    release_queue
    _first=$(echo $_ids | cut -d' ' -f1)
    wait_until 400 state_is "$_first" blocked
    check "a job that meets the full disk is blocked, not failed" \
        test "$(jget "$_first" state)" = blocked
    check "... and says why" sh -c \
        "'$TESSERA' status $_first | grep -q 'message: *the spool.s disk is full'"
    check "list shows it blocked" sh -c "'$TESSERA' list --state blocked | grep -q '^ *$_first '"
    check "no job has failed" sh -c "! '$TESSERA' list --state failed | grep -q '[0-9]'"
    rm -f "$T_TMP/disk/filler"
    for _j in $_ids; do
        check "job $_j goes on when there is room again, to its end" "$TESSERA" wait "$_j"
    done
    "$TESSERAD" render scenes/tiny.json --width 512 --height 512 --float \
        --compression none -o "$T_TMP/disk-ref.exr" -q
    check "the blocked job's image is the one-shot's" sh -c \
        "'$TESSERA' -q fetch $_first -o '$T_TMP/disk-f.exr' && '$EXRCHECK' same '$T_TMP/disk-f.exr' '$T_TMP/disk-ref.exr'"
    stop_daemon
    umount "$T_TMP/disk" || umount -l "$T_TMP/disk"
    unset D_SPOOL
else
    echo "bounds: skipped the full-disk checks: they need root to mount a tmpfs"
fi

# --- scene memory: built scenes count against scene_memory ----------------
# a rock of 199808 triangles is ~29 MiB built (150 bytes a triangle, plus
# 1 MiB): one fits a budget of 40 MiB, two do not; 300k triangles never do
"$B/mkmesh" -n 200000 -o "$T_TMP/rock" >/dev/null
"$B/mkmesh" -n 300000 -o "$T_TMP/rock3" >/dev/null
D_SPOOL=$T_TMP/spool-mem
start_daemon --scene-memory 40 --threads 1 || { fail "daemon start"; finish bounds; exit 1; }
TESSERA_SERVER=$D_ADDR; export TESSERA_SERVER
check_fails "a scene bigger than the whole budget is refused at once (LIMIT)" 69 \
    "its scene needs ~43 MiB to render .* scene memory of 40 MiB \(scene_memory\)" \
    "$TESSERA" submit "$T_TMP/rock3.json" --width 64 --height 48 -o "$T_TMP/r3.exr"
# preempted: A (running, held) loses its scene to B of a higher priority,
# and builds it again when its turn comes; the budget holds throughout
hold_queue
JA=$("$TESSERA" -q submit "$T_TMP/rock.json" --width 1280 --height 720 --spp 4 --detach)
step_queue
_i=0
while [ "$(jget "$JA" tiles_done)" = 0 ] && [ $_i -lt 400 ]; do
    step_queue; _i=$((_i + 1)); done
_st=$(jget "$JA" state); _d=$(jget "$JA" tiles_done); _t=$(jget "$JA" tiles_total)
check "job A runs, held with tiles left ($_st, $_d of $_t)" sh -c \
    "[ '$_st' = running ] && [ '$_d' -lt '$_t' ]"
JB=$("$TESSERA" -q submit "$T_TMP/rock.json" --width 320 --height 180 --priority 10 --detach)
release_queue
check "B of a higher priority is done" "$TESSERA" wait "$JB"
check "A is done too" "$TESSERA" wait "$JA"
check "A's scene was dropped to make room for B's" \
    grep -q "job $JA: its scene (~29 MiB) is dropped to make room for job $JB's" "$D_LOG"
check "A's image is the one-shot's all the same" sh -c \
    "'$TESSERA' -q fetch $JA -o '$T_TMP/ra.exr' &&
     '$TESSERAD' render '$T_TMP/rock.json' --width 1280 --height 720 --spp 4 -o '$T_TMP/ra-ref.exr' -q &&
     '$EXRCHECK' same '$T_TMP/ra.exr' '$T_TMP/ra-ref.exr'"
check "built scenes never passed the budget (the log's account)" sh -c \
    "grep 'scenes in memory' '$D_LOG' | sed 's/.*scenes in memory ~\([0-9]*\) of \([0-9]*\) MiB.*/\1 \2/' |
     awk '\$1 > \$2 { bad = 1 } END { exit bad || NR < 3 }'"
stop_daemon
# blocked: B cannot build beside A's scene while A's one long tile renders
# (two workers); it waits, saying so, and goes on once A's scene is gone
start_daemon --scene-memory 40 --threads 2 || { fail "daemon start"; finish bounds; exit 1; }
JA=$("$TESSERA" -q submit "$T_TMP/rock.json" --width 512 --height 512 --spp 256 --tile 512 --detach)
wait_until 400 state_is "$JA" running
JB=$("$TESSERA" -q submit "$T_TMP/rock.json" --width 64 --height 48 --detach)
wait_until 400 state_is "$JB" blocked
check "B waits for scene memory: blocked" test "$(jget "$JB" state)" = blocked
_st=$(jget "$JA" state); _d=$(jget "$JA" tiles_done)
check "... while A's only tile was still rendering ($_st, $_d tiles)" sh -c \
    "[ '$_st' = running ] && [ '$_d' = 0 ]"
check "... saying why" sh -c "'$TESSERA' status $JB | grep -q 'waits for scene memory: its scene needs ~29 MiB'"
check "cancel A" "$TESSERA" -q cancel "$JA"
check "B goes on once A's scene is gone, to its end" "$TESSERA" wait "$JB"
stop_daemon
unset D_SPOOL

if [ -n "${TESSERA_SAN:-}" ] || echo "$B" | grep -q san; then
    echo "bounds: the memory attacks skipped under a sanitizer build"
    finish bounds; exit
fi

# --- output memory and slow readers -----------------------------------------
# many readers of one job from one address: the stream memory is the point
cat >"$T_TMP/mem.conf" <<EOF
max_connections = 400
max_connections_per_user = 300
EOF
start_daemon --config "$T_TMP/mem.conf" || { fail "daemon start"; finish bounds; exit 1; }
TESSERA_SERVER=$D_ADDR; export TESSERA_SERVER
check "warm-up job" "$TESSERA" -q submit scenes/tiny.json -o "$T_TMP/w.exr"
check "4 connections that PING and never read (bounds.py pings)" bounds_py pings
check "200 readers of a 256 MiB job that never read (bounds.py readers)" bounds_py readers
check "four 62 MB scenes of 30M inline numbers at once (bounds.py intake)" bounds_py intake
stop_daemon

finish bounds
