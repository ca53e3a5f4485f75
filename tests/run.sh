#!/bin/sh
# run.sh BUILD_DIR -- runs every test against the binaries in BUILD_DIR:
# the unit tests (build/tests/test_*), the replay of the fuzz corpora
# (build/tests/fuzz_*), then the black-box tests in tests/it/
# that drive the real programs. Prints each suite's line and a total.
set -u
B=${1:-build}
export B
log=$(mktemp)
status=0

run() {
    name=$1; shift
    start=$(date +%s)
    if "$@" >"$log.out" 2>&1; then r=ok; else r=FAILED; status=1; fi
    line=$(grep -E '^[A-Za-z0-9_.-]+: [0-9]+ passed, [0-9]+ failed' "$log.out" | tail -n 1)
    if [ -z "$line" ]; then
        # a suite that died before its summary counts as one failure
        line="$name: 0 passed, 1 failed"
        status=1
    fi
    echo "$line" >>"$log"
    printf '%-40s %s (%ss)\n' "$line" "$r" "$(( $(date +%s) - start ))"
    if [ "$r" != ok ]; then sed 's/^/  | /' "$log.out" | tail -n 40; fi
}

for t in "$B"/tests/test_*; do
    [ -x "$t" ] || continue
    case "$(basename "$t")" in
        test_scene) run test_scene "$t" tests/bad-scenes ;;
        *) run "$(basename "$t")" "$t" ;;
    esac
done
# the fuzz harnesses' plain builds replay their corpora (tests/fuzz/)
for t in "$B"/tests/fuzz_*; do
    [ -x "$t" ] || continue
    name=$(basename "$t")
    run "$name" "$t" "tests/fuzz/${name#fuzz_}"
done
for t in tests/it/*.sh; do
    [ -f "$t" ] || continue
    run "$(basename "$t" .sh)" sh "$t"
done

passed=$(awk -F'[:,]' '{ split($2, a, " "); p += a[1] } END { print p + 0 }' "$log")
failed=$(awk -F'[:,]' '{ split($3, a, " "); f += a[1] } END { print f + 0 }' "$log")
rm -f "$log" "$log.out"
echo "total: $passed passed, $failed failed"
[ "$failed" -eq 0 ] && [ "$status" -eq 0 ]
