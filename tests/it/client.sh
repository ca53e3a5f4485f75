#!/bin/sh
# client.sh -- `tessera` as a user runs it, against the real daemon on
# loopback: images come back bit-identical to the one-shot renderer, with
# mesh attachments, over TCP and the Unix socket; --detach, status, list,
# wait, cancel, priority and fetch behave (also after a daemon restart and
# across a restart in the middle of a stream); --json lines parse; bad
# scenes, missing files, unreachable or lying servers give the documented
# exit codes and say where; Ctrl-C leaves the job rendering and no file; a
# busy server is waited for, a limit on one's own jobs is not; a quiet
# server is pinged and a stopped one gives exit 75 and the fetch command.
. tests/lib.sh
TESSERA="$B/tessera"

TESSERA_ABS=$(cd "$(dirname "$TESSERA")" && pwd)/tessera
JSON_LINES="import json,sys; [json.loads(l) for l in sys.stdin]"

# --- the command line, no server needed ------------------------------------
check "--help shows the exit codes" sh -c "'$TESSERA' --help | grep -q '76  protocol error'"
check "submit --help" sh -c "'$TESSERA' submit --help | grep -q -- '--detach'"
check "help fetch" sh -c "'$TESSERA' help fetch | grep -q 'usage: tessera fetch'"
check "--version" sh -c "'$TESSERA' --version | grep -q '^tessera [0-9]'"
check_fails "no command" 64 "usage" "$TESSERA"
check_fails "unknown command" 64 "unknown command 'frob'" "$TESSERA" frob
check_fails "unknown option" 64 "unknown option '--frob'" "$TESSERA" list --frob
check_fails "option of another command" 64 "--spp is not an option of .tessera list" \
    "$TESSERA" list --spp 4
check_fails "submit without -o" 64 "no output file" "$TESSERA" submit scenes/fig3.json
check_fails "bad --spp" 64 "--spp: expected an integer 1..4096" \
    "$TESSERA" submit scenes/fig3.json -o "$T_TMP/x.exr" --spp 0
check_fails "bad --compression" 64 "--compression: unknown 'dwaa'" \
    "$TESSERA" submit scenes/fig3.json -o "$T_TMP/x.exr" --compression dwaa
check_fails "bad job id" 64 "expected a job id" "$TESSERA" status abc
check_fails "bad --server" 64 "expected HOST:PORT" "$TESSERA" --server host:99999 list
check_fails "unreachable server" 69 "cannot connect to 127.0.0.1:1" \
    "$TESSERA" --server 127.0.0.1:1 list
check_fails "no socket" 69 "cannot connect to $T_TMP/none.sock" \
    "$TESSERA" --server "$T_TMP/none.sock" status 1
check_fails "missing scene" 66 "nonexistent.json: No such file" \
    "$TESSERA" --server 127.0.0.1:1 submit "$T_TMP/nonexistent.json" -o "$T_TMP/x.exr"

if ! start_daemon; then
    fail "the daemon starts"
    finish client
    exit 1
fi

# --- images ----------------------------------------------------------------
# fig3 at its own size, bit-identical to the one-shot with the same defaults
# (half, RLE, 64x64 tiles)
check "submit fig3" "$TESSERA" -q submit scenes/fig3.json -o "$T_TMP/fig3.exr"
"$TESSERAD" render scenes/fig3.json -o "$T_TMP/fig3-ref.exr" -q
check "fig3 equals the one-shot bit for bit" \
    "$EXRCHECK" same "$T_TMP/fig3.exr" "$T_TMP/fig3-ref.exr"
check "exrheader accepts it" exrheader "$T_TMP/fig3.exr"
check "no temporary file is left" sh -c "! ls '$T_TMP'/fig3.exr.tmp.* 2>/dev/null"

check "float, piz, tile 32 over the Unix socket equal the one-shot" sh -c "
    '$TESSERA' -q --server '$D_SOCK' submit scenes/spheres.json -o '$T_TMP/s.exr' \
        --float --compression piz --tile 32 --width 160 --height 90 --spp 2 &&
    '$TESSERAD' render scenes/spheres.json -o '$T_TMP/s-ref.exr' -q \
        --float --compression piz --tile 32 --width 160 --height 90 --spp 2 &&
    '$EXRCHECK' same '$T_TMP/s.exr' '$T_TMP/s-ref.exr' &&
    [ \"\$('$EXRCHECK' info '$T_TMP/s.exr')\" = '160 90 32 32 float piz' ]"

# a binary mesh, named relative to the scene, submitted from another folder
check "mkmesh" "$B/mkmesh" -n 20000 -o "$T_TMP/m"
mkdir -p "$T_TMP/elsewhere"
check "submit a scene with a mesh attachment" sh -c "cd '$T_TMP/elsewhere' &&
    '$TESSERA_ABS' -q submit ../m.json -o m.exr --width 160 --height 90"
"$TESSERAD" render "$T_TMP/m.json" -o "$T_TMP/m-ref.exr" -q --width 160 --height 90
check "the mesh scene equals the one-shot" \
    "$EXRCHECK" same "$T_TMP/elsewhere/m.exr" "$T_TMP/m-ref.exr"
check "over the Unix socket the daemon reads the mesh from the open file" sh -c "
    '$TESSERA' -q --server '$D_SOCK' submit '$T_TMP/m.json' -o '$T_TMP/mu.exr' \
        --width 160 --height 90 &&
    '$EXRCHECK' same '$T_TMP/mu.exr' '$T_TMP/m-ref.exr' &&
    grep -q 'bytes of attachments copied from the client.s files' '$D_LOG'"
# from another file system (tmpfs) copy_file_range says EXDEV: the daemon
# copies through a buffer instead
if [ -d /dev/shm ] && [ -w /dev/shm ]; then
    shm=$(mktemp -d /dev/shm/tessera-test.XXXXXX)
    cp "$T_TMP/m.json" "$T_TMP/m.tmsh" "$shm/"
    check "a mesh passed from another file system renders the same" sh -c "
        '$TESSERA' -q --server '$D_SOCK' submit '$shm/m.json' -o '$T_TMP/mshm.exr' \
            --width 160 --height 90 &&
        '$EXRCHECK' same '$T_TMP/mshm.exr' '$T_TMP/m-ref.exr'"
    rm -rf "$shm"
fi
sed 's/"m\.tmsh"/"gone.tmsh"/' "$T_TMP/m.json" >"$T_TMP/gone.json"
check_fails "a missing mesh file: 66, with the place" 66 \
    'gone.json:[0-9]+:[0-9]+: objects\[1\]\.file: cannot read .*gone\.tmsh' \
    "$TESSERA" submit "$T_TMP/gone.json" -o "$T_TMP/x.exr"
# a FIFO named as a mesh: refused at once, not waited on (timeout: a hang
# fails the check instead of the suite)
mkfifo "$T_TMP/fifo.tmsh"
sed 's/"m\.tmsh"/"fifo.tmsh"/' "$T_TMP/m.json" >"$T_TMP/fifo-mesh.json"
check_fails "a FIFO as a mesh file: refused, not waited on" 66 \
    'fifo-mesh.json:[0-9]+:[0-9]+: objects\[1\]\.file: cannot read .*fifo\.tmsh: not a regular file' \
    timeout 20 "$TESSERA" submit "$T_TMP/fifo-mesh.json" -o "$T_TMP/x.exr"
check_fails "... by tesserad render too" 65 'fifo\.tmsh: not a regular file' \
    timeout 20 "$TESSERAD" render "$T_TMP/fifo-mesh.json" -o "$T_TMP/x.exr"

# --json: one object per line, accepted first, done last with the output
"$TESSERA" --json submit scenes/fig3.json -o "$T_TMP/j.exr" --width 160 \
    --height 90 >"$T_TMP/j.out" 2>"$T_TMP/j.err"
check "--json submit exits 0" test $? -eq 0
check "--json lines parse" sh -c "python3 -c '$JSON_LINES' <'$T_TMP/j.out'"
check "--json events: accepted ... progress ... done with the output" python3 -c "
import json, sys
ev = [json.loads(l) for l in open('$T_TMP/j.out')]
assert ev[0]['event'] == 'accepted' and ev[0]['job'] > 0, ev[0]
assert any(e['event'] == 'progress' and e['tiles_total'] == 6 for e in ev), ev
assert ev[-1]['event'] == 'done' and ev[-1]['output'] == '$T_TMP/j.exr', ev[-1]
"

# --- bad input ---------------------------------------------------------------
rlo=$(printf 'gnp.\342\200\256exe')
check_fails "a label with U+202E: refused before connecting" 64 \
    "--label: contains a C1 control or a bidirectional" \
    "$TESSERA" --server 127.0.0.1:1 submit scenes/tiny.json -o "$T_TMP/x.exr" --label "$rlo"
printf '{"camera": {"position": [0,-5,1], "look_at": [0,0,0]},\n "objects": [{"type": "sphere", "radius": -1}]}\n' >"$T_TMP/bad.json"
check_fails "bad scene: 65 with file:line:col and the JSON path" 65 \
    'bad\.json:2:[0-9]+: objects\[0\]\.radius: expected a number > 0' \
    "$TESSERA" submit "$T_TMP/bad.json" -o "$T_TMP/x.exr"
printf '{"camera": {' >"$T_TMP/trunc.json"
check_fails "invalid JSON: 65 with the server's message" 65 'trunc\.json:1:[0-9]+: invalid JSON' \
    "$TESSERA" submit "$T_TMP/trunc.json" -o "$T_TMP/x.exr"
check "no output left behind by a refused scene" sh -c "! ls '$T_TMP'/x.exr* 2>/dev/null"
check_fails "unwritable output: 73 before submitting" 73 "/nonexistent-dir/x.exr" \
    "$TESSERA" submit scenes/tiny.json -o /nonexistent-dir/x.exr
check_fails "no such job" 66 "no job 999999" "$TESSERA" status 999999
check_fails "fetch of no such job" 66 "no job 999999" "$TESSERA" fetch 999999 -o "$T_TMP/x.exr"

# --- detach, status, list, wait, fetch ----------------------------------------
id=$("$TESSERA" submit --detach scenes/fig3.json --width 160 --height 90 \
    --label "detached one" 2>"$T_TMP/err")
check "--detach prints the job id" sh -c "[ '$id' -gt 0 ]"
check "wait exits 0 once done" "$TESSERA" -q wait "$id"
check "status says done" sh -c "'$TESSERA' status $id | grep -q '^job $id: done'"
check "status --json" sh -c "'$TESSERA' --json status $id | python3 -c '
import json, sys
j = json.loads(sys.stdin.read())
assert j[\"job\"] == $id and j[\"state\"] == \"done\" and j[\"label\"] == \"detached one\"
assert j[\"width\"] == 160 and j[\"tiles_done\"] == j[\"tiles_total\"] == 6'"
owner=$("$TESSERA" --json status "$id" | python3 -c 'import json, sys; print(json.load(sys.stdin)["owner"])')
check "list shows it with its owner ($owner) and label" sh -c "'$TESSERA' list | grep -E '^ *$id +$owner +done .*detached one'"
check "list --json lines parse" sh -c "'$TESSERA' list --json | python3 -c '$JSON_LINES'"
check "list --state queued leaves it out" sh -c "! '$TESSERA' list --state queued | grep -q 'detached one'"
check "list --state done,failed keeps it" sh -c "'$TESSERA' list --state done,failed | grep -q 'detached one'"
check "fetch after completion" "$TESSERA" -q fetch "$id" -o "$T_TMP/f.exr"
"$TESSERAD" render scenes/fig3.json -o "$T_TMP/small-ref.exr" -q --width 160 --height 90
check "the fetched image equals the one-shot" "$EXRCHECK" same "$T_TMP/f.exr" "$T_TMP/small-ref.exr"

# a slow job to steer: priority, cancel, then wait and fetch report it
slow=$("$TESSERA" submit --detach scenes/fig1.json --spp 1024 --priority -5 2>/dev/null)
check "priority" sh -c "'$TESSERA' priority $slow 7 | grep -q 'priority 7'"
check "status shows the new priority" sh -c "'$TESSERA' status $slow | grep -q 'priority: *7'"
check_fails "priority out of range" 64 "expected an integer -100..100 .admins to 1000." \
    "$TESSERA" priority "$slow" 1001
# above 100 is an admin's (PROTOCOL.md 9.3); this client is not one (it is
# $owner, over TCP); the admins' side is in users.sh
check_fails "priority 101 by a user: PERMISSION, 77" 77 "priorities above 100 are for admins" \
    "$TESSERA" priority "$slow" 101
check "cancel" sh -c "'$TESSERA' cancel $slow | grep -q cancelled"
check_fails "wait on a cancelled job exits 2" 2 "job $slow was cancelled" "$TESSERA" wait "$slow"
check_fails "cancel a finished job: 65" 65 "" "$TESSERA" cancel "$slow"
check_fails "fetch of a cancelled job exits 2, no file" 2 "cancelled" \
    "$TESSERA" fetch "$slow" -o "$T_TMP/c.exr"
check "no file from a cancelled job" sh -c "! ls '$T_TMP'/c.exr* 2>/dev/null"

# fetch while the job renders: waits for the remaining tiles
mid=$("$TESSERA" submit --detach scenes/fig1.json --width 320 --height 180 --spp 16 2>/dev/null)
check "fetch during rendering" "$TESSERA" -q fetch "$mid" -o "$T_TMP/mid.exr"
"$TESSERAD" render scenes/fig1.json -o "$T_TMP/mid-ref.exr" -q --width 320 --height 180 --spp 16
check "it equals the one-shot" "$EXRCHECK" same "$T_TMP/mid.exr" "$T_TMP/mid-ref.exr"
check "wait --json: progress then done" sh -c "'$TESSERA' --json wait $mid | python3 -c '
import json, sys
ev = [json.loads(l) for l in sys.stdin]
assert ev[-1][\"event\"] == \"done\" and ev[-1][\"job\"] == $mid, ev'"

# on a terminal: a progress bar redrawn in place, ended by a newline
if command -v script >/dev/null 2>&1; then
    script -qc "'$TESSERA' submit scenes/fig3.json --width 160 --height 90 \
        -o '$T_TMP/tty.exr'" "$T_TMP/tty.log" >/dev/null 2>&1
    check "a terminal gets a progress bar" python3 -c "
import re
t = open('$T_TMP/tty.log', 'rb').read().decode()
assert re.search(r'\rjob [0-9]+ \[#+\] 100\.0%  6/6 tiles', t), t
assert 'done' in t.split('100.0%')[-1], t"
fi

# Ctrl-C during submit: exit 130, the job keeps rendering, no file is left.
# The queue is held, so the job is still unfinished when the signal comes.
check "the queue is held" hold_queue
"$TESSERA" submit scenes/fig1.json --spp 32 --width 320 --height 180 \
    -o "$T_TMP/int.exr" 2>"$T_TMP/int.err" &
cpid=$!
check "the job to interrupt is accepted" wait_grep accepted "$T_TMP/int.err"
intjob=$(sed -n 's/.*job \([0-9][0-9]*\).*/\1/p' "$T_TMP/int.err" | head -n 1)
check "the job is held queued when SIGINT comes" sh -c \
    "'$TESSERA' --json status '$intjob' | grep -q '\"state\":\"queued\"'"
kill -INT $cpid
wait $cpid
check "SIGINT exits 130" test $? -eq 130
check "SIGINT names the job and fetch" grep -Eq 'job [0-9]+ keeps rendering.*tessera( --server [^ ]+)? fetch' "$T_TMP/int.err"
check "SIGINT leaves no file" sh -c "! ls '$T_TMP'/int.exr* 2>/dev/null"
check "the job is still there, unfinished" sh -c \
    "'$TESSERA' --json status '$intjob' | grep -q '\"state\":\"queued\"'"
check "the queue is released" release_queue
iid=$(sed -n 's/.*job \([0-9]*\) accepted.*/\1/p' "$T_TMP/int.err")
check "the interrupted job can be fetched" "$TESSERA" -q fetch "$iid" -o "$T_TMP/int.exr"

# --- outputs that are not regular files: written into, never replaced -----
"$TESSERAD" render scenes/tiny.json -o "$T_TMP/od-ref.exr" -q
mkfifo "$T_TMP/od-fifo"
timeout 60 cat "$T_TMP/od-fifo" >"$T_TMP/od-from-fifo.exr" &
cat_pid=$!
check "submit -o FIFO" "$TESSERA" -q submit scenes/tiny.json -o "$T_TMP/od-fifo"
wait $cat_pid
check "submit -o FIFO: still a FIFO, the reader got the EXR" sh -c \
    "[ -p '$T_TMP/od-fifo' ] && '$EXRCHECK' same '$T_TMP/od-from-fifo.exr' '$T_TMP/od-ref.exr'"
check "submit -o -: the EXR on standard output" sh -c \
    "'$TESSERA' -q submit scenes/tiny.json -o - >'$T_TMP/od-stdout.exr' &&
     '$EXRCHECK' same '$T_TMP/od-stdout.exr' '$T_TMP/od-ref.exr'"
if [ "$(id -u)" -eq 0 ]; then
    mknod -m 666 "$T_TMP/od-null" c 1 3
    check "submit -o a character device (as root)" \
        "$TESSERA" -q submit scenes/tiny.json -o "$T_TMP/od-null"
    j=$("$TESSERA" --json list | tail -n 1 | sed -n 's/.*"job":\([0-9]*\).*/\1/p')
    check "fetch -o a character device" "$TESSERA" -q fetch "$j" -o "$T_TMP/od-null"
    check "the device is still that device" sh -c \
        "[ -c '$T_TMP/od-null' ] && [ \"\$(stat -c %t:%T '$T_TMP/od-null')\" = 1:3 ]"
else
    echo "client: skipped the device output checks: mknod needs root"
fi
check "no temporary file is left beside them" sh -c "! ls '$T_TMP' | grep -q 'od-.*\.tmp\.'"

# --- a daemon restart ----------------------------------------------------------
stop_daemon
start_daemon
check "fetch after a daemon restart" "$TESSERA" -q fetch "$id" -o "$T_TMP/f2.exr"
check "same pixels after the restart" "$EXRCHECK" same "$T_TMP/f2.exr" "$T_TMP/f.exr"

# a restart in the middle of a stream: the client reconnects (the socket path
# stays the same) and resumes with the tiles it has; the file is complete.
# The queue is held and stepped, never released, until the client has
# written tiles: the job is surely part way, and the client mid-stream,
# when the daemon stops (a restarted daemon's queue runs again).
RE_OPTS="--spp 32 --width 320 --height 180 --tile 32"   # 60 tiles
# re_tiles: the tiles_received of the client's last progress event
re_tiles() {
    sed -n 's/.*"tiles_received":\([0-9]*\).*/\1/p' "$T_TMP/re.out" | tail -n 1
}
check "the queue is held" hold_queue
# shellcheck disable=SC2086
"$TESSERA" --server "$D_SOCK" --json submit scenes/fig1.json $RE_OPTS \
    -o "$T_TMP/re.exr" >"$T_TMP/re.out" 2>"$T_TMP/re.err" &
cpid=$!
check "the job is accepted" wait_grep '"event":"accepted"' "$T_TMP/re.out"
rejob=$(sed -n 's/.*"event":"accepted","job":\([0-9]*\).*/\1/p' "$T_TMP/re.out")
steps=0
while [ $steps -lt 100 ]; do
    step_queue || break
    steps=$((steps + 1))
    k=0         # the tiles taken in the step finish and reach the client
    while [ "$(re_tiles)" = 0 ] || [ -z "$(re_tiles)" ]; do
        k=$((k + 1))
        [ $k -gt 40 ] && break
        sleep 0.025
    done
    [ -n "$(re_tiles)" ] && [ "$(re_tiles)" -gt 0 ] && break
done
pre=$(re_tiles)
check "the client has written tiles after $steps steps of the queue (${pre:-none} of 60)" \
    sh -c "[ -n '$pre' ] && [ '$pre' -ge 1 ] && [ '$pre' -lt 60 ]"
check "... and is still streaming" kill -0 "$cpid"
check "the job is unfinished when the daemon stops" sh -c "'$TESSERA' --json status '$rejob' |
    python3 -c 'import json, sys; j = json.load(sys.stdin)
assert j[\"state\"] in (\"queued\", \"running\") and j[\"tiles_done\"] < j[\"tiles_total\"], j'"
stop_daemon
start_daemon
wait $cpid
rerc=$?
check "submit survives a daemon restart mid-stream (exit $rerc)" [ "$rerc" -eq 0 ]
check "it reconnected" grep -q reconnect "$T_TMP/re.err"
check "... and finished on the new daemon with every tile" python3 -c "
import json
ev = [json.loads(l) for l in open('$T_TMP/re.out')]
assert ev[-1]['event'] == 'done' and ev[-1]['tiles_received'] == 60, ev[-1]"
# shellcheck disable=SC2086
"$TESSERAD" render scenes/fig1.json -o "$T_TMP/re-ref.exr" -q $RE_OPTS
check "the resumed image equals the one-shot" "$EXRCHECK" same "$T_TMP/re.exr" "$T_TMP/re-ref.exr"

# the same for a scene with a mesh passed as an open file (FILES, Unix
# socket): the resume's ATTACH carries the stream bits only. Held, so the
# job is surely unfinished when the daemon restarts.
check "the queue is held" hold_queue
"$TESSERA" --server "$D_SOCK" submit "$T_TMP/m.json" -o "$T_TMP/mre.exr" \
    2>"$T_TMP/mre.err" &
cpid=$!
check "the mesh job is accepted" wait_grep accepted "$T_TMP/mre.err"
stop_daemon
start_daemon
wait $cpid
mrc=$?
check "a FILES submit survives a daemon restart (exit $mrc)" [ "$mrc" -eq 0 ]
check "... resuming with ATTACH, not refused" sh -c \
    "grep -q reconnect '$T_TMP/mre.err' && ! grep -q 'unknown bits' '$T_TMP/mre.err'"
"$TESSERAD" render "$T_TMP/m.json" -o "$T_TMP/mre-ref.exr" -q
check "... and the image equals the one-shot" "$EXRCHECK" same "$T_TMP/mre.exr" "$T_TMP/mre-ref.exr"

# --- the link breaks after the job was accepted, before the client saw
# ACCEPTED: it reconnects and sends the same SUBMIT (same client token), and
# the server answers with the existing job instead of making a second one
cat >"$T_TMP/dropper.py" <<'PY'
import socket, struct, sys, threading
up = ('127.0.0.1', int(sys.argv[1]))
s = socket.socket(); s.bind(('127.0.0.1', 0)); s.listen(4)
print(s.getsockname()[1], flush=True)
def close(*socks):
    for x in socks:
        try: x.shutdown(socket.SHUT_RDWR)
        except OSError: pass
def pump(a, b):
    try:
        while True:
            d = a.recv(65536)
            if not d: break
            b.sendall(d)
    except OSError: pass
    close(a, b)
def drop_accepted(srv, cli):
    # forward the server's frames until ACCEPTED, then cut both links
    buf = b''
    while True:
        d = srv.recv(65536)
        if not d: break
        buf += d
        while len(buf) >= 16:
            _, t, _, n, _ = struct.unpack('<4sHHII', buf[:16])
            if len(buf) < 16 + n: break
            if t == 0x44:
                close(cli, srv); return
            cli.sendall(buf[:16 + n]); buf = buf[16 + n:]
first = True
while True:
    c, _ = s.accept()
    u = socket.create_connection(up)
    threading.Thread(target=pump, args=(c, u), daemon=True).start()
    threading.Thread(target=drop_accepted if first else pump, args=(u, c),
                     daemon=True).start()
    first = False
PY
python3 "$T_TMP/dropper.py" "${D_ADDR##*:}" >"$T_TMP/dropper.port" &
ppid=$!
i=0
while [ $i -lt 100 ] && [ ! -s "$T_TMP/dropper.port" ]; do sleep 0.05; i=$((i + 1)); done
"$TESSERA" --server "127.0.0.1:$(cat "$T_TMP/dropper.port")" --json submit \
    scenes/fig3.json --width 160 --height 90 --label "resubmitted" \
    -o "$T_TMP/rs.exr" >"$T_TMP/rs.out" 2>"$T_TMP/rs.err"
check "submit survives losing ACCEPTED" test $? -eq 0
kill $ppid 2>/dev/null
wait $ppid 2>/dev/null
check "the resubmission got the existing job" python3 -c "
import json
ev = [json.loads(l) for l in open('$T_TMP/rs.out')]
acc = [e for e in ev if e['event'] == 'accepted']
assert len(acc) == 1 and acc[0]['existing'] is True, ev
assert ev[-1]['event'] == 'done', ev"
check "one job, not two" sh -c "[ \$('$TESSERA' list | grep -c resubmitted) -eq 1 ]"
check "the resubmitted image equals the one-shot" \
    "$EXRCHECK" same "$T_TMP/rs.exr" "$T_TMP/small-ref.exr"

# --- a busy server is waited for; a limit on one's own jobs is not ---------
# max_connections 2 (no reserve), held by a helper that did HELLO on both: the client is
# refused with BUSY and waits (--wait-busy, on by default); once it says so,
# the helper goes and the same command goes through.
stop_daemon
D_SPOOL=$T_TMP/spool-busy
start_daemon --max-connections 2 --connection-reserve 0 --max-jobs-per-user 1 || exit 1
cat >"$T_TMP/holder.py" <<'PY'
import sys, threading
sys.dont_write_bytecode = True
sys.path.insert(0, 'tests/it')
import pyclient as pc
conns = []
for i in range(int(sys.argv[2])):
    c = pc.Conn(sys.argv[1])
    c.hello()
    conns.append(c)
print('holding', len(conns), flush=True)
threading.Event().wait()
PY
# hold_conns N: the helper holds N connections (its pid in $H_PID)
hold_conns() {
    : >"$T_TMP/holder.out"
    python3 "$T_TMP/holder.py" "$D_ADDR" "$1" >"$T_TMP/holder.out" 2>&1 &
    H_PID=$!
    wait_grep "^holding $1\$" "$T_TMP/holder.out"
}
free_conns() {
    kill "$H_PID" 2>/dev/null
    wait "$H_PID" 2>/dev/null
}
check "the helper holds both connections" hold_conns 2
"$TESSERA" submit scenes/tiny.json -o "$T_TMP/busy.exr" 2>"$T_TMP/busy.err" &
cpid=$!
check "refused with BUSY, the client says it waits" \
    wait_grep 'server is busy: too many connections.*waiting up to 60 s' "$T_TMP/busy.err"
free_conns
wait $cpid
brc=$?
check "once a connection is free the submit goes through (exit $brc)" [ "$brc" -eq 0 ]
check "... and writes the image" "$EXRCHECK" same "$T_TMP/busy.exr" "$T_TMP/od-ref.exr"
check "... saying it waited once" [ "$(grep -c 'waiting up to' "$T_TMP/busy.err")" -eq 1 ]
check "the helper holds both connections again" hold_conns 2
check_fails "--wait-busy=0: exit 69 at once" 69 'server is busy: too many connections' \
    "$TESSERA" --wait-busy=0 list
check "... without waiting" sh -c "! grep -q 'waiting' '$T_TMP/err'"
check_fails "--no-wait-busy: the same" 69 'server is busy: too many connections' \
    "$TESSERA" status 1 --no-wait-busy
check "... without waiting" sh -c "! grep -q 'waiting' '$T_TMP/err'"
free_conns

# max_jobs_per_user 1, one job held queued: the next submit is refused with
# LIMIT, at once and for good, whatever --wait-busy says
check "the queue is held" hold_queue
lim=$("$TESSERA" submit --detach scenes/tiny.json 2>/dev/null)
check "one job queued ($lim)" sh -c "'$TESSERA' --json status '$lim' | grep -q '\"state\":\"queued\"'"
check_fails "the owner's second job: LIMIT, exit 69" 69 \
    'already has 1 job queued or running, and 1 is the limit \(max_jobs_per_user\) \(LIMIT\)' \
    "$TESSERA" -v --wait-busy=60 submit scenes/tiny.json -o "$T_TMP/lim.exr"
check "... not retried" sh -c "! grep -Eq 'waiting|asking again' '$T_TMP/err'"
check "... and no file" sh -c "! ls '$T_TMP'/lim.exr* 2>/dev/null"
check "cancel the held job" "$TESSERA" -q cancel "$lim"
check "the queue is released" release_queue
stop_daemon
D_SPOOL=$T_TMP/spool
start_daemon || exit 1

# --- a quiet server is pinged; a stopped one is noticed -------------------------
# wait_count PATTERN FILE N: until FILE has N lines matching PATTERN
# (grep -E), 20 s at most
wait_count() {
    _i=0
    while [ $_i -lt 800 ]; do
        [ "$(grep -Ec -- "$1" "$2" 2>/dev/null)" -ge "$3" ] && return 0
        sleep 0.025
        _i=$((_i + 1))
    done
    return 1
}
# Held queued, the job's stream is quiet (a PROGRESS every 30 s): with
# --server-timeout 2 the client pings after 1 s of silence, and the PONGs
# keep the connection; -v says so on stderr.
check "the queue is held" hold_queue
"$TESSERA" -v --server-timeout 2 submit scenes/tiny.json -o "$T_TMP/ka.exr" \
    2>"$T_TMP/ka.err" &
cpid=$!
check "a quiet server is pinged, twice" wait_count 'sent PING' "$T_TMP/ka.err" 2
check "... and answers" wait_count 'PONG after' "$T_TMP/ka.err" 2
check "the queue is released" release_queue
wait $cpid
krc=$?
check "the answered pings kept the stream (exit $krc)" [ "$krc" -eq 0 ]
check "... never taking the server for gone" sh -c "! grep -q 'not answered' '$T_TMP/ka.err'"
check "... and the image is whole" "$EXRCHECK" same "$T_TMP/ka.exr" "$T_TMP/od-ref.exr"

# A stopped daemon (SIGSTOP) answers nothing: after --server-timeout the
# client says so, tries to reconnect for --reconnect, and exits 75 naming
# the command that fetches the job later, which works once the daemon runs
# again. Held queued, so the job is unfinished when the daemon stops.
check "the queue is held" hold_queue
"$TESSERA" --server-timeout 2 --reconnect 2 submit scenes/tiny.json \
    -o "$T_TMP/st.exr" 2>"$T_TMP/st.err" &
cpid=$!
check "the job is accepted" wait_grep 'job [0-9]+ accepted' "$T_TMP/st.err"
kill -STOP "$D_PID"
wait $cpid
src=$?
kill -CONT "$D_PID"
check "a stopped server: exit 75 (exit $src)" [ "$src" -eq 75 ]
check "... saying it does not answer, reconnecting" \
    grep -q 'the server has not answered for 2 s; reconnecting' "$T_TMP/st.err"
check "... and giving up after --reconnect" grep -q 'gave up after 2 s' "$T_TMP/st.err"
check "... leaving no file" sh -c "! ls '$T_TMP'/st.exr* 2>/dev/null"
later=$(sed -n 's/.*`\(tessera [^`]*\)` gets the image later.*/\1/p' "$T_TMP/st.err")
check "... naming the fetch command with the server ($later)" sh -c \
    "echo '$later' | grep -Eq '^tessera --server $D_ADDR fetch [0-9]+ -o $T_TMP/st\\.exr\$'"
check "the queue is released" release_queue
check "the printed command fetches the image" sh -c "${later:+\"\$0\"}${later#tessera}" "$TESSERA"
check "... whole" "$EXRCHECK" same "$T_TMP/st.exr" "$T_TMP/od-ref.exr"

# --- a server that lies ----------------------------------------------------------
# answers HELLO properly, then sends IMAGE_INFO and a TILE outside the grid
cat >"$T_TMP/liar.py" <<'EOF'
import socket, struct, sys
def frame(t, tag, p): return struct.pack('<4sHHII', b'TSRP', t, 0, len(p), tag) + p
def s16(b): return struct.pack('<H', len(b)) + b
def recv_frame(c):
    h = b''
    while len(h) < 16:
        part = c.recv(16 - len(h))
        if not part: sys.exit(0)
        h += part
    _, t, _, n, tag = struct.unpack('<4sHHII', h)
    b = b''
    while len(b) < n: b += c.recv(n - len(b))
    return t, tag, b
mode = sys.argv[1]
s = socket.socket(); s.bind(('127.0.0.1', 0)); s.listen(1)
print(s.getsockname()[1], flush=True)
c, _ = s.accept()
t, tag, _ = recv_frame(c)
c.sendall(frame(0x41, tag, struct.pack('<H', 1) + s16(b'liar 1')))
t, tag, _ = recv_frame(c)
if mode == 'garbage':
    c.sendall(b'TSRX' + b'\0' * 12)
else:
    c.sendall(frame(0x45, tag, struct.pack('<QIIIIIIIIBBB', 5, 16, 16, 8, 8, 2, 2, 1, 0, 1, 1, 4)))
    c.sendall(frame(0x46, tag, struct.pack('<QIII', 5, 7, 0, 4) + b'abcd'))
c.recv(1)
EOF
for mode in garbage tile; do
    python3 "$T_TMP/liar.py" $mode >"$T_TMP/liar.port" &
    lpid=$!
    i=0
    while [ $i -lt 100 ] && [ ! -s "$T_TMP/liar.port" ]; do sleep 0.05; i=$((i + 1)); done
    check_fails "a server sending $mode: 76" 76 "protocol error" \
        "$TESSERA" --server "127.0.0.1:$(cat "$T_TMP/liar.port")" fetch 5 -o "$T_TMP/liar.exr"
    kill $lpid 2>/dev/null
    wait $lpid 2>/dev/null
    : >"$T_TMP/liar.port"
done
check "nothing written from a lying server" sh -c "! ls '$T_TMP'/liar.exr* 2>/dev/null"

stop_daemon
finish client
