#!/bin/sh
# soak.sh -- the tests again and again on a busy machine (issue #11): the
# normal build's suite (`sh tests/run.sh build`) N times in a row while CPU
# hogs keep every core busy, then `make check` M times, hogs still running.
# A test that races the machine instead of waiting for a state shows here.
#
#   sh tests/soak.sh [--runs N] [--check-runs M] [--no-hog] [--fresh]
#                    [--out DIR]
#
#   --runs N        runs of tests/run.sh (default 10)
#   --check-runs M  runs of make check after them (default 3; 0: none)
#   --no-hog        no CPU hogs
#   --fresh         clone this repository's HEAD (committed work only) into
#                   a temporary folder and run there, as a fresh clone would
#   --out DIR       where each run's output is kept (default: a new folder
#                   under $TMPDIR); a failed run's is named in its line
#
# Prints one line per run (ok or FAILED, seconds) and a summary; exits 1 if
# any run failed, 64 on a bad command line. The hogs are `sh -c 'while :;
# do :; done'` loops at normal priority, one per online CPU, killed on exit.
set -u

RUNS=10
CHECK_RUNS=3
HOG=1
FRESH=0
OUT=
usage() {
    sed -n '7,16p' "$0" | sed 's/^# \{0,1\}//'
}
count() {
    case "$2" in ''|*[!0-9]*) echo "soak: $1: expected a count, got '$2'" >&2; exit 64 ;; esac
}
while [ $# -gt 0 ]; do
    case "$1" in
        --runs|--check-runs|--out)
            [ $# -ge 2 ] || { echo "soak: $1 needs a value" >&2; exit 64; } ;;
    esac
    case "$1" in
        --runs) count "$1" "$2"; RUNS=$2; shift 2 ;;
        --check-runs) count "$1" "$2"; CHECK_RUNS=$2; shift 2 ;;
        --no-hog) HOG=0; shift ;;
        --fresh) FRESH=1; shift ;;
        --out) OUT=$2; shift 2 ;;
        -h|--help) usage; exit 0 ;;
        *) echo "soak: unknown option '$1'" >&2; usage >&2; exit 64 ;;
    esac
done

ROOT=$(cd "$(dirname "$0")/.." && pwd)
OUT_MADE=0
if [ -z "$OUT" ]; then
    OUT=$(mktemp -d "${TMPDIR:-/tmp}/tessera-soak.XXXXXX") || exit 1
    OUT_MADE=1
else
    mkdir -p "$OUT" || exit 1
fi
OUT=$(cd "$OUT" && pwd)
HOGS=""
CLONE=""
cleanup() {
    for p in $HOGS; do kill "$p" 2>/dev/null; done
    for p in $HOGS; do wait "$p" 2>/dev/null; done
    HOGS=""
    [ -n "$CLONE" ] && rm -rf "$CLONE"
}
trap cleanup EXIT
trap 'exit 130' INT TERM HUP

if [ "$FRESH" -eq 1 ]; then
    CLONE=$OUT/clone
    rm -rf "$CLONE"
    if ! git clone -q "$ROOT" "$CLONE"; then
        echo "soak: cannot clone $ROOT" >&2
        exit 1
    fi
    cd "$CLONE" || exit 1
    echo "soak: a fresh clone of $(git -C "$CLONE" rev-parse --short HEAD) in $CLONE"
else
    cd "$ROOT" || exit 1
    echo "soak: the work tree $ROOT"
fi
echo "soak: outputs in $OUT"
if ! make -j2 all >"$OUT/build.log" 2>&1; then
    echo "soak: the build failed, see $OUT/build.log" >&2
    exit 1
fi

ncpu=$(getconf _NPROCESSORS_ONLN 2>/dev/null || echo 2)
start_hogs() {
    [ "$HOG" -eq 1 ] || return 0
    HOGS=""
    i=0
    while [ $i -lt "$ncpu" ]; do
        sh -c 'while :; do :; done' &
        HOGS="$HOGS $!"
        i=$((i + 1))
    done
}
# hogs_alive: every hog still spins (else the run was not under load)
hogs_alive() {
    for p in $HOGS; do kill -0 "$p" 2>/dev/null || return 1; done
}
start_hogs
[ "$HOG" -eq 1 ] && echo "soak: $ncpu CPU hogs running (pids$HOGS)"

failed=0
runs_ok=0
checks_ok=0
# one NAME N TOTAL CMD...: runs CMD, output to $OUT/NAME-N.log, one line
one() {
    _name=$1; _n=$2; _total=$3; shift 3
    _log=$OUT/$_name-$_n.log
    _t0=$(date +%s)
    "$@" >"$_log" 2>&1
    _rc=$?
    _dt=$(( $(date +%s) - _t0 ))
    _load=""
    if [ "$HOG" -eq 1 ] && ! hogs_alive; then
        _load=" (a CPU hog had died: not all of it under load)"
        cleanup
        start_hogs
    fi
    _total_line=$(grep -E '^total: [0-9]+ passed, [0-9]+ failed' "$_log" | tail -n 1)
    if [ $_rc -eq 0 ]; then
        printf 'soak: %s %d/%d: ok (%d s)%s %s\n' "$_name" "$_n" "$_total" "$_dt" \
            "$_load" "$_total_line"
        rm -f "$_log"
        return 0
    fi
    printf 'soak: %s %d/%d: FAILED, exit %d (%d s)%s, output kept in %s\n' "$_name" \
        "$_n" "$_total" "$_rc" "$_dt" "$_load" "$_log"
    # the suites that failed, as run.sh prints them
    grep -E '^[A-Za-z0-9_.-]+: [0-9]+ passed, [0-9]+ failed +FAILED' "$_log" |
        sed 's/^/soak:     /'
    failed=$((failed + 1))
    return 1
}

i=1
while [ $i -le "$RUNS" ]; do
    one run.sh "$i" "$RUNS" sh tests/run.sh build && runs_ok=$((runs_ok + 1))
    i=$((i + 1))
done
i=1
while [ $i -le "$CHECK_RUNS" ]; do
    one make-check "$i" "$CHECK_RUNS" make check && checks_ok=$((checks_ok + 1))
    i=$((i + 1))
done

echo "soak: tests/run.sh passed $runs_ok of $RUNS, make check $checks_ok of $CHECK_RUNS;" \
    "$([ "$HOG" -eq 1 ] && echo "$ncpu CPU hogs" || echo "no CPU hog")"
[ "$failed" -eq 0 ] || echo "soak: failed runs' output is in $OUT"
[ "$failed" -eq 0 ] || exit 1
# all passed: nothing worth keeping
[ -n "$CLONE" ] && rm -rf "$CLONE" && CLONE=""
rm -f "$OUT/build.log"
[ "$OUT_MADE" -eq 1 ] && rmdir "$OUT" 2>/dev/null
exit 0
