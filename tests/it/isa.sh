# isa.sh -- Tessera renders the same bits whatever instruction set Embree's
# kernels run at: every scene in scenes/ with Embree forced to each ISA this
# CPU can run, through the one-shot and once through the daemon. A render
# farm mixes CPU generations, and tiles from different machines end up in
# one image. Also the device configuration's errors and the ISA reports.
. tests/lib.sh
TESSERA="$B/tessera"

# What this CPU runs, from Embree's own start-up report (verbose=1 prints
# the targets it supports under "Config"): the widest is what it picks.
embree_widest() {
    "$TESSERAD" render scenes/tiny.json -o "$T_TMP/v.exr" -q --width 8 --height 8 \
        --embree-config "verbose=1${1:+,$1}" 2>/dev/null |
        sed -n '/Config/,$ s/^ *Targets *: \(.*\) (supported).*/\1/p' | head -n 1 |
        awk '{ print tolower($NF) }'
}
cpu=$(embree_widest "")
check "Embree reports what this CPU supports ($cpu)" [ -n "$cpu" ]
v=$("$TESSERAD" --version | sed -n 's/^embree isa: //p')
check "--version names the ISA Embree picks ($v, Embree: $cpu)" [ "$v" = "$cpu" ]
v2=$("$TESSERAD" --version --embree-config isa=sse4.2 | sed -n 's/^embree isa: //p')
w2=$(embree_widest isa=sse4.2)
check "--version --embree-config isa=sse4.2 says so ($v2, Embree: $w2)" \
    sh -c "[ '$v2' = sse4.2 ] && [ '$w2' = sse4.2 ]"

# the ISAs to compare: the default, and every narrower one the CPU has
isas="sse2 sse4.2"
case "$cpu" in avx2|avx512) isas="$isas avx avx2" ;; avx) isas="$isas avx" ;; esac

for s in scenes/*.json; do
    n=$(basename "$s" .json)
    "$TESSERAD" render "$s" -o "$T_TMP/$n-default.exr" --float --width 160 --height 90 \
        -q --stats-json "$T_TMP/$n-default.json"
    check "$n: --stats-json names the ISA" \
        grep -q "\"embree_isa\": \"$cpu\"" "$T_TMP/$n-default.json"
    for isa in $isas; do
        r=0
        "$TESSERAD" render "$s" -o "$T_TMP/$n-$isa.exr" --float --width 160 --height 90 \
            -q --embree-config "isa=$isa" --stats-json "$T_TMP/$n-$isa.json" || r=$?
        check "$n renders with isa=$isa (exit $r)" [ "$r" -eq 0 ]
        check "$n: isa=$isa gives the default's bits" \
            "$EXRCHECK" same "$T_TMP/$n-default.exr" "$T_TMP/$n-$isa.exr"
        check "$n: --stats-json says $isa" \
            grep -q "\"embree_isa\": \"$isa\"" "$T_TMP/$n-$isa.json"
    done
done
# the scenes' own frames on the narrowest kernels, also at 1 and 4 spp.
# (Not cornell at 1 spp: its pixel centres fall on the edges where two
# walls meet, where Embree's kernels decide differently per ISA; see
# docs/RENDERING.md.)
for s in scenes/tiny.json scenes/spheres.json scenes/cornell.json; do
    n=$(basename "$s" .json)
    spps="1 4 0"
    [ "$n" = cornell ] && spps=0
    for spp in $spps; do
        sppf=""; [ "$spp" -gt 0 ] && sppf="--spp $spp"
        # shellcheck disable=SC2086
        "$TESSERAD" render "$s" -o "$T_TMP/$n-$spp-d.exr" --float $sppf -q
        # shellcheck disable=SC2086
        "$TESSERAD" render "$s" -o "$T_TMP/$n-$spp-s.exr" --float $sppf -q \
            --embree-config isa=sse4.2
        check "$n at its own size ($sppf): sse4.2 gives the default's bits" \
            "$EXRCHECK" same "$T_TMP/$n-$spp-d.exr" "$T_TMP/$n-$spp-s.exr"
    done
done

# the EXR packer's narrow path (scalar halves) writes the wide path's bytes
for c in rle zip piz none; do
    "$TESSERAD" render scenes/fig3.json --width 200 --height 120 --threads 1 \
        --order rows --compression $c -o "$T_TMP/wide-$c.exr" -q
    TESSERA_EXRIO_NARROW=1 "$TESSERAD" render scenes/fig3.json --width 200 --height 120 \
        --threads 1 --order rows --compression $c -o "$T_TMP/narrow-$c.exr" -q
    check "TESSERA_EXRIO_NARROW=1, $c: the same file, byte for byte" \
        cmp "$T_TMP/wide-$c.exr" "$T_TMP/narrow-$c.exr"
done

# the binaries run on any x86-64: no instruction past SSE2 outside the one
# function chosen at run time (the F16C packer)
if command -v objdump >/dev/null 2>&1; then
    for b in tesserad tessera; do
        wide=$(objdump -d --no-show-raw-insn "$B/$b" | awk '
            /^[0-9a-f]+ <.*>:$/ { fn = $2 }
            /^ *[0-9a-f]+:\t(v[a-z]|andn |bextr|blsi|blsr|bzhi|lzcnt|pdep|pext|sarx|shlx|shrx|mulx|popcnt|crc32|pcmp[ei]str|ptest|pblend|pshufb|palignr|roundss|roundsd|roundps|pmulld|pminsd|pmaxsd)/ {
                if (fn != "<halves_f16c>:") print fn, $2 }' | sort -u | head -5)
        check "$b: nothing wider than SSE2 but the F16C packer${wide:+ ($wide)}" [ -z "$wide" ]
    done
fi

# refusals: what and where
check_fails "an unknown ISA name" 64 "isa: expected sse2, sse4.2, avx, avx2 or avx512, got 'avx3'" \
    "$TESSERAD" render scenes/tiny.json -o "$T_TMP/x.exr" --embree-config isa=avx3
check_fails "an unknown key" 64 "expected KEY=VALUE .*got 'iza=avx2'" \
    "$TESSERAD" render scenes/tiny.json -o "$T_TMP/x.exr" --embree-config iza=avx2
printf 'embree_config = isa=sse9\n' >"$T_TMP/isa.conf"
check_fails "a bad embree_config in the config file names file and line" 64 \
    "isa.conf:1: embree_config: isa: expected" "$TESSERAD" --config "$T_TMP/isa.conf"
if [ "$cpu" != avx512 ]; then
    check_fails "an ISA the CPU lacks" 64 "isa=avx512: this CPU runs at most $cpu" \
        "$TESSERAD" render scenes/tiny.json -o "$T_TMP/x.exr" --embree-config isa=avx512
fi

# the daemon with a narrower ISA: same bits as the one-shot's default
start_daemon --threads 2 --embree-config isa=sse4.2 || exit 1
check "the ready line names the ISA" grep -q "embree isa sse4.2" "$D_LOG"
check "the daemon renders fig3 at sse4.2" "$TESSERA" -q submit scenes/fig3.json \
    --width 160 --height 90 -o "$T_TMP/d.exr"
"$TESSERAD" render scenes/fig3.json --width 160 --height 90 -o "$T_TMP/d-ref.exr" -q
check "... bit-identical to the one-shot at the default ISA" \
    "$EXRCHECK" same "$T_TMP/d.exr" "$T_TMP/d-ref.exr"
stop_daemon

# A job half rendered at one ISA and recovered by a daemon at another starts
# over: an image never mixes tiles of two ISAs (docs/RENDERING.md)
jget() {
    "$TESSERA" --json status "$1" 2>/dev/null |
        python3 -c 'import json,sys; print(json.load(sys.stdin)[sys.argv[1]])' "$2"
}
if [ "$cpu" != sse4.2 ] && [ "$cpu" != sse2 ]; then
    D_SPOOL=$T_TMP/spool-isa
    start_daemon --threads 1 --embree-config isa=sse4.2 || exit 1
    check "the queue is held" hold_queue
    j=$("$TESSERA" submit scenes/fig1.json --width 640 --height 360 --tile 16 -o "$T_TMP/h.exr" -q --detach)
    check "meta.json records the job's ISA" \
        grep -q '"embree_isa": "sse4.2"' "$D_SPOOL/jobs/$j/meta.json"
    # stepped, never released, until the job has tiles: it cannot finish
    n=0
    while [ $n -lt 100 ]; do
        step_queue || break
        n=$((n + 1))
        k=0     # the tiles taken in the step finish on their own
        while [ "$(jget "$j" tiles_done)" -lt 3 ] && [ $k -lt 20 ]; do
            k=$((k + 1)); done
        [ "$(jget "$j" tiles_done)" -ge 3 ] && break
    done
    jst=$(jget "$j" state); jdone=$(jget "$j" tiles_done); jn=$(jget "$j" tiles_total)
    check "the job is part way at sse4.2 after $n steps ($jst, $jdone of $jn tiles)" \
        sh -c "[ '$jst' = running ] && [ '$jdone' -ge 3 ] && [ '$jdone' -lt '$jn' ]"
    stop_daemon
    mark=$(wc -l <"$D_LOG")
    start_daemon --threads 2 || exit 1
    check "the job waits for its image" "$TESSERA" -q wait "$j"
    check "the log says its tiles are rendered again" sh -c \
        "tail -n +$((mark + 1)) '$D_LOG' | grep -q 'job $j: its tiles were rendered at sse4.2, this daemon runs $cpu: rendering them all again'"
    again=$(tail -n +$((mark + 1)) "$D_LOG" | grep -c "job $j: tile [0-9]* rendered")
    check "every tile was rendered again ($again of $jn)" [ "$again" -eq "$jn" ]
    check "meta.json records the new ISA" \
        grep -q "\"embree_isa\": \"$cpu\"" "$D_SPOOL/jobs/$j/meta.json"
    "$TESSERAD" render scenes/fig1.json --width 640 --height 360 --tile 16 -o "$T_TMP/h-ref.exr" -q
    check "the image is the one-shot's, bit for bit" sh -c \
        "'$TESSERA' fetch $j -o '$T_TMP/hf.exr' -q && '$EXRCHECK' same '$T_TMP/hf.exr' '$T_TMP/h-ref.exr'"
    stop_daemon

    # a finished job that lost tiles and still has its scene, recovered at
    # another ISA: it renders all its tiles again, not just the lost ones
    start_daemon --threads 1 || exit 1
    check "the queue is held" hold_queue
    k=$("$TESSERA" submit scenes/fig3.json --width 160 --height 90 --tile 32 \
        -o "$T_TMP/k.exr" -q --detach)
    cp "$D_SPOOL/jobs/$k/upload" "$T_TMP/k.upload"
    check "the queue is released" release_queue
    check "the job finishes at $cpu" "$TESSERA" -q wait "$k"
    stop_daemon
    cp "$T_TMP/k.upload" "$D_SPOOL/jobs/$k/upload"     # as if never given back
    python3 -c "
import sys
p = sys.argv[1]
b = bytearray(open(p, 'rb').read())
b[len(b) // 2] ^= 0xff
open(p, 'wb').write(b)" "$D_SPOOL/jobs/$k/tiles"
    mark=$(wc -l <"$D_LOG")
    start_daemon --threads 1 --embree-config isa=sse4.2 || exit 1
    check "... lost tiles and another ISA: it renders again" "$TESSERA" -q wait "$k"
    kn=$(jget "$k" tiles_total)
    again=$(tail -n +$((mark + 1)) "$D_LOG" | grep -c "job $k: tile [0-9]* rendered")
    check "... all $kn of its tiles, not just the lost ones ($again)" [ "$again" -eq "$kn" ]
    check "... and says why" sh -c "tail -n +$((mark + 1)) '$D_LOG' |
        grep -q 'job $k: its tiles were rendered at $cpu, this daemon runs sse4.2'"
    "$TESSERAD" render scenes/fig3.json --width 160 --height 90 --tile 32 \
        -o "$T_TMP/k-ref.exr" -q --embree-config isa=sse4.2
    check "... the image is sse4.2's" sh -c \
        "'$TESSERA' fetch $k -o '$T_TMP/kf.exr' -q && '$EXRCHECK' same '$T_TMP/kf.exr' '$T_TMP/k-ref.exr'"
    stop_daemon
fi
finish isa
