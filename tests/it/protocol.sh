#!/bin/sh
# protocol.sh -- TSRP as PROTOCOL.md specifies it, tested against the live
# daemon by clients written from the document alone: pyclient.py (submit,
# upload, stream, writes the EXR container itself) must produce pixels
# bit-identical to the one-shot renderer; abuse.py misbehaves in every way
# the spec names and checks each reaction; afterwards the daemon must still
# be alive and render a job for a well-behaved client.
#
# Run from the repository root: B=build sh tests/it/protocol.sh
. tests/lib.sh

PY=${PYTHON:-python3}
pyc() { "$PY" tests/it/pyclient.py "$@"; }

if ! $PY -c 'import sys; sys.exit(sys.version_info < (3, 7))' 2>/dev/null; then
    fail "python3 (3.7 or later) is needed"
    finish protocol
    exit 1
fi

# the reference image: the one-shot renderer, default half, RLE, 64x64
check "one-shot reference render" "$TESSERAD" render scenes/fig3.json \
    -o "$T_TMP/ref.exr" -q --width 160 --height 90

# a short handshake timeout keeps abuse.py's handshake cases quick
start_daemon --handshake-timeout 2 || { fail "daemon start"; finish protocol; exit 1; }

# -- pyclient over TCP
check "pyclient submit over TCP" pyc --server "$D_ADDR" -q submit \
    scenes/fig3.json -o "$T_TMP/tcp.exr" --width 160 --height 90
JOB=$(cat "$T_TMP/out")
check "pyclient printed the job id" sh -c "[ '$JOB' -gt 0 ] 2>/dev/null"
check "exrcheck reads pyclient's EXR as 160x90 half rle" sh -c \
    "[ \"\$('$EXRCHECK' info '$T_TMP/tcp.exr')\" = '160 90 64 64 half rle' ]"
check "exrheader accepts pyclient's EXR" exrheader "$T_TMP/tcp.exr"
check "exrheader: tiled, random y, 64x64 tiles, A B G R half" sh -c "
    exrheader '$T_TMP/tcp.exr' >'$T_TMP/hdr' &&
    grep -q 'flags 0x200' '$T_TMP/hdr' &&
    grep -q 'lineOrder (type lineOrder): random y' '$T_TMP/hdr' &&
    grep -q 'tile size 64 by 64 pixels' '$T_TMP/hdr' &&
    grep -q 'single level' '$T_TMP/hdr' &&
    grep -q 'dataWindow (type box2i): (0 0) - (159 89)' '$T_TMP/hdr' &&
    [ \"\$(grep -c '16-bit floating-point, sampling 1 1' '$T_TMP/hdr')\" = 4 ]"
check "pyclient's pixels are bit-identical to the one-shot render" \
    "$EXRCHECK" same "$T_TMP/tcp.exr" "$T_TMP/ref.exr"

# -- over the Unix socket, and the same job fetched again with ATTACH
check "pyclient submit over the Unix socket" pyc --server "$D_SOCK" -q \
    submit scenes/fig3.json -o "$T_TMP/unix.exr" --width 160 --height 90
check "Unix socket image is bit-identical too" \
    "$EXRCHECK" same "$T_TMP/unix.exr" "$T_TMP/ref.exr"
check "pyclient fetch (ATTACH) of the finished job" pyc --server "$D_ADDR" \
    -q fetch "$JOB" -o "$T_TMP/fetch.exr"
check "fetched image is bit-identical" \
    "$EXRCHECK" same "$T_TMP/fetch.exr" "$T_TMP/ref.exr"

# -- float, PIZ, 32x32 tiles
check "pyclient float piz 32x32" pyc --server "$D_ADDR" -q submit \
    scenes/fig3.json -o "$T_TMP/f.exr" --width 160 --height 90 --float \
    --compression piz --tile 32
check "one-shot float piz 32x32" "$TESSERAD" render scenes/fig3.json \
    -o "$T_TMP/fref.exr" -q --width 160 --height 90 --float \
    --compression piz --tile 32
check "float piz image is bit-identical" \
    "$EXRCHECK" same "$T_TMP/f.exr" "$T_TMP/fref.exr"
check "float piz image is 160 90 32 32 float piz" sh -c \
    "[ \"\$('$EXRCHECK' info '$T_TMP/f.exr')\" = '160 90 32 32 float piz' ]"

# -- a mesh attachment (uploaded after the scene, across DATA frames)
if [ -x "$B/mkmesh" ]; then
    check "mkmesh writes a 100k-triangle mesh" "$B/mkmesh" -n 100000 \
        -o "$T_TMP/mesh"
    check "pyclient submits the scene with its .tmsh attachment" pyc \
        --server "$D_ADDR" -q submit "$T_TMP/mesh.json" \
        -o "$T_TMP/mesh.exr" --width 160 --height 90
    check "one-shot render of the mesh scene" "$TESSERAD" render \
        "$T_TMP/mesh.json" -o "$T_TMP/meshref.exr" -q --width 160 --height 90
    check "mesh image is bit-identical" \
        "$EXRCHECK" same "$T_TMP/mesh.exr" "$T_TMP/meshref.exr"
fi

# -- a bad scene: BAD_SCENE reported with file:line:col
printf '{\n  "camera": {"position": [0, -10, 2], "look_at": [0, 0, 0]},\n  "objects": [{"type": "sphere", "radius": -1}]\n}\n' >"$T_TMP/bad.json"
check_fails "pyclient reports BAD_SCENE" 1 \
    'BAD_SCENE: bad\.json:3:[0-9]+: objects\[0\]\.radius' \
    pyc --server "$D_ADDR" -q submit "$T_TMP/bad.json" -o "$T_TMP/bad.exr"

# -- abuse
$PY tests/it/abuse.py --server "$D_ADDR" --socket "$D_SOCK" --pid "$D_PID" \
    --handshake-timeout 2 >"$T_TMP/abuse.out" 2>&1
rc=$?
cat "$T_TMP/abuse.out"
if [ $rc -eq 0 ] && grep -q '^abuse: [0-9]* passed, 0 failed' "$T_TMP/abuse.out"; then
    ok
else
    fail "abuse.py: exit $rc, $(grep '^abuse:' "$T_TMP/abuse.out" | tail -n 1)"
fi

# -- after all that, the daemon is alive and serves a well-behaved client
check "daemon still running after the abuse" kill -0 "$D_PID"
check "pyclient submit after the abuse" pyc --server "$D_ADDR" -q submit \
    scenes/fig3.json -o "$T_TMP/after.exr" --width 160 --height 90
check "image after the abuse is bit-identical" \
    "$EXRCHECK" same "$T_TMP/after.exr" "$T_TMP/ref.exr"
check "pyclient ping after the abuse" pyc --server "$D_SOCK" ping

stop_daemon TERM
check "daemon stops cleanly on SIGTERM (exit $D_STATUS)" [ "$D_STATUS" -eq 0 ]
D_PID=
finish protocol
