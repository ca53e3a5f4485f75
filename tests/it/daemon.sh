#!/bin/sh
# daemon.sh -- tesserad as a shared host, through the tessera client:
# many clients at once, cancel, priorities that reorder the queue, list and
# status that tell the truth, a client killed mid-stream, and the daemon
# SIGKILLed at several points and restarted: every accepted job completes,
# bit-identical to the one-shot render, rendering only the tiles it lacked.
# Also the config file's errors.
. tests/lib.sh

TESSERA="$B/tessera"

# jget JOB KEY: one field of `tessera --json status JOB`
jget() {
    "$TESSERA" --json status "$1" 2>/dev/null |
        python3 -c 'import json,sys; print(json.load(sys.stdin)[sys.argv[1]])' "$2"
}

# wait_tiles JOB N: until the job has at least N tiles (10 s at most);
# wait_tiles_for JOB N POLLS: the same for POLLS tries 25 ms apart
wait_tiles() { wait_tiles_for "$1" "$2" 400; }
wait_tiles_for() {
    _i=0
    while [ $_i -lt "$3" ]; do
        _d=$(jget "$1" tiles_done)
        [ -n "$_d" ] && [ "$_d" -ge "$2" ] && return 0
        sleep 0.025
        _i=$((_i + 1))
    done
    return 1
}

# submit_bg OUT VAR ARGS...: `tessera --json submit ARGS` in the
# background (its pid in $SUB_PID); once accepted, the job id is in $VAR
submit_bg() {
    _out=$1; _var=$2; shift 2
    "$TESSERA" --json submit "$@" >"$_out" 2>/dev/null &
    SUB_PID=$!
    _i=0
    while ! grep -q '"job"' "$_out" 2>/dev/null && [ $_i -lt 800 ]; do
        sleep 0.025; _i=$((_i + 1)); done
    eval "$_var=\$(python3 -c 'import json,sys
for l in open(sys.argv[1]):
    o = json.loads(l)
    if \"job\" in o: print(o[\"job\"]); break' \"\$_out\")"
}

# a job slow enough on one worker to be caught in the middle
SLOW="scenes/spheres.json --width 640 --height 360 --spp 8"
"$TESSERAD" render scenes/spheres.json --width 640 --height 360 --spp 8 \
    -o "$T_TMP/slow-ref.exr" -q
"$TESSERAD" render scenes/fig3.json --width 160 --height 90 -o "$T_TMP/small-ref.exr" -q

# --- config file errors name file and line ---------------------------------
printf 'threads = 2\n# comment\nthread = 3\n' >"$T_TMP/bad.conf"
check_fails "unknown config key" 64 "bad.conf:3: unknown key 'thread'" \
    "$TESSERAD" --config "$T_TMP/bad.conf"
printf 'retention = soon\n' >"$T_TMP/bad.conf"
check_fails "bad config value" 64 "bad.conf:1: retention: expected an integer" \
    "$TESSERAD" --config "$T_TMP/bad.conf"
check_fails "bad flag value" 64 "--threads: expected an integer 0..1024" \
    "$TESSERAD" --threads many
printf 'threads = 1\nlog_level = debug\n' >"$T_TMP/good.conf"
check "a good config file and flags combine" sh -c \
    "'$TESSERAD' --config '$T_TMP/good.conf' --tile 32 --print-config |
     grep -q '^threads = 1' && '$TESSERAD' --config '$T_TMP/good.conf' --tile 32 \
     --print-config | grep -q '^tile = 32'"
# what --print-config writes loads again, even a spool path near PATH_MAX
# (its quoted line once passed the parser's 4094-byte line limit)
printf 'spool=%s\n' "$(python3 -c 'print("/s" * 2044)')" >"$T_TMP/long.conf"
check "--print-config of a long spool path loads again" sh -c \
    "'$TESSERAD' --config '$T_TMP/long.conf' --print-config >'$T_TMP/dump.conf' &&
     '$TESSERAD' --config '$T_TMP/dump.conf' --print-config | cmp -s - '$T_TMP/dump.conf'"

# --- 20 clients at once -------------------------------------------------------
start_daemon || exit 1
for w in 64 80 96 112; do
    "$TESSERAD" render scenes/fig3.json --width $w --height 48 -o "$T_TMP/ref$w.exr" -q
done
pids=""
for i in $(seq 1 20); do
    w=$((64 + (i % 4) * 16))
    "$TESSERA" submit scenes/fig3.json --width $w --height 48 -o "$T_TMP/c$i.exr" -q \
        --label "client $i" 2>"$T_TMP/c$i.err" &
    pids="$pids $!"
done
n=0
for p in $pids; do wait "$p" && n=$((n + 1)); done
check "20 concurrent submits all succeed" [ "$n" -eq 20 ]
bad=0
for i in $(seq 1 20); do
    w=$((64 + (i % 4) * 16))
    "$EXRCHECK" same "$T_TMP/c$i.exr" "$T_TMP/ref$w.exr" 2>/dev/null || bad=$((bad + 1))
done
check "each of the 20 images is bit-identical to its one-shot render" [ "$bad" -eq 0 ]
check "list shows the 20 jobs done" sh -c \
    "[ \$('$TESSERA' --json list | grep -c '\"state\":\"done\"') -eq 20 ]"
# a worker gives a finished job's upload back after its END went out (the
# client may have its image first): wait for that state, bounded
check "a finished job keeps its tiles" sh -c "[ \$(ls '$D_SPOOL'/jobs/*/tiles | wc -l) -eq 20 ]"
check "but not its upload, once the workers have given it back" wait_until 800 sh -c \
    "[ -z \"\$(ls '$D_SPOOL'/jobs/*/upload 2>/dev/null)\" ]"
check "a few upload files wait in the spool for reuse, no more" sh -c \
    "n=\$(ls '$D_SPOOL'/tmp | grep -c '^free-'); [ \$n -ge 1 ] && [ \$n -le 4 ]"
# a second daemon on the same spool (its own socket and port) is refused,
# and leaves the first one's spool alone
touch "$D_SPOOL/tmp/in-flight"
check_fails "a second daemon on a spool in use: exit 75, names the first's PID" 75 \
    "is in use by tesserad PID $D_PID" \
    timeout 20 "$TESSERAD" --listen 127.0.0.1:0 --socket "$T_TMP/second.sock" --spool "$D_SPOOL"
check "... and empties nothing of the first's" test -e "$D_SPOOL/tmp/in-flight"
check "... which still serves" "$TESSERA" -q status 1
stop_daemon
# the ready line with one listener only
timeout 20 "$TESSERAD" --listen "" --socket "$T_TMP/only.sock" --spool "$T_TMP/spool-u" \
    >"$T_TMP/only.out" 2>/dev/null &
op=$!
wait_grep listening "$T_TMP/only.out"
kill $op 2>/dev/null; wait $op 2>/dev/null
check "--listen \"\": 'listening on SOCKET'" \
    grep -qx "tesserad: listening on $T_TMP/only.sock" "$T_TMP/only.out"
# a lost next-id: ids continue after the highest job, nothing fails
rm -f "$D_SPOOL/next-id"
start_daemon || exit 1
nid=$("$TESSERA" submit scenes/tiny.json -o "$T_TMP/nid.exr" -q --detach)
check "next-id lost: the next job is 21 ($nid)" [ "$nid" = 21 ]
check "... and the log says why" grep -q "next-id is missing; job ids continue after job 20" "$D_LOG"
check "... and it renders" "$TESSERA" -q wait "$nid"
stop_daemon
# a finished job's tile log damaged (a flipped byte) or deleted while the
# daemon was down: the job says so and fails, no fetch waits for ever
python3 -c "
import sys
p = sys.argv[1]
b = bytearray(open(p, 'rb').read())
b[40] ^= 0xff
open(p, 'wb').write(b)" "$D_SPOOL/jobs/3/tiles"
rm -f "$D_SPOOL/jobs/4/tiles"
start_daemon || exit 1
for dj in 3 4; do
    dst=$(jget "$dj" state)
    check "job $dj with a damaged tile log: failed ($dst)" [ "$dst" = failed ]
    check_fails "job $dj: fetch ends at once, saying why" 1 "tiles were lost from the spool" \
        timeout 20 "$TESSERA" fetch "$dj" -o "$T_TMP/dj$dj.exr"
done
check "the log says what was lost" grep -Eq "job 4: done, but [0-9]+ of its [0-9]+ tiles are missing" "$D_LOG"
check "an intact job still fetches" "$TESSERA" -q fetch 5 -o "$T_TMP/dj5.exr"
stop_daemon

# --- cancel, priorities, list and status (one worker: a clear order) --------
# The queue is held from before A is submitted until C is raised, and
# stepped until A has a tile: A is running, part way, when B and C queue
# behind it and C is raised; once released the one worker takes C first.
D_SPOOL=$T_TMP/spool2
start_daemon --threads 1 || exit 1
check "the queue is held" hold_queue
# shellcheck disable=SC2086
a=$("$TESSERA" submit $SLOW -o "$T_TMP/a.exr" -q --detach --label A)
step_until wait_tiles_for "$a" 1 40
ast=$(jget "$a" state); adone=$(jget "$a" tiles_done); an=$(jget "$a" tiles_total)
check "A is part way after $T_STEPS steps of the queue ($ast, $adone of $an)" \
    sh -c "[ '$ast' = running ] && [ '$adone' -ge 1 ] && [ '$adone' -lt '$an' ]"
b=$("$TESSERA" submit scenes/fig3.json --width 160 --height 90 -o "$T_TMP/b.exr" -q --detach --label B)
c=$("$TESSERA" submit scenes/fig3.json --width 160 --height 90 -o "$T_TMP/c.exr" -q --detach --label C)
check "-q --detach prints job ids" sh -c "[ -n '$a' ] && [ -n '$b' ] && [ -n '$c' ] && [ '$a' != '$b' ]"
st=$(jget "$c" state); bst=$(jget "$b" state)
check "a queued job reports queued (B $bst, C $st)" sh -c "[ '$st' = queued ] && [ '$bst' = queued ]"
check "priority change is accepted" "$TESSERA" priority "$c" 10
check "status shows the new priority" sh -c "'$TESSERA' --json status $c | grep -q '\"priority\":10'"
adone2=$(jget "$a" tiles_done)
check "A is still part way when C is raised ($adone2 of $an)" [ "$adone2" -lt "$an" ]
check "the queue is released" release_queue
check "wait for C" "$TESSERA" wait "$c"
check "wait for A" "$TESSERA" wait "$a"
check "wait for B" "$TESSERA" wait "$b"
fa=$(jget "$a" finished_ms); fb=$(jget "$b" finished_ms); fc=$(jget "$c" finished_ms)
check "raised C finished before A (running) and B (queued before it)" \
    sh -c "[ $fc -lt $fa ] && [ $fc -lt $fb ]"
check "A finished before B (same priority: submission order)" [ "$fa" -lt "$fb" ]
check "fetch A: bit-identical to the one-shot" sh -c \
    "'$TESSERA' fetch $a -o '$T_TMP/af.exr' -q && '$EXRCHECK' same '$T_TMP/af.exr' '$T_TMP/slow-ref.exr'"

# D is held part way, as A was, and cancelled while it is running
check "the queue is held" hold_queue
# shellcheck disable=SC2086
d=$("$TESSERA" submit $SLOW -o "$T_TMP/d.exr" -q --detach --label D)
step_until wait_tiles_for "$d" 1 40
dst=$(jget "$d" state); ddone=$(jget "$d" tiles_done); dn=$(jget "$d" tiles_total)
check "D is running, part way, after $T_STEPS steps ($dst, $ddone of $dn)" \
    sh -c "[ '$dst' = running ] && [ '$ddone' -ge 1 ] && [ '$ddone' -lt '$dn' ]"
check "cancel a running job" "$TESSERA" cancel "$d"
check "status says cancelled" sh -c "[ \"\$('$TESSERA' --json status $d | python3 -c \
    'import json,sys; print(json.load(sys.stdin)[\"state\"])')\" = cancelled ]"
check "the queue is released" release_queue
check_fails "wait on a cancelled job exits 2" 2 "cancel" "$TESSERA" wait "$d"
check_fails "cancel it again: already cancelled" 65 "already cancelled" "$TESSERA" cancel "$d"
check "a cancelled job's upload leaves the job" sh -c "[ ! -e '$D_SPOOL/jobs/$d/upload' ]"
check_fails "status of an unknown job" 66 "no job 999" "$TESSERA" status 999
total=$("$TESSERA" --json list | wc -l)
check "list shows all four jobs" [ "$total" -eq 4 ]
check "list --state done shows three" sh -c \
    "[ \$('$TESSERA' --json list --state done | wc -l) -eq 3 ]"

# --- a client killed mid-stream, then fetch --------------------------------
# shellcheck disable=SC2086
# The queue is held, so the job cannot finish before the kill; the client
# is killed while it streams (ACCEPTED, waiting for tiles).
check "the queue is held" hold_queue
submit_bg "$T_TMP/k.json" k $SLOW -o "$T_TMP/k.exr"
kp=$SUB_PID
kst=$(jget "$k" state)
check "the killed client's job is held queued ($kst)" [ "$kst" = queued ]
kill -9 $kp 2>/dev/null
wait $kp 2>/dev/null
check "no finished file from the killed client" sh -c "[ ! -e '$T_TMP/k.exr' ]"
kst=$(jget "$k" state); kdone=$(jget "$k" tiles_done)
check "the job outlived its client, unfinished ($kst, $kdone tiles)" \
    sh -c "[ '$kst' = queued ] && [ '$kdone' -eq 0 ]"
check "the queue is released" release_queue
check "fetch after the client died: complete and bit-identical" sh -c \
    "'$TESSERA' fetch $k -o '$T_TMP/kf.exr' -q && '$EXRCHECK' same '$T_TMP/kf.exr' '$T_TMP/slow-ref.exr'"
# a fetch that attaches while the job is held part way: it streams what is
# done, then the rest as the job renders once released
check "the queue is held" hold_queue
# shellcheck disable=SC2086
x=$("$TESSERA" submit $SLOW -o "$T_TMP/x.exr" -q --detach)
step_until wait_tiles_for "$x" 1 40
na=$(grep -c ": attached to job $x\$" "$D_LOG")
"$TESSERA" fetch "$x" -o "$T_TMP/xf.exr" -q 2>"$T_TMP/xf.err" &
fp=$!
check "the fetch attaches" wait_log ": attached to job $x\$" $((na + 1))
xst=$(jget "$x" state); xdone=$(jget "$x" tiles_done); xn=$(jget "$x" tiles_total)
check "... while the job is rendering, part way ($xst, $xdone of $xn)" \
    sh -c "[ '$xst' = running ] && [ '$xdone' -ge 1 ] && [ '$xdone' -lt '$xn' ]"
check "the queue is released" release_queue
wait $fp
frc=$?
check "fetch during rendering works too (exit $frc)" sh -c \
    "[ $frc -eq 0 ] && '$EXRCHECK' same '$T_TMP/xf.exr' '$T_TMP/slow-ref.exr'"
stop_daemon
check "SIGTERM: the daemon exits 0" [ "$D_STATUS" -eq 0 ]

# --- SIGKILL and restart ----------------------------------------------------
# log lines since the last restart
log_mark() { D_MARK=$(wc -l <"$D_LOG"); }
log_since() { tail -n +$((D_MARK + 1)) "$D_LOG"; }

D_SPOOL=$T_TMP/spool3
start_daemon --threads 1 || exit 1

# just after accept: -q --detach returns once the job is durable
j1=$("$TESSERA" submit scenes/fig3.json --width 160 --height 90 -o "$T_TMP/j1.exr" -q --detach)
stop_daemon KILL
log_mark
start_daemon --threads 1 || exit 1
st=$(jget "$j1" state)
check "killed just after accept: the job is still there ($st)" [ -n "$st" ]
check "... and completes" "$TESSERA" wait "$j1"
check "... bit-identical" sh -c \
    "'$TESSERA' fetch $j1 -o '$T_TMP/j1f.exr' -q && '$EXRCHECK' same '$T_TMP/j1f.exr' '$T_TMP/small-ref.exr'"

# mid-tiles (one job running) and while queued (one waiting behind it).
# Held from here to the kill, and stepped until j2 has a tile: j2 cannot
# finish, j3 cannot start.
check "the queue is held" hold_queue
# shellcheck disable=SC2086
j2=$("$TESSERA" submit $SLOW -o "$T_TMP/j2.exr" -q --detach)
j3=$("$TESSERA" submit scenes/fig3.json --width 160 --height 90 -o "$T_TMP/j3.exr" -q --detach)
steps=0
while [ $steps -lt 100 ]; do
    step_queue || break
    steps=$((steps + 1))
    wait_tiles_for "$j2" 1 40 && break
done
check "j2 is part way after $steps steps of the queue" wait_tiles "$j2" 1
j2st=$(jget "$j2" state); j2done=$(jget "$j2" tiles_done); j2n=$(jget "$j2" tiles_total)
check "j2 is still rendering when killed ($j2st, $j2done of $j2n)" \
    sh -c "[ '$j2st' = running ] && [ '$j2done' -lt '$j2n' ]"
check "j3 is queued behind it" sh -c "'$TESSERA' --json status $j3 | grep -q '\"state\":\"queued\"'"
stop_daemon KILL
log_mark
start_daemon --threads 1 || exit 1
check "killed mid-render: completes" "$TESSERA" wait "$j2"
check "killed while queued: completes" "$TESSERA" wait "$j3"
have=$(log_since | sed -n "s/.*job $j2 recovered: [a-z]*, \([0-9]*\) of \([0-9]*\) tiles.*/\1 \2/p")
kept=${have% *}
ntiles=${have#* }
rendered=$(log_since | grep -c "job $j2: tile [0-9]* rendered")
check "restart kept the finished tiles ($kept of $ntiles)" sh -c "[ -n '$kept' ] && [ '$kept' -ge 1 ] && [ '$kept' -ge '$j2done' ]"
check "only the missing tiles were rendered again ($rendered = $ntiles - $kept)" \
    [ "$rendered" -eq $((ntiles - kept)) ]
check "killed mid-render: bit-identical" sh -c \
    "'$TESSERA' fetch $j2 -o '$T_TMP/j2f.exr' -q && '$EXRCHECK' same '$T_TMP/j2f.exr' '$T_TMP/slow-ref.exr'"
check "killed while queued: bit-identical" sh -c \
    "'$TESSERA' fetch $j3 -o '$T_TMP/j3f.exr' -q && '$EXRCHECK' same '$T_TMP/j3f.exr' '$T_TMP/small-ref.exr'"

# a client streaming through the kill resumes on its own. The queue is held
# and stepped until the job has a tile: the kill comes while it is part way
# and its client is streaming it (the daemon that comes back is not held).
check "the queue is held" hold_queue
# shellcheck disable=SC2086
submit_bg "$T_TMP/r.json" r $SLOW -o "$T_TMP/r.exr"
rp=$SUB_PID
step_until wait_tiles_for "$r" 1 40
rst=$(jget "$r" state); rdone=$(jget "$r" tiles_done); rn=$(jget "$r" tiles_total)
check "the streamed job is part way when the daemon is killed ($rst, $rdone of $rn)" \
    sh -c "[ '$rst' = running ] && [ '$rdone' -ge 1 ] && [ '$rdone' -lt '$rn' ]"
check "... and its client is still streaming" kill -0 "$rp"
stop_daemon KILL
D_LISTEN=$D_ADDR start_daemon --threads 1 || exit 1
wait $rp
rrc=$?
check "a client streaming through a daemon kill finishes its file (exit $rrc)" [ "$rrc" -eq 0 ]
check "... bit-identical" "$EXRCHECK" same "$T_TMP/r.exr" "$T_TMP/slow-ref.exr"
stop_daemon

# SIGTERM in the middle of a very long tile: the daemon stops at once
# (the tile is dropped and rendered again later), the job stays. The
# worker is inside the tile once the job runs and the daemon has used
# CPU time since (rendering is all that burns it); the watchdog is a hang
# guard: the tile alone takes minutes.
D_SPOOL=$T_TMP/spool5
start_daemon --threads 1 || exit 1
h=$("$TESSERA" submit scenes/spheres.json --spp 4096 --tile 512 -q --detach)
job_is() { [ "$(jget "$1" state)" = "$2" ]; }
in_tile() { wait_until 800 job_is "$1" running && wait_cpu "$D_PID" 20; }
check "the long job runs, a worker in its tile" in_tile "$h"
hst=$(jget "$h" state); hdone=$(jget "$h" tiles_done); hn=$(jget "$h" tiles_total)
check "... which is not done when SIGTERM comes ($hst, $hdone of $hn tiles)" \
    sh -c "[ '$hst' = running ] && [ '$hdone' -lt '$hn' ]"
stop_daemon_within 30
check "SIGTERM during a long tile: a clean exit, not the 30 s watchdog ($D_STATUS)" \
    [ "$D_STATUS" -eq 0 ]
start_daemon --threads 1 || exit 1
st=$(jget "$h" state); hdone=$(jget "$h" tiles_done)
check "the interrupted job is still there, its tile dropped ($st, $hdone tiles)" \
    sh -c "{ [ '$st' = queued ] || [ '$st' = running ]; } && [ '$hdone' -eq 0 ]"
check "it runs again, a worker in its tile" in_tile "$h"
check "cancelling a job in a long tile is immediate too" "$TESSERA" cancel "$h"
# the one worker is free again at once: the tile stopped, a small job renders
check "... the tile stops: the one worker renders the next job" \
    timeout 30 "$TESSERA" submit scenes/fig3.json --width 64 --height 48 -o "$T_TMP/after.exr" -q
stop_daemon_within 30
check "... and the daemon stops cleanly after it ($D_STATUS)" [ "$D_STATUS" -eq 0 ]

# retention: a finished job goes away after its time (and not before: the
# first status that finds it gone must come a second or more after it
# finished; a late look only makes that gap longer)
D_SPOOL=$T_TMP/spool4
start_daemon --retention 1 || exit 1
j=$("$TESSERA" submit scenes/fig3.json --width 64 --height 48 -o "$T_TMP/ret.exr" -q --detach)
check "the job finishes" "$TESSERA" -q wait "$j"
fj=$(jget "$j" finished_ms)
check "the finished job is listed with its end time ($fj)" [ -n "$fj" ]
gone() { ! "$TESSERA" status "$1" >/dev/null 2>&1; }
wait_until 800 gone "$j"
tg=$(date +%s%3N)
check_fails "past its retention the job is gone" 66 "no job" "$TESSERA" status "$j"
check "... not before its retention ($((tg - fj)) ms after it finished)" \
    [ $((tg - fj)) -ge 1000 ]
check "... the log says so" grep -q "job $j expired and removed" "$D_LOG"
check "... and so is its spool folder" sh -c "[ ! -d '$D_SPOOL/jobs/$j' ]"
stop_daemon

# a full spool when a mesh passed as an open file is to be copied in: the
# upload is not promised room, so it is refused at once (BUSY, exit 69 with
# --no-wait-busy, saying how much is missing), never a bad request
mkdir -p "$T_TMP/small"
if [ "$(id -u)" -eq 0 ] && mount -t tmpfs -o size=3m tmpfs "$T_TMP/small" 2>/dev/null; then
    "$B/mkmesh" -n 40000 -o "$T_TMP/fm" >/dev/null
    D_SPOOL=$T_TMP/small/spool
    start_daemon --spool-min-free 0 || exit 1
    dd if=/dev/zero of="$T_TMP/small/filler" bs=1k count=2500 2>/dev/null
    check_fails "a full spool for a FILES upload: exit 69, the room named" 69 \
        "the spool has no room for it now: 0 MiB free.*MiB needed" \
        "$TESSERA" --no-wait-busy --server "$D_SOCK" submit "$T_TMP/fm.json" -o "$T_TMP/fm.exr"
    stop_daemon
    umount "$T_TMP/small" || umount -l "$T_TMP/small"
elif [ "$(id -u)" -ne 0 ]; then
    echo "daemon: skipped the full-disk copy check: it needs root to mount a tmpfs"
else
    echo "daemon: skipped the full-disk copy check: mount -t tmpfs failed (a container without CAP_SYS_ADMIN?)"
fi

finish daemon
