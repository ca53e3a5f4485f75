# valgrind.sh -- the renderer under valgrind memcheck: every scene, small
# frames, one thread, and the renderer's unit tests. Valgrind's CPU has no
# AVX-512, so Embree takes its AVX2 kernels here: the closest thing to a
# lab CPU on a machine that has AVX-512, and it sees uninitialised data
# handed to a library, which the sanitizers do not. Normal build only.
. tests/lib.sh

case "$B" in *san*)
    echo "valgrind: skipped: the ASan build cannot run under valgrind"
    finish valgrind; exit $? ;;
esac
if ! command -v valgrind >/dev/null 2>&1; then
    echo "valgrind: not installed (tools/deps.sh installs it)" >&2
    fail "valgrind is missing"; finish valgrind; exit 1
fi
VG="valgrind -q --error-exitcode=99 --leak-check=full --show-leak-kinds=definite --errors-for-leak-kinds=definite"

isa=$($VG "$TESSERAD" --version 2>"$T_TMP/vg.err" | sed -n 's/^embree isa: //p')
check "under valgrind Embree runs narrower than AVX-512 ($isa)" sh -c \
    "[ -n '$isa' ] && [ '$isa' != avx512 ]"
for s in scenes/*.json; do
    n=$(basename "$s" .json)
    r=0
    # shellcheck disable=SC2086
    $VG "$TESSERAD" render "$s" -o "$T_TMP/$n.exr" --width 64 --height 36 --threads 1 \
        -q 2>"$T_TMP/$n.vg" || r=$?
    check "$n under memcheck: no error (exit $r)" sh -c "[ $r -eq 0 ] && [ ! -s '$T_TMP/$n.vg' ]"
    [ $r -eq 0 ] || sed 's/^/    /' "$T_TMP/$n.vg" | head -20 >&2
    "$TESSERAD" render "$s" -o "$T_TMP/$n-ref.exr" --width 64 --height 36 --threads 1 -q
    check "$n under memcheck: the same bits as outside it" \
        "$EXRCHECK" same "$T_TMP/$n.exr" "$T_TMP/$n-ref.exr"
done
for t in test_shade test_scene; do
    r=0
    case $t in
        test_scene) $VG "$B/tests/$t" tests/bad-scenes >"$T_TMP/$t.out" 2>&1 || r=$? ;;
        *) $VG "$B/tests/$t" >"$T_TMP/$t.out" 2>&1 || r=$? ;;
    esac
    check "$t under memcheck (exit $r)" [ $r -eq 0 ]
    [ $r -eq 0 ] || tail -n 20 "$T_TMP/$t.out" | sed 's/^/    /' >&2
done
finish valgrind
