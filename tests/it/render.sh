#!/bin/sh
# render.sh -- the one-shot renderer as a user runs it: every shipped scene
# renders, the EXR reads back through OpenEXRCore and exrheader, images are
# bit-identical whatever the thread count, tile size and tile order, and bad
# command lines fail with the documented exit codes.
. tests/lib.sh

# every scene in scenes/ renders (the big ones at a reduced size: this is
# about rendering without error, not about speed)
for s in scenes/*.json; do
    n=$(basename "$s" .json)
    check "render $n" "$TESSERAD" render "$s" -o "$T_TMP/$n.exr" -q \
        --width 320 --height 180
    check "$n: exrheader accepts it" exrheader "$T_TMP/$n.exr"
    check "$n: reads back 320x180 half rle" sh -c \
        "[ \"\$('$EXRCHECK' info '$T_TMP/$n.exr')\" = '320 180 64 64 half rle' ]"
    check "$n: all pixels finite" sh -c \
        "'$EXRCHECK' stats '$T_TMP/$n.exr' | awk '{ exit (\$4 != 0) }'"
done

# the generated ~1M-triangle mesh scene
check "mkmesh writes the mesh scene" "$B/mkmesh" -n 1000000 -o "$T_TMP/mesh1m"
check "render the 1M mesh scene" "$TESSERAD" render "$T_TMP/mesh1m.json" \
    -o "$T_TMP/mesh.exr" -q --width 160 --height 90

# full-size figure at its own resolution, with a preview
check "fig3 at its own size" "$TESSERAD" render scenes/fig3.json \
    -o "$T_TMP/fig3.exr" --preview "$T_TMP/fig3.png" -q
check "fig3 is 480x270" sh -c \
    "'$EXRCHECK' info '$T_TMP/fig3.exr' | grep -q '^480 270 '"
check "preview is a PNG" sh -c \
    "head -c 8 '$T_TMP/fig3.png' | od -An -tx1 | grep -q '89 50 4e 47 0d 0a 1a 0a'"

# channels as exrheader (the C++ library) sees them
check "exrheader lists R G B A as half" sh -c "exrheader '$T_TMP/fig3.exr' |
    grep -c '^ *[RGBA], 16-bit floating-point' | grep -qx 4"
check "exrheader: tiled 64x64, random y" sh -c "exrheader '$T_TMP/fig3.exr' |
    grep -q 'tile size 64 by 64' && exrheader '$T_TMP/fig3.exr' | grep -q 'random y'"
# Tessera writes RLE chunks itself: the C++ library must decode every pixel
# (exrmaketiled reads the whole image) to what OpenEXRCore reads
check "the C++ library decodes Tessera's RLE pixels" sh -c \
    "exrmaketiled '$T_TMP/fig3.exr' '$T_TMP/fig3-cpp.exr' >/dev/null &&
     '$EXRCHECK' same '$T_TMP/fig3.exr' '$T_TMP/fig3-cpp.exr'"

# pixels that read back are the analytic answer: a diffuse sphere seen and
# lit head on from d = 4 gives kd * color * energy / d^2 at the centre
cat >"$T_TMP/centre.json" <<'JSON'
{"render": {"width": 33, "height": 33, "spp": 1, "depth": 1},
 "camera": {"position": [0, 0, 5], "look_at": [0, 0, 0], "up": [0, 1, 0], "fov": 20},
 "lights": [{"position": [0, 0, 5], "color": [1, 0.5, 0.25], "energy": 100}],
 "objects": [{"type": "sphere", "radius": 1,
   "material": {"diffuse_color": [0.5, 0.5, 0.5], "specular_color": [0, 0, 0]}}]}
JSON
check "centre pixel scene renders (float)" "$TESSERAD" render "$T_TMP/centre.json" \
    -o "$T_TMP/centre.exr" -q --float --tile 16
check "centre pixel is kd*I/d^2 = (3.125, 1.5625, 0.78125, 1)" sh -c \
    "[ \"\$('$EXRCHECK' pixel '$T_TMP/centre.exr' 16 16)\" = '3.125 1.5625 0.78125 1' ]"
check "a corner pixel sees the black background" sh -c \
    "[ \"\$('$EXRCHECK' pixel '$T_TMP/centre.exr' 0 0)\" = '0 0 0 1' ]"

# determinism: threads x tile size x order, float output, 4 spp
"$TESSERAD" render scenes/fig3.json -o "$T_TMP/d0.exr" -q --float --spp 4 \
    --threads 1 --order rows --tile 64
i=1
for v in "--threads 2 --order shuffle --tile 64" \
         "--threads 2 --order reverse --tile 16" \
         "--threads 1 --order spiral --tile 32"; do
    # shellcheck disable=SC2086
    "$TESSERAD" render scenes/fig3.json -o "$T_TMP/d$i.exr" -q --float --spp 4 $v
    check "bit-identical with $v" "$EXRCHECK" same "$T_TMP/d0.exr" "$T_TMP/d$i.exr"
    i=$((i + 1))
done
check "spp 5 (not a square) is deterministic too" sh -c "
    '$TESSERAD' render scenes/spheres.json -o '$T_TMP/s1.exr' -q --float --spp 5 --width 96 --height 54 --threads 1 --order rows &&
    '$TESSERAD' render scenes/spheres.json -o '$T_TMP/s2.exr' -q --float --spp 5 --width 96 --height 54 --threads 2 --order shuffle --tile 8 &&
    '$EXRCHECK' same '$T_TMP/s1.exr' '$T_TMP/s2.exr'"

# every compression the writer offers gives a file exrheader accepts
for c in none rle zips zip piz pxr24 b44 b44a; do
    check "compression $c" sh -c "'$TESSERAD' render scenes/fig3.json -o '$T_TMP/c.exr' -q \
        --width 100 --height 60 --compression $c && exrheader '$T_TMP/c.exr' >/dev/null &&
        '$EXRCHECK' info '$T_TMP/c.exr' | grep -q ' $c\$'"
done

# bad command lines and bad scenes
check_fails "no output" 64 "no output file" "$TESSERAD" render scenes/fig3.json
check_fails "missing scene" 66 "nonexistent.json: No such file" \
    "$TESSERAD" render "$T_TMP/nonexistent.json" -o "$T_TMP/x.exr"
check_fails "bad spp" 64 "--spp: expected an integer 1..4096" \
    "$TESSERAD" render scenes/fig3.json -o "$T_TMP/x.exr" --spp 0
check_fails "bad compression" 64 "unknown 'dwaa'" \
    "$TESSERAD" render scenes/fig3.json -o "$T_TMP/x.exr" --compression dwaa
printf '{"camera": {"position": [0,-5,1], "look_at": [0,0,0]},\n "objects": [{"type": "sphere", "radius": -1}]}\n' >"$T_TMP/bad.json"
check_fails "bad scene names the path" 65 "bad.json:2:.*objects\[0\]\.radius" \
    "$TESSERAD" render "$T_TMP/bad.json" -o "$T_TMP/x.exr"
check "no output left behind by a failed render" sh -c "[ ! -e '$T_TMP/x.exr' ]"
check_fails "unwritable output" 73 "" \
    "$TESSERAD" render scenes/fig3.json -o /nonexistent-dir/x.exr -q

# outputs that are not regular files are written into, never replaced
# (a device made here, never the machine's own /dev/null)
"$TESSERAD" render scenes/tiny.json -o "$T_TMP/plain.exr" --threads 1 -q
mkfifo "$T_TMP/fifo"
timeout 60 cat "$T_TMP/fifo" >"$T_TMP/from-fifo.exr" &
cat_pid=$!
check "-o FIFO: renders" "$TESSERAD" render scenes/tiny.json -o "$T_TMP/fifo" --threads 1 -q
wait $cat_pid
check "-o FIFO: still a FIFO" test -p "$T_TMP/fifo"
check "-o FIFO: the reader got the whole EXR" \
    "$EXRCHECK" same "$T_TMP/from-fifo.exr" "$T_TMP/plain.exr"
check "-o -: the EXR goes to standard output" sh -c \
    "'$TESSERAD' render scenes/tiny.json -o - --threads 1 -q >'$T_TMP/stdout.exr' &&
     '$EXRCHECK' same '$T_TMP/stdout.exr' '$T_TMP/plain.exr'"
if [ "$(id -u)" -eq 0 ]; then
    mknod -m 666 "$T_TMP/null" c 1 3
    check "-o a character device (as root): renders" \
        "$TESSERAD" render scenes/tiny.json -o "$T_TMP/null" -q
    check "-o a character device: still that device" sh -c \
        "[ -c '$T_TMP/null' ] && [ \"\$(stat -c %t:%T '$T_TMP/null')\" = 1:3 ]"
else
    echo "render: skipped the device output check: mknod needs root"
fi
check "no temporary file is left beside the outputs" sh -c \
    "! ls '$T_TMP' | grep -q '\.tmp\.'"
check_fails "-o a directory: refused before rendering" 73 "is a directory" \
    "$TESSERAD" render scenes/tiny.json -o "$T_TMP"

finish render
