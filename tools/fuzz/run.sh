#!/bin/sh
# run.sh [-fresh] BUILD_DIR SECONDS NAME... -- runs each libFuzzer harness
# BUILD_DIR/fuzz/NAME for SECONDS on a copy of its corpus, made in
# BUILD_DIR/fuzz/corpus/NAME from tests/fuzz/NAME/ (seeds and regress/),
# with the dictionary tools/fuzz/NAME.dict when there is one.
# New inputs the fuzzer keeps stay in the copy (and serve the next run);
# with -fresh (make fuzz-smoke) the copy is BUILD_DIR/fuzz/smoke/NAME,
# made anew, so that the run takes as long whatever ran before.
# A crash, leak, UB report or broken promise is saved as
# BUILD_DIR/fuzz/NAME-crash-* (or -leak-, -timeout-, -oom-) and fails the
# run. Prints one line per harness with its executions, and its log when
# it fails. Used by make fuzz and make fuzz-smoke.
set -u
fresh=0
if [ "${1:-}" = -fresh ]; then fresh=1; shift; fi
B=$1
secs=$2
shift 2
status=0

for t in "$@"; do
    if [ $fresh = 1 ]; then
        corpus="$B/fuzz/smoke/$t"
        rm -rf "$corpus"
    else
        corpus="$B/fuzz/corpus/$t"
    fi
    log="$B/fuzz/$t.log"
    # the longest input worth trying: a few frames, scenes, small meshes;
    # config lines reach 4 KiB and more
    case "$t" in
        modbus) maxlen=1024 ;;
        config|scene) maxlen=8192 ;;
        *) maxlen=4096 ;;
    esac
    dict=
    [ -f "tools/fuzz/$t.dict" ] && dict="-dict=tools/fuzz/$t.dict"
    mkdir -p "$corpus"
    cp -R "tests/fuzz/$t/." "$corpus/"
    start=$(date +%s)
    if "$B/fuzz/$t" -max_total_time="$secs" -max_len="$maxlen" \
            -timeout=10 -rss_limit_mb=2048 -detect_leaks=1 \
            -print_final_stats=1 -artifact_prefix="$B/fuzz/$t-" $dict \
            "$corpus" >"$log" 2>&1; then
        r=ok
    else
        r=FAILED
        status=1
    fi
    runs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -n 1)
    printf 'fuzz %-8s %s: %s runs in %ss\n' "$t" "$r" "${runs:-?}" \
        "$(( $(date +%s) - start ))"
    if [ "$r" != ok ]; then tail -n 60 "$log" | sed 's/^/  | /'; fi
done
exit $status
