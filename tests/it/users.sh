#!/bin/sh
# users.sh -- a shared host's users (issue #12, PROTOCOL.md 9): real Unix
# users made with useradd talk to the real daemon over its Unix socket as
# themselves. Who owns a job and how `list`/`status --json` show it; fair
# share (a user with a small job is not stuck behind another's flood); user
# B trying every verb on user A's job; admins by group; priorities above
# 100; the per-user quotas of [user NAME] sections; the three
# job_visibility settings; the audit fields of the log.
#
# Needs root (useradd, runuser); skips with a line saying so otherwise.
. tests/lib.sh
TESSERAD="$B/tesserad"

if [ "$(id -u)" != 0 ] || ! command -v useradd >/dev/null || ! command -v runuser >/dev/null; then
    echo "users: skipped: needs root with useradd and runuser (it creates Unix users)"
    finish users
    exit 0
fi

UA=tsr_alice UB=tsr_bob UC=tsr_carol GA=tsr_admins
made_users=""
cleanup_users() {
    for u in $made_users; do userdel "$u" 2>/dev/null; done
    [ -n "$made_group" ] && groupdel "$GA" 2>/dev/null
}
trap cleanup_users EXIT
made_group=
if ! getent group "$GA" >/dev/null; then
    groupadd "$GA" && made_group=1
fi
for u in $UA $UB $UC; do
    if ! id -u "$u" >/dev/null 2>&1; then
        useradd -M -N -s /usr/sbin/nologin "$u" && made_users="$made_users $u"
    fi
done
usermod -a -G "$GA" "$UC"
check "three users and an admin group exist" sh -c "id -u $UA && id -u $UB && id -nG $UC | grep -qw $GA"

# what the users run and read must be theirs to reach: a copy under T_TMP
chmod 755 "$T_TMP"
mkdir -p "$T_TMP/bin" "$T_TMP/scenes" "$T_TMP/images"
cp "$B/tessera" "$T_TMP/bin/tessera"
cp scenes/fig1.json scenes/tiny.json "$T_TMP/scenes/"
chmod -R a+rX "$T_TMP/bin" "$T_TMP/scenes"
chmod 1777 "$T_TMP/images"

CONF=$T_TMP/users.conf
cat >"$CONF" <<EOF
admin_group = $GA
[user $UA]
max_jobs_per_user = 21
[user $UB]
max_job_samples = 100000
max_spool_per_user = 1
EOF
start_daemon --config "$CONF" --threads 1 || { finish users; exit 1; }
S=$D_SOCK
# as USER tessera ARGS...: the client run by USER on the Unix socket
as() {
    _u=$1; shift
    runuser -u "$_u" -- "$T_TMP/bin/tessera" --server "$S" "$@"
}
# field JSON KEY: a key of one JSON object
field() {
    python3 -c 'import json, sys; v = json.loads(sys.argv[1])[sys.argv[2]]; print(json.dumps(v) if not isinstance(v, str) else v)' "$1" "$2"
}
FIG1=$T_TMP/scenes/fig1.json
TINY=$T_TMP/scenes/tiny.json

# --- who owns a job --------------------------------------------------------
a0=$(as $UA submit "$TINY" --detach --label "alice warm-up" 2>/dev/null)
check "alice's first job is accepted" [ -n "$a0" ]
check "it finishes" as $UA -q wait "$a0"
j=$(as $UA --json status "$a0")
check "status --json: owner is alice" [ "$(field "$j" owner)" = "$UA" ]
check "status --json: owner_uid is alice's uid" [ "$(field "$j" owner_uid)" = "$(id -u $UA)" ]
check "status --json: auth is unix" [ "$(field "$j" auth)" = unix ]
check "status --json: her own label is shown" [ "$(field "$j" label)" = "alice warm-up" ]
check "list --json carries owner, owner_uid and auth" sh -c "
    '$T_TMP/bin/tessera' --server '$S' --json list | python3 -c '
import json, sys
rows = [json.loads(l) for l in sys.stdin]
r = [x for x in rows if x[\"job\"] == $a0][0]
assert r[\"owner\"] == \"$UA\" and r[\"owner_uid\"] == $(id -u $UA) and r[\"auth\"] == \"unix\"'"
check "submit is logged with its user (ACTION, USER, JOB)" \
    grep -q "job $a0 accepted: .*\[ACTION=submit USER=$UA JOB=$a0\]" "$D_LOG"

# --- fair share: alice floods, bob's one job goes first -----------------
# The queue is held while they submit, so all 21 jobs are queued when it
# is released; one worker, so the order is the scheduler's alone.
"$B/tessera" --server "$S" -q admin pause
check "root is an admin: admin pause" sh -c "'$B/tessera' --server '$S' --json admin info | grep -q '\"paused\":true'"
flood=""
i=1
while [ $i -le 20 ]; do
    id=$(as $UA submit "$FIG1" --detach --width 160 --height 120 --spp 4 --tile 16 \
         --label "alice flood $i" 2>/dev/null)
    flood="$flood $id"
    i=$((i + 1))
done
set -- $flood
A1=$1 A2=$2 A20=${20}
check "alice queued 20 jobs" [ "$#" -eq 20 ] && [ -n "$A20" ]
bj=$(as $UB submit "$TINY" --detach --label "bob's small one" 2>/dev/null)
check "bob's job is accepted" [ -n "$bj" ]
# alice has rendered (her warm-up), bob has not: his job is first in line
check "bob's job is first in the queue (queue_pos 1)" \
    [ "$(field "$(as $UB --json status "$bj")" queue_pos)" = 1 ]
check "alice's first flood job is behind it (queue_pos 2)" \
    [ "$(field "$(as $UA --json status "$A1")" queue_pos)" = 2 ]
check "status says the host is paused" sh -c "'$T_TMP/bin/tessera' --server '$S' status $bj | grep -q 'host: *paused'"

# --- bob tries every verb on alice's job (job_visibility summary) ---------
j=$(as $UB --json status "$A1")
check "bob sees alice's job's owner and state" [ "$(field "$j" owner)" = "$UA" ] && [ "$(field "$j" state)" = queued ]
check "but not its label or scene (hidden)" [ "$(field "$j" label)" = "" ] && \
    [ "$(field "$j" scene)" = "" ] && [ "$(field "$j" hidden)" = true ]
check "bob's list shows alice's jobs without labels" sh -c "
    runuser -u $UB -- '$T_TMP/bin/tessera' --server '$S' list | grep -E '^ *$A1 +$UA ' | grep -vq 'alice flood'"
check_fails "bob cannot cancel alice's job: 77" 77 "belongs to $UA; only its owner and admins may cancel it" \
    as $UB cancel "$A1"
check_fails "bob cannot re-prioritise it: 77" 77 "belongs to $UA" as $UB priority "$A1" 50
check_fails "bob cannot fetch its image: 77" 77 "only its owner and admins may fetch" \
    as $UB fetch "$A1" -o "$T_TMP/images/bob-took.exr"
check "and nothing was written" test ! -e "$T_TMP/images/bob-took.exr"
check_fails "bob cannot wait on it either (a stream of it): 77" 77 "belongs to $UA" as $UB wait "$A1"
check_fails "bob cancelling alice's jobs by --user: 77 for each" 77 "belongs to $UA" \
    as $UB cancel --user $UA --state queued
check "none of alice's jobs was cancelled" sh -c "[ \$('$B/tessera' --server '$S' --json list --state cancelled | wc -l) -eq 0 ]"
check_fails "bob cannot pause the host: 77" 77 "is for admins" as $UB admin pause
check_fails "alice cannot give a priority above 100: 77" 77 "priorities above 100 are for admins" \
    as $UA priority "$A20" 150
check "bob's list --user alice has her jobs" sh -c "
    runuser -u $UB -- '$T_TMP/bin/tessera' --server '$S' --json list --user $UA | grep -q '\"job\":$A1,'"
check "but none of their labels" sh -c "
    ! runuser -u $UB -- '$T_TMP/bin/tessera' --server '$S' --json list --user $UA | grep -Eq 'alice (flood|warm-up)'"

# carol is in the admin group
check "carol (admin group) may cancel alice's last job" sh -c "
    runuser -u $UC -- '$T_TMP/bin/tessera' --server '$S' cancel $A20 | grep -q cancelled"
check "the cancel is logged with who did it" \
    grep -q "job $A20 (${UA}'s) cancelled by $UC \[ACTION=cancel USER=$UC JOB=$A20\]" "$D_LOG"
check "an admin sees alice's labels" [ "$(field "$(as $UC --json status "$A1")" label)" = "alice flood 1" ]

# --- release: bob's job ends before alice's second one does ----------------
as $UC -q admin resume
check "resume is logged with who did it" grep -q "resume by $UC \[ACTION=resume USER=$UC\]" "$D_LOG"
check "bob's job finishes" as $UB -q wait "$bj"
# the worker logs "done" after the END went out: wait for the line
check "the log says so" wait_log "job $bj done" 1
# the order of events in the log, not a clock: bob's end comes before
# alice's second job ends (her first runs while he waits for nothing)
check "bob's job ended before alice's second job did" sh -c "
    b=\$(grep -n 'job $bj done' '$D_LOG' | head -n 1 | cut -d: -f1)
    a=\$(grep -n 'job $A2 done' '$D_LOG' | head -n 1 | cut -d: -f1)
    [ -n \"\$b\" ] && { [ -z \"\$a\" ] || [ \"\$b\" -lt \"\$a\" ]; }"
check "and before alice's second job even started" sh -c "
    b=\$(grep -n 'job $bj done' '$D_LOG' | head -n 1 | cut -d: -f1)
    a=\$(grep -n 'job $A2 started' '$D_LOG' | head -n 1 | cut -d: -f1)
    [ -n \"\$b\" ] && { [ -z \"\$a\" ] || [ \"\$b\" -lt \"\$a\" ]; }"
check "bob fetches his own image" as $UB -q fetch "$bj" -o "$T_TMP/images/bob.exr"

# held again, and no tile in flight: nothing changes state by itself now
"$B/tessera" --server "$S" -q admin pause
check "the workers are idle once paused" wait_until 800 sh -c \
    "'$B/tessera' --server '$S' --json admin info | grep -q '\"busy\":0,'"
# an admin's priority above 100 goes ahead of every user's share
a21=$(as $UA submit "$TINY" --detach 2>/dev/null)
check "root raises alice's new job $a21 to 150" sh -c "'$B/tessera' --server '$S' priority $a21 150 | grep -q 'priority 150'"
check "it is next in the queue" [ "$(field "$(as $UA --json status "$a21")" queue_pos)" = 1 ]

# --- quotas ([user NAME] sections) ----------------------------------------
# alice may have 21 jobs queued, running or blocked: fill up to it
active=$(as $UA --json list --mine --state active | wc -l)
while [ "$active" -lt 21 ]; do
    as $UA submit "$TINY" --detach -q >/dev/null || break
    active=$((active + 1))
done
check "alice has 21 active jobs" [ "$(as $UA --json list --mine --state active | wc -l)" -eq 21 ]
check_fails "alice's 22nd active job: LIMIT naming her quota, 69" 69 \
    "$UA already has 21 jobs queued or running, and 21 is the limit \(max_jobs_per_user\)" \
    as $UA submit "$TINY" --detach
check_fails "bob's job over his max_job_samples: LIMIT, 69" 69 \
    "per job of $UB \(max_job_samples\)" \
    as $UB submit "$FIG1" --width 400 --height 300 --spp 4 --detach
check_fails "bob's job over his max_spool_per_user (1 MiB): LIMIT, 69" 69 \
    "the limit is 1 MiB \(max_spool_per_user\)" \
    as $UB submit "$TINY" --width 300 --height 300 --float --detach
check "carol has the top-level quota: her job is accepted" sh -c "
    runuser -u $UC -- '$T_TMP/bin/tessera' --server '$S' submit '$TINY' --width 300 --height 300 --float --detach"

# --- job_visibility private, then open (a reload) -----------------------
printf 'job_visibility = private\nadmin_group = %s\n' "$GA" >"$CONF"
_n=$(grep -c 'configuration reloaded' "$D_LOG")
kill -HUP "$D_PID"
wait_log 'configuration reloaded' $((_n + 1))
check "private: bob's list has none of alice's jobs" sh -c "
    ! runuser -u $UB -- '$T_TMP/bin/tessera' --server '$S' --json list | grep -q '\"owner\":\"$UA\"'"
check "private: bob's list has his own" sh -c "
    runuser -u $UB -- '$T_TMP/bin/tessera' --server '$S' --json list | grep -q '\"job\":$bj,'"
check_fails "private: alice's job is no job to bob: 66" 66 "no job $A1" as $UB status "$A1"
check_fails "private: nor to cancel: 66" 66 "no job $A1" as $UB cancel "$A1"
check_fails "private: bob's list --user alice is empty" 0 "no jobs" as $UB list --user $UA
printf 'job_visibility = open\nadmin_group = %s\n' "$GA" >"$CONF"
_n=$(grep -c 'configuration reloaded' "$D_LOG")
kill -HUP "$D_PID"
wait_log 'configuration reloaded' $((_n + 1))
check "open: bob sees alice's label" [ "$(field "$(as $UB --json status "$a0")" label)" = "alice warm-up" ]
check "open: bob may fetch alice's finished image" as $UB -q fetch "$a0" -o "$T_TMP/images/bob-open.exr"
check_fails "open: bob still cannot cancel alice's job: 77" 77 "belongs to $UA" as $UB cancel "$A1"

"$B/tessera" --server "$S" -q cancel --user $UA
"$B/tessera" --server "$S" -q cancel --user $UC
stop_daemon
check "the daemon stops cleanly" [ "$D_STATUS" -eq 0 ]
finish users
