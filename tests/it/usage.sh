#!/bin/sh
# usage.sh -- `tessera usage` against the real daemon: the accounting it
# reports survives a restart; per-user totals and per-job rows (--jobs)
# add up to what was recorded (worked out by hand below); --since/--until
# cut the window, --limit says there is more; --json lines parse with
# plain keys; users see their own usage only (--user other, --all: 77),
# admins everyone's; a corrupt accounting.db leaves the daemon running and
# `tessera usage` saying why there is no accounting; a version 3 server is
# not sent a USAGE.
#
# Until the daemon records jobs itself, the rows are written into the
# spool's accounting.db with the sqlite3 shell while the daemon is stopped,
# as an admin could (docs/ACCOUNTING.md); the daemon created the file and
# its schema at its first start.
. tests/lib.sh
TESSERA="$B/tessera"
JSON_LINES="import json,sys; [json.loads(l) for l in sys.stdin]"
# the rows' times are UTC; the client reads dates as local time
TZ=UTC
export TZ

# --- the command line, no server needed -----------------------------------
check "usage --help" sh -c "'$TESSERA' usage --help | grep -q -- '--since'"
check "help lists usage" sh -c "'$TESSERA' --help | grep -q '^  usage '"
check_fails "--since with a bad month: 64, saying what is expected" 64 \
    "--since: expected YYYY-MM-DD, YYYY-MM-DDTHH:MM\[:SS\] \(local time\), now, or now-N.*got '2025-13-01'" \
    "$TESSERA" --server 127.0.0.1:1 usage --since 2025-13-01
check_fails "--until on a day that does not exist" 64 "--until: expected .*got '2025-04-31'" \
    "$TESSERA" --server 127.0.0.1:1 usage --until 2025-04-31
check_fails "a relative date without a unit" 64 "--since: expected .*got 'now-7'" \
    "$TESSERA" --server 127.0.0.1:1 usage --since now-7
check_fails "--until before --since" 64 "--until must be after --since" \
    "$TESSERA" --server 127.0.0.1:1 usage --since 2025-12-02 --until 2025-12-01T23:59
check_fails "--all with --user" 64 "--all or --user, not both" \
    "$TESSERA" --server 127.0.0.1:1 usage --all --user alice
check_fails "--jobs is not an option of list" 64 "--jobs is not an option of .tessera list" \
    "$TESSERA" list --jobs

# --- another Unix user, for who-sees-what ------------------------------------
OTHER=
if [ "$(id -u)" -eq 0 ] && command -v useradd >/dev/null 2>&1 &&
   command -v runuser >/dev/null 2>&1; then
    OTHER=tsrusage$$
    if useradd -M -N -s /bin/sh "$OTHER" 2>"$T_TMP/useradd.err"; then
        trap 'userdel "$OTHER" 2>/dev/null; [ -n "$D_PID" ] && kill -9 $D_PID 2>/dev/null; rm -rf "$T_TMP"' EXIT
        chmod 711 "$T_TMP"          # its socket is there
    else
        echo "usage: useradd failed: $(cat "$T_TMP/useradd.err")" >&2
        OTHER=
    fi
fi
OTHER_NAME=${OTHER:-tsrusage}
OTHER_UID=$( [ -n "$OTHER" ] && id -u "$OTHER" || echo 4242)
ME=$(id -un)
ME_UID=$(id -u)

# --- the first start creates the file -----------------------------------------
if ! start_daemon; then
    fail "the daemon starts"
    finish usage
    exit 1
fi
stop_daemon
DB=$D_SPOOL/accounting.db
check "the first start creates SPOOL/accounting.db" test -f "$DB"
check "... readable by its owner only (0600)" sh -c "[ \"\$(stat -c %a '$DB')\" = 600 ]"
check "... with the schema" sh -c "[ \"\$(sqlite3 '$DB' 'PRAGMA user_version')\" = 1 ]"

# Rows (UTC; a row's time is its end, or its last record while running):
#  job  owner        outcome    time              render_ms  rays        tiles  pix*spp  bytes
#   1   alice        done       12-01 13:00       3600000    1000000000  100    1000000  1048576
#   2   alice        failed     12-02 13:00        600000      50000000   10     100000    10240
#   3   alice        (running)  12-03 13:00       1200000     200000000   20     200000    20480
#   4   bob          cancelled  12-02 14:00        300000             1    3         30      300
#   5   $ME          done       12-03 14:00          1000          1000    1         10      100
#   6   $OTHER_NAME  done       12-03 15:00          2000          2000    6         60      600
# alice in all: 3 jobs (1 done, 1 failed), render 5400000 (1h30m00s), rays
# 1250000000, tiles 130, pix 1300000, bytes 1079296, first submitted
# 1764590400000 (12-01 12:00), last 1764766800000.
sqlite3 "$DB" <<EOF
INSERT INTO job (job_id, submitted_ms, owner, uid, auth, started_ms, ended_ms,
  outcome, render_ms, rays, tiles, pixel_samples, bytes, recorded_ms) VALUES
 (1, 1764590400000, 'alice', 1001, 'unix', 1764590401000, 1764594000000, 'done',
  3600000, 1000000000, 100, 1000000, 1048576, 1764594000000),
 (2, 1764676800000, 'alice', 1001, 'munge', 1764676801000, 1764680400000, 'failed',
  600000, 50000000, 10, 100000, 10240, 1764680400000),
 (3, 1764763200000, 'alice', 1001, 'unix', 1764763201000, 0, '',
  1200000, 200000000, 20, 200000, 20480, 1764766800000),
 (4, 1764680000000, 'bob', -1, 'token', 0, 1764684000000, 'cancelled',
  300000, 1, 3, 30, 300, 1764684000000),
 (5, 1764770000000, '$ME', $ME_UID, 'unix', 1764770001000, 1764770400000, 'done',
  1000, 1000, 1, 10, 100, 1764770400000),
 (6, 1764773000000, '$OTHER_NAME', $OTHER_UID, 'unix', 1764773001000, 1764774000000,
  'done', 2000, 2000, 6, 60, 600, 1764774000000);
EOF
check "the rows are in (sqlite3)" sh -c "[ \"\$(sqlite3 '$DB' 'SELECT count(*) FROM job')\" = 6 ]"

# --- after a restart, as an admin (root on the Unix socket) -----------------------
if ! start_daemon; then
    fail "the daemon starts again"
    finish usage
    exit 1
fi
AS_ADMIN="--server $D_SOCK"
if [ "$ME_UID" -ne 0 ]; then
    echo "usage: SKIP: the admin's view (root on the Unix socket) needs root" >&2
    AS_ADMIN=
fi

if [ -n "$AS_ADMIN" ]; then
    # shellcheck disable=SC2086
    "$TESSERA" $AS_ADMIN --json usage >"$T_TMP/all.json" 2>"$T_TMP/err"
    check "usage --json exits 0" test $? -eq 0
    check "usage --json lines parse" sh -c "python3 -c '$JSON_LINES' <'$T_TMP/all.json'"
    check "an admin sees every user's totals, added up" python3 -c "
import json
u = {j['user']: j for j in map(json.loads, open('$T_TMP/all.json'))}
assert sorted(u) == sorted(['alice', 'bob', '$ME', '$OTHER_NAME']), sorted(u)
a = u['alice']
want = dict(uid=1001, jobs=3, done=1, failed=1, cancelled=0, render_ms=5400000,
            rays=1250000000, tiles=130, pixel_samples=1300000, bytes=1079296,
            first_ms=1764590400000, last_ms=1764766800000, decayed_ms=0)
assert {k: a[k] for k in want} == want, a
# fair share's figures (fairshare_half_life, a day by default): the rows are
# a year old, 2^-365 of them is left, 0 ms when rounded; the shares of that
# remainder still add up to the whole (each rounded to a ppm)
assert abs(sum(x['share_ppm'] for x in u.values()) - 1000000) <= len(u), u
b = u['bob']
assert b['uid'] is None and b['jobs'] == 1 and b['cancelled'] == 1, b
assert b['render_ms'] == 300000 and b['bytes'] == 300, b
assert u['$OTHER_NAME']['tiles'] == 6 and u['$OTHER_NAME']['uid'] == $OTHER_UID
"
    # shellcheck disable=SC2086
    check "the table: alice's line with 1h30m00s of rendering" sh -c "
        '$TESSERA' $AS_ADMIN usage 2>'$T_TMP/table.err' | grep -E '^alice +3 +1 +1 +0 +1h30m00s +1.25e\+09 +1.3e\+06 +1.0 MiB'"
    check "... under its header" sh -c "'$TESSERA' $AS_ADMIN usage 2>/dev/null | head -1 |
        grep -E '^USER +JOBS +DONE +FAILED +CANCELLED +RENDER +RAYS +PIX\*SPP +BYTES'"
    check "... and a note of the window on stderr" \
        grep -q "your (an admin: every user's) usage from the beginning to now" "$T_TMP/table.err"

    # one user's jobs, newest first (sacct)
    # shellcheck disable=SC2086
    check "usage --jobs --user alice: jobs 3, 2, 1 with their fields" sh -c "
        '$TESSERA' $AS_ADMIN --json usage --jobs --user alice | python3 -c '
import json, sys
j = [json.loads(l) for l in sys.stdin]
assert [r[\"job\"] for r in j] == [3, 2, 1], j
assert j[0][\"outcome\"] is None and j[0][\"ended_ms\"] == 0, j[0]
assert j[1][\"outcome\"] == \"failed\" and j[1][\"auth\"] == \"munge\", j[1]
r = j[2]
want = dict(job=1, owner=\"alice\", owner_uid=1001, auth=\"unix\",
            submitted_ms=1764590400000, started_ms=1764590401000,
            ended_ms=1764594000000, outcome=\"done\", render_ms=3600000,
            rays=1000000000, tiles=100, pixel_samples=1000000, bytes=1048576)
assert {k: r[k] for k in want} == want, r'"
    # shellcheck disable=SC2086
    check "the --jobs table: job 3 is running, job 1 done" sh -c "
        '$TESSERA' $AS_ADMIN usage --jobs --user alice 2>/dev/null >'$T_TMP/jobs.txt' &&
        grep -Eq '^ +3 +alice +running +2025-12-03 12:00 +2025-12-03 12:00 +- +20m00s +20 ' '$T_TMP/jobs.txt' &&
        grep -Eq '^ +1 +alice +done +2025-12-01 12:00 +2025-12-01 12:00 +2025-12-01 13:00 +1h00m00s +100 ' '$T_TMP/jobs.txt'"

    # the window [12-02 00:00, 12-03 00:00): job 2 (alice) and job 4 (bob)
    # shellcheck disable=SC2086
    check "--since 2025-12-02 --until 2025-12-03: jobs 4 and 2" sh -c "
        [ \"\$('$TESSERA' $AS_ADMIN --json usage --jobs --since 2025-12-02 --until 2025-12-03 |
              python3 -c 'import json,sys; print(*[json.loads(l)[\"job\"] for l in sys.stdin])')\" = '4 2' ]"
    # shellcheck disable=SC2086
    check "... in totals: alice 1 failed, bob 1 cancelled" sh -c "
        '$TESSERA' $AS_ADMIN --json usage --since 2025-12-02 --until 2025-12-03 | python3 -c '
import json, sys
u = {j[\"user\"]: j for j in map(json.loads, sys.stdin)}
assert sorted(u) == [\"alice\", \"bob\"], u
assert (u[\"alice\"][\"jobs\"], u[\"alice\"][\"failed\"], u[\"alice\"][\"render_ms\"]) == (1, 1, 600000)
assert (u[\"bob\"][\"jobs\"], u[\"bob\"][\"cancelled\"]) == (1, 1)'"
    # shellcheck disable=SC2086
    check "--since 2025-12-03T13:30: jobs 6 and 5" sh -c "
        [ \"\$('$TESSERA' $AS_ADMIN --json usage --jobs --since 2025-12-03T13:30 |
              python3 -c 'import json,sys; print(*[json.loads(l)[\"job\"] for l in sys.stdin])')\" = '6 5' ]"
    # shellcheck disable=SC2086
    check "--since now-1d: none of them (they are older)" sh -c "
        '$TESSERA' $AS_ADMIN usage --since now-1d 2>&1 | grep -q 'no usage recorded'"
    # shellcheck disable=SC2086
    check "--limit 2 --jobs: the newest two, and a warning that there is more" sh -c "
        [ \"\$('$TESSERA' $AS_ADMIN --json usage --jobs --limit 2 2>'$T_TMP/more.err' |
              python3 -c 'import json,sys; print(*[json.loads(l)[\"job\"] for l in sys.stdin])')\" = '6 5' ] &&
        grep -q 'more jobs matched than the 2 shown' '$T_TMP/more.err'"
    # shellcheck disable=SC2086
    check "--all: every user, for an admin" sh -c "
        [ \"\$('$TESSERA' $AS_ADMIN --json usage --all | wc -l)\" -eq 4 ]"
    # shellcheck disable=SC2086
    check "--user bob: bob only" sh -c "
        [ \"\$('$TESSERA' $AS_ADMIN --json usage --user bob | python3 -c 'import json,sys; print(*[json.loads(l)[\"user\"] for l in sys.stdin])')\" = bob ]"
    # a client written from PROTOCOL.md 7.24/7.25 alone, with struct
    check "PROTOCOL.md's layouts read the daemon's USAGE_REPLY" python3 -c "
import socket, struct
def frame(t, tag, p):
    return struct.pack('<4sHHII', b'TSRP', t, 0, len(p), tag) + p
def s16(b):
    return struct.pack('<H', len(b)) + b
def exact(c, n):
    b = b''
    while len(b) < n:
        part = c.recv(n - len(b))
        assert part, 'closed'
        b += part
    return b
def read(c):
    _, t, _, n, tag = struct.unpack('<4sHHII', exact(c, 16))
    return t, tag, exact(c, n)
def name(p, off):
    (n,) = struct.unpack_from('<H', p, off)
    return p[off + 2:off + 2 + n].decode(), off + 2 + n
c = socket.socket(socket.AF_UNIX)
c.connect('$D_SOCK')
c.sendall(frame(0x01, 1, struct.pack('<HHH', 4, 4, 0) + s16(b'spec 1') + struct.pack('<I', 0)))
t, tag, p = read(c)
assert t == 0x41 and struct.unpack_from('<H', p)[0] == 4, (t, p)
# alice's jobs in [12-01 13:00, 12-03 00:00): jobs 2 and 1
c.sendall(frame(0x0c, 9, struct.pack('<IqqI', 1, 1764594000000, 1764720000000, 0) + s16(b'alice')))
t, tag, p = read(c)
assert (t, tag) == (0x4d, 9), (t, tag, p)
flags, now, half, count = struct.unpack_from('<IqII', p)
assert (flags, half, count) == (1, 0, 2), (flags, half, count)
off, jobs = 20, []
for i in range(count):
    r = struct.unpack_from('<QqqqBQQQQQqB', p, off)
    owner, off = name(p, off + 82)
    jobs.append(r + (owner,))
assert off == len(p)
assert jobs[0] == (2, 1764676800000, 1764676801000, 1764680400000, 4, 600000, 50000000,
                   10, 100000, 10240, 1001, 2, 'alice'), jobs[0]
assert jobs[1][0] == 1 and jobs[1][4] == 3 and jobs[1][11] == 1, jobs[1]
# every user's totals (empty user, an admin): bob's line
c.sendall(frame(0x0c, 10, struct.pack('<IqqI', 0, 0, 0, 0) + s16(b'')))
t, tag, p = read(c)
assert (t, tag) == (0x4d, 10)
flags, now, half, count = struct.unpack_from('<IqII', p)
off, users = 20, {}
for i in range(count):
    r = struct.unpack_from('<IIIIQQQQQqqQIq', p, off)
    user, off = name(p, off + 92)
    users[user] = r
assert off == len(p) and count == 4, users
assert users['bob'][:12] == (1, 0, 0, 1, 300000, 1, 3, 30, 300, 1764680000000,
                             1764684000000, 0), users['bob']
assert 0 < users['bob'][12] < 1000000 and users['bob'][13] == -1, users['bob']
assert half == 86400, half     # fairshare_half_life's default
"
    # shellcheck disable=SC2086
    check "--user nobody-here: an empty report, exit 0" sh -c "
        '$TESSERA' $AS_ADMIN usage --user nobody-here 2>&1 | grep -q 'no usage recorded'"
fi

# --- a user sees their own usage only ---------------------------------------------
# Over TCP this client is the one user "anonymous", not an admin.
TCP="--server $D_ADDR"
# shellcheck disable=SC2086
check "anonymous over TCP: its own usage, which is none" sh -c "
    '$TESSERA' $TCP usage 2>&1 | grep -q 'no usage recorded'"
# shellcheck disable=SC2086
check_fails "anonymous asks for alice's: PERMISSION, 77" 77 \
    "USAGE: anonymous may see their own usage, not alice's" "$TESSERA" $TCP usage --user alice
# shellcheck disable=SC2086
check_fails "anonymous asks for everyone's: 77" 77 "USAGE of every user is for admins" \
    "$TESSERA" $TCP usage --all
# shellcheck disable=SC2086
check "anonymous may name itself" "$TESSERA" $TCP usage --user anonymous

if [ -n "$OTHER" ]; then
    AS_OTHER="runuser -u $OTHER --"
    check "$OTHER can run the client" $AS_OTHER "$TESSERA" --version
    $AS_OTHER "$TESSERA" --server "$D_SOCK" --json usage >"$T_TMP/other.json" 2>"$T_TMP/err"
    check "$OTHER's usage exits 0" test $? -eq 0
    check "$OTHER sees their own row only" python3 -c "
import json
u = [json.loads(l) for l in open('$T_TMP/other.json')]
assert [r['user'] for r in u] == ['$OTHER'], u
assert u[0]['jobs'] == 1 and u[0]['tiles'] == 6 and u[0]['uid'] == $OTHER_UID, u
"
    check "... also with --jobs" sh -c "
        [ \"\$($AS_OTHER '$TESSERA' --server '$D_SOCK' --json usage --jobs |
              python3 -c 'import json,sys; print(*[json.loads(l)[\"job\"] for l in sys.stdin])')\" = 6 ]"
    check_fails "$OTHER asks for alice's: 77" 77 "USAGE: $OTHER may see their own usage, not alice's" \
        $AS_OTHER "$TESSERA" --server "$D_SOCK" usage --user alice
    check_fails "$OTHER asks for everyone's: 77" 77 "USAGE of every user is for admins.*$OTHER is not one" \
        $AS_OTHER "$TESSERA" --server "$D_SOCK" usage --all
else
    echo "usage: SKIP: the views of another Unix user need root, useradd and runuser" >&2
fi

# --- the daemon's own records: a job rendered here, then a restart ----------------
j=$("$TESSERA" --server "$D_SOCK" submit scenes/fig3.json --width 160 --height 96 \
    --tile 32 -o "$T_TMP/own.exr" -q --detach)
check "a job of the daemon's own finishes" "$TESSERA" --server "$D_SOCK" -q wait "$j"
ntiles=$("$TESSERA" --server "$D_SOCK" --json status "$j" | python3 -c \
    'import json, sys; print(json.load(sys.stdin)["tiles_total"])')
check "it has 5 x 3 tiles" [ "$ntiles" = 15 ]
stop_daemon
if ! start_daemon; then
    fail "the daemon restarts"
    finish usage
    exit 1
fi
check "after the restart, usage --jobs has it: its tiles, render time, outcome, pixels x samples" sh -c "
    '$TESSERA' --server '$D_SOCK' --json usage --jobs --limit 1000 | python3 -c '
import json, sys
rows = [json.loads(l) for l in sys.stdin]
r = [x for x in rows if x[\"job\"] == $j]
assert len(r) == 1, rows
r = r[0]
assert r[\"tiles\"] == 15 and r[\"outcome\"] == \"done\", r
assert r[\"render_ms\"] > 0 and r[\"started_ms\"] > 0 and r[\"ended_ms\"] >= r[\"started_ms\"], r
assert r[\"pixel_samples\"] == 160 * 96 * 4, r      # fig3 has 4 spp
assert r[\"owner\"] == \"$(id -un)\" and r[\"auth\"] == \"unix\", r'"

# --- a corrupt accounting.db: the daemon runs on, usage says why ----------------------
stop_daemon
rm -f "$DB-wal" "$DB-shm"
python3 -c "open('$DB', 'wb').write(b'this is not an SQLite database. ' * 200)"
if ! start_daemon; then
    fail "the daemon starts with a corrupt accounting.db"
    finish usage
    exit 1
fi
check "the log says accounting is unavailable and why" \
    grep -q "accounting is unavailable, running without it: .*accounting.db: opening: file is not a database" "$D_LOG"
check "the daemon still answers" "$TESSERA" --server "$D_ADDR" list
check_fails "usage: accounting is unavailable, 69" 69 \
    "accounting is unavailable: .*accounting.db: opening: file is not a database" \
    "$TESSERA" --server "$D_ADDR" usage
check "the corrupt file is left for the admin" sh -c "head -c 16 '$DB' | grep -q 'this is not'"
stop_daemon

# --- a version 3 server is not sent a USAGE -------------------------------------
cat >"$T_TMP/v3.py" <<'EOF'
import socket, struct, sys
def frame(t, tag, p):
    return struct.pack('<4sHHII', b'TSRP', t, 0, len(p), tag) + p
def s16(b):
    return struct.pack('<H', len(b)) + b
s = socket.socket(); s.bind(('127.0.0.1', 0)); s.listen(1)
print(s.getsockname()[1], flush=True)
c, _ = s.accept()
h = c.recv(16)
_, t, _, n, tag = struct.unpack('<4sHHII', h)
while n > 0:
    n -= len(c.recv(n))
c.sendall(frame(0x41, tag, struct.pack('<H', 3) + s16(b'old 3')))
more = c.recv(16)           # nothing: the client closes
sys.exit(0 if not more else 3)
EOF
python3 "$T_TMP/v3.py" >"$T_TMP/v3.port" &
vpid=$!
i=0
while [ $i -lt 100 ] && [ ! -s "$T_TMP/v3.port" ]; do sleep 0.05; i=$((i + 1)); done
check_fails "a version 3 server: 76, and USAGE is not sent" 76 \
    "USAGE needs protocol version 4; 127.0.0.1:[0-9]+ speaks version 3" \
    "$TESSERA" --server "127.0.0.1:$(cat "$T_TMP/v3.port")" usage
wait $vpid
check "... the server received nothing after HELLO" test $? -eq 0

finish usage
